#include <gtest/gtest.h>

#include <cmath>
#include <filesystem>
#include <string>

#include "redlab/rig/block_file.hpp"

namespace redlab::rig {
namespace {

std::string error_of(const std::string& text) {
  try {
    (void)parse_block_toml(text, "lab.toml");
  } catch (const BlockFileError& e) {
    return e.what();
  }
  return "";
}

TEST(BlockFile, ReadsVectorsAndAnglesIntoTheSameGeometry) {
  const estimators::Block b = parse_block_toml(R"(
name = "mixed"
[[sensor]]
axis = [1, 0, 0]
[[sensor]]
axis = { azimuth_deg = 90, elevation_deg = 0 }
[[sensor]]
name = "top"
axis = { azimuth_deg = 0, from_z_deg = 0 }
)", "mixed.toml");
  EXPECT_EQ(b.name(), "mixed");
  ASSERT_EQ(b.channel_count(), 3);
  EXPECT_TRUE(b.axis_inB(1).isApprox(Vec3::UnitY(), 1e-12));
  EXPECT_TRUE(b.axis_inB(2).isApprox(Vec3::UnitZ(), 1e-12));
  EXPECT_EQ(b.sensor(2).name, "top");
}

TEST(BlockFile, DualAxisSensorOwnsTwoConsecutiveChannels) {
  const estimators::Block b = parse_block_toml(R"(
[[sensor]]
kind = "dual"
axis_a = [1, 0, 0]
axis_b = [0, 1, 0]
[[sensor]]
axis = [0, 0, 1]
)", "d.toml");
  ASSERT_EQ(b.sensor_count(), 2);
  EXPECT_EQ(b.sensor(0).kind, estimators::SensorKind::kDualAxis);
  EXPECT_EQ(b.sensor(0).channels, (std::vector<int>{0, 1}));
  EXPECT_EQ(b.sensor(1).channels, (std::vector<int>{2}));
}

TEST(BlockFile, NonUnitAxisNamesFileLineAndField) {
  const std::string e = error_of("[[sensor]]\naxis = [1, 0, 0]\n[[sensor]]\naxis = [0, 2, 0]\n[[sensor]]\naxis = [0, 0, 1]\n");
  EXPECT_NE(e.find("lab.toml:4"), std::string::npos) << e;
  EXPECT_NE(e.find("sensor[2].axis"), std::string::npos) << e;
  EXPECT_NE(e.find("unit vector"), std::string::npos) << e;
}

TEST(BlockFile, NonOrthogonalDualPairNamesTheSensor) {
  const std::string e = error_of(
      "[[sensor]]\nname = \"A\"\nkind = \"dual\"\naxis_a = [1, 0, 0]\naxis_b = [0.5, 0.8660254, 0]\n"
      "[[sensor]]\naxis = [0, 0, 1]\n");
  EXPECT_NE(e.find("lab.toml:4"), std::string::npos) << e;
  EXPECT_NE(e.find("not orthogonal"), std::string::npos) << e;
  EXPECT_NE(e.find("sensor[1].axis_b"), std::string::npos) << e;
}

TEST(BlockFile, DuplicateChannelNamesBothFields) {
  const std::string e = error_of(
      "[[sensor]]\naxis = [1, 0, 0]\n[[sensor]]\naxis = [0, 1, 0]\n[[sensor]]\naxis = [0, 0, 1]\n"
      "[[sensor]]\naxis = { azimuth_deg = 0, elevation_deg = 0 }\n");
  EXPECT_NE(e.find("sensor[4].axis"), std::string::npos) << e;
  EXPECT_NE(e.find("sensor[1].axis"), std::string::npos) << e;
  EXPECT_NE(e.find("duplicates"), std::string::npos) << e;
}

TEST(BlockFile, TooFewIndependentAxesIsReported) {
  const std::string e = error_of("[[sensor]]\naxis = [1, 0, 0]\n[[sensor]]\naxis = [0, 1, 0]\n");
  EXPECT_NE(e.find("at least 3 independent axes"), std::string::npos) << e;
}

TEST(BlockFile, SyntaxErrorsAndTyposGiveLineAndField) {
  EXPECT_NE(error_of("[[sensor]]\naxis = [1, 0, \n").find("lab.toml:"), std::string::npos);
  const std::string typo = error_of("[[sensor]]\naxes = [1, 0, 0]\n");
  EXPECT_NE(typo.find("lab.toml:2"), std::string::npos) << typo;
  EXPECT_NE(typo.find("sensor[1].axes"), std::string::npos) << typo;
  const std::string kind = error_of("[[sensor]]\nkind = \"triple\"\naxis = [1, 0, 0]\n");
  EXPECT_NE(kind.find("sensor[1].kind"), std::string::npos) << kind;
  const std::string text = error_of("[[sensor]]\naxis = [1, \"x\", 0]\n");
  EXPECT_NE(text.find("sensor[1].axis[1]"), std::string::npos) << text;
  EXPECT_NE(error_of("name = \"x\"\n").find("no [[sensor]]"), std::string::npos);
}

TEST(BlockFile, ShippedExampleFilesLoadAndMatchTheirPresets) {
  const estimators::Block file = load_block_file(std::string(REDLAB_SOURCE_DIR) + "/rig/blocks/cone6.toml");
  const estimators::Block preset = estimators::make_preset("cone:6");
  ASSERT_EQ(file.channel_count(), 6);
  for (int c = 0; c < 6; ++c) {
    EXPECT_TRUE(file.axis_inB(c).isApprox(preset.axis_inB(c), 1e-9)) << c;
  }
  const estimators::Block adxl = load_block_file(std::string(REDLAB_SOURCE_DIR) + "/rig/blocks/adxl203-octa.toml");
  const estimators::Block octa = estimators::make_preset("n4-octa");
  ASSERT_EQ(adxl.channel_count(), 8);
  for (int c = 0; c < 8; ++c) {
    EXPECT_TRUE(adxl.axis_inB(c).isApprox(octa.axis_inB(c), 1e-4)) << c;
  }
}

TEST(BlockFile, MissingFileAndUnknownSpecSayWhatToDo) {
  try {
    (void)resolve_block("/nonexistent/rig.toml");
    FAIL();
  } catch (const BlockFileError& e) {
    EXPECT_NE(std::string(e.what()).find("/nonexistent/rig.toml"), std::string::npos);
  }
  try {
    (void)resolve_block("hexapod");
    FAIL();
  } catch (const estimators::BlockError& e) {
    EXPECT_NE(std::string(e.what()).find("n4-octa"), std::string::npos);
  }
}

TEST(BlockFile, ADirectoryIsNamedAsOne) {
  // Before: an ifstream on a directory opens and reads nothing, so the message blamed the
  // content ("no [[sensor]] tables").
  const std::filesystem::path dir = std::filesystem::temp_directory_path();
  try {
    (void)resolve_block(dir.string());
    FAIL();
  } catch (const BlockFileError& e) {
    EXPECT_NE(std::string(e.what()).find(dir.string() + ": is a directory, not a block file"), std::string::npos)
        << e.what();
  }
}

}  // namespace
}  // namespace redlab::rig
