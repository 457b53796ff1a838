#pragma once
/// Deterministic random numbers: the simulated rig's sensors and the Monte Carlo study.
///
/// Promise: the same seed gives the same sequence on every platform and standard library. The
/// generator is xoshiro256** seeded through splitmix64, and the normal deviates come from our
/// own Box–Muller transform (std::normal_distribution is not specified bit-for-bit, so it is not
/// used here). Not cryptographic. One object per stream; not shared between threads.

#include <array>
#include <cstdint>

namespace redlab::estimators {

/// splitmix64 finaliser: a bijective 64-bit mix, used to spread seeds.
std::uint64_t mix_seed(std::uint64_t x);

/// Seed of a sub-stream: `parent` → the stream for purpose `stream` and item `index`
/// (e.g. sensor k of a board, or channel c's noise of a unit). Distinct (stream, index) pairs
/// give unrelated seeds; the mapping is fixed and documented in rig/docs/sensor-models.md.
std::uint64_t derive_seed(std::uint64_t parent, std::uint64_t stream, std::uint64_t index = 0);

class SimRng {
 public:
  explicit SimRng(std::uint64_t seed = 0);

  std::uint64_t next_u64();
  /// Uniform on [0, 1), 53 random bits.
  double uniform();
  /// Standard normal N(0, 1).
  double normal();
  /// Standard normal conditioned on |z| ≤ limit (by rejection), e.g. limit 3; 0 when limit ≤ 0.
  double truncated_normal(double limit);

 private:
  std::array<std::uint64_t, 4> s_{};
  double spare_{0.0};
  bool has_spare_{false};
};

}  // namespace redlab::estimators
