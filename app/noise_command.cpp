// `redlab noise`: a static capture (rig/still_capture.hpp) on the simulated rig or a rig file, its
// noise characterisation (estimators/noise.hpp: R and its correlations, c, the Allan deviation
// with the white-noise level and bias instability, a Welch PSD density), printed, written as a
// TOML noise file and plotted (gui/line_plot.hpp). Argument handling, presentation and the file's
// text only: the capture is rig::capture_still on a rig::Session, the figures are
// estimators::characterise_noise. The page is app/docs/noise.md.
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <limits>
#include <map>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include <fmt/format.h>

#include "command_errors.hpp"
#include "commands.hpp"
#include "redlab/estimators/noise.hpp"
#include "redlab/estimators/number_text.hpp"
#include "redlab/gui/line_plot.hpp"
#include "redlab/gui/offscreen_display.hpp"
#include "redlab/rig/adxl203.hpp"
#include "redlab/rig/calibration_file.hpp"
#include "redlab/rig/kx67.hpp"
#include "redlab/rig/rig_file.hpp"
#include "redlab/rig/sensor_board_model.hpp"
#include "redlab/rig/session.hpp"
#include "redlab/rig/session_setup.hpp"
#include "redlab/rig/still_capture.hpp"
#include "redlab/rig/table_text.hpp"
#include "redlab/rig/toml_writing.hpp"
#include "run/terminal.hpp"
#include "version_line.hpp"

namespace redlab::app {
namespace {

namespace fs = std::filesystem;
using estimators::number_text;
using estimators::to_micro_g;

/// The schema version of the noise file this build writes (app/docs/noise.md).
constexpr int kNoiseFileSchemaVersion = 1;
/// Longest capture (s): a day; the counts of 16 channels at 2 kHz are then 22 GB.
constexpr double kMaxSeconds = 86400.0;
/// The flat band of the PSD density ends at this fraction of the sensors' lowest filter corner:
/// a single pole is 1 % low in power there (estimators::psd_density).
constexpr double kBandFractionOfCorner = 0.1;
/// Width of the progress bar (characters).
constexpr int kBarWidth = 24;
/// Points per decade of the plotted PSD: the Welch bins are averaged (in power) in log-spaced
/// bands, so the plot has a few dozen points per channel, not thousands.
constexpr double kPsdPlotPointsPerDecade = 20.0;
/// Fewest Welch segments of the PSD when the capture is too short for the default segments.
constexpr int kMinPsdSegments = 3;
/// √3600: m/s/√s → m/s/√h.
constexpr double kRootSecondsPerHour = 60.0;

struct NoiseArgs {
  double seconds{60.0};
  std::string rig;
  std::string block{"n4-octa"};
  std::uint64_t seed{1};
  double rate_Hz{100.0};
  bool unit_spread{false};
  std::string cal;
  std::string out;
  bool no_plots{false};
  CLI::Option* rig_opt{nullptr};
  CLI::Option* rate_opt{nullptr};
};

std::string fixed(double v, int decimals) { return fmt::format("{:.{}f}", v, decimals); }

/// `s` padded with spaces to `width` characters (UTF-8 code points, so σ, µ and √ count as one).
std::string pad(const std::string& s, int width, bool right) {
  int chars = 0;
  for (const char ch : s) chars += (static_cast<unsigned char>(ch) & 0xC0U) != 0x80U ? 1 : 0;
  const std::string fill(static_cast<std::size_t>(std::max(0, width - chars)), ' ');
  return right ? fill + s : s + fill;
}

/// What the command works with before anything starts.
struct Bench {
  std::optional<rig::SessionConfig> session;
  bool simulated{true};
  std::string rig_name;
  std::vector<rig::SensorModel> models;  ///< one per block sensor
  std::string scale_source;              ///< "nominal" or "calibration"
  std::string calibration;               ///< the calibration file converted with, or ""
};

Bench make_bench(const NoiseArgs& a) {
  Bench b;
  try {
    if (a.rig_opt->count() == 0) {
      rig::SimBenchOptions o;
      o.block = a.block;
      o.rate_Hz = a.rate_Hz;
      o.seed = a.seed;
      o.unit_spread = a.unit_spread;
      // Counts are what the capture keeps; the conversion only turns its figures into µg. Without
      // --cal that is the datasheet's, as on a real rig before its calibration (not the
      // simulator's own unit parameters).
      o.nominal = a.unit_spread && a.cal.empty();
      o.calibration = a.cal;
      o.exe = "/proc/self/exe";
      b.session = rig::simulated_session_config(o);
      b.rig_name = "simulated rig";
      b.calibration = a.cal;
      b.models.assign(static_cast<std::size_t>(b.session->pipeline.block.sensor_count()), rig::SensorModel::kAdxl203);
    } else {
      const rig::RigFile rig = rig::load_rig_file(a.rig);
      b.session = rig::rig_session_config(rig, a.cal);
      if (a.rate_opt->count() > 0) b.session->rate_Hz = a.rate_Hz;
      b.simulated = false;
      b.rig_name = rig.name;
      b.models = rig.sensor_board.models;
      b.calibration = !a.cal.empty() ? a.cal : rig.calibration.string();
    }
  } catch (const rig::SessionSetupError& e) {
    throw UsageError(e.what());
  } catch (const rig::RigFileError& e) {
    throw UsageError(e.what());
  }
  b.scale_source = b.calibration.empty() ? "nominal" : "calibration";
  return b;
}

/// The datasheet figures of a sensor model's default configuration.
rig::AccelUnitSpec unit_spec(rig::SensorModel m) {
  const rig::SensorBoardConfig board;
  return m == rig::SensorModel::kKx67 ? rig::kx67_unit_spec(board.kx67) : rig::adxl203_unit_spec(board.adxl203);
}

/// The shortest Welch segment (a power of two, samples) whose bin 2, the first the density uses,
/// lies within the flat band: 2·fs/L ≤ band_high_Hz.
int min_psd_segment(double sample_rate_Hz, double band_high_Hz) {
  int L = 8;
  while (2.0 * sample_rate_Hz / L > band_high_Hz) L *= 2;
  return L;
}

/// Sets the PSD's segment length when the default (the largest power of two ≤ N/8) is too short
/// for the band; refuses a capture too short for kMinPsdSegments half-overlapping segments of it.
void choose_psd_segment(estimators::NoiseCharacterisationOptions& o, long long samples, double sample_rate_Hz) {
  const int L = min_psd_segment(sample_rate_Hz, o.band_high_Hz);
  const long long needed = static_cast<long long>(L) * (kMinPsdSegments + 1) / 2;
  if (samples < needed) {
    throw CommandError(kExitFailure,
                       fmt::format("the capture of {} sample sets is too short for the PSD density below {} Hz: it "
                                   "needs {} ({} s at {} Hz); give a longer --seconds; no noise file written",
                                   samples, fmt::format("{:.3g}", o.band_high_Hz), needed,
                                   fmt::format("{:.3g}", static_cast<double>(needed) / sample_rate_Hz),
                                   fmt::format("{:.4g}", sample_rate_Hz)));
  }
  if (samples / 8 < L) o.psd_segment_length = L;
}

/// The paths the command writes: FILE and its two plots beside it.
struct OutPaths {
  fs::path file;
  fs::path allan_png;
  fs::path psd_png;
};

OutPaths out_paths(const std::string& out) {
  OutPaths p;
  p.file = out;
  const fs::path dir = p.file.parent_path();
  p.allan_png = dir / (p.file.stem().string() + "-allan.png");
  p.psd_png = dir / (p.file.stem().string() + "-psd.png");
  return p;
}

/// Refuses an --out that cannot be written before the capture starts, naming the path.
void check_writable(const fs::path& file) {
  if (file.empty() || !file.has_filename()) {
    throw CommandError(kExitFailure, fmt::format("--out '{}': no file name given; give e.g. --out noise.toml", file.string()));
  }
  const fs::path dir = file.parent_path().empty() ? fs::path(".") : file.parent_path();
  std::error_code ec;
  if (!fs::is_directory(dir, ec)) {
    throw CommandError(kExitFailure, fmt::format("--out {}: the folder '{}' does not exist; create it or choose "
                                                 "another path",
                                                 file.string(), dir.string()));
  }
  if (::access(dir.c_str(), W_OK | X_OK) != 0) {
    throw CommandError(kExitFailure, fmt::format("--out {}: cannot write in the folder '{}' ({}); choose a folder you "
                                                 "can write to",
                                                 file.string(), dir.string(), std::strerror(errno)));
  }
  if (fs::is_directory(file, ec)) {
    throw CommandError(kExitFailure, fmt::format("--out {}: is a folder; give a file name, e.g. {}", file.string(),
                                                 (file / "noise.toml").string()));
  }
}

// ---------------------------------------------------------------------------------------------
// The noise file's text (app/docs/noise.md)
// ---------------------------------------------------------------------------------------------

std::string flt(double x) { return rig::toml_float(x); }
std::string quoted(const std::string& s) { return rig::toml_string(s); }

template <class Range>
std::string array_text(const Range& values) {
  std::string s = "[";
  bool first = true;
  for (const double v : values) {
    s += (first ? "" : ", ") + flt(v);
    first = false;
  }
  return s + "]";
}

std::string vec_text(const Eigen::VectorXd& v) { return array_text(std::vector<double>(v.data(), v.data() + v.size())); }

std::string matrix_text(const Eigen::MatrixXd& m) {
  std::string out = "[\n";
  for (Eigen::Index i = 0; i < m.rows(); ++i) {
    out += "  [";
    for (Eigen::Index j = 0; j < m.cols(); ++j) out += (j > 0 ? ", " : "") + flt(m(i, j));
    out += "],\n";
  }
  return out + "]";
}

/// `key = value` when the value is finite; nothing otherwise (the key is then absent).
void add_if_finite(std::string& s, const char* key, double v) {
  if (std::isfinite(v)) s += fmt::format("{} = {}\n", key, flt(v));
}

/// Everything the file records besides the figures.
struct Provenance {
  std::string rig;
  std::string block;
  std::string date_utc;
  std::string software;
  double seconds{0.0};
  bool simulated{true};
  std::uint64_t seed{0};
  bool unit_spread{false};
  std::string scale_source;
  std::string calibration;  ///< the --cal path, or ""
};

struct ChannelInfo {
  std::string label;
  rig::SensorModel model{rig::SensorModel::kAdxl203};
  double datasheet_ug_rtHz{0.0};
};

std::string noise_toml(const Provenance& pv, const rig::StillCapture& cap, const estimators::NoiseCharacterisation& nc,
                       const std::vector<ChannelInfo>& info) {
  const estimators::NoiseEstimate& e = nc.noise;
  std::string s;
  s += "# Noise characterisation of a still capture, written by redlab noise (app/docs/noise.md).\n";
  s += "format = \"redlab noise\"\n";
  s += fmt::format("schema_version = {}\n", kNoiseFileSchemaVersion);
  s += "\n[provenance]\n";
  s += "rig = " + quoted(pv.rig) + "\n";
  s += "block = " + quoted(pv.block) + "\n";
  s += "date_utc = " + quoted(pv.date_utc) + "\n";
  s += "software = " + quoted(pv.software) + "\n";
  s += "seconds = " + flt(pv.seconds) + "\n";
  s += fmt::format("samples = {}\n", cap.counts.cols());
  s += "# measured on the board's clock: (samples - 1) / device_span_s\n";
  s += "sample_rate_Hz = " + flt(cap.sample_rate_Hz) + "\n";
  s += "configured_rate_Hz = " + flt(cap.configured_rate_Hz) + "\n";
  s += "device_span_s = " + flt(cap.device_span_s) + "\n";
  s += fmt::format("first_seq = {}\nlast_seq = {}\n", cap.first_seq, cap.last_seq);
  s += "table_roll_rad = " + flt(cap.table_angles.roll_rad) + "\n";
  s += "table_pitch_rad = " + flt(cap.table_angles.pitch_rad) + "\n";
  s += "f_inB_mps2 = " + vec_text(cap.f_inB) + "\n";
  if (pv.simulated) {
    s += fmt::format("seed = {}\n", pv.seed);
    s += fmt::format("unit_spread = {}\n", pv.unit_spread ? "true" : "false");
  }
  s += "# scale factors of the µg figures: nominal (datasheet) or calibration (a calibration file)\n";
  s += "scale = " + quoted(pv.scale_source) + "\n";
  if (!pv.calibration.empty()) s += "calibration = " + quoted(pv.calibration) + "\n";

  s += "\n[noise]\n";
  s += "channels = [";
  for (std::size_t i = 0; i < info.size(); ++i) s += (i > 0 ? ", " : "") + quoted(info[i].label);
  s += "]\n";
  s += "# channel covariance of single samples (counts²), each entry's standard error, correlation\n";
  s += "R_counts2 = " + matrix_text(e.model.R) + "\n";
  s += "R_dof = " + flt(e.model.dof) + "\n";
  s += "R_se_counts2 = " + matrix_text(e.R_se) + "\n";
  s += "correlation = " + matrix_text(e.correlation) + "\n";
  s += "# integrated autocorrelation: Var(mean of n samples) = R_ii c_i / n\n";
  s += "c = " + vec_text(e.model.c) + "\n";
  s += "c_se = " + vec_text(e.c_se) + "\n";
  s += "effective_dof = " + vec_text(e.effective_dof) + "\n";
  s += "lag_window = [";
  for (std::size_t i = 0; i < e.window.size(); ++i) s += (i > 0 ? ", " : "") + std::to_string(e.window[i]);
  s += "]\n";
  s += "unconverged = [";
  for (std::size_t i = 0; i < e.unconverged_channels.size(); ++i) {
    s += (i > 0 ? ", " : "") + quoted(info[static_cast<std::size_t>(e.unconverged_channels[i])].label);
  }
  s += "]\n";

  for (std::size_t i = 0; i < nc.channels.size(); ++i) {
    const estimators::ChannelNoiseFigures& f = nc.channels[i];
    const estimators::AllanReadout& r = f.allan_readout;
    const double k = f.scale_counts_per_mps2;
    s += "\n[[channel]]\n";
    s += "label = " + quoted(info[i].label) + "\n";
    s += "model = " + quoted(std::string(rig::to_string(info[i].model))) + "\n";
    s += "scale_counts_per_mps2 = " + flt(k) + "\n";
    s += "sigma_counts = " + flt(std::sqrt(e.model.R(static_cast<Eigen::Index>(i), static_cast<Eigen::Index>(i)))) + "\n";
    s += "sigma_ug = " + flt(f.noise_rms_ug) + "\n";
    s += "datasheet_density_ug_rtHz = " + flt(info[i].datasheet_ug_rtHz) + "\n";
    s += "# from the Allan deviation's -1/2 range: sqrt(2)·N, its standard error an upper bound\n";
    s += fmt::format("white_found = {}\n", r.white_found ? "true" : "false");
    add_if_finite(s, "density_allan_ug_rtHz", f.density_allan_ug_rtHz);
    add_if_finite(s, "density_allan_se_ug_rtHz", std::sqrt(2.0) * to_micro_g(r.white_sigma_1s_se, k));
    if (r.white_found) {
      s += "white_tau_first_s = " + flt(f.allan.tau_s[static_cast<std::size_t>(r.white_first)]) + "\n";
      s += "white_tau_last_s = " + flt(f.allan.tau_s[static_cast<std::size_t>(r.white_last)]) + "\n";
    }
    add_if_finite(s, "white_bend_s", r.white_bend_s);
    add_if_finite(s, "allan_slope", r.white_slope);
    add_if_finite(s, "allan_slope_se", r.white_slope_se);
    add_if_finite(s, "velocity_random_walk_mps_rts", r.white_sigma_1s / k);
    add_if_finite(s, "bias_instability_ug", f.bias_instability_ug);
    add_if_finite(s, "bias_instability_tau_s", r.bias_instability_tau_s);
    s += fmt::format("bias_instability_is_bound = {}\n", r.bias_instability_is_bound ? "true" : "false");
    s += "# from the Welch PSD over the flat band, with its 68.3 % interval and degrees of freedom\n";
    s += "density_psd_ug_rtHz = " + flt(f.density_psd_ug_rtHz) + "\n";
    s += "density_psd_low_ug_rtHz = " + flt(to_micro_g(f.psd.density_low, k)) + "\n";
    s += "density_psd_high_ug_rtHz = " + flt(to_micro_g(f.psd.density_high, k)) + "\n";
    s += "density_psd_dof = " + flt(f.psd.dof) + "\n";
    s += "psd_band_low_Hz = " + flt(f.psd.band_low_Hz) + "\n";
    s += "psd_band_high_Hz = " + flt(f.psd.band_high_Hz) + "\n";
    s += fmt::format("psd_bins = {}\n", f.psd.bins);
    s += fmt::format("psd_segment_length = {}\n", 2 * (static_cast<int>(f.psd.psd.psd.size()) - 1));
    s += fmt::format("psd_segments = {}\n", f.psd.psd.segments);
    s += "\n[channel.allan]\n";
    s += "# overlapping Allan deviation at octave tau (counts), its 68.3 % interval and degrees of freedom\n";
    s += "tau_s = " + array_text(f.allan.tau_s) + "\n";
    s += "adev_counts = " + array_text(f.allan.adev) + "\n";
    s += "adev_low_counts = " + array_text(f.allan.adev_low) + "\n";
    s += "adev_high_counts = " + array_text(f.allan.adev_high) + "\n";
    s += "edf = " + array_text(f.allan.edf) + "\n";
  }
  return s;
}

/// Writes `text` to `path` atomically. A full disk or an unwritable path leaves no file behind
/// and ends with a message naming the path.
void write_atomically(const fs::path& path, const std::string& text) {
  try {
    rig::write_file_atomically(path, text);
  } catch (const rig::FileWriteError& e) {
    throw CommandError(kExitFailure, fmt::format("{}: cannot write the noise file: {}", path.string(), e.what()));
  }
}

// ---------------------------------------------------------------------------------------------
// Plots
// ---------------------------------------------------------------------------------------------

gui::LinePlot allan_plot(const estimators::NoiseCharacterisation& nc, const std::vector<ChannelInfo>& info,
                         const std::string& title) {
  gui::LinePlot p;
  p.title = "Allan deviation, " + title;
  // The plots' embedded font has µ and √ but no Greek σ or τ.
  p.x_label = "averaging time tau (s)";
  p.y_label = "Allan deviation (µg)";
  p.log_x = true;
  p.log_y = true;
  // Channels first, then their fitted lines: with 8 channels, line i gets channel i's colour (the
  // palette repeats after eight series, with another marker).
  for (std::size_t i = 0; i < nc.channels.size(); ++i) {
    const estimators::ChannelNoiseFigures& f = nc.channels[i];
    gui::PlotSeries s;
    s.label = info[i].label;
    s.x = f.allan.tau_s;
    for (const double a : f.allan.adev) s.y.push_back(to_micro_g(a, f.scale_counts_per_mps2));
    p.series.push_back(std::move(s));
  }
  for (std::size_t i = 0; i < nc.channels.size(); ++i) {
    const estimators::ChannelNoiseFigures& f = nc.channels[i];
    gui::PlotSeries s;
    s.label = info[i].label + " fit N/√tau";
    s.x = f.allan.tau_s;
    for (const double a : f.allan_readout.white_line) s.y.push_back(to_micro_g(a, f.scale_counts_per_mps2));
    p.series.push_back(std::move(s));
  }
  return p;
}

gui::LinePlot psd_plot(const estimators::NoiseCharacterisation& nc, const std::vector<ChannelInfo>& info,
                       const std::string& title) {
  gui::LinePlot p;
  p.title = "Noise density (Welch PSD), " + title;
  p.x_label = "frequency (Hz)";
  p.y_label = "√PSD (µg/√Hz)";
  p.log_x = true;
  p.log_y = true;
  double f_lo = std::numeric_limits<double>::infinity();
  double f_hi = 0.0;
  for (std::size_t i = 0; i < nc.channels.size(); ++i) {
    const estimators::ChannelNoiseFigures& f = nc.channels[i];
    const std::vector<double>& fk = f.psd.psd.frequency_hz;
    const std::vector<double>& pk = f.psd.psd.psd;
    gui::PlotSeries s;
    s.label = info[i].label;
    // Bins 0 and 1 carry the segments' mean removal (as in the density); from bin 2 on, the bins
    // are averaged in power over bands of kPsdPlotPointsPerDecade per decade.
    std::size_t k = 2;
    while (k < fk.size()) {
      const double edge = fk[k] * std::pow(10.0, 1.0 / kPsdPlotPointsPerDecade);
      double sum_f = 0.0;
      double sum_p = 0.0;
      int n = 0;
      for (; k < fk.size() && (n == 0 || fk[k] < edge); ++k, ++n) {
        sum_f += fk[k];
        sum_p += pk[k];
      }
      s.x.push_back(sum_f / n);
      s.y.push_back(to_micro_g(std::sqrt(sum_p / n), f.scale_counts_per_mps2));
    }
    if (!s.x.empty()) {
      f_lo = std::min(f_lo, s.x.front());
      f_hi = std::max(f_hi, s.x.back());
    }
    p.series.push_back(std::move(s));
  }
  std::map<std::string, double> datasheet;
  for (const ChannelInfo& c : info) datasheet[std::string(rig::to_string(c.model))] = c.datasheet_ug_rtHz;
  for (const auto& [model, d] : datasheet) {
    gui::PlotSeries s;
    s.label = fmt::format("{} datasheet {} µg/√Hz", model, number_text(d));
    s.x = {f_lo, f_hi};
    s.y = {d, d};
    p.series.push_back(std::move(s));
  }
  return p;
}

// ---------------------------------------------------------------------------------------------
// Printing
// ---------------------------------------------------------------------------------------------

void print_figures(const rig::StillCapture& cap, const estimators::NoiseCharacterisation& nc,
                   const std::vector<ChannelInfo>& info, double corner_Hz, const std::string& calibration) {
  const estimators::NoiseEstimate& e = nc.noise;
  std::printf("capture: %lld sample sets in %s s on the board's clock: %s Hz measured (%s), table at %s\n",
              static_cast<long long>(cap.counts.cols()), fixed(cap.device_span_s, 3).c_str(),
              fixed(cap.sample_rate_Hz, 3).c_str(),
              cap.configured_rate_Hz > 0.0 ? (number_text(cap.configured_rate_Hz) + " Hz configured").c_str()
                                           : "no rate configured",
              rig::angles_text(cap.table_angles).c_str());
  double nu_lo = INFINITY;
  double nu_hi = 0.0;
  double c_lo = INFINITY;
  double c_hi = 0.0;
  for (Eigen::Index i = 0; i < e.effective_dof.size(); ++i) {
    nu_lo = std::min(nu_lo, e.effective_dof(i));
    nu_hi = std::max(nu_hi, e.effective_dof(i));
    c_lo = std::min(c_lo, e.model.c(i));
    c_hi = std::max(c_hi, e.model.c(i));
  }
  std::printf("R: %s dof (white-noise equivalent per channel %s … %s), c = %s … %s\n",
              number_text(e.model.dof).c_str(), fixed(nu_lo, 0).c_str(), fixed(nu_hi, 0).c_str(),
              fixed(c_lo, 3).c_str(), fixed(c_hi, 3).c_str());
  for (const int c : e.unconverged_channels) {
    std::printf("  %s: its autocorrelation window reached the cap unconverged: c is low (a longer capture)\n",
                info[static_cast<std::size_t>(c)].label.c_str());
  }
  const estimators::PsdDensity& psd0 = nc.channels.front().psd;
  if (calibration.empty()) {
    std::printf("µg: with the nominal (datasheet) scale factors\n");
  } else {
    std::printf("µg: with the scale factors of the calibration file %s\n", calibration.c_str());
  }
  std::printf("PSD: Welch, %d segments of %zu samples (Δf %s Hz), Hann, 50 %% overlap; density over %s … %s Hz (%d "
              "bins), below a tenth of the sensors' %s Hz filter corner\n",
              psd0.psd.segments, 2 * (psd0.psd.psd.size() - 1), fmt::format("{:.3g}", psd0.psd.resolution_hz).c_str(),
              fmt::format("{:.3g}", psd0.band_low_Hz).c_str(), fmt::format("{:.3g}", psd0.band_high_Hz).c_str(),
              psd0.bins, fmt::format("{:.3g}", corner_Hz).c_str());
  // What the datasheet's analog figure becomes once sampled (estimators/noise.hpp, "folds"): a
  // single pole at f_c sampled at fs without an anti-alias filter has its low-frequency density
  // raised by √(x·coth x), x = π·f_c/fs, so a ratio near that factor is the sensor's own figure.
  std::map<std::string, double> corners;
  for (const ChannelInfo& c : info) corners[std::string(rig::to_string(c.model))] = unit_spec(c.model).f3dB_Hz;
  for (const auto& [model, fc] : corners) {
    const double x = kPi * fc / cap.sample_rate_Hz;
    std::printf("aliasing: %s (%s Hz single pole) sampled at %s Hz folds its noise above %s Hz into the band: "
                "expect ×%s its datasheet density (√(x·coth x), x = π·f_c/fs)\n",
                model.c_str(), fmt::format("{:.3g}", fc).c_str(), fixed(cap.sample_rate_Hz, 1).c_str(),
                fixed(cap.sample_rate_Hz / 2.0, 1).c_str(), fixed(std::sqrt(x / std::tanh(x)), 3).c_str());
  }
  std::printf("density: Allan √2·σ(1 s) of the fitted −1/2 line ± its standard error (an upper bound); PSD with its "
              "68.3 %% interval; ratio = Allan / datasheet\n");
  const auto row = [](const std::vector<std::string>& cells) {
    static constexpr int kWidths[] = {7, 8, 8, 16, 22, 9, 6, 12, 22, 0};
    static constexpr bool kRight[] = {false, true, true, false, false, true, true, true, false, false};
    std::string line = " ";
    for (std::size_t c = 0; c < cells.size(); ++c) line += " " + pad(cells[c], kWidths[c], kRight[c]);
    while (!line.empty() && line.back() == ' ') line.pop_back();
    std::printf("%s\n", line.c_str());
  };
  row({"channel", "σ (cts)", "σ (µg)", "Allan (µg/√Hz)", "PSD (µg/√Hz)", "datasheet", "ratio", "VRW (m/s/√h)",
       "bias instab. (µg) @ τ", "Allan slope"});
  for (std::size_t i = 0; i < nc.channels.size(); ++i) {
    const estimators::ChannelNoiseFigures& f = nc.channels[i];
    const estimators::AllanReadout& r = f.allan_readout;
    const double k = f.scale_counts_per_mps2;
    const auto ii = static_cast<Eigen::Index>(i);
    const std::string allan = r.white_found ? fmt::format("{} ± {}", fixed(f.density_allan_ug_rtHz, 1),
                                                          fixed(std::sqrt(2.0) * to_micro_g(r.white_sigma_1s_se, k), 1))
                                            : std::string("no −1/2 range");
    const std::string psd = fmt::format("{} [{}, {}]", fixed(f.density_psd_ug_rtHz, 1),
                                        fixed(to_micro_g(f.psd.density_low, k), 1),
                                        fixed(to_micro_g(f.psd.density_high, k), 1));
    const std::string ratio = r.white_found ? fixed(f.density_allan_ug_rtHz / info[i].datasheet_ug_rtHz, 3) : "-";
    const std::string vrw = r.white_found ? fmt::format("{:.3e}", r.white_sigma_1s / k * kRootSecondsPerHour) : "-";
    const std::string bi = std::isfinite(f.bias_instability_ug)
                               ? fmt::format("{}{} @ {} s", r.bias_instability_is_bound ? "≤ " : "",
                                             fixed(f.bias_instability_ug, 2),
                                             fmt::format("{:.3g}", r.bias_instability_tau_s))
                               : std::string("-");
    const std::string slope = r.white_found ? fmt::format("{} ± {}", fixed(r.white_slope, 3), fixed(r.white_slope_se, 3))
                                            : std::string("-");
    row({info[i].label, fixed(std::sqrt(e.model.R(ii, ii)), 2), fixed(f.noise_rms_ug, 1), allan, psd,
         number_text(info[i].datasheet_ug_rtHz), ratio, vrw, bi, slope});
  }
  std::printf("correlation of R (sd of an entry between independent channels ≈ 1/√ν = %s):\n",
              fixed(1.0 / std::sqrt(nu_lo), 3).c_str());
  std::string head = "  " + std::string(7, ' ');
  for (const ChannelInfo& c : info) head += fmt::format(" {:>6}", c.label);
  std::printf("%s\n", head.c_str());
  for (Eigen::Index i = 0; i < e.correlation.rows(); ++i) {
    std::string line = fmt::format("  {:<7}", info[static_cast<std::size_t>(i)].label);
    for (Eigen::Index j = 0; j <= i; ++j) {
      line += j == i ? fmt::format(" {:>6}", "1") : fmt::format(" {:>+6.3f}", e.correlation(i, j));
    }
    std::printf("%s\n", line.c_str());
  }
  std::fflush(stdout);
}

/// "[#####-----]  42%  collecting 8.4/20.0 s" or "waiting: the table is homing (3.2 s)".
std::string progress_line(const rig::StillCaptureProgress& p, bool bar) {
  if (p.phase != rig::StillCapturePhase::kCollecting && p.phase != rig::StillCapturePhase::kDone) {
    return fmt::format("{} ({} s)", p.message, fixed(p.waited_s, 1));
  }
  const double fraction = p.target > 0 ? static_cast<double>(p.collected) / static_cast<double>(p.target) : 0.0;
  std::string line;
  if (bar) {
    const int filled = static_cast<int>(std::lround(fraction * kBarWidth));
    line = "[" + std::string(static_cast<std::size_t>(filled), '#') +
           std::string(static_cast<std::size_t>(kBarWidth - filled), '-') + "] ";
  }
  return line + fmt::format("{:3d}%  collecting {}/{} s", static_cast<int>(std::lround(fraction * 100.0)),
                            fixed(p.collected_s, 1), fixed(p.target_s, 1));
}

ExitCode noise(const NoiseArgs& a) {
  if (!(a.seconds > 0.0) || a.seconds > kMaxSeconds) {
    throw UsageError(fmt::format("--seconds {} is out of range; give the capture's length in seconds, above 0 and at "
                                 "most {}",
                                 number_text(a.seconds), number_text(kMaxSeconds)));
  }
  if (!(a.rate_Hz > 0.0)) {
    throw UsageError(fmt::format("--rate {} must be a positive number of sample sets per second", number_text(a.rate_Hz)));
  }
  const OutPaths paths = out_paths(a.out);
  check_writable(paths.file);
  SignalCatcher signals;
  Bench bench = make_bench(a);
  const estimators::Block block = bench.session->pipeline.block;
  const int C = block.channel_count();

  // Per channel: its label, sensor model and datasheet density; the scale factor of its µg
  // figures (k = 1/scale of the session's conversion: the calibration file's k with --cal, the
  // datasheet's otherwise); the flat band below the lowest filter corner.
  std::vector<ChannelInfo> info(static_cast<std::size_t>(C));
  VecN scale(C);
  double corner_Hz = INFINITY;
  for (int i = 0; i < C; ++i) {
    ChannelInfo& ci = info[static_cast<std::size_t>(i)];
    ci.label = block.channel_label(i);
    ci.model = bench.models.at(static_cast<std::size_t>(block.sensor_of(i)));
    const rig::AccelUnitSpec spec = unit_spec(ci.model);
    ci.datasheet_ug_rtHz = spec.noise_density_g_rtHz * 1e6;
    corner_Hz = std::min(corner_Hz, spec.f3dB_Hz);
    scale(i) = 1.0 / bench.session->pipeline.conversion[static_cast<std::size_t>(i)].scale_mps2_per_count;
  }

  // A capture too short for the PSD density is refused before it starts, when the rate is known.
  if (const double rate = bench.session->rate_Hz; rate > 0.0) {
    const int L = min_psd_segment(rate, kBandFractionOfCorner * corner_Hz);
    const double needed_s = static_cast<double>(L) * (kMinPsdSegments + 1) / 2.0 / rate;
    if (a.seconds * rate < static_cast<double>(L) * (kMinPsdSegments + 1) / 2.0) {
      throw UsageError(fmt::format("--seconds {} is too short: the PSD density below {} Hz needs at least {} s at {} Hz",
                                   number_text(a.seconds), fmt::format("{:.3g}", kBandFractionOfCorner * corner_Hz),
                                   fmt::format("{:.3g}", needed_s), number_text(rate)));
    }
  }

  Provenance pv;
  pv.rig = bench.rig_name;
  pv.block = block.name();
  pv.software = rig::software_version();
  pv.seconds = a.seconds;
  pv.simulated = bench.simulated;
  pv.seed = a.seed;
  pv.unit_spread = a.unit_spread;
  pv.scale_source = bench.scale_source;
  pv.calibration = bench.calibration;

  const bool tty_out = ::isatty(STDOUT_FILENO) != 0;
  rig::Session session(std::move(*bench.session));
  bench.session.reset();
  const rig::Transition started = session.start();
  rig::SessionSnapshot snap;
  session.snapshot(snap);
  for (const rig::ComponentView& c : snap.components) {
    if ((c.name == "simulated rig" || c.name == "sensor board") && c.state == rig::ComponentState::kError) {
      throw LinkError(started.message);
    }
  }
  std::printf("source: %s\ncalibration: %s\n", session.config().source_text.c_str(),
              session.config().calibration_text.c_str());
  std::printf("version: %s\n",
              version_and_seed(pv.simulated ? std::optional<std::uint64_t>(pv.seed) : std::nullopt).c_str());
  if (!started.ok()) std::printf("%s; the capture waits for the table\n", started.message.c_str());
  std::printf("capturing %s s of still data from %d channels\n", number_text(a.seconds).c_str(), C);
  std::fflush(stdout);

  rig::StillCaptureOptions options;
  options.seconds = a.seconds;
  std::string last_plain;
  int last_quarter = -1;
  bool interrupted = false;
  const auto show = [&](const rig::StillCaptureProgress& p) {
    if (SignalCatcher::caught() != 0) {
      interrupted = true;
      return false;
    }
    if (tty_out) {
      std::printf("\r\033[K%s", progress_line(p, true).c_str());
    } else {
      // Plain lines: one per change of what it waits for, and one per quarter of the capture.
      const int quarter = p.target > 0 ? static_cast<int>(4 * p.collected / p.target) : -1;
      const bool collecting = p.phase == rig::StillCapturePhase::kCollecting;
      const std::string key = collecting                                    ? "collecting"
                              : p.phase == rig::StillCapturePhase::kLeadIn ? "lead-in"
                                                                            : p.message;
      if (key != last_plain || (collecting && quarter != last_quarter)) {
        last_plain = key;
        last_quarter = quarter;
        std::printf("progress: %s\n", progress_line(p, false).c_str());
      }
    }
    std::fflush(stdout);
    return true;
  };
  rig::StillCapture cap;
  pv.date_utc = rig::utc_timestamp(std::chrono::system_clock::now());
  try {
    cap = rig::capture_still(session, options, show);
  } catch (const rig::StillCaptureError& e) {
    if (tty_out) std::printf("\r\033[K");
    session.stop();
    if (e.problem() == rig::StillCaptureProblem::kAborted && interrupted) {
      std::printf("interrupted: no noise file written\n");
      std::fflush(stdout);
      return kExitInterrupted;
    }
    const bool link = e.problem() == rig::StillCaptureProblem::kLinkFailed ||
                      e.problem() == rig::StillCaptureProblem::kTableLink;
    throw CommandError(link ? kExitLink : kExitFailure,
                       fmt::format("the capture was refused ({}): {}; no noise file written", rig::to_string(e.problem()),
                                   e.what()));
  }
  if (tty_out) std::printf("\r\033[K");
  session.stop();
  if (cap.configured_rate_Hz > 0.0 && std::abs(cap.sample_rate_Hz - cap.configured_rate_Hz) > 0.01 * cap.configured_rate_Hz) {
    std::printf("note: the board's clock gives %s Hz, not the %s Hz configured; the figures use the measured rate\n",
                fixed(cap.sample_rate_Hz, 3).c_str(), number_text(cap.configured_rate_Hz).c_str());
  }

  estimators::NoiseCharacterisationOptions o;
  o.band_high_Hz = kBandFractionOfCorner * corner_Hz;
  choose_psd_segment(o, cap.counts.cols(), cap.sample_rate_Hz);
  estimators::NoiseCharacterisation nc;
  try {
    nc = estimators::characterise_noise(cap.counts, cap.sample_rate_Hz, scale, o);
  } catch (const std::invalid_argument& e) {
    throw CommandError(kExitFailure, fmt::format("the capture cannot be characterised: {}; no noise file written", e.what()));
  }
  print_figures(cap, nc, info, corner_Hz, bench.calibration);

  write_atomically(paths.file, noise_toml(pv, cap, nc, info));
  std::printf("wrote %s\n", paths.file.string().c_str());
  std::fflush(stdout);
  if (a.no_plots) return kExitOk;
  const std::string title = fmt::format("block {}, {} s at {} Hz", block.name(), number_text(a.seconds),
                                        fixed(cap.sample_rate_Hz, 1));
  try {
    const gui::OffscreenDisplay display;  // one X server for both plots (a private Xvfb if needed)
    gui::write_png(allan_plot(nc, info, title), paths.allan_png);
    std::printf("wrote %s\n", paths.allan_png.string().c_str());
    gui::write_png(psd_plot(nc, info, title), paths.psd_png);
    std::printf("wrote %s\n", paths.psd_png.string().c_str());
  } catch (const gui::PlotError& e) {
    throw CommandError(kExitFailure, fmt::format("{}; the noise file {} was written (--no-plots skips the plots)",
                                                 e.what(), paths.file.string()));
  } catch (const gui::DisplayError& e) {
    throw CommandError(kExitFailure, fmt::format("{}; the noise file {} was written (--no-plots skips the plots)",
                                                 e.what(), paths.file.string()));
  }
  std::fflush(stdout);
  return kExitOk;
}

}  // namespace

// -- noise --
void add_noise_command(CLI::App& app) {
  auto args = std::make_shared<NoiseArgs>();
  CLI::App* cmd = app.add_subcommand(
      "noise", "Characterise the channels' noise from a still capture: R, Allan deviation, PSD density, plots; the "
               "simulated rig unless --rig (app/docs/noise.md)");
  cmd->add_option("--seconds", args->seconds, "length of the still capture (default 60 s)");
  args->rig_opt = cmd->add_option("--rig", args->rig, "rig file of a real bench (rig/docs/rig-file.md)");
  CLI::Option* block = cmd->add_option("--block", args->block, "simulated rig: block preset or file (default n4-octa)");
  CLI::Option* seed = cmd->add_option("--seed", args->seed, "simulated rig: seed of its units and noise (default 1)");
  args->rate_opt = cmd->add_option("--rate", args->rate_Hz,
                                   "sample sets per second: the simulated rig's (10-2000, default 100), or a real "
                                   "board's if known (it is measured either way)");
  CLI::Option* spread = cmd->add_flag("--unit-spread", args->unit_spread,
                                      "simulated rig: units as manufactured (own offset, sensitivity, filter corner)");
  cmd->add_option("--cal", args->cal,
                  "calibration file whose scale factors convert the figures to µg (rig/docs/calibration-file.md); "
                  "default: the datasheet's");
  cmd->add_option("--out", args->out, "the noise file to write (TOML, app/docs/noise.md); the plots go beside it")
      ->required();
  cmd->add_flag("--no-plots", args->no_plots, "do not write FILE's -allan.png and -psd.png plots");
  args->rig_opt->excludes(block)->excludes(seed)->excludes(spread);
  cmd->callback([args] { run_subcommand("noise", [&] { return noise(*args); }); });
}

}  // namespace redlab::app
