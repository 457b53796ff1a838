// `redlab cal show FILE` and `redlab cal diff A B`: a calibration file (rig/docs/calibration-file.md)
// printed readably, and the drift between two calibrations of one block in units of their stated
// uncertainties. Presentation only: reading, checking and the z-scores are rig/config's
// (calibration_file.hpp). The page is app/docs/cal.md.
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <memory>
#include <optional>
#include <string>

#include <fmt/format.h>

#include "command_errors.hpp"
#include "commands.hpp"
#include "redlab/estimators/number_text.hpp"
#include "redlab/rig/calibration_file.hpp"

namespace redlab::app {
namespace {

using estimators::number_text;

struct CalArgs {
  std::string show_file;
  std::string a_file;
  std::string b_file;
};

/// Seconds in an hour, for the velocity random walk in m/s/√h.
constexpr double kSecondsPerHour = 3600.0;

rig::CalibrationFile load(const std::string& path) {
  try {
    return rig::load_calibration_file(path);
  } catch (const rig::CalibrationFileError& e) {
    throw UsageError(e.what());
  }
}

/// Decimals that show `se` with two significant digits (0 when se ≥ 10; for se = 0, none known).
int decimals_for(double se) {
  if (!(se > 0.0) || !std::isfinite(se)) return -1;
  return std::max(0, 1 - static_cast<int>(std::floor(std::log10(se))));
}

/// `v` with `decimals` (−1: the shortest exact text).
std::string fixed(double v, int decimals, bool sign = false) {
  if (decimals < 0) return (sign && v >= 0.0 ? "+" : "") + number_text(v);
  return sign ? fmt::format("{:+.{}f}", v, decimals) : fmt::format("{:.{}f}", v, decimals);
}

/// "40.7721 ± 0.0012": the value to the precision of its standard error.
std::string with_se(double v, double se) {
  const int d = decimals_for(se);
  return d < 0 ? number_text(v) + " ± 0" : fmt::format("{:.{}f} ± {:.{}f}", v, d, se, d);
}

std::string optional_text(const std::optional<double>& v, int decimals) {
  return v ? fmt::format("{:.{}f}", *v, decimals) : std::string("-");
}

// ---------------------------------------------------------------------------------------------
// show

void print_provenance(const rig::CalibrationFile& f) {
  const rig::CalibrationProvenance& p = f.provenance;
  const auto [lo, hi] = std::minmax_element(p.samples_per_position.begin(), p.samples_per_position.end());
  const std::string samples = *lo == *hi ? std::to_string(*lo) : fmt::format("{} … {}", *lo, *hi);
  std::printf("calibration file: %s\n", f.path.string().c_str());
  std::printf("  schema version %d, %s calibration%s\n", f.schema_version, rig::to_string(f.mode),
              f.mode == rig::CalibrationMode::kTableFree
                  ? " (attitudes unknown: the block's orientation is fixed by a gauge, see rig/docs/calibration-file.md)"
                  : "");
  std::printf("  rig       %s\n", p.rig.c_str());
  std::printf("  block     %s, %d channels\n", p.block.c_str(), f.channel_count());
  std::printf("  date      %s (UTC)\n", p.date_utc.c_str());
  std::printf("  plan      %s: %d %s, %s s each, %s samples per %s at %s Hz\n", p.plan.c_str(), p.positions,
              f.mode == rig::CalibrationMode::kTable ? "positions" : "still intervals",
              number_text(p.seconds_per_position).c_str(), samples.c_str(),
              f.mode == rig::CalibrationMode::kTable ? "position" : "interval", number_text(p.sample_rate_Hz).c_str());
  std::printf("  software  %s\n", p.software.c_str());
  // The strongest correlation between two channels' noise says whether R is nearly diagonal.
  double rho_max = 0.0;
  std::string pair = "-";
  for (int i = 0; i < f.channel_count(); ++i) {
    for (int j = i + 1; j < f.channel_count(); ++j) {
      const double rho = f.R_counts2(i, j) / std::sqrt(f.R_counts2(i, i) * f.R_counts2(j, j));
      if (std::abs(rho) > std::abs(rho_max)) {
        rho_max = rho;
        pair = f.channels[static_cast<std::size_t>(i)].label + ", " + f.channels[static_cast<std::size_t>(j)].label;
      }
    }
  }
  std::printf("  noise     R %s; c %s … %s; %s\n",
              f.R_dof > 0.0 ? fmt::format("from {} degrees of freedom", number_text(f.R_dof)).c_str()
                            : "known exactly (dof 0)",
              fmt::format("{:.3f}", f.c.minCoeff()).c_str(), fmt::format("{:.3f}", f.c.maxCoeff()).c_str(),
              rho_max == 0.0 ? "channels uncorrelated (R diagonal)"
                             : fmt::format("largest correlation between channels {:+.3f} ({})", rho_max, pair).c_str());
  if (f.table_offsets) {
    const rig::CalibrationTableOffsets& o = *f.table_offsets;
    std::printf("  table     offsets roll %s ± %s °, pitch %s ± %s ° (the base's tilt and the roll encoder's zero)\n",
                fmt::format("{:.4f}", o.roll_rad * kRadToDeg).c_str(), fmt::format("{:.4f}", o.se[0] * kRadToDeg).c_str(),
                fmt::format("{:.4f}", o.pitch_rad * kRadToDeg).c_str(), fmt::format("{:.4f}", o.se[1] * kRadToDeg).c_str());
  }
}

void print_channels(const rig::CalibrationFile& f) {
  const bool any_q = std::any_of(f.channels.begin(), f.channels.end(),
                                 [](const rig::CalibrationChannel& c) { return c.quadratic_counts_per_mps2_2.has_value(); });
  std::string head = fmt::format("{:<8} {:<28} {:<22} {:<20} {:>21} {:>8}", "channel", "scale k (counts per m/s²)",
                                 "bias b (counts)", "misalignment (°)", "residual rms (counts)", "outliers");
  if (any_q) head += fmt::format("  {:<26}", "q (counts per (m/s²)²)");
  std::printf("\n%s\n", head.c_str());
  for (const rig::CalibrationChannel& c : f.channels) {
    std::string line = fmt::format(
        "{:<8} {:<28} {:<22} {:<20} {:>21.3g} {:>8}", c.label, with_se(c.scale_counts_per_mps2, c.se[estimators::kScale]),
        with_se(c.bias_counts, c.se[estimators::kBias]),
        with_se(c.misalignment_rad * kRadToDeg, rig::misalignment_se_rad(c) * kRadToDeg), c.residual_rms_counts,
        c.outlier_count);
    if (any_q) {
      line += "  " + (c.quadratic_counts_per_mps2_2 ? with_se(*c.quadratic_counts_per_mps2_2, c.se[estimators::kQuadratic])
                                                     : std::string("-"));
    }
    std::printf("%s\n", line.c_str());
  }
}

void print_noise(const rig::CalibrationFile& f) {
  std::printf("%s\n", fmt::format("\n{:<8} {:>12} {:>12} {:>8}  {:<26} {:>14}  {}", "noise", "σ (counts)", "σ (mg)", "c",
                                  "density (µg/√Hz)", "VRW (m/s/√h)", "bias instability (µg)")
                          .c_str());
  for (int i = 0; i < f.channel_count(); ++i) {
    const rig::CalibrationChannel& c = f.channels[static_cast<std::size_t>(i)];
    const rig::ChannelNoiseFigures& n = c.noise;
    const double sd_counts = std::sqrt(f.R_counts2(i, i));
    const double sd_mg = sd_counts / c.scale_counts_per_mps2 / kGravity * 1e3;
    std::string density = optional_text(n.density_ug_rtHz, 1);
    if (n.datasheet_density_ug_rtHz) density += fmt::format(" (datasheet {})", number_text(*n.datasheet_density_ug_rtHz));
    const std::optional<double> vrw_h =
        n.velocity_random_walk_mps_rts ? std::optional<double>(*n.velocity_random_walk_mps_rts * std::sqrt(kSecondsPerHour))
                                       : std::nullopt;
    const std::string bias = n.bias_instability_ug ? fmt::format("{:.2f} at τ = {} s", *n.bias_instability_ug,
                                                                 number_text(*n.bias_instability_tau_s))
                                                   : std::string("-");
    std::printf("%s\n", fmt::format("{:<8} {:>12.4g} {:>12.4g} {:>8.3f}  {:<26} {:>14}  {}", c.label, sd_counts, sd_mg,
                                    f.c(i), density, vrw_h ? fmt::format("{:.4g}", *vrw_h) : std::string("-"), bias)
                            .c_str());
  }
}

ExitCode run_show(const CalArgs& a) {
  const rig::CalibrationFile f = load(a.show_file);
  print_provenance(f);
  print_channels(f);
  print_noise(f);
  std::fflush(stdout);
  return kExitOk;
}

// ---------------------------------------------------------------------------------------------
// diff

/// Name and unit of a parameter as `diff` prints it, and the factor from the file's unit.
struct Shown {
  const char* name;
  double factor;
};
Shown shown(estimators::ChannelParameter p) {
  switch (p) {
    case estimators::kScale: return {"k (counts per m/s²)", 1.0};
    case estimators::kBias: return {"b (counts)", 1.0};
    case estimators::kTiltU: return {"tilt u (°)", kRadToDeg};
    case estimators::kTiltW: return {"tilt w (°)", kRadToDeg};
    case estimators::kQuadratic: return {"q (counts per (m/s²)²)", 1.0};
  }
  return {"?", 1.0};
}

ExitCode run_diff(const CalArgs& args) {
  const rig::CalibrationFile a = load(args.a_file);
  const rig::CalibrationFile b = load(args.b_file);
  rig::CalibrationDiff d;
  try {
    d = rig::diff_calibrations(a, b);
  } catch (const rig::CalibrationMismatchError& e) {
    throw UsageError(e.what());
  }
  std::printf("calibration diff: A = %s (%s), B = %s (%s)\n", a.path.string().c_str(), a.provenance.date_utc.c_str(),
              b.path.string().c_str(), b.provenance.date_utc.c_str());
  std::printf("block %s, %d channels; z = (B − A) / √(σ_A² + σ_B²) with the stated standard errors; ! marks |z| > %s\n\n",
              a.provenance.block.c_str(), a.channel_count(), number_text(d.threshold_z).c_str());
  std::printf("%s\n", fmt::format("{:<8} {:<24} {:>18} {:>18} {:>18} {:>8} {}", "channel", "parameter", "A", "B",
                                  "B − A", "z", "!")
                          .c_str());
  const rig::ParameterChange* largest = nullptr;
  std::string flagged;
  for (const rig::ParameterChange& c : d.changes) {
    const Shown s = shown(c.parameter);
    // Every figure to two significant digits of the combined uncertainty.
    const int digits = decimals_for(std::hypot(c.se_a, c.se_b) * s.factor);
    std::string line = fmt::format("{:<8} {:<24} {:>18} {:>18} {:>18} {:>8}", c.label, s.name,
                                   fixed(c.a * s.factor, digits), fixed(c.b * s.factor, digits),
                                   fixed(c.delta() * s.factor, digits, true),
                                   c.z ? fmt::format("{:+.2f}", *c.z) : std::string("-"));
    if (c.flagged) line += " !";
    std::printf("%s\n", line.c_str());
    if (c.z && (largest == nullptr || std::abs(*c.z) > std::abs(*largest->z))) largest = &c;
    if (c.flagged) {
      flagged += fmt::format("{}{} {} ({:+.1f}σ)", flagged.empty() ? "" : ", ", c.label, s.name, *c.z);
    }
  }
  if (d.flagged > 0) {
    std::printf("\nsummary: %d of %zu changes beyond %sσ: %s\n", d.flagged, d.changes.size(),
                number_text(d.threshold_z).c_str(), flagged.c_str());
  } else if (largest != nullptr) {
    std::printf("\nsummary: no change beyond %sσ among %zu (largest |z| %.2f: %s %s)\n", number_text(d.threshold_z).c_str(),
                d.changes.size(), std::abs(*largest->z), largest->label.c_str(), shown(largest->parameter).name);
  } else {
    std::printf("\nsummary: no change can be judged: neither file states an uncertainty\n");
  }
  std::fflush(stdout);
  return kExitOk;
}

}  // namespace

// -- cal --
void add_cal_command(CLI::App& app) {
  auto args = std::make_shared<CalArgs>();
  CLI::App* cmd = app.add_subcommand("cal", "Show a calibration file, or how a rig drifted between two (app/docs/cal.md)");
  cmd->require_subcommand(1);

  CLI::App* show = cmd->add_subcommand("show", "Print a calibration file: provenance, per-channel parameters ± standard errors, noise");
  show->add_option("FILE", args->show_file, "calibration file (rig/docs/calibration-file.md)")->required();
  show->callback([args] { run_subcommand("cal", [&] { return run_show(*args); }); });

  CLI::App* diff = cmd->add_subcommand(
      "diff", "Per channel and parameter the change from A to B in units of its stated uncertainty; flags |z| > 3");
  diff->add_option("A", args->a_file, "the earlier calibration file")->required();
  diff->add_option("B", args->b_file, "the later calibration file")->required();
  diff->callback([args] { run_subcommand("cal", [&] { return run_diff(*args); }); });
}

}  // namespace redlab::app
