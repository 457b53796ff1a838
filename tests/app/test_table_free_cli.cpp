// `redlab calibrate --table-free --from FILE`: a recording written here as CSV, the way another
// tool would write it (time, then one column per channel), of a simulated block turned by hand
// through still orientations with moves between them. Truth: every axis along its nominal
// direction (so the fit's gauge — channel 0 along its nominal axis, channel 1 in the nominal
// plane of axes 0 and 1 — holds for the truth as it is), per-channel scale factors and biases,
// white noise of 12 counts. The file the command writes must hold the truth within 4.5 of its
// stated standard errors for every parameter: with 32 parameters the chance that an honest
// N(0, 1) error exceeds 4.5 anywhere is 32 · 6.8e-6 = 2e-4.
#include <cmath>
#include <filesystem>
#include <fstream>
#include <random>
#include <string>

#include <fmt/format.h>
#include <gtest/gtest.h>

#include "redlab/estimators/block.hpp"
#include "redlab/rig/calibration_file.hpp"
#include "redlab_cli.hpp"

namespace redlab {
namespace {

namespace fs = std::filesystem;
using test::CliResult;
using test::run_cli;

constexpr double kRate_Hz = 100.0;
constexpr double kNoise_counts = 12.0;

struct Truth {
  std::vector<double> k;  ///< counts per m/s²
  std::vector<double> b;  ///< counts
};

/// Writes `orientations` still holds of 3 s each, joined by 1 s turns, as CSV; returns the truth.
Truth write_recording(const fs::path& file, const estimators::Block& block, int orientations, unsigned seed) {
  std::mt19937_64 rng(seed);
  std::normal_distribution<double> normal(0.0, 1.0);
  Truth t;
  for (int c = 0; c < block.channel_count(); ++c) {
    t.k.push_back(1336.6 * (1.0 + 0.01 * normal(rng)));
    t.b.push_back(32768.0 + 200.0 * normal(rng));
  }
  std::ofstream out(file);
  out << "time_s";
  for (int c = 0; c < block.channel_count(); ++c) out << ",ch" << c + 1;
  out << "\n";
  // One draw per statement: the order of a constructor's arguments is unspecified, and g++ and
  // clang (the sanitizer build) would otherwise make different recordings from one seed.
  const auto draw3 = [&] {
    Vec3 v;
    for (int k = 0; k < 3; ++k) v(k) = normal(rng);
    return v;
  };
  const auto random_up = [&] { return Vec3(draw3().normalized()); };
  int n = 0;
  const auto emit = [&](const Vec3& f_inB) {
    out << fmt::format("{:.4f}", n / kRate_Hz);
    for (int c = 0; c < block.channel_count(); ++c) {
      const double y = t.k[c] * block.axis_inB(c).dot(f_inB) + t.b[c] + kNoise_counts * normal(rng);
      out << "," << fmt::format("{:.3f}", y);
    }
    out << "\n";
    ++n;
  };
  Vec3 up = random_up();
  for (int o = 0; o < orientations; ++o) {
    for (int i = 0; i < 3 * static_cast<int>(kRate_Hz); ++i) emit(kGravity * up);
    const Vec3 next = random_up();
    for (int i = 0; i < static_cast<int>(kRate_Hz); ++i) {
      // A hand turn: the direction swings over, with a shake of 0.5 m/s² on top.
      const double s = (i + 1) / kRate_Hz;
      const Vec3 dir = ((1.0 - s) * up + s * next).normalized();
      emit(kGravity * dir + 0.5 * draw3());
    }
    up = next;
  }
  return t;
}

fs::path scratch(const std::string& name) {
  const fs::path dir = fs::path(testing::TempDir()) / ("redlab_table_free_" + name);
  fs::remove_all(dir);
  fs::create_directories(dir);
  return dir;
}

TEST(TableFreeCli, CalibratesARecordingOfStillOrientationsToWithinItsStatedErrors) {
  const fs::path dir = scratch("fit");
  const estimators::Block block = estimators::make_preset("n4-octa");
  const Truth t = write_recording(dir / "rec.csv", block, 30, 5);
  const CliResult r = run_cli(REDLAB_BINARY, fmt::format("calibrate --table-free --from '{}' --block n4-octa --out '{}'",
                                                         (dir / "rec.csv").string(), (dir / "cal.toml").string()));
  ASSERT_EQ(r.exit_code, 0) << r.out << r.err;
  EXPECT_NE(r.out.find("still intervals: 30 found"), std::string::npos) << r.out;
  const rig::CalibrationFile f = rig::load_calibration_file(dir / "cal.toml");
  EXPECT_EQ(f.mode, rig::CalibrationMode::kTableFree);
  EXPECT_EQ(f.provenance.positions, 30);
  ASSERT_EQ(f.channel_count(), block.channel_count());
  double sum_z2 = 0.0;
  int gauge_fixed = 0;
  int counted = 0;
  for (int c = 0; c < block.channel_count(); ++c) {
    const rig::CalibrationChannel& ch = f.channels[static_cast<std::size_t>(c)];
    const double z[4] = {(ch.scale_counts_per_mps2 - t.k[c]) / ch.se[0], (ch.bias_counts - t.b[c]) / ch.se[1],
                         ch.tilt_u_rad / ch.se[2], ch.tilt_w_rad / ch.se[3]};
    for (int p = 0; p < 4; ++p) {
      if (ch.se[static_cast<std::size_t>(p)] == 0.0) {
        // A tilt the gauge fixes: exactly zero, with no uncertainty.
        ++gauge_fixed;
        EXPECT_LT(std::abs(p == 2 ? ch.tilt_u_rad : ch.tilt_w_rad), 1e-9) << ch.label << " parameter " << p;
        continue;
      }
      EXPECT_LT(std::abs(z[p]), 4.5) << ch.label << " parameter " << p << ": z " << z[p];
      // Channel 1's two tilts share one constraint (its axis stays in a plane): their z are
      // perfectly correlated, so only the other channels' parameters enter the χ² below.
      if (!(c == 1 && p >= 2)) {
        sum_z2 += z[p] * z[p];
        ++counted;
      }
    }
  }
  // The gauge fixes channel 0's two tilts at exactly zero (no uncertainty) and channel 1's axis
  // in the plane of the nominal axes 0 and 1.
  EXPECT_EQ(gauge_fixed, 2);
  // Σz² over the 28 independent ones ~ χ²(28): its 99.9 % range is 9.6 … 59.4 (Wilson–Hilferty).
  // Too small would mean inflated errors, too large dishonest ones.
  EXPECT_EQ(counted, 28);
  EXPECT_GT(sum_z2, 9.6);
  EXPECT_LT(sum_z2, 59.4);
}

TEST(TableFreeCli, TooFewOrientationsAreRefusedWithWhatToRecord) {
  const fs::path dir = scratch("few");
  (void)write_recording(dir / "rec.csv", estimators::make_preset("n4-octa"), 3, 6);
  const CliResult r = run_cli(REDLAB_BINARY, fmt::format("calibrate --table-free --from '{}' --out '{}'",
                                                         (dir / "rec.csv").string(), (dir / "cal.toml").string()));
  EXPECT_EQ(r.exit_code, 1) << r.out << r.err;
  EXPECT_NE(r.err.find("3 still intervals found"), std::string::npos) << r.err;
  EXPECT_NE(r.err.find("more orientations"), std::string::npos) << r.err;
  EXPECT_FALSE(fs::exists(dir / "cal.toml"));
}

TEST(TableFreeCli, ARecordingForAnotherBlockIsRefusedNamingTheColumns) {
  const fs::path dir = scratch("columns");
  (void)write_recording(dir / "rec.csv", estimators::make_preset("n4-octa"), 12, 7);
  const CliResult r = run_cli(REDLAB_BINARY, fmt::format("calibrate --table-free --from '{}' --block cone:6 --out '{}'",
                                                         (dir / "rec.csv").string(), (dir / "cal.toml").string()));
  EXPECT_EQ(r.exit_code, 2) << r.out << r.err;
  EXPECT_NE(r.err.find("8 channel columns"), std::string::npos) << r.err;
  EXPECT_NE(r.err.find("has 6 channels"), std::string::npos) << r.err;
}

}  // namespace
}  // namespace redlab
