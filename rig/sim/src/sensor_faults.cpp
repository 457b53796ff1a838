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

const char* const kFaultWordList =
    "stuck, dead-zero, dead-rail, bias-step M/S2, bias-ramp M/S2_PER_S, noise FACTOR, scale FACTOR, "
    "dropout PROBABILITY";

std::optional<Fault> parse_fault_words(std::string_view kind, std::optional<double> value, std::string& error) {
  struct Word {
    std::string_view name;
    const char* unit;  ///< what the value is, or nullptr when the kind takes none
    Fault (*make)(double value);
  };
  static constexpr Word kWords[] = {
      {"stuck", nullptr, [](double) { return Fault::stuck(); }},
      {"dead-zero", nullptr, [](double) { return Fault::dead(DeadLevel::kZeroVolts); }},
      {"dead-rail", nullptr, [](double) { return Fault::dead(DeadLevel::kHighRail); }},
      {"bias-step", "m/s²", [](double v) { return Fault::bias_step(v); }},
      {"bias-ramp", "m/s² per s", [](double v) { return Fault::bias_ramp(v); }},
      {"noise", "factor >= 0", [](double v) { return Fault::noise_increase(v); }},
      {"scale", "factor >= 0", [](double v) { return Fault::scale_change(v); }},
      {"dropout", "probability 0..1", [](double v) { return Fault::dropouts(v); }},
  };
  for (const Word& w : kWords) {
    if (w.name != kind) continue;
    if (w.unit == nullptr && value) {
      error = std::string(kind) + " takes no value";
      return std::nullopt;
    }
    if (w.unit != nullptr && !value) {
      error = std::string(kind) + " needs a VALUE (" + w.unit + ")";
      return std::nullopt;
    }
    return w.make(value.value_or(0.0));
  }
  error = "unknown fault kind '" + std::string(kind) + "'; use one of " + kFaultWordList;
  return std::nullopt;
}

}  // namespace redlab::rig
