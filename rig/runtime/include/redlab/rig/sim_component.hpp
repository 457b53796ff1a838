#pragma once
/// The simulated rig as a Session component, in two forms with one interface:
///   - SimRigProcess: `redlab sim` as a child process (what `redlab run` uses: a crash of the
///     simulator cannot take the bench down with it, and the link is exactly a real rig's);
///   - SimRigInProcess: a rig::SimulatedRig in this process (tests, and front ends that want no
///     second process).
/// Both speak the same protocols over real OS interfaces: a pty for the board, Modbus TCP for the
/// table. endpoints() says where, once active.
///
/// Lifecycle (component.hpp): configure() validates; activate() starts the rig (the child must
/// print "ready" within its timeout); deactivate() stops it. A child that exits, or a rig that
/// stops, puts the component in kError. Recovery needs the user: the bench is restarted.

#include <chrono>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "redlab/rig/component.hpp"
#include "redlab/rig/sensor_faults.hpp"
#include "redlab/rig/sim_child.hpp"
#include "redlab/rig/sim_rig.hpp"

namespace redlab::rig {

/// A command for the simulated rig.
struct SimCommand {
  enum class Kind : std::uint8_t { kFault, kClear, kClearAll, kNoise };
  Kind kind{Kind::kClearAll};
  int sensor{0};    ///< kFault, kClear: 0-based
  Fault fault{};    ///< kFault
  double factor{1.0};  ///< kNoise: noise multiplier (≥ 0, 1 = nominal)
};
/// The command in `redlab sim`'s stdin language ("fault 3 bias-step 1", "clear 2", "noise 2").
std::string sim_command_text(const SimCommand& c);

/// How a command to the simulated rig ended: ok, or the rig's answer saying why not.
struct SimOutcome {
  bool ok{false};
  bool refused{false};  ///< the rig refused the value (else: it could not be reached in time)
  std::string text;     ///< the rig's answer ("ok fault 3 bias-step 1 from seq 812")
};

class SimRigComponent : public Component {
 public:
  using Component::Component;
  [[nodiscard]] RecoveryPolicy recovery() const noexcept override {
    return {std::nullopt, "the simulated rig is not restarted by itself: restart the bench"};
  }
  /// Where the board and the table are (valid while active).
  [[nodiscard]] virtual SimEndpoints endpoints() const = 0;
  /// "simulated rig (pid 123, serial /dev/pts/4, modbus 127.0.0.1:40123)".
  [[nodiscard]] virtual std::string description() const = 0;
  /// Carries out one command; bounded by kSimCommandTimeout plus a margin. Control thread only.
  virtual SimOutcome apply(const SimCommand& c) = 0;
  /// Lines the rig wrote on its own (a child's stderr), since the last call. Control thread only.
  virtual void take_diagnostics(std::vector<std::string>& out) { (void)out; }
};

class SimRigProcess final : public SimRigComponent {
 public:
  /// Runs `exe sim args...` (e.g. "/proc/self/exe", {"--block", …}).
  SimRigProcess(std::string exe, std::vector<std::string> args,
                std::chrono::milliseconds ready_timeout = std::chrono::milliseconds(10'000));
  ~SimRigProcess() override;
  [[nodiscard]] SimEndpoints endpoints() const override;
  [[nodiscard]] std::string description() const override;
  SimOutcome apply(const SimCommand& c) override;
  void take_diagnostics(std::vector<std::string>& out) override;

 private:
  Transition on_configure() override;
  Transition on_activate() override;
  void on_deactivate() noexcept override;
  void on_cleanup() noexcept override {}
  std::optional<std::string> on_check_health() override;

  std::string exe_;
  std::vector<std::string> args_;
  std::chrono::milliseconds ready_timeout_;
  std::unique_ptr<SimChild> child_;
  std::vector<std::string> answers_;
};

class SimRigInProcess final : public SimRigComponent {
 public:
  explicit SimRigInProcess(SimRigConfig config);
  ~SimRigInProcess() override;
  [[nodiscard]] SimEndpoints endpoints() const override;
  [[nodiscard]] std::string description() const override;
  SimOutcome apply(const SimCommand& c) override;
  /// The rig itself (valid after configure()), for tests that need its truth.
  [[nodiscard]] SimulatedRig* rig() noexcept { return rig_.get(); }

 private:
  Transition on_configure() override;
  Transition on_activate() override;
  void on_deactivate() noexcept override;
  void on_cleanup() noexcept override;
  std::optional<std::string> on_check_health() override;

  SimRigConfig config_;
  std::unique_ptr<SimulatedRig> rig_;
};

}  // namespace redlab::rig
