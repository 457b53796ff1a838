// `redlab noise` as a user runs it, on the simulated rig as its child process: a 20 s capture at
// 500 Hz whose noise file (read back with toml++) holds the simulator's known noise within the
// uncertainties the file states, and whose two plots are valid PNGs; --no-plots; an --out folder
// that does not exist and a capture too short for the PSD are refused before anything starts.
//
// The truth. Without --unit-spread the simulated units are datasheet-typical ADXL-203s: white noise
// of analog density D_a = 110 µg/√Hz through a single pole at f_c = 50 Hz, sampled at fs with no
// anti-alias filter, plus the ADC's rounding (white, 1/12 count²). The sampled channel is AR(1) of
// stationary variance σ² = D_a²·(π/2)·f_c plus white noise (rig/sim/src/sim_calibration.cpp adds the
// same LSB²/12), so
//   R_ii = σ² + 1/12 (counts², channels independent),
//   S₁(0) = (2/fs)·(σ²·(1 + φ)/(1 − φ) + LSB²/12) = D_a²·x·coth(x) + (2/fs)·LSB²/12,
// with φ = e^{−2x} the AR(1) coefficient and x = π·f_c/fs: that is
// the one-sided low-frequency density of the samples (estimators/noise.hpp, "folds"): 111.8 µg/√Hz
// at 500 Hz, 1.6 % above the datasheet's analog figure. The Allan curve and the PSD both see it.
// The file's scale factors are the datasheet's, exact for these units, so µg are exact too.
#include <unistd.h>

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <cstdio>
#include <filesystem>
#include <string>

#include <toml++/toml.h>

#include "../gui/png_image.hpp"
#include "redlab/estimators/stats.hpp"
#include "redlab/estimators/types.hpp"
#include "redlab/rig/adxl203.hpp"
#include "redlab_cli.hpp"

namespace {

namespace fs = std::filesystem;
using redlab::kGravity;
using redlab::kPi;
using redlab::estimators::stats::chi2_threshold;

redlab::test::CliResult run(const std::string& args) { return redlab::test::run_cli(REDLAB_BINARY, args); }

using redlab::test::fresh_dir;

constexpr double kRate_Hz = 500.0;
constexpr double kSeconds = 20.0;

/// The 20 s run, once for the tests that read its output.
struct NoiseRun {
  fs::path dir;
  redlab::test::CliResult result;
};

const NoiseRun& twenty_seconds() {
  static const NoiseRun r = [] {
    // The plots render with Mesa's llvmpipe, whose worker threads synchronise through futexes
    // that ThreadSanitizer cannot see: in the TSan build it reports their barrier's destruction as
    // a race in swrast_dri.so. One rendering thread avoids that, and costs nothing at 960 × 600.
    ::setenv("LP_NUM_THREADS", "0", 1);
    NoiseRun x;
    x.dir = fresh_dir("noise_cli_20s");
    x.result = run("noise --seconds 20 --rate 500 --out '" + (x.dir / "n.toml").string() + "'");
    std::printf("%s", x.result.out.c_str());
    return x;
  }();
  return r;
}

double num(const toml::node_view<const toml::node>& n) {
  const std::optional<double> v = n.value<double>();
  EXPECT_TRUE(v.has_value()) << "missing or not a number";
  return v.value_or(std::nan(""));
}

TEST(NoiseCli, TwentySecondsAt500HzHoldTheSimulatorsNoiseWithinTheStatedUncertainties) {
  const NoiseRun& r = twenty_seconds();
  ASSERT_EQ(r.result.exit_code, 0) << r.result.out << r.result.err;
  const toml::table doc = toml::parse_file((r.dir / "n.toml").string());
  EXPECT_EQ(doc["format"].value<std::string>(), "redlab noise");
  EXPECT_EQ(doc["schema_version"].value<int>(), 1);
  const auto prov = doc["provenance"];
  const double N = num(prov["samples"]);
  EXPECT_EQ(N, kSeconds * kRate_Hz);
  const double fs = num(prov["sample_rate_Hz"]);
  EXPECT_NEAR(fs, kRate_Hz, 0.005 * kRate_Hz) << "measured on the board's clock";
  EXPECT_EQ(prov["seed"].value<int>(), 1);
  EXPECT_EQ(prov["scale"].value<std::string>(), "nominal");
  EXPECT_TRUE(prov["date_utc"].value<std::string>().has_value());
  EXPECT_NE(prov["software"].value<std::string>().value_or("").find("redlab"), std::string::npos);

  const redlab::rig::AccelUnitSpec spec = redlab::rig::adxl203_unit_spec(redlab::rig::Adxl203Config{});
  const double Da_ug = spec.noise_density_g_rtHz * 1e6;
  const double x = kPi * spec.f3dB_Hz / fs;
  const toml::array* channels = doc["channel"].as_array();
  ASSERT_NE(channels, nullptr);
  const int C = static_cast<int>(channels->size());
  ASSERT_EQ(C, 8);

  // R against the model's: the 36 distinct entries' z (entries of R̂ of independent channels are
  // uncorrelated, Bartlett), Σz² is χ²_36; 99.9 % two-sided.
  const toml::array* R = doc["noise"]["R_counts2"].as_array();
  const toml::array* R_se = doc["noise"]["R_se_counts2"].as_array();
  ASSERT_NE(R, nullptr);
  ASSERT_NE(R_se, nullptr);
  EXPECT_EQ(num(doc["noise"]["R_dof"]), N - 1.0);
  double sum_z2_R = 0.0;
  int entries = 0;
  double sum_z2_psd = 0.0;
  double max_z_psd = 0.0;
  int psd_inside = 0;
  for (int i = 0; i < C; ++i) {
    const toml::table& c = *channels->get(static_cast<std::size_t>(i))->as_table();
    const std::string label = c["label"].value<std::string>().value_or("?");
    const double k = num(c["scale_counts_per_mps2"]);  // counts per m/s²
    const double lsb_ug = 1e6 / (k * kGravity);
    const double sigma_counts = spec.noise_density_g_rtHz * std::sqrt(kPi / 2.0 * spec.f3dB_Hz) * kGravity * k;
    const double R_true = sigma_counts * sigma_counts + 1.0 / 12.0;
    for (int j = i; j < C; ++j) {
      const double Rij = num(toml::node_view<const toml::node>{R->get(static_cast<std::size_t>(i))}[static_cast<std::size_t>(j)]);
      const double se = num(toml::node_view<const toml::node>{R_se->get(static_cast<std::size_t>(i))}[static_cast<std::size_t>(j)]);
      const double z = (Rij - (i == j ? R_true : 0.0)) / se;
      sum_z2_R += z * z;
      ++entries;
    }
    // The sampled density the model implies (header comment).
    const double Ds_ug = std::sqrt(Da_ug * Da_ug * x / std::tanh(x) + 2.0 / fs * lsb_ug * lsb_ug / 12.0);
    EXPECT_EQ(num(c["datasheet_density_ug_rtHz"]), Da_ug);

    // Allan: the level within 4 of its stated standard error (an upper bound, so the test is
    // conservative: P(|z| > 4) < 6e-5 per channel), the free slope over the white range −1/2
    // within 4·√2 of its stated SE (noise.hpp: overlapping octaves make it ≈ √2 too small).
    ASSERT_EQ(c["white_found"].value<bool>(), true) << label;
    const double d_allan = num(c["density_allan_ug_rtHz"]);
    const double se_allan = num(c["density_allan_se_ug_rtHz"]);
    const double slope = num(c["allan_slope"]);
    const double slope_se = num(c["allan_slope_se"]);
    EXPECT_NEAR(d_allan, Ds_ug, 4.0 * se_allan) << label;
    EXPECT_NEAR(slope, -0.5, 4.0 * std::sqrt(2.0) * slope_se) << label;

    // PSD: the band estimate has ν = density_psd_dof degrees of freedom, so the density (a square
    // root of a χ²_ν/ν variable) has relative sd 1/√(2ν) (5.5 % here); the band ends at a tenth of
    // the corner, where the model's PSD is flat to 0.2 % in density, well inside that.
    const double d_psd = num(c["density_psd_ug_rtHz"]);
    const double nu = num(c["density_psd_dof"]);
    const double lo = num(c["density_psd_low_ug_rtHz"]);
    const double hi = num(c["density_psd_high_ug_rtHz"]);
    EXPECT_LT(lo, d_psd);
    EXPECT_GT(hi, d_psd);
    const double z = (d_psd - Ds_ug) / (Ds_ug / std::sqrt(2.0 * nu));
    sum_z2_psd += z * z;
    max_z_psd = std::max(max_z_psd, std::abs(z));
    psd_inside += (lo <= Ds_ug && Ds_ug <= hi) ? 1 : 0;

    // The Allan points: τ octave-spaced from 1/fs, each σ inside its own interval.
    const toml::array* tau = c["allan"]["tau_s"].as_array();
    const toml::array* adev = c["allan"]["adev_counts"].as_array();
    const toml::array* a_lo = c["allan"]["adev_low_counts"].as_array();
    const toml::array* a_hi = c["allan"]["adev_high_counts"].as_array();
    ASSERT_TRUE(tau != nullptr && adev != nullptr && a_lo != nullptr && a_hi != nullptr) << label;
    ASSERT_EQ(tau->size(), 12U) << label << ": m = 1 … 2048 ≤ N/4";
    for (std::size_t p = 0; p < tau->size(); ++p) {
      const auto at = [p](const toml::array* a) { return num(toml::node_view<const toml::node>{a->get(p)}); };
      EXPECT_NEAR(at(tau), std::ldexp(1.0, static_cast<int>(p)) / fs, 1e-12) << label;
      EXPECT_LT(at(a_lo), at(adev)) << label;
      EXPECT_GT(at(a_hi), at(adev)) << label;
    }
    std::printf("[ figures  ] %s: Allan %.2f ± %.2f, PSD %.2f [%.2f, %.2f] (ν %.0f, z %+.2f), truth %.2f µg/√Hz; "
                "slope %.4f ± %.4f; R %.2f (truth %.2f)\n",
                label.c_str(), d_allan, se_allan, d_psd, lo, hi, nu, z, Ds_ug, slope, slope_se,
                num(toml::node_view<const toml::node>{R->get(static_cast<std::size_t>(i))}[static_cast<std::size_t>(i)]),
                R_true);
  }
  std::printf("[ figures  ] R: Σz² %.1f on %d entries (99.9 %%: %.1f–%.1f); PSD: Σz² %.1f on %d (99.9 %%: %.1f–%.1f), "
              "max |z| %.2f, truth inside the stated 68.3 %% interval for %d of %d\n",
              sum_z2_R, entries, chi2_threshold(0.9995, entries), chi2_threshold(0.0005, entries), sum_z2_psd, C,
              chi2_threshold(0.9995, C), chi2_threshold(0.0005, C), max_z_psd, psd_inside, C);
  EXPECT_GT(sum_z2_R, chi2_threshold(0.9995, entries));
  EXPECT_LT(sum_z2_R, chi2_threshold(0.0005, entries));
  // The PSD densities of the 8 independent channels: Σz² is χ²_8 when the stated dof are right (a
  // too-small ν, i.e. an interval too wide, makes it small; a too-large one makes it large).
  EXPECT_GT(sum_z2_psd, chi2_threshold(0.9995, C));
  EXPECT_LT(sum_z2_psd, chi2_threshold(0.0005, C));
  EXPECT_LT(max_z_psd, 4.0);

  // The printed table has a row per channel with the datasheet figure.
  EXPECT_NE(r.result.out.find("capture: 10000 sample sets"), std::string::npos) << r.result.out;
  EXPECT_NE(r.result.out.find("  S4.b "), std::string::npos) << r.result.out;
  EXPECT_NE(r.result.out.find("correlation of R"), std::string::npos) << r.result.out;
}

TEST(NoiseCli, WritesTheAllanAndPsdPlotsBesideTheFileAsValidPngs) {
  const NoiseRun& r = twenty_seconds();
  ASSERT_EQ(r.result.exit_code, 0) << r.result.err;
  for (const char* name : {"n-allan.png", "n-psd.png"}) {
    const fs::path png = r.dir / name;
    ASSERT_TRUE(fs::exists(png)) << png;
    EXPECT_NE(r.result.out.find("wrote " + png.string()), std::string::npos) << r.result.out;
    const redlab::gui::test::Image img = redlab::gui::test::read_png(png);
    EXPECT_EQ(img.width, 960) << name;
    EXPECT_EQ(img.height, 600) << name;
    // The first channel's line is drawn (its colour covers more than a few glyph pixels).
    const int blue = redlab::gui::test::count_in(img, {0, 0, img.width, img.height}, [](redlab::gui::Rgb p) {
      return redlab::gui::test::near(p, redlab::gui::series_colour(0));
    });
    EXPECT_GT(blue, 200) << name;
  }
  // No temporary file is left beside them.
  for (const fs::directory_entry& e : fs::directory_iterator(r.dir)) {
    EXPECT_EQ(e.path().filename().string().find(".tmp"), std::string::npos) << e.path();
  }
}

TEST(NoiseCli, NoPlotsWritesOnlyTheFile) {
  const fs::path dir = fresh_dir("noise_cli_no_plots");
  const redlab::test::CliResult r =
      run("noise --seconds 2 --seed 3 --out '" + (dir / "q.toml").string() + "' --no-plots");
  ASSERT_EQ(r.exit_code, 0) << r.out << r.err;
  // The output's header names the software and the simulated rig's seed, as the file does.
  const std::string version = run("--version").out;  // "redlab 0.1.0\n"
  EXPECT_NE(r.out.find("\nversion: " + version.substr(0, version.find('\n')) + ", seed 3\n"), std::string::npos)
      << r.out;
  EXPECT_TRUE(fs::exists(dir / "q.toml"));
  EXPECT_FALSE(fs::exists(dir / "q-allan.png"));
  EXPECT_FALSE(fs::exists(dir / "q-psd.png"));
  const toml::table doc = toml::parse_file((dir / "q.toml").string());
  EXPECT_EQ(doc["provenance"]["samples"].value<int>(), 200);  // 2 s at the default 100 Hz
}

TEST(NoiseCli, AnOutFolderThatDoesNotExistExits1NamingThePathBeforeTheCapture) {
  const fs::path missing = fs::path(testing::TempDir()) / "noise_cli_no_such_folder" / "n.toml";
  fs::remove_all(missing.parent_path());
  const redlab::test::CliResult r = run("noise --seconds 20 --out '" + missing.string() + "'");
  EXPECT_EQ(r.exit_code, 1) << r.out << r.err;  // app/docs/exit-codes.md: the file cannot be written
  EXPECT_NE(r.err.find(missing.parent_path().string()), std::string::npos) << r.err;
  EXPECT_NE(r.err.find("does not exist"), std::string::npos) << r.err;
  EXPECT_EQ(r.out.find("capturing"), std::string::npos) << "refused before the capture: " << r.out;
  EXPECT_FALSE(fs::exists(missing.parent_path()));
}

TEST(NoiseCli, ACaptureTooShortForThePsdDensityIsAUsageError) {
  const fs::path dir = fresh_dir("noise_cli_short");
  const redlab::test::CliResult r = run("noise --seconds 0.5 --out '" + (dir / "n.toml").string() + "'");
  EXPECT_EQ(r.exit_code, 2) << r.out << r.err;
  EXPECT_NE(r.err.find("--seconds 0.5 is too short"), std::string::npos) << r.err;
  EXPECT_FALSE(fs::exists(dir / "n.toml"));
  const redlab::test::CliResult no_out = run("noise --seconds 5");
  EXPECT_EQ(no_out.exit_code, 2) << no_out.err;
  EXPECT_NE(no_out.err.find("--out"), std::string::npos) << no_out.err;
}

}  // namespace
