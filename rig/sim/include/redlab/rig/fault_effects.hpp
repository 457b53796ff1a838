#pragma once
/// What an active fault does to one sample, in the one form both fault injectors use: the
/// simulated channel (AccelChannel, in volts before its ADC) and the software faults on a real
/// board's readings (ReadingFaults, reading_faults.hpp, in counts after the board's ADC). The
/// meaning of each kind is in rig/docs/sensor-models.md ("Faults"); these functions fix the
/// parts the two must agree on: which fault replaces the delivered value (and when a dropout
/// draws its random number), how a bias ramp grows, and how a sensor's own noise fault combines
/// with the board-wide `noise FACTOR`.
/// Real-time: nothing here allocates or throws. Not thread-safe (the generator is the caller's).

#include <cstdint>

#include "redlab/rig/sensor_faults.hpp"
#include "redlab/rig/sim_rng.hpp"

namespace redlab::rig {

/// The fault that replaces a sample's delivered value, if any.
enum class FaultReplacement : std::uint8_t {
  kNone,     ///< the value goes out as the chain made it
  kDead,     ///< 0 V or the high rail (Fault::dead_level)
  kStuck,    ///< the value held since the stuck fault was injected
  kDropout,  ///< this sample is lost: 0 V or the last value (Fault::dropout_reading)
};

/// Which fault replaces this sample's value, in the precedence dead, then stuck, then dropout.
/// A dropout draws one uniform number from `dropout_rng` per sample, and only while it is active
/// and neither dead nor stuck is: the draws a channel makes depend on its own faults alone.
inline FaultReplacement draw_replacement(const ChannelFaults& faults, SimRng& dropout_rng) {
  if (faults.active(FaultKind::kDead)) return FaultReplacement::kDead;
  if (faults.active(FaultKind::kStuck)) return FaultReplacement::kStuck;
  if (faults.active(FaultKind::kDropout) && dropout_rng.uniform() < faults.fault(FaultKind::kDropout).value) {
    return FaultReplacement::kDropout;
  }
  return FaultReplacement::kNone;
}

/// Advances an active bias ramp by `dt_s` (s) and returns its bias now (m/s²): rate · time since
/// injection, the time counted in the samples' steps, so the first sample after the injection
/// already carries rate · dt. `elapsed_s` is the ramp's clock, set to 0 at injection and at
/// clearing by the owner. Call only while the ramp is active.
inline double advance_ramp_mps2(const ChannelFaults& faults, double& elapsed_s, double dt_s) {
  elapsed_s += dt_s;
  return faults.fault(FaultKind::kBiasRamp).value * elapsed_s;
}

/// A sensor's effective noise multiplier: its own noise fault's factor (`own` < 0: it has none)
/// times the board-wide `noise FACTOR` (`global`, 1 = nominal).
inline double combined_noise_factor(double own, double global) { return (own >= 0.0 ? own : 1.0) * global; }

/// True when a sensor with its own noise factor `own` (< 0: none) under the board-wide factor
/// `global` runs at its nominal noise, so no noise fault needs to be active on its channels.
inline bool noise_nominal(double own, double global) { return own < 0.0 && global == 1.0; }

}  // namespace redlab::rig
