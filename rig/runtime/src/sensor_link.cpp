#include "redlab/rig/sensor_link.hpp"

#include <utility>

namespace redlab::rig {

SensorLink::SensorLink(LivePipeline::Config config, std::function<std::unique_ptr<SampleSource>()> make_source)
    : Component("sensor board"), config_(std::move(config)), make_source_(std::move(make_source)) {}

SensorLink::~SensorLink() { on_deactivate(); }

Transition SensorLink::on_configure() {
  std::unique_ptr<SampleSource> source = make_source_();
  if (!source) return Transition::failure("sensor board: no sample source to read");
  try {
    pipeline_ = std::make_unique<LivePipeline>(config_, std::move(source));
  } catch (const std::invalid_argument& e) {
    return Transition::failure(std::string("sensor board: cannot set up the live pipeline: ") + e.what());
  }
  return Transition::success();
}

Transition SensorLink::on_activate() {
  if (const daq::Error e = pipeline_->start(); !e.ok()) {
    return Transition::failure("sensor board: cannot start the link: " + e.message);
  }
  return Transition::success();
}

void SensorLink::on_deactivate() noexcept {
  if (pipeline_) pipeline_->stop();
}

void SensorLink::on_cleanup() noexcept { pipeline_.reset(); }

std::optional<std::string> SensorLink::on_check_health() {
  if (pipeline_ && pipeline_->state() == PipelineState::kFailed) {
    return "sensor board link failed: " + pipeline_->error();
  }
  return std::nullopt;
}

}  // namespace redlab::rig
