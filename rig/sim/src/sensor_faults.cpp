#include "redlab/rig/sensor_faults.hpp"

#include <algorithm>
#include <cmath>

namespace redlab::rig {
namespace {

constexpr std::array<std::string_view, kFaultKindCount> kNames = {
    "stuck", "dead", "bias-step", "bias-ramp", "noise-increase", "scale-change", "dropout"};

}  // namespace

std::string_view fault_kind_name(FaultKind kind) {
  return kNames[static_cast<std::size_t>(kind)];
}

std::optional<FaultKind> parse_fault_kind(std::string_view name) {
  for (std::size_t i = 0; i < kNames.size(); ++i) {
    if (kNames[i] == name) {
      return static_cast<FaultKind>(i);
    }
  }
  return std::nullopt;
}

std::string_view to_string(FaultStatus status) {
  switch (status) {
    case FaultStatus::kOk:
      return "ok";
    case FaultStatus::kBadValue:
      return "bad fault value";
    case FaultStatus::kNoChannel:
      return "no such channel";
  }
  return "unknown fault status";
}

bool ChannelFaults::valid(const Fault& fault) {
  if (!std::isfinite(fault.value)) {
    return false;
  }
  switch (fault.kind) {
    case FaultKind::kNoiseIncrease:
    case FaultKind::kScaleChange:
      return fault.value >= 0.0;
    case FaultKind::kDropout:
      return fault.value >= 0.0 && fault.value <= 1.0;
    case FaultKind::kStuck:
    case FaultKind::kDead:
    case FaultKind::kBiasStep:
    case FaultKind::kBiasRamp:
      return true;
  }
  return false;
}

FaultStatus ChannelFaults::inject(const Fault& fault) {
  if (static_cast<std::size_t>(fault.kind) >= faults_.size() || !valid(fault)) {
    return FaultStatus::kBadValue;
  }
  faults_[index(fault.kind)] = fault;
  active_[index(fault.kind)] = true;
  return FaultStatus::kOk;
}

void ChannelFaults::clear(FaultKind kind) {
  if (static_cast<std::size_t>(kind) < active_.size()) {
    active_[index(kind)] = false;
  }
}

void ChannelFaults::clear_all() { active_.fill(false); }

bool ChannelFaults::any_active() const {
  return std::any_of(active_.begin(), active_.end(), [](bool a) { return a; });
}

}  // namespace redlab::rig
