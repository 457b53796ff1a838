#pragma once
/// The sensor-board link as a Session component: the live pipeline (live_pipeline.hpp) with the
/// sample source it reads.
///
/// Lifecycle (component.hpp): configure() makes the source (serial or CAN) and builds the
/// pipeline, validating the conversion and noise and training the bank's net; activate() opens
/// the device and starts the reader and processing threads; deactivate() stops and drains them;
/// cleanup() drops the pipeline. Recovery: a device that vanishes while active (a USB adapter
/// pulled, a CAN interface down) is reopened by the source itself with bounded backoff and
/// counted in the link's disconnects and reopens, without leaving kActive. A source error that it
/// cannot get past (the pipeline's kFailed) puts the link in kError; that needs the user (the
/// `recover sensors` command, or a restart).

#include <functional>
#include <memory>

#include "redlab/rig/component.hpp"
#include "redlab/rig/live_pipeline.hpp"
#include "redlab/rig/sample_source.hpp"

namespace redlab::rig {

class SensorLink final : public Component {
 public:
  /// `make_source` is called by configure() (the simulated rig's pty is known only by then).
  SensorLink(LivePipeline::Config config, std::function<std::unique_ptr<SampleSource>()> make_source);
  ~SensorLink() override;

  [[nodiscard]] RecoveryPolicy recovery() const noexcept override {
    return {std::nullopt,
            "a vanished device is reopened by itself with backoff; a source error needs the user (recover sensors)"};
  }
  /// The pipeline, once configured (null before). Its own calls are thread-safe as documented.
  [[nodiscard]] LivePipeline* pipeline() noexcept { return pipeline_.get(); }
  [[nodiscard]] const LivePipeline* pipeline() const noexcept { return pipeline_.get(); }
  [[nodiscard]] const LivePipeline::Config& config() const noexcept { return config_; }

 private:
  Transition on_configure() override;
  Transition on_activate() override;
  void on_deactivate() noexcept override;
  void on_cleanup() noexcept override;
  std::optional<std::string> on_check_health() override;

  LivePipeline::Config config_;
  std::function<std::unique_ptr<SampleSource>()> make_source_;
  std::unique_ptr<LivePipeline> pipeline_;
};

}  // namespace redlab::rig
