#include "redlab/rig/sim_component.hpp"

#include <fmt/format.h>

#include "redlab/estimators/number_text.hpp"

namespace redlab::rig {

namespace {
/// Longest wait for the child's answer: the rig's own bound plus a margin for the pipes.
constexpr std::chrono::milliseconds kAnswerTimeout = kSimCommandTimeout + std::chrono::milliseconds(500);

SimOutcome from_result(const SimCommandResult& r, const std::string& what) {
  if (r.ok()) return {true, false, fmt::format("ok {} from seq {}", what, r.effective_seq)};
  const bool refused = r.status == SimCommandStatus::kNoSensor || r.status == SimCommandStatus::kBadValue;
  return {false, refused, fmt::format("error: {}: {}", what, to_string(r.status))};
}
}  // namespace

std::string sim_command_text(const SimCommand& c) {
  switch (c.kind) {
    case SimCommand::Kind::kFault: return fmt::format("fault {} {}", c.sensor + 1, sim_fault_text(c.fault));
    case SimCommand::Kind::kClear: return fmt::format("clear {}", c.sensor + 1);
    case SimCommand::Kind::kClearAll: return "clear";
    case SimCommand::Kind::kNoise: return "noise " + estimators::number_text(c.factor);
  }
  return "status";
}

// ---------------------------------------------------------------------------------------------

SimRigProcess::SimRigProcess(std::string exe, std::vector<std::string> args, std::chrono::milliseconds ready_timeout)
    : SimRigComponent("simulated rig"), exe_(std::move(exe)), args_(std::move(args)), ready_timeout_(ready_timeout) {}

SimRigProcess::~SimRigProcess() { on_deactivate(); }

Transition SimRigProcess::on_configure() {
  if (exe_.empty()) return Transition::failure("simulated rig: no executable given");
  return Transition::success();
}

Transition SimRigProcess::on_activate() {
  try {
    child_ = std::make_unique<SimChild>(exe_, args_, ready_timeout_);
  } catch (const SimChildError& e) {
    return Transition::failure(e.what());
  }
  return Transition::success();
}

void SimRigProcess::on_deactivate() noexcept {
  if (child_) {
    child_->stop();
    child_.reset();
  }
}

std::optional<std::string> SimRigProcess::on_check_health() {
  std::string how;
  if (child_ && child_->exited(how)) {
    return fmt::format("the simulated rig (pid {}) {}", child_->pid(), how);
  }
  return std::nullopt;
}

SimEndpoints SimRigProcess::endpoints() const { return child_ ? child_->endpoints() : SimEndpoints{}; }

std::string SimRigProcess::description() const {
  if (!child_) return "simulated rig (not running)";
  const SimEndpoints& ep = child_->endpoints();
  return fmt::format("simulated rig (pid {}, serial {}, modbus {}:{})", child_->pid(), ep.serial_device, ep.modbus_host,
                     ep.modbus_port);
}

SimOutcome SimRigProcess::apply(const SimCommand& c) {
  const std::string text = sim_command_text(c);
  if (!child_) return {false, false, text + ": the simulated rig is not running"};
  try {
    const std::string answer = child_->request(text, kAnswerTimeout);
    const bool ok = answer.rfind("ok", 0) == 0;
    return {ok, !ok, answer};
  } catch (const SimChildError& e) {
    return {false, false, e.what()};
  }
}

void SimRigProcess::take_diagnostics(std::vector<std::string>& out) {
  if (!child_) return;
  answers_.clear();
  child_->poll(answers_, out);
}

// ---------------------------------------------------------------------------------------------

SimRigInProcess::SimRigInProcess(SimRigConfig config)
    : SimRigComponent("simulated rig"), config_(std::move(config)) {}

SimRigInProcess::~SimRigInProcess() { on_deactivate(); }

Transition SimRigInProcess::on_configure() {
  try {
    rig_ = std::make_unique<SimulatedRig>(config_);
  } catch (const SimRigError& e) {
    return Transition::failure(std::string("simulated rig: ") + e.what());
  }
  return Transition::success();
}

Transition SimRigInProcess::on_activate() {
  try {
    rig_->start();
  } catch (const SimRigError& e) {
    return Transition::failure(std::string("simulated rig: ") + e.what());
  }
  return Transition::success();
}

void SimRigInProcess::on_deactivate() noexcept {
  if (rig_) rig_->stop();
}

void SimRigInProcess::on_cleanup() noexcept { rig_.reset(); }

std::optional<std::string> SimRigInProcess::on_check_health() {
  if (rig_ && !rig_->running()) return std::string("the simulated rig stopped");
  return std::nullopt;
}

SimEndpoints SimRigInProcess::endpoints() const {
  SimEndpoints ep;
  if (!rig_) return ep;
  ep.serial_device = rig_->serial_device();
  ep.modbus_host = rig_->modbus_address();
  ep.modbus_port = rig_->modbus_port();
  ep.modbus_rtu = rig_->rtu_device();
  return ep;
}

std::string SimRigInProcess::description() const {
  const SimEndpoints ep = endpoints();
  return fmt::format("simulated rig (in process, serial {}, modbus {}:{})", ep.serial_device, ep.modbus_host,
                     ep.modbus_port);
}

SimOutcome SimRigInProcess::apply(const SimCommand& c) {
  const std::string what = sim_command_text(c);
  if (!rig_ || !rig_->running()) return {false, false, what + ": the simulated rig is not running"};
  switch (c.kind) {
    case SimCommand::Kind::kFault: return from_result(rig_->inject_fault(c.sensor, c.fault), what);
    case SimCommand::Kind::kClear: return from_result(rig_->clear_faults(c.sensor), what);
    case SimCommand::Kind::kClearAll: return from_result(rig_->clear_all_faults(), "clear all");
    case SimCommand::Kind::kNoise: return from_result(rig_->set_noise_factor(c.factor), what);
  }
  return {false, true, what + ": unknown command"};
}

}  // namespace redlab::rig
