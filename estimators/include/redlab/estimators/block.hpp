#pragma once
/// Block geometry: the sensing axes of a redundant block of accelerometers, grouped into the
/// physical sensors that own them, and the named presets of the method.
///
/// Frames: every axis is a unit vector in block axes B (x, y in the mounting plane, z up the
/// cone's axis). Indices are 0-based in code; user-facing text numbers sensors from 1.
/// A Block is immutable once built and validated; copying it is cheap enough for set-up code
/// but it is not meant for per-sample paths.

#include <cstdint>
#include <span>
#include <stdexcept>
#include <string>
#include <string_view>
#include <vector>

#include "redlab/estimators/types.hpp"

namespace redlab::estimators {

/// A set of channels, bit i standing for channel i (i < kMaxChannels).
class ChannelMask {
 public:
  constexpr ChannelMask() = default;
  constexpr explicit ChannelMask(std::uint32_t bits) : bits_(bits) {}
  /// Channels 0..n-1 all present.
  static constexpr ChannelMask all(int n) {
    return ChannelMask(n >= 32 ? ~std::uint32_t{0} : ((std::uint32_t{1} << n) - 1U));
  }
  constexpr bool test(int channel) const { return ((bits_ >> channel) & 1U) != 0U; }
  constexpr void set(int channel, bool on = true) {
    if (on) {
      bits_ |= (std::uint32_t{1} << channel);
    } else {
      bits_ &= ~(std::uint32_t{1} << channel);
    }
  }
  constexpr int count() const { return __builtin_popcount(bits_); }
  constexpr std::uint32_t bits() const { return bits_; }
  constexpr ChannelMask operator&(ChannelMask o) const { return ChannelMask(bits_ & o.bits_); }
  constexpr ChannelMask operator|(ChannelMask o) const { return ChannelMask(bits_ | o.bits_); }
  /// Channels in this mask and not in `o`.
  constexpr ChannelMask minus(ChannelMask o) const { return ChannelMask(bits_ & ~o.bits_); }
  constexpr bool operator==(const ChannelMask&) const = default;

 private:
  std::uint32_t bits_{0};
};

enum class SensorKind {
  kSingleAxis,  ///< one channel
  kDualAxis,    ///< two orthogonal channels on one die (e.g. ADXL-203); a failure removes both
};

/// One physical sensor and the channels it owns.
struct Sensor {
  std::string name;           ///< user-facing name, e.g. "S3"
  SensorKind kind{SensorKind::kSingleAxis};
  std::vector<int> channels;  ///< 0-based channel indices, 1 or 2 of them
};

/// One thing wrong with a block definition. `channel` is -1 when the problem is block-wide.
struct BlockProblem {
  int channel{-1};
  int other_channel{-1};  ///< second channel involved (pairs, duplicates), else -1
  std::string field;      ///< "axis", "pair", "rank", "channels"
  std::string message;    ///< human sentence, with the offending value
};

/// Thrown when a block cannot be built; what() names the block and every problem found.
class BlockError : public std::runtime_error {
 public:
  BlockError(const std::string& what, std::vector<BlockProblem> problems = {})
      : std::runtime_error(what), problems_(std::move(problems)) {}
  const std::vector<BlockProblem>& problems() const { return problems_; }

 private:
  std::vector<BlockProblem> problems_;
};

/// Tolerances applied by validation.
struct BlockTolerances {
  double unit_norm = 1e-3;      ///< | ‖n‖ − 1 | allowed before an axis counts as non-unit
  double pair_cosine = 1e-3;    ///< |n₁·n₂| allowed for the two axes of a dual-axis sensor
  double duplicate_cosine = 1e-6;  ///< axes with 1 − n_i·n_j below this are duplicates (same direction)
  double rank = 1e-9;           ///< singular-value threshold (relative) for independence
};

/// The sensing geometry of a block.
class Block {
 public:
  /// Builds and validates. `axes_inB[i]` is the axis of channel i; `sensors` partition the
  /// channels. Axes are normalised after validation (so small rounding in a file is harmless).
  /// Throws BlockError listing every problem.
  Block(std::string name, std::vector<Vec3> axes_inB, std::vector<Sensor> sensors,
        const BlockTolerances& tol = {});

  /// Every problem in a candidate definition, without throwing. Empty means valid.
  static std::vector<BlockProblem> validate(const std::vector<Vec3>& axes_inB,
                                            const std::vector<Sensor>& sensors,
                                            const BlockTolerances& tol = {});

  const std::string& name() const { return name_; }
  int channel_count() const { return static_cast<int>(axes_.size()); }
  int sensor_count() const { return static_cast<int>(sensors_.size()); }
  /// Unit sensing axis of a channel, in block axes (dimensionless).
  const Vec3& axis_inB(int channel) const { return axes_[static_cast<std::size_t>(channel)]; }
  const Sensor& sensor(int s) const { return sensors_[static_cast<std::size_t>(s)]; }
  const std::vector<Sensor>& sensors() const { return sensors_; }
  /// Index of the sensor that owns a channel.
  int sensor_of(int channel) const { return channel_sensor_[static_cast<std::size_t>(channel)]; }
  /// User-facing channel label, e.g. "S2.b" for a dual-axis sensor's second axis, "S4" otherwise.
  std::string channel_label(int channel) const;

  /// Direction-cosine matrix N (n×3), row i = axis_inB(i)ᵀ.
  MatN3 N() const;
  ChannelMask all_channels() const { return ChannelMask::all(channel_count()); }
  ChannelMask channels_of(int sensor) const;
  /// All channels except those of the listed (0-based) sensors.
  ChannelMask without_sensors(std::span<const int> failed_sensors) const;

  /// The same block turned about its z axis by `angle_rad` (counter-clockwise seen from +z).
  Block rotated_about_z(double angle_rad, std::string new_name = {}) const;

 private:
  std::string name_;
  std::vector<Vec3> axes_;
  std::vector<Sensor> sensors_;
  std::vector<int> channel_sensor_;
};

/// Half-angle of the "magic" cone on which three orthogonal axes lie: acos(1/√3) (rad).
inline constexpr double kMagicConeHalfAngle_rad = 0.9553166181245093;

/// Builds a preset by its spec string:
///   n4-octa[:ALPHA_DEG]  half-octahedron, 4 dual-axis sensors turned by α (default 45°)
///   n4-thesis            the printed 8×3 matrix N4, 4 dual-axis sensors
///   n6-cone              the printed 6×3 matrix N6
///   cone:N[:ROT_DEG]     N single-axis sensors on the 54.74° cone, sensor k at ROT+360°(k−1)/N
///   central:N[:ROT_DEG]  one axis along z and N−1 on the cone that equalises the components
///   dodeca6              six axes normal to the faces of half a regular dodecahedron
///   triad                x, y, z
/// Throws BlockError naming the spec and the accepted forms.
Block make_preset(std::string_view spec);

/// One line per accepted preset form, for help and error texts.
std::vector<std::string> preset_forms();

/// True if `spec` names a preset form (it may still be malformed, e.g. "cone:x").
bool looks_like_preset(std::string_view spec);

}  // namespace redlab::estimators
