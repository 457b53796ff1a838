#include "redlab/rig/calibration_file.hpp"

#include <algorithm>
#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <ctime>
#include <functional>
#include <initializer_list>
#include <map>
#include <set>

#include <toml++/toml.h>

#include "redlab/estimators/number_text.hpp"
#include "redlab/rig/block_file.hpp"
#include "redlab/rig/toml_writing.hpp"

#ifndef REDLAB_VERSION
#error "REDLAB_VERSION (the project version) must be defined by the build (rig/CMakeLists.txt)"
#endif

namespace redlab::rig {
namespace {

using estimators::number_text;

/// |n| − 1 allowed for a unit axis in the file.
constexpr double kUnitNormTolerance = 1e-6;
/// Allowed disagreement between the stated misalignment and the one the axes (or the tilts)
/// give (rad): far above rounding (1e-8 rad for acos near 0), far below any real misalignment.
constexpr double kAngleConsistency_rad = 1e-6;
/// Relative asymmetry allowed in R (as estimators::ChannelNoise) and in a covariance (a fit's
/// covariance is symmetric to a few ulps of its largest entry).
constexpr double kRSymmetry = 1e-12;
constexpr double kCovSymmetry = 1e-9;
/// A standard error must be sqrt of its covariance's diagonal to this relative tolerance.
constexpr double kSeConsistency = 1e-6;
/// Per-component tolerance when comparing nominal axes of a file and a block.
constexpr double kNominalAxisTolerance = 1e-9;

constexpr const char* kRecalibrate =
    "recalibrate (redlab calibrate), or restore the file as redlab wrote it";

// ---------------------------------------------------------------------------------------------
// Validation, shared by reading and writing. `locate` turns a key path into "file:line:column"
// (or "calibration" for a value in memory).

using Locate = std::function<std::string(const std::string& key)>;

[[noreturn]] void bad(const Locate& at, const std::string& key, const std::string& what) {
  throw CalibrationFileError(at(key) + ": " + key + ": " + what);
}

std::string idx(const std::string& key, std::size_t i) { return key + "[" + std::to_string(i + 1) + "]"; }

void finite(const Locate& at, const std::string& key, double v) {
  if (!std::isfinite(v)) bad(at, key, number_text(v) + " is not a finite number; " + kRecalibrate);
}

void positive(const Locate& at, const std::string& key, double v, const char* unit) {
  finite(at, key, v);
  if (!(v > 0.0)) bad(at, key, number_text(v) + unit + " must be > 0; " + kRecalibrate);
}

void not_empty(const Locate& at, const std::string& key, const std::string& v, const char* what) {
  if (v.empty()) bad(at, key, std::string("must not be empty; give ") + what);
}

/// The canonical text of an offset date-time in UTC ("2025-03-01T14:05:09Z", with the fraction
/// only when non-zero); nullopt unless `dt` has offset 0.
std::optional<std::string> canonical_utc(const toml::date_time& dt) {
  if (!dt.offset || dt.offset->minutes != 0) return std::nullopt;
  char buf[64];
  std::snprintf(buf, sizeof buf, "%04u-%02u-%02uT%02u:%02u:%02u", unsigned{dt.date.year}, unsigned{dt.date.month},
                unsigned{dt.date.day}, unsigned{dt.time.hour}, unsigned{dt.time.minute}, unsigned{dt.time.second});
  std::string s = buf;
  if (dt.time.nanosecond != 0) {
    std::snprintf(buf, sizeof buf, ".%09u", unsigned{dt.time.nanosecond});
    std::string frac = buf;
    while (frac.back() == '0') frac.pop_back();
    s += frac;
  }
  return s + "Z";
}

void check_date(const Locate& at, const std::string& key, const std::string& date) {
  const char* what = "give the UTC date and time in ISO 8601 form, e.g. 2025-03-01T14:05:09Z";
  try {
    const toml::table t = toml::parse("d = " + date);
    if (const toml::date_time* dt = t["d"].as_date_time() ? &t["d"].as_date_time()->get() : nullptr) {
      if (canonical_utc(*dt) == date) return;
    }
  } catch (const toml::parse_error&) {
  }
  bad(at, key, "'" + date + "' is not a UTC date-time; " + what);
}

double angle_between(const Vec3& a, const Vec3& b) { return std::atan2(a.cross(b).norm(), a.dot(b)); }

void check_unit(const Locate& at, const std::string& key, const Vec3& n, const std::string& label) {
  for (int i = 0; i < 3; ++i) finite(at, idx(key, static_cast<std::size_t>(i)), n(i));
  if (std::abs(n.norm() - 1.0) > kUnitNormTolerance) {
    bad(at, key,
        "channel " + label + ": |n| = " + number_text(n.norm()) + " is not 1 within 1e-6; a sensing axis is a unit " +
            "vector; " + kRecalibrate);
  }
}

/// `whose` names the parameters in messages: "channel S1.a", "the table's offsets".
void check_covariance(const Locate& at, const std::string& key, const Eigen::MatrixXd& cov, const std::string& whose) {
  const Eigen::Index m = cov.rows();
  for (Eigen::Index i = 0; i < m; ++i) {
    for (Eigen::Index j = 0; j < m; ++j) {
      finite(at, idx(idx(key, static_cast<std::size_t>(i)), static_cast<std::size_t>(j)), cov(i, j));
    }
  }
  const double scale = m > 0 ? cov.cwiseAbs().maxCoeff() : 0.0;
  for (Eigen::Index i = 0; i < m; ++i) {
    for (Eigen::Index j = i + 1; j < m; ++j) {
      if (std::abs(cov(i, j) - cov(j, i)) > kCovSymmetry * scale) {
        bad(at, idx(idx(key, static_cast<std::size_t>(i)), static_cast<std::size_t>(j)),
            whose + ": the covariance is not symmetric (" + number_text(cov(i, j)) + " here, " +
                number_text(cov(j, i)) + " at [" + std::to_string(j + 1) + "][" + std::to_string(i + 1) + "]); " +
                kRecalibrate);
      }
    }
  }
  if (m > 0 && scale > 0.0) {
    const Eigen::MatrixXd sym = 0.5 * (cov + cov.transpose());
    const Eigen::SelfAdjointEigenSolver<Eigen::MatrixXd> eig(sym, Eigen::EigenvaluesOnly);
    const double lo = eig.eigenvalues().minCoeff();
    const double hi = eig.eigenvalues().cwiseAbs().maxCoeff();
    if (lo < -kCovSymmetry * hi) {
      bad(at, key,
          whose + ": the covariance is not positive semi-definite (smallest eigenvalue " +
              number_text(lo) + "); " + kRecalibrate);
    }
  }
}

void check_noise_figures(const Locate& at, const std::string& key, const ChannelNoiseFigures& f) {
  if (f.density_ug_rtHz) positive(at, key + ".density_ug_rtHz", *f.density_ug_rtHz, " µg/√Hz");
  if (f.datasheet_density_ug_rtHz) {
    positive(at, key + ".datasheet_density_ug_rtHz", *f.datasheet_density_ug_rtHz, " µg/√Hz");
  }
  if (f.velocity_random_walk_mps_rts) {
    positive(at, key + ".velocity_random_walk_mps_rts", *f.velocity_random_walk_mps_rts, " m/s/√s");
  }
  if (f.bias_instability_ug.has_value() != f.bias_instability_tau_s.has_value()) {
    bad(at, key + (f.bias_instability_ug ? ".bias_instability_ug" : ".bias_instability_tau_s"),
        "bias_instability_ug and bias_instability_tau_s go together (the floor and the τ it was read at); give "
        "both or neither");
  }
  if (f.bias_instability_ug) {
    finite(at, key + ".bias_instability_ug", *f.bias_instability_ug);
    if (*f.bias_instability_ug < 0.0) {
      bad(at, key + ".bias_instability_ug", number_text(*f.bias_instability_ug) + " µg must be ≥ 0");
    }
    positive(at, key + ".bias_instability_tau_s", *f.bias_instability_tau_s, " s");
  }
}

void check_channel(const Locate& at, std::size_t i, const CalibrationChannel& ch, int positions) {
  const std::string p = idx("channel", i);
  const std::string& label = ch.label;
  check_unit(at, p + ".nominal_axis_inB", ch.nominal_axis_inB, label);
  positive(at, p + ".scale_counts_per_mps2", ch.scale_counts_per_mps2, " counts per m/s²");
  finite(at, p + ".bias_counts", ch.bias_counts);
  check_unit(at, p + ".axis_inB", ch.axis_inB, label);
  finite(at, p + ".tilt_u_rad", ch.tilt_u_rad);
  finite(at, p + ".tilt_w_rad", ch.tilt_w_rad);
  finite(at, p + ".misalignment_rad", ch.misalignment_rad);
  if (ch.misalignment_rad < 0.0 || ch.misalignment_rad > kPi) {
    bad(at, p + ".misalignment_rad", number_text(ch.misalignment_rad) + " rad is not an angle in [0, π]");
  }
  const double from_axes = angle_between(ch.axis_inB.normalized(), ch.nominal_axis_inB.normalized());
  if (std::abs(from_axes - ch.misalignment_rad) > kAngleConsistency_rad) {
    bad(at, p + ".misalignment_rad",
        "channel " + label + ": " + number_text(ch.misalignment_rad) + " rad, but axis_inB is " +
            number_text(from_axes) + " rad from nominal_axis_inB; " + kRecalibrate);
  }
  // n ∝ n0 + tilt_u·u + tilt_w·w with (u, w) ⟂ n0 unit: tan(misalignment) = |(tilt_u, tilt_w)|.
  const double from_tilts = std::atan(std::hypot(ch.tilt_u_rad, ch.tilt_w_rad));
  if (std::abs(from_tilts - ch.misalignment_rad) > kAngleConsistency_rad) {
    bad(at, p + ".tilt_u_rad",
        "channel " + label + ": the tilts (" + number_text(ch.tilt_u_rad) + ", " + number_text(ch.tilt_w_rad) +
            ") rad give a misalignment of " + number_text(from_tilts) + " rad, not misalignment_rad = " +
            number_text(ch.misalignment_rad) + "; " + kRecalibrate);
  }
  if (ch.quadratic_counts_per_mps2_2) finite(at, p + ".quadratic_counts_per_mps2_2", *ch.quadratic_counts_per_mps2_2);
  const std::size_t params = ch.quadratic_counts_per_mps2_2 ? 5 : 4;
  const char* order = ch.quadratic_counts_per_mps2_2 ? "(k, b, tilt_u, tilt_w, q)" : "(k, b, tilt_u, tilt_w)";
  if (ch.se.size() != params) {
    bad(at, p + ".se",
        "channel " + label + ": " + std::to_string(ch.se.size()) + " standard errors given; give " +
            std::to_string(params) + ", of " + order);
  }
  for (std::size_t k = 0; k < params; ++k) {
    finite(at, idx(p + ".se", k), ch.se[k]);
    if (ch.se[k] < 0.0) bad(at, idx(p + ".se", k), number_text(ch.se[k]) + " must be ≥ 0 (a standard error)");
  }
  if (static_cast<std::size_t>(ch.cov.rows()) != params || static_cast<std::size_t>(ch.cov.cols()) != params) {
    bad(at, p + ".cov",
        "channel " + label + ": the covariance is " + std::to_string(ch.cov.rows()) + "×" +
            std::to_string(ch.cov.cols()) + "; give " + std::to_string(params) + "×" + std::to_string(params) +
            ", of " + order);
  }
  check_covariance(at, p + ".cov", ch.cov, "channel " + label);
  for (std::size_t k = 0; k < params; ++k) {
    const double from_cov = std::sqrt(std::max(0.0, ch.cov(static_cast<Eigen::Index>(k), static_cast<Eigen::Index>(k))));
    if (std::abs(from_cov - ch.se[k]) > kSeConsistency * std::max(from_cov, ch.se[k])) {
      bad(at, idx(p + ".se", k),
          "channel " + label + ": " + number_text(ch.se[k]) + " is not the square root of the covariance's "
          "diagonal (" + number_text(from_cov) + "); " + kRecalibrate);
    }
  }
  finite(at, p + ".residual_rms_counts", ch.residual_rms_counts);
  if (ch.residual_rms_counts < 0.0) {
    bad(at, p + ".residual_rms_counts", number_text(ch.residual_rms_counts) + " counts must be ≥ 0");
  }
  if (ch.outlier_count < 0 || ch.outlier_count > positions) {
    bad(at, p + ".outliers",
        std::to_string(ch.outlier_count) + " is not a count of outliers among " + std::to_string(positions) +
            " positions");
  }
  check_noise_figures(at, p + ".noise", ch.noise);
}

/// Larger offsets than this are not a table's mounting error: the table or its angles are wrong.
constexpr double kMaxTableOffset_rad = 10.0 * kDegToRad;

void check_table_offsets(const Locate& at, const CalibrationTableOffsets& o, CalibrationMode mode) {
  if (mode != CalibrationMode::kTable) {
    bad(at, "table_offsets", "a table-free calibration has no table; remove [table_offsets]");
  }
  for (const auto& [key, value] : {std::pair{"table_offsets.roll_rad", o.roll_rad},
                                   std::pair{"table_offsets.pitch_rad", o.pitch_rad}}) {
    finite(at, key, value);
    if (std::abs(value) > kMaxTableOffset_rad) {
      bad(at, key,
          number_text(value) + " rad is more than 10° of table offset; check the table's angles and its mounting, "
          "and " + kRecalibrate);
    }
  }
  for (std::size_t k = 0; k < 2; ++k) {
    finite(at, idx("table_offsets.se", k), o.se[k]);
    if (o.se[k] < 0.0) bad(at, idx("table_offsets.se", k), number_text(o.se[k]) + " must be ≥ 0 (a standard error)");
  }
  check_covariance(at, "table_offsets.cov", o.cov, "the table's offsets");
  for (std::size_t k = 0; k < 2; ++k) {
    const auto i = static_cast<Eigen::Index>(k);
    const double from_cov = std::sqrt(std::max(0.0, o.cov(i, i)));
    if (std::abs(from_cov - o.se[k]) > kSeConsistency * std::max(from_cov, o.se[k])) {
      bad(at, idx("table_offsets.se", k),
          number_text(o.se[k]) + " is not the square root of the covariance's diagonal (" + number_text(from_cov) +
              "); " + kRecalibrate);
    }
  }
}

void validate_with(const CalibrationFile& f, const Locate& at) {
  if (f.schema_version != kCalibrationSchemaVersion) {
    bad(at, "schema_version",
        std::to_string(f.schema_version) + " is not a schema version this build writes; it writes version " +
            std::to_string(kCalibrationSchemaVersion));
  }
  const CalibrationProvenance& pr = f.provenance;
  not_empty(at, "provenance.rig", pr.rig, "the rig's name (\"simulated rig\" or the rig file's name)");
  not_empty(at, "provenance.block", pr.block, "the block's name");
  check_date(at, "provenance.date", pr.date_utc);
  not_empty(at, "provenance.plan", pr.plan, "the plan (\"6\", \"24\", a plan file, \"table-free\")");
  not_empty(at, "provenance.software", pr.software, "the software version, e.g. \"redlab 0.1.0\"");
  if (pr.positions < 1) {
    bad(at, "provenance.positions", std::to_string(pr.positions) + " must be ≥ 1 (positions or still intervals)");
  }
  positive(at, "provenance.seconds_per_position", pr.seconds_per_position, " s");
  if (static_cast<int>(pr.samples_per_position.size()) != pr.positions) {
    bad(at, "provenance.samples_per_position",
        std::to_string(pr.samples_per_position.size()) + " entries for " + std::to_string(pr.positions) +
            " positions; give one sample count per position");
  }
  for (std::size_t k = 0; k < pr.samples_per_position.size(); ++k) {
    if (pr.samples_per_position[k] < 1) {
      bad(at, idx("provenance.samples_per_position", k),
          std::to_string(pr.samples_per_position[k]) + " must be ≥ 1 (samples averaged at the position)");
    }
  }
  positive(at, "provenance.sample_rate_Hz", pr.sample_rate_Hz, " Hz");
  if (f.table_offsets) check_table_offsets(at, *f.table_offsets, f.mode);

  const std::size_t n = f.channels.size();
  if (n < 1 || n > static_cast<std::size_t>(kMaxChannels)) {
    bad(at, "channel",
        std::to_string(n) + " [[channel]] tables; a block has 1 … " + std::to_string(kMaxChannels) +
            " channels, give one table per channel in block order");
  }
  std::set<std::string> labels;
  for (std::size_t i = 0; i < n; ++i) {
    const CalibrationChannel& ch = f.channels[i];
    not_empty(at, idx("channel", i) + ".label", ch.label, "the channel's label, e.g. \"S1.a\"");
    if (!labels.insert(ch.label).second) {
      bad(at, idx("channel", i) + ".label", "'" + ch.label + "' is the label of an earlier channel too");
    }
    check_channel(at, i, ch, pr.positions);
  }

  const auto ni = static_cast<Eigen::Index>(n);
  if (f.R_counts2.rows() != ni || f.R_counts2.cols() != ni) {
    bad(at, "noise.R_counts2",
        "R is " + std::to_string(f.R_counts2.rows()) + "×" + std::to_string(f.R_counts2.cols()) + " for " +
            std::to_string(n) + " channels; give " + std::to_string(n) + "×" + std::to_string(n) +
            " (counts², rows and columns in channel order)");
  }
  for (Eigen::Index i = 0; i < ni; ++i) {
    for (Eigen::Index j = 0; j < ni; ++j) {
      finite(at, idx(idx("noise.R_counts2", static_cast<std::size_t>(i)), static_cast<std::size_t>(j)),
             f.R_counts2(i, j));
    }
  }
  const double scale = f.R_counts2.cwiseAbs().maxCoeff();
  for (Eigen::Index i = 0; i < ni; ++i) {
    for (Eigen::Index j = i + 1; j < ni; ++j) {
      if (std::abs(f.R_counts2(i, j) - f.R_counts2(j, i)) > kRSymmetry * scale) {
        bad(at, idx(idx("noise.R_counts2", static_cast<std::size_t>(i)), static_cast<std::size_t>(j)),
            "R is not symmetric: " + number_text(f.R_counts2(i, j)) + " here, " + number_text(f.R_counts2(j, i)) +
                " at [" + std::to_string(j + 1) + "][" + std::to_string(i + 1) + "]; " + kRecalibrate);
      }
    }
  }
  const Eigen::LLT<MatNN> llt(0.5 * (f.R_counts2 + f.R_counts2.transpose()));
  if (llt.info() != Eigen::Success) {
    bad(at, "noise.R_counts2",
        "R is not positive definite (a channel's noise is zero, or a channel is a combination of others); "
        "measure the noise again (redlab noise) or recalibrate");
  }
  finite(at, "noise.dof", f.R_dof);
  if (f.R_dof < 0.0) bad(at, "noise.dof", number_text(f.R_dof) + " must be ≥ 0 (0: R is known exactly)");
  if (f.c.size() != ni) {
    bad(at, "noise.c",
        std::to_string(f.c.size()) + " entries for " + std::to_string(n) +
            " channels; give one integrated autocorrelation per channel (1 for white noise)");
  }
  for (Eigen::Index i = 0; i < ni; ++i) {
    positive(at, idx("noise.c", static_cast<std::size_t>(i)), f.c(i), "");
  }
}

// ---------------------------------------------------------------------------------------------
// Reading

class Reader {
 public:
  explicit Reader(std::string source) : source_(std::move(source)) {}

  /// "file:line:column" of the closest key recorded for `key` (its parents, if it was not read).
  std::string locate(const std::string& key) const {
    std::string k = key;
    for (;;) {
      if (const auto it = where_.find(k); it != where_.end()) {
        return source_ + ":" + std::to_string(it->second.line) + ":" + std::to_string(it->second.column);
      }
      const std::size_t cut = k.find_last_of(".[");
      if (cut == std::string::npos || cut == 0) break;
      k.resize(cut);
    }
    return source_ + ":1:1";
  }

  void note(const std::string& key, const toml::node& node) { where_[key] = node.source().begin; }

  [[noreturn]] void fail(const std::string& key, const std::string& what) const {
    throw CalibrationFileError(locate(key) + ": " + key + ": " + what);
  }

  void only_keys(const toml::table& t, std::initializer_list<std::string_view> allowed, const std::string& prefix,
                 const std::string& hint) {
    for (const auto& entry : t) {
      const toml::key& key = entry.first;
      const std::string path = prefix + std::string(key.str());
      if (std::find(allowed.begin(), allowed.end(), key.str()) == allowed.end()) {
        where_[path] = key.source().begin;
        fail(path, "unknown key; " + hint);
      }
    }
  }

  const toml::node& need(const toml::table& t, std::string_view key, const std::string& path, const std::string& hint) {
    const toml::node* n = t.get(key);
    if (n == nullptr) fail(path, "missing; " + hint);
    note(path, *n);
    return *n;
  }
  const toml::node* maybe(const toml::table& t, std::string_view key, const std::string& path) {
    const toml::node* n = t.get(key);
    if (n != nullptr) note(path, *n);
    return n;
  }

  const toml::table& table(const toml::node& n, const std::string& path, const std::string& form) {
    note(path, n);
    if (const toml::table* t = n.as_table()) return *t;
    fail(path, "expected a table " + form);
  }

  double number(const toml::node& n, const std::string& path) {
    note(path, n);
    if (n.is_integer() || n.is_floating_point()) {
      if (const auto v = n.value<double>()) return *v;
    }
    fail(path, "expected a number");
  }

  std::int64_t integer(const toml::node& n, const std::string& path) {
    note(path, n);
    if (const auto v = n.value_exact<std::int64_t>()) return *v;
    fail(path, "expected an integer");
  }

  int small_int(const toml::node& n, const std::string& path) {
    const std::int64_t v = integer(n, path);
    if (v < -1'000'000'000 || v > 1'000'000'000) fail(path, std::to_string(v) + " is out of range");
    return static_cast<int>(v);
  }

  std::string text(const toml::node& n, const std::string& path) {
    note(path, n);
    if (const auto v = n.value_exact<std::string>()) return *v;
    fail(path, "expected a string");
  }

  const toml::array& array(const toml::node& n, const std::string& path, const std::string& form) {
    note(path, n);
    if (const toml::array* a = n.as_array()) return *a;
    fail(path, "expected an array " + form);
  }

  std::vector<double> numbers(const toml::node& n, const std::string& path, const std::string& form) {
    const toml::array& a = array(n, path, form);
    std::vector<double> out;
    for (std::size_t i = 0; i < a.size(); ++i) out.push_back(number(a[i], idx(path, i)));
    return out;
  }

  Vec3 vec3(const toml::node& n, const std::string& path) {
    const std::vector<double> v = numbers(n, path, "[x, y, z]");
    if (v.size() != 3) fail(path, "expected 3 components [x, y, z], got " + std::to_string(v.size()));
    return {v[0], v[1], v[2]};
  }

  /// A square matrix as an array of rows; at most `max_rows` rows.
  Eigen::MatrixXd matrix(const toml::node& n, const std::string& path, std::size_t max_rows) {
    const toml::array& rows = array(n, path, "of rows [[...], [...]]");
    if (rows.size() > max_rows) {
      fail(path, std::to_string(rows.size()) + " rows; at most " + std::to_string(max_rows) + " are possible here");
    }
    Eigen::MatrixXd m(static_cast<Eigen::Index>(rows.size()), static_cast<Eigen::Index>(rows.size()));
    for (std::size_t i = 0; i < rows.size(); ++i) {
      const std::vector<double> row = numbers(rows[i], idx(path, i), "(a row of numbers)");
      if (row.size() != rows.size()) {
        fail(idx(path, i),
             "row " + std::to_string(i + 1) + " has " + std::to_string(row.size()) + " entries; a " +
                 std::to_string(rows.size()) + "×" + std::to_string(rows.size()) + " matrix needs " +
                 std::to_string(rows.size()));
      }
      for (std::size_t j = 0; j < row.size(); ++j) {
        m(static_cast<Eigen::Index>(i), static_cast<Eigen::Index>(j)) = row[j];
      }
    }
    return m;
  }

  const std::string& source() const { return source_; }

 private:
  std::string source_;
  std::map<std::string, toml::source_position> where_;
};

CalibrationProvenance read_provenance(Reader& r, const toml::table& t) {
  const std::string p = "provenance.";
  r.only_keys(t, {"rig", "block", "date", "plan", "positions", "seconds_per_position", "samples_per_position",
                  "sample_rate_Hz", "software"},
              p,
              "[provenance] takes rig, block, date, plan, positions, seconds_per_position, samples_per_position, "
              "sample_rate_Hz and software");
  CalibrationProvenance pr;
  const std::string hint = "write it with redlab calibrate (rig/docs/calibration-file.md)";
  pr.rig = r.text(r.need(t, "rig", p + "rig", "give the rig's name; " + hint), p + "rig");
  pr.block = r.text(r.need(t, "block", p + "block", "give the block's name; " + hint), p + "block");
  const toml::node& date = r.need(t, "date", p + "date", "give the UTC date-time, e.g. date = 2025-03-01T14:05:09Z");
  const toml::date_time* dt = date.as_date_time() ? &date.as_date_time()->get() : nullptr;
  const std::optional<std::string> iso = dt != nullptr ? canonical_utc(*dt) : std::nullopt;
  if (!iso) {
    r.fail(p + "date", "expected a UTC date-time (ISO 8601, ending in Z, not quoted), e.g. 2025-03-01T14:05:09Z");
  }
  pr.date_utc = *iso;
  pr.plan = r.text(r.need(t, "plan", p + "plan", "give the plan's name; " + hint), p + "plan");
  pr.positions = r.small_int(r.need(t, "positions", p + "positions", "give the number of positions"), p + "positions");
  pr.seconds_per_position =
      r.number(r.need(t, "seconds_per_position", p + "seconds_per_position", "give the seconds per position"),
               p + "seconds_per_position");
  const toml::array& samples = r.array(
      r.need(t, "samples_per_position", p + "samples_per_position", "give the sample count of every position"),
      p + "samples_per_position", "of integers");
  for (std::size_t i = 0; i < samples.size(); ++i) {
    pr.samples_per_position.push_back(r.small_int(samples[i], idx(p + "samples_per_position", i)));
  }
  pr.sample_rate_Hz =
      r.number(r.need(t, "sample_rate_Hz", p + "sample_rate_Hz", "give the sample rate (Hz)"), p + "sample_rate_Hz");
  pr.software = r.text(r.need(t, "software", p + "software", "give the software version; " + hint), p + "software");
  return pr;
}

ChannelNoiseFigures read_noise_figures(Reader& r, const toml::table& t, const std::string& p) {
  r.only_keys(t, {"density_ug_rtHz", "datasheet_density_ug_rtHz", "velocity_random_walk_mps_rts",
                  "bias_instability_ug", "bias_instability_tau_s"},
              p + ".",
              "[channel.noise] takes density_ug_rtHz, datasheet_density_ug_rtHz, velocity_random_walk_mps_rts, "
              "bias_instability_ug and bias_instability_tau_s (all optional)");
  ChannelNoiseFigures f;
  const auto opt = [&](std::string_view key, std::optional<double>& out) {
    const std::string path = p + "." + std::string(key);
    if (const toml::node* n = r.maybe(t, key, path)) out = r.number(*n, path);
  };
  opt("density_ug_rtHz", f.density_ug_rtHz);
  opt("datasheet_density_ug_rtHz", f.datasheet_density_ug_rtHz);
  opt("velocity_random_walk_mps_rts", f.velocity_random_walk_mps_rts);
  opt("bias_instability_ug", f.bias_instability_ug);
  opt("bias_instability_tau_s", f.bias_instability_tau_s);
  return f;
}

CalibrationChannel read_channel(Reader& r, const toml::table& t, const std::string& p) {
  r.only_keys(t, {"label", "nominal_axis_inB", "scale_counts_per_mps2", "bias_counts", "axis_inB", "tilt_u_rad",
                  "tilt_w_rad", "misalignment_rad", "quadratic_counts_per_mps2_2", "se", "cov",
                  "residual_rms_counts", "outliers", "noise"},
              p + ".",
              "a [[channel]] takes label, nominal_axis_inB, scale_counts_per_mps2, bias_counts, axis_inB, tilt_u_rad, "
              "tilt_w_rad, misalignment_rad, quadratic_counts_per_mps2_2 (optional), se, cov, residual_rms_counts, "
              "outliers and [channel.noise] (optional)");
  CalibrationChannel ch;
  const auto key = [&](std::string_view k) { return p + "." + std::string(k); };
  const auto req = [&](std::string_view k) -> const toml::node& {
    return r.need(t, k, key(k), "every [[channel]] has it (rig/docs/calibration-file.md)");
  };
  ch.label = r.text(req("label"), key("label"));
  ch.nominal_axis_inB = r.vec3(req("nominal_axis_inB"), key("nominal_axis_inB"));
  ch.scale_counts_per_mps2 = r.number(req("scale_counts_per_mps2"), key("scale_counts_per_mps2"));
  ch.bias_counts = r.number(req("bias_counts"), key("bias_counts"));
  ch.axis_inB = r.vec3(req("axis_inB"), key("axis_inB"));
  ch.tilt_u_rad = r.number(req("tilt_u_rad"), key("tilt_u_rad"));
  ch.tilt_w_rad = r.number(req("tilt_w_rad"), key("tilt_w_rad"));
  ch.misalignment_rad = r.number(req("misalignment_rad"), key("misalignment_rad"));
  if (const toml::node* q = r.maybe(t, "quadratic_counts_per_mps2_2", key("quadratic_counts_per_mps2_2"))) {
    ch.quadratic_counts_per_mps2_2 = r.number(*q, key("quadratic_counts_per_mps2_2"));
  }
  ch.se = r.numbers(req("se"), key("se"), "of standard errors");
  ch.cov = r.matrix(req("cov"), key("cov"), 5);
  ch.residual_rms_counts = r.number(req("residual_rms_counts"), key("residual_rms_counts"));
  ch.outlier_count = r.small_int(req("outliers"), key("outliers"));
  if (const toml::node* n = r.maybe(t, "noise", key("noise"))) {
    ch.noise = read_noise_figures(r, r.table(*n, key("noise"), "[channel.noise]"), key("noise"));
  }
  return ch;
}

// ---------------------------------------------------------------------------------------------
// Writing

std::string quoted(const std::string& s) { return toml_string(s); }
std::string flt(double x) { return toml_float(x); }

std::string vec_text(const Vec3& v) { return "[" + flt(v(0)) + ", " + flt(v(1)) + ", " + flt(v(2)) + "]"; }

template <class Matrix>
std::string matrix_text(const Matrix& m) {
  std::string out = "[\n";
  for (Eigen::Index i = 0; i < m.rows(); ++i) {
    out += "  [";
    for (Eigen::Index j = 0; j < m.cols(); ++j) out += (j > 0 ? ", " : "") + flt(m(i, j));
    out += "],\n";
  }
  return out + "]";
}

[[noreturn]] void write_fail(const std::filesystem::path& path, const std::string& what) {
  throw CalibrationFileError(path.string() + ": cannot write the calibration file: " + what);
}

}  // namespace

const char* to_string(CalibrationMode mode) noexcept {
  switch (mode) {
    case CalibrationMode::kTable: return "table";
    case CalibrationMode::kTableFree: return "table-free";
  }
  return "unknown";
}

std::string software_version() { return std::string("redlab ") + REDLAB_VERSION; }

std::string utc_timestamp(std::chrono::system_clock::time_point t) {
  const std::time_t secs = std::chrono::system_clock::to_time_t(t);
  std::tm tm{};
  gmtime_r(&secs, &tm);
  char buf[32];
  std::strftime(buf, sizeof buf, "%Y-%m-%dT%H:%M:%SZ", &tm);
  return buf;
}

void validate(const CalibrationFile& file) {
  validate_with(file, [](const std::string&) { return std::string("calibration"); });
}

CalibrationFile calibration_from_fit(const estimators::Block& nominal, const estimators::CalibrationFit& fit,
                                     const estimators::NoiseModel& noise, CalibrationProvenance provenance,
                                     CalibrationMode mode) {
  if (static_cast<int>(fit.channels.size()) != nominal.channel_count()) {
    throw CalibrationFileError("calibration of block '" + nominal.name() + "': the fit has " +
                               std::to_string(fit.channels.size()) + " channels, the block " +
                               std::to_string(nominal.channel_count()) + "; fit every channel of the block");
  }
  CalibrationFile f;
  f.mode = mode;
  f.provenance = std::move(provenance);
  f.provenance.block = nominal.name();
  for (int c = 0; c < nominal.channel_count(); ++c) {
    const estimators::ChannelFit& fc = fit.channels[static_cast<std::size_t>(c)];
    CalibrationChannel ch;
    ch.label = nominal.channel_label(c);
    ch.nominal_axis_inB = nominal.axis_inB(c);
    ch.scale_counts_per_mps2 = fc.scale_counts_per_mps2;
    ch.bias_counts = fc.bias_counts;
    ch.axis_inB = fc.axis_inB;
    ch.tilt_u_rad = fc.tilt_u_rad;
    ch.tilt_w_rad = fc.tilt_w_rad;
    ch.misalignment_rad = fc.misalignment_rad;
    if (fit.quadratic) ch.quadratic_counts_per_mps2_2 = fc.quadratic_counts_per_mps2_2;
    ch.se = fc.se;
    ch.cov = fc.cov;
    ch.residual_rms_counts = fc.residual_rms_counts;
    ch.outlier_count = static_cast<int>(fc.outliers.size());
    f.channels.push_back(std::move(ch));
  }
  f.R_counts2 = noise.R;
  f.R_dof = noise.dof;
  f.c = noise.c;
  if (fit.table_offsets) {
    CalibrationTableOffsets o;
    o.roll_rad = fit.table_offsets->value.roll_rad;
    o.pitch_rad = fit.table_offsets->value.pitch_rad;
    o.se = fit.table_offsets->se;
    o.cov = fit.table_offsets->cov;
    f.table_offsets = o;
  }
  validate(f);
  return f;
}

std::string calibration_toml(const CalibrationFile& f) {
  validate(f);
  const CalibrationProvenance& pr = f.provenance;
  std::string s;
  s += "# RedLab calibration file (rig/docs/calibration-file.md). Counts, m/s², radians.\n";
  s += "schema_version = " + std::to_string(f.schema_version) + "\n";
  s += std::string("mode = ") + quoted(to_string(f.mode)) + "\n\n";
  s += "[provenance]\n";
  s += "rig = " + quoted(pr.rig) + "\n";
  s += "block = " + quoted(pr.block) + "\n";
  s += "date = " + pr.date_utc + "\n";
  s += "plan = " + quoted(pr.plan) + "\n";
  s += "positions = " + std::to_string(pr.positions) + "\n";
  s += "seconds_per_position = " + flt(pr.seconds_per_position) + "\n";
  s += "samples_per_position = [";
  for (std::size_t i = 0; i < pr.samples_per_position.size(); ++i) {
    s += (i > 0 ? ", " : "") + std::to_string(pr.samples_per_position[i]);
  }
  s += "]\n";
  s += "sample_rate_Hz = " + flt(pr.sample_rate_Hz) + "\n";
  s += "software = " + quoted(pr.software) + "\n";
  for (const CalibrationChannel& ch : f.channels) {
    s += "\n[[channel]]\n";
    s += "label = " + quoted(ch.label) + "\n";
    s += "nominal_axis_inB = " + vec_text(ch.nominal_axis_inB) + "\n";
    s += "scale_counts_per_mps2 = " + flt(ch.scale_counts_per_mps2) + "\n";
    s += "bias_counts = " + flt(ch.bias_counts) + "\n";
    s += "axis_inB = " + vec_text(ch.axis_inB) + "\n";
    s += "tilt_u_rad = " + flt(ch.tilt_u_rad) + "\n";
    s += "tilt_w_rad = " + flt(ch.tilt_w_rad) + "\n";
    s += "misalignment_rad = " + flt(ch.misalignment_rad) + "\n";
    if (ch.quadratic_counts_per_mps2_2) {
      s += "quadratic_counts_per_mps2_2 = " + flt(*ch.quadratic_counts_per_mps2_2) + "\n";
    }
    s += "# (k, b, tilt_u, tilt_w" + std::string(ch.quadratic_counts_per_mps2_2 ? ", q" : "") + ")\n";
    s += "se = [";
    for (std::size_t k = 0; k < ch.se.size(); ++k) s += (k > 0 ? ", " : "") + flt(ch.se[k]);
    s += "]\n";
    s += "cov = " + matrix_text(ch.cov) + "\n";
    s += "residual_rms_counts = " + flt(ch.residual_rms_counts) + "\n";
    s += "outliers = " + std::to_string(ch.outlier_count) + "\n";
    const ChannelNoiseFigures& nf = ch.noise;
    if (nf.density_ug_rtHz || nf.datasheet_density_ug_rtHz || nf.velocity_random_walk_mps_rts ||
        nf.bias_instability_ug) {
      s += "[channel.noise]\n";
      if (nf.density_ug_rtHz) s += "density_ug_rtHz = " + flt(*nf.density_ug_rtHz) + "\n";
      if (nf.datasheet_density_ug_rtHz) {
        s += "datasheet_density_ug_rtHz = " + flt(*nf.datasheet_density_ug_rtHz) + "\n";
      }
      if (nf.velocity_random_walk_mps_rts) {
        s += "velocity_random_walk_mps_rts = " + flt(*nf.velocity_random_walk_mps_rts) + "\n";
      }
      if (nf.bias_instability_ug) {
        s += "bias_instability_ug = " + flt(*nf.bias_instability_ug) + "\n";
        s += "bias_instability_tau_s = " + flt(*nf.bias_instability_tau_s) + "\n";
      }
    }
  }
  if (f.table_offsets) {
    const CalibrationTableOffsets& o = *f.table_offsets;
    s += "\n[table_offsets]\n";
    s += "# the vertical as the table's outer axis sees it, as table angles (rad): the base's tilt and the roll\n";
    s += "# encoder's zero (roll), the base's tilt about y (pitch)\n";
    s += "roll_rad = " + flt(o.roll_rad) + "\n";
    s += "pitch_rad = " + flt(o.pitch_rad) + "\n";
    s += "se = [" + flt(o.se[0]) + ", " + flt(o.se[1]) + "]\n";
    s += "cov = " + matrix_text(o.cov) + "\n";
  }
  s += "\n[noise]\n";
  s += "# channel covariance of single samples (counts²), rows and columns in channel order\n";
  s += "R_counts2 = " + matrix_text(f.R_counts2) + "\n";
  s += "dof = " + flt(f.R_dof) + "\n";
  s += "c = [";
  for (Eigen::Index i = 0; i < f.c.size(); ++i) s += (i > 0 ? ", " : "") + flt(f.c(i));
  s += "]\n";
  return s;
}

void write_calibration_file(const CalibrationFile& file, const std::filesystem::path& path) {
  const std::string text = calibration_toml(file);
  if (path.empty() || !path.has_filename()) write_fail(path, "no file name given; give e.g. --out cal.toml");
  try {
    write_file_atomically(path, text);
  } catch (const FileWriteError& e) {
    write_fail(path, e.what());
  }
}

CalibrationFile parse_calibration_toml(std::string_view text, const std::string& source_name) {
  toml::table doc;
  try {
    doc = toml::parse(text, source_name);
  } catch (const toml::parse_error& e) {
    throw CalibrationFileError(source_name + ":" + std::to_string(e.source().begin.line) + ":" +
                               std::to_string(e.source().begin.column) +
                               ": not valid TOML: " + std::string(e.description()) +
                               "; a calibration file is written by redlab calibrate (rig/docs/calibration-file.md)");
  }
  Reader r(source_name);
  // The version first: a newer file may have keys this build does not know.
  const toml::node* version = doc.get("schema_version");
  if (version == nullptr) {
    r.fail("schema_version",
           "missing; a calibration file starts with schema_version = " + std::to_string(kCalibrationSchemaVersion) +
               " (is this a calibration file? see rig/docs/calibration-file.md)");
  }
  const std::int64_t v = r.integer(*version, "schema_version");
  if (v > kCalibrationSchemaVersion) {
    r.fail("schema_version",
           "version " + std::to_string(v) + " is newer than this build of RedLab reads (version " +
               std::to_string(kCalibrationSchemaVersion) + "); use a newer RedLab, or recalibrate with this one");
  }
  if (v < 1) r.fail("schema_version", std::to_string(v) + " is not a schema version; this build reads version 1");
  r.only_keys(doc, {"schema_version", "mode", "provenance", "channel", "table_offsets", "noise"}, "",
              "a calibration file has schema_version, mode, [provenance], [[channel]] tables, [table_offsets] "
              "(optional) and [noise]");

  CalibrationFile f;
  f.schema_version = static_cast<int>(v);
  const std::string mode = r.text(r.need(doc, "mode", "mode", "give mode = \"table\" or \"table-free\""), "mode");
  if (mode == "table") {
    f.mode = CalibrationMode::kTable;
  } else if (mode == "table-free") {
    f.mode = CalibrationMode::kTableFree;
  } else {
    r.fail("mode", "'" + mode + "' is not a calibration mode; use \"table\" or \"table-free\"");
  }
  f.provenance = read_provenance(
      r, r.table(r.need(doc, "provenance", "provenance", "add a [provenance] table (rig, block, date, plan, …)"),
                 "provenance", "[provenance]"));

  const toml::array& channels = r.array(
      r.need(doc, "channel", "channel", "add one [[channel]] table per channel of the block, in block order"),
      "channel", "of [[channel]] tables");
  if (channels.size() > static_cast<std::size_t>(kMaxChannels)) {
    r.fail("channel", std::to_string(channels.size()) + " [[channel]] tables; a block has at most " +
                          std::to_string(kMaxChannels) + " channels");
  }
  for (std::size_t i = 0; i < channels.size(); ++i) {
    const std::string p = idx("channel", i);
    f.channels.push_back(read_channel(r, r.table(channels[i], p, "[[channel]]"), p));
  }

  const toml::table& noise =
      r.table(r.need(doc, "noise", "noise", "add a [noise] table with R_counts2, dof and c"), "noise", "[noise]");
  r.only_keys(noise, {"R_counts2", "dof", "c"}, "noise.", "[noise] takes R_counts2, dof and c");
  const Eigen::MatrixXd R = r.matrix(
      r.need(noise, "R_counts2", "noise.R_counts2", "give the channel noise covariance (counts²)"), "noise.R_counts2",
      static_cast<std::size_t>(kMaxChannels));
  f.R_counts2 = R;
  f.R_dof = r.number(r.need(noise, "dof", "noise.dof", "give the degrees of freedom of R (0: known)"), "noise.dof");
  const std::vector<double> c = r.numbers(
      r.need(noise, "c", "noise.c", "give one integrated autocorrelation per channel"), "noise.c", "of numbers");
  if (c.size() > static_cast<std::size_t>(kMaxChannels)) {
    r.fail("noise.c", std::to_string(c.size()) + " entries; a block has at most " + std::to_string(kMaxChannels) +
                          " channels");
  }
  f.c = Eigen::Map<const Eigen::VectorXd>(c.data(), static_cast<Eigen::Index>(c.size()));

  if (const toml::node* node = r.maybe(doc, "table_offsets", "table_offsets")) {
    const toml::table& t = r.table(*node, "table_offsets", "[table_offsets]");
    r.only_keys(t, {"roll_rad", "pitch_rad", "se", "cov"}, "table_offsets.",
                "[table_offsets] takes roll_rad, pitch_rad, se and cov");
    const auto req = [&](std::string_view k) -> const toml::node& {
      return r.need(t, k, "table_offsets." + std::string(k), "[table_offsets] has it (rig/docs/calibration-file.md)");
    };
    CalibrationTableOffsets o;
    o.roll_rad = r.number(req("roll_rad"), "table_offsets.roll_rad");
    o.pitch_rad = r.number(req("pitch_rad"), "table_offsets.pitch_rad");
    const std::vector<double> se = r.numbers(req("se"), "table_offsets.se", "of standard errors");
    if (se.size() != 2) {
      r.fail("table_offsets.se", std::to_string(se.size()) + " standard errors given; give 2, of (roll, pitch)");
    }
    o.se = {se[0], se[1]};
    const Eigen::MatrixXd cov = r.matrix(req("cov"), "table_offsets.cov", 2);
    if (cov.rows() != 2 || cov.cols() != 2) {
      r.fail("table_offsets.cov", "the covariance is " + std::to_string(cov.rows()) + "×" +
                                      std::to_string(cov.cols()) + "; give 2×2, of (roll, pitch)");
    }
    o.cov = cov;
    f.table_offsets = o;
  }

  validate_with(f, [&r](const std::string& key) { return r.locate(key); });
  return f;
}

CalibrationFile load_calibration_file(const std::filesystem::path& path) {
  CalibrationFile f = parse_calibration_toml(
      read_config_file<CalibrationFileError>(
          path, "calibration", "give the path of a calibration file written by redlab calibrate (rig/docs/calibration-file.md)"),
      path.string());
  f.path = path;
  return f;
}

namespace {

std::string file_name(const CalibrationFile& f) {
  return f.path.empty() ? std::string("the calibration") : "calibration file " + f.path.string();
}

/// The first difference between the blocks two channel lists were made for, as a sentence.
std::optional<std::string> block_difference(const std::string& a_name, const std::vector<std::string>& a_labels,
                                            const std::vector<Vec3>& a_axes, const std::string& b_name,
                                            const std::vector<std::string>& b_labels,
                                            const std::vector<Vec3>& b_axes) {
  if (a_name != b_name) return "made for block '" + a_name + "', not for block '" + b_name + "'";
  if (a_labels.size() != b_labels.size()) {
    return "made for block '" + a_name + "' with " + std::to_string(a_labels.size()) + " channels, but block '" +
           b_name + "' has " + std::to_string(b_labels.size());
  }
  for (std::size_t c = 0; c < a_labels.size(); ++c) {
    if (a_labels[c] != b_labels[c]) {
      return "channel " + std::to_string(c + 1) + " is '" + a_labels[c] + "' in the file but '" + b_labels[c] +
             "' in block '" + b_name + "'";
    }
  }
  for (std::size_t c = 0; c < a_axes.size(); ++c) {
    if ((a_axes[c] - b_axes[c]).cwiseAbs().maxCoeff() > kNominalAxisTolerance) {
      return "channel " + a_labels[c] + " of block '" + b_name + "': the file's nominal axis " +
             vec_text(a_axes[c]) + " is not the block's " + vec_text(b_axes[c]) + " (" +
             number_text(angle_between(a_axes[c], b_axes[c]) * kRadToDeg) +
             "° apart): the block's geometry changed since the calibration";
    }
  }
  return std::nullopt;
}

void labels_axes(const CalibrationFile& f, std::vector<std::string>& labels, std::vector<Vec3>& axes) {
  for (const CalibrationChannel& ch : f.channels) {
    labels.push_back(ch.label);
    axes.push_back(ch.nominal_axis_inB);
  }
}

}  // namespace

void check_against(const CalibrationFile& file, const estimators::Block& block) {
  std::vector<std::string> labels;
  std::vector<Vec3> axes;
  labels_axes(file, labels, axes);
  std::vector<std::string> block_labels;
  std::vector<Vec3> block_axes;
  for (int c = 0; c < block.channel_count(); ++c) {
    block_labels.push_back(block.channel_label(c));
    block_axes.push_back(block.axis_inB(c));
  }
  if (const auto why = block_difference(file.provenance.block, labels, axes, block.name(), block_labels, block_axes)) {
    throw CalibrationMismatchError(file_name(file) + " does not fit block '" + block.name() + "': " + *why +
                                   ". Use a calibration of block '" + block.name() +
                                   "' (redlab calibrate), or run with the block it was made for");
  }
}

void check_same_block(const CalibrationFile& a, const CalibrationFile& b) {
  std::vector<std::string> la;
  std::vector<std::string> lb;
  std::vector<Vec3> xa;
  std::vector<Vec3> xb;
  labels_axes(a, la, xa);
  labels_axes(b, lb, xb);
  if (const auto why = block_difference(a.provenance.block, la, xa, b.provenance.block, lb, xb)) {
    throw CalibrationMismatchError(file_name(a) + " and " + file_name(b) + " are calibrations of different blocks: " +
                                   *why + "; compare two calibrations of the same block");
  }
}

double misalignment_se_rad(const CalibrationChannel& ch) {
  if (ch.cov.rows() < 4) return 0.0;
  const Eigen::Matrix2d S = ch.cov.block<2, 2>(estimators::kTiltU, estimators::kTiltU);
  const Eigen::Vector2d t(ch.tilt_u_rad, ch.tilt_w_rad);
  const double r = t.norm();
  if (r == 0.0) {
    const Eigen::SelfAdjointEigenSolver<Eigen::Matrix2d> eig(0.5 * (S + S.transpose()), Eigen::EigenvaluesOnly);
    return std::sqrt(std::max(0.0, eig.eigenvalues().maxCoeff()));
  }
  // misalignment = atan(|t|): d/dt = t / (|t|·(1 + |t|²)).
  const Eigen::Vector2d g = t / (r * (1.0 + r * r));
  return std::sqrt(std::max(0.0, g.dot(S * g)));
}

CalibrationDiff diff_calibrations(const CalibrationFile& a, const CalibrationFile& b, double threshold_z) {
  check_same_block(a, b);
  CalibrationDiff d;
  d.threshold_z = threshold_z;
  for (std::size_t c = 0; c < a.channels.size(); ++c) {
    const CalibrationChannel& ca = a.channels[c];
    const CalibrationChannel& cb = b.channels[c];
    const auto add = [&](estimators::ChannelParameter p, double va, double vb) {
      ParameterChange ch;
      ch.channel = static_cast<int>(c);
      ch.label = ca.label;
      ch.parameter = p;
      ch.a = va;
      ch.b = vb;
      ch.se_a = ca.se[static_cast<std::size_t>(p)];
      ch.se_b = cb.se[static_cast<std::size_t>(p)];
      const double combined = std::hypot(ch.se_a, ch.se_b);
      if (combined > 0.0) {
        ch.z = ch.delta() / combined;
        ch.flagged = std::abs(*ch.z) > threshold_z;
      }
      d.flagged += ch.flagged ? 1 : 0;
      d.changes.push_back(ch);
    };
    add(estimators::kScale, ca.scale_counts_per_mps2, cb.scale_counts_per_mps2);
    add(estimators::kBias, ca.bias_counts, cb.bias_counts);
    add(estimators::kTiltU, ca.tilt_u_rad, cb.tilt_u_rad);
    add(estimators::kTiltW, ca.tilt_w_rad, cb.tilt_w_rad);
    if (ca.quadratic_counts_per_mps2_2 && cb.quadratic_counts_per_mps2_2) {
      add(estimators::kQuadratic, *ca.quadratic_counts_per_mps2_2, *cb.quadratic_counts_per_mps2_2);
    }
  }
  return d;
}

}  // namespace redlab::rig
