#pragma once
/// The calibration file: what a calibration of one block found (per channel the scale factor,
/// bias, sensing axis and their uncertainties; the channel noise R; optional noise figures) and
/// where it came from (rig, block, date, plan, sample counts, software). TOML with a schema
/// version; the format is specified in rig/docs/calibration-file.md.
///
/// Promises:
/// - A file is read completely and checked completely, or refused with one CalibrationFileError
///   whose what() has the form "file:line:column: key.path: message" and says what to do.
///   Unknown keys are errors. A calibration is never applied partly: a file that reads is whole.
/// - write_calibration_file() checks the value with the same rules before it writes, writes every
///   double in its shortest round-trip text (so read(write(x)) == x bit for bit), and replaces the
///   target atomically (a temporary file in the same folder, fsync, rename).
/// - check_against() refuses a file made for another block, naming the block and the channel.
///
/// Units as in the fit (estimators/calibration.hpp): outputs in counts, specific force in m/s²,
/// angles in radians in the structs and the file. Set-up code: allocates and throws; nothing
/// here runs per sample.

#include <array>
#include <chrono>
#include <cstdint>
#include <filesystem>
#include <optional>
#include <stdexcept>
#include <string>
#include <string_view>
#include <vector>

#include "redlab/estimators/block.hpp"
#include "redlab/estimators/calibration.hpp"
#include "redlab/estimators/types.hpp"

namespace redlab::rig {

/// The schema version this build reads and writes.
inline constexpr int kCalibrationSchemaVersion = 1;

/// A calibration file that cannot be used (malformed, out of range, or not writable). what()
/// names the file, line, column and key, and says what to do.
class CalibrationFileError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

/// A valid calibration file made for another block than the one it is applied to. what() names
/// both blocks and the first channel that does not match.
class CalibrationMismatchError : public CalibrationFileError {
 public:
  using CalibrationFileError::CalibrationFileError;
};

/// How the calibration was made.
enum class CalibrationMode : std::uint8_t {
  kTable,      ///< positions of a table plan, attitudes known
  kTableFree,  ///< still orientations of unknown attitude, |f| = g (the block's orientation gauge fixed)
};
/// "table", "table-free".
const char* to_string(CalibrationMode mode) noexcept;

/// Where a calibration came from.
struct CalibrationProvenance {
  std::string rig;               ///< rig name ("simulated rig", or the rig file's name)
  std::string block;             ///< block name (estimators::Block::name())
  /// When the data were taken, ISO 8601 UTC to the second: "2025-03-01T14:05:09Z" (see utc_timestamp()).
  std::string date_utc;
  std::string plan;              ///< "6", "12", "24", "optimal:N", a plan file's name, or "table-free"
  int positions{0};              ///< positions (table) or still intervals (table-free), ≥ 1
  double seconds_per_position{0.0};       ///< collection time per position (s), > 0
  std::vector<int> samples_per_position;  ///< samples averaged at each position, one per position, each ≥ 1
  double sample_rate_Hz{0.0};             ///< sample sets per second of the recording (Hz), > 0
  std::string software;                   ///< e.g. "redlab 0.1.0" (software_version())
};

/// Noise figures of one channel from a static capture (`redlab noise`). Every field is optional:
/// a table calibration may not have them. Bias instability and its τ go together.
struct ChannelNoiseFigures {
  std::optional<double> density_ug_rtHz;            ///< white-noise density (µg/√Hz), > 0
  std::optional<double> datasheet_density_ug_rtHz;  ///< the sensor's datasheet figure (µg/√Hz), > 0
  std::optional<double> velocity_random_walk_mps_rts;  ///< velocity random walk (m/s/√s), > 0
  std::optional<double> bias_instability_ug;        ///< flat floor of the Allan deviation (µg), ≥ 0
  std::optional<double> bias_instability_tau_s;     ///< the τ it was read at (s), > 0
};

/// One channel's calibration: the model y = k·(n·f) + q·(n·f)² + b (counts, f in m/s²).
struct CalibrationChannel {
  std::string label;                  ///< Block::channel_label(), e.g. "S2.a"
  Vec3 nominal_axis_inB{Vec3::UnitX()};  ///< the block's nominal axis (unit): identifies the block
  double scale_counts_per_mps2{0.0};  ///< k (counts per m/s²), > 0
  double bias_counts{0.0};            ///< b (counts)
  Vec3 axis_inB{Vec3::UnitX()};       ///< fitted sensing axis n (unit, |n| = 1 within 1e-6)
  double tilt_u_rad{0.0};             ///< tilts of n from nominal (estimators::tilt_basis) (rad)
  double tilt_w_rad{0.0};
  double misalignment_rad{0.0};       ///< angle between n and the nominal axis (rad)
  /// q (counts per (m/s²)²), when the fit had a nonlinearity term.
  std::optional<double> quadratic_counts_per_mps2_2;
  /// Standard errors of (k, b, tilt_u, tilt_w[, q]) in that order (estimators::ChannelParameter):
  /// 4 entries, 5 with q; each sqrt of the covariance's diagonal.
  std::vector<double> se;
  /// Covariance of the same parameters (4×4 or 5×5, symmetric positive semi-definite).
  Eigen::MatrixXd cov;
  double residual_rms_counts{0.0};    ///< rms of the fit's residuals (counts), ≥ 0
  int outlier_count{0};               ///< residuals of this channel flagged as outliers, 0 … positions
  ChannelNoiseFigures noise;
};

/// The table's offsets a table calibration estimated with the channels (estimators/
/// table_offsets.hpp): the vertical as the table's outer axis sees it, as the attitude of a table
/// whose vertical it would be. Optional: written only by `redlab calibrate --table-offsets`.
struct CalibrationTableOffsets {
  double roll_rad{0.0};   ///< β_x: the base's tilt about x plus the roll encoder's zero offset (rad)
  double pitch_rad{0.0};  ///< β_y: the base's tilt about y (rad)
  std::array<double, 2> se{0.0, 0.0};            ///< standard errors of (roll, pitch) (rad), ≥ 0
  Eigen::Matrix2d cov{Eigen::Matrix2d::Zero()};  ///< their covariance (rad²)
};

struct CalibrationFile {
  int schema_version{kCalibrationSchemaVersion};
  CalibrationMode mode{CalibrationMode::kTable};
  CalibrationProvenance provenance;
  /// One per block channel, in block order.
  std::vector<CalibrationChannel> channels;
  /// Channel covariance of single samples (counts²), full, symmetric positive definite.
  MatNN R_counts2;
  /// Degrees of freedom R was estimated with (0: known, e.g. a simulator's truth).
  double R_dof{0.0};
  /// Integrated autocorrelation per channel: Var(mean of N samples) = R_ii·c_i/N; > 0.
  VecN c;
  /// The table's offsets, when the calibration estimated them (mode table only).
  std::optional<CalibrationTableOffsets> table_offsets;
  /// The file it was read from ("" when parsed from text or built in memory).
  std::filesystem::path path;

  int channel_count() const { return static_cast<int>(channels.size()); }
};

/// "redlab 0.1.0": the software version a new calibration records (the project's version).
std::string software_version();
/// `t` as ISO 8601 UTC to the second, "2025-03-01T14:05:09Z", the form provenance.date_utc takes.
std::string utc_timestamp(std::chrono::system_clock::time_point t);

/// The file of a fit (estimators/calibration.hpp) of `nominal`'s channels with `noise`:
/// channels, R and c from the fit; provenance and mode as given (provenance.block is set to
/// nominal's name). Noise figures are left empty. Throws CalibrationFileError if the result
/// would not be a valid file (the same checks as writing).
CalibrationFile calibration_from_fit(const estimators::Block& nominal, const estimators::CalibrationFit& fit,
                                     const estimators::NoiseModel& noise, CalibrationProvenance provenance,
                                     CalibrationMode mode = CalibrationMode::kTable);

/// Checks a value with every rule reading applies. Throws CalibrationFileError naming the key
/// ("calibration: channel[2].se[1]: …"; channels and matrix entries count from 1).
void validate(const CalibrationFile& file);

/// The TOML text of a valid file (validate()s it first).
std::string calibration_toml(const CalibrationFile& file);
/// Writes `file` to `path` atomically. Throws CalibrationFileError naming the path, the key of an
/// invalid value, or the system error and what to do.
void write_calibration_file(const CalibrationFile& file, const std::filesystem::path& path);

/// Parses a calibration from TOML text. `source_name` is used in messages (usually the path).
CalibrationFile parse_calibration_toml(std::string_view text, const std::string& source_name);
/// Reads and parses a calibration file; the result's path is `path`.
CalibrationFile load_calibration_file(const std::filesystem::path& path);

/// Refuses (CalibrationMismatchError) a file made for another block than `block`: a different
/// name, channel count, channel labels, or nominal axes (more than 1e-9 apart per component).
void check_against(const CalibrationFile& file, const estimators::Block& block);
/// The same between two files (`redlab cal diff`): both made for the same block.
void check_same_block(const CalibrationFile& a, const CalibrationFile& b);

/// Standard error of the misalignment angle atan|t| (rad), t = (tilt_u, tilt_w), from the tilts'
/// covariance Σ_t by the delta method: sqrt(t·Σ_t·t) / (|t|·(1 + |t|²)); at zero misalignment,
/// the square root of Σ_t's larger eigenvalue (the spread of the angle in its worst direction).
double misalignment_se_rad(const CalibrationChannel& channel);

/// One parameter of one channel in two calibrations of the same block.
struct ParameterChange {
  int channel{0};
  std::string label;
  estimators::ChannelParameter parameter{estimators::kScale};
  double a{0.0};     ///< value in A (k: counts/(m/s²), b: counts, tilts: rad, q: counts/(m/s²)²)
  double b{0.0};     ///< value in B
  double se_a{0.0};  ///< stated standard errors
  double se_b{0.0};
  double delta() const { return b - a; }
  /// Δ / sqrt(se_a² + se_b²); nullopt when neither states an uncertainty.
  std::optional<double> z;
  bool flagged{false};  ///< |z| > the diff's threshold
};

struct CalibrationDiff {
  std::vector<ParameterChange> changes;  ///< channel by channel, parameters in ChannelParameter order
  int flagged{0};
  double threshold_z{3.0};
};

/// Per channel, the changes from A to B of k, b, tilt_u, tilt_w (and q when both have it), each in
/// units of its combined stated uncertainty; |z| > threshold_z is flagged. Throws
/// CalibrationMismatchError if the files are for different blocks.
CalibrationDiff diff_calibrations(const CalibrationFile& a, const CalibrationFile& b, double threshold_z = 3.0);

}  // namespace redlab::rig
