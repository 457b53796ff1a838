#include <gtest/gtest.h>

#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <optional>
#include <string>
#include <unistd.h>

#include "redlab/rig/rig_file.hpp"
#include "redlab/rig/table_controller.hpp"

namespace redlab::rig {
namespace {

const std::filesystem::path kRigs = std::filesystem::path(REDLAB_SOURCE_DIR) / "rig" / "rigs";

/// A minimal valid rig; tests append or replace lines to make one thing wrong.
const std::string kSerialHead = R"(block = "n4-octa"
[sensor_board]
transport = "serial"
device = "/dev/ttyUSB0"
model = "adxl203"
)";
const std::string kTcpTable = R"([table]
modbus = "tcp"
host = "127.0.0.1"
)";

std::string error_of(const std::string& text) {
  try {
    (void)parse_rig_toml(text, "lab-rig.toml", ".");
  } catch (const RigFileError& e) {
    return e.what();
  }
  return "";
}

void expect_has(const std::string& text, const std::string& part) {
  EXPECT_NE(text.find(part), std::string::npos) << "missing '" << part << "' in: " << text;
}

TEST(RigFile, ExampleSerialRigReadsEveryField) {
  const RigFile rig = load_rig_file(kRigs / "bench-serial.toml");
  EXPECT_EQ(rig.name, "bench-A");
  EXPECT_EQ(rig.block.channel_count(), 8);
  EXPECT_EQ(rig.block.sensor_count(), 4);
  EXPECT_EQ(rig.sensor_board.transport, BoardTransport::kSerial);
  EXPECT_EQ(rig.sensor_board.baud, 921600U);
  EXPECT_EQ(rig.sensor_board.rate_Hz, std::optional<double>(100.0));
  ASSERT_EQ(rig.sensor_board.models.size(), 4U);
  for (const SensorModel m : rig.sensor_board.models) {
    EXPECT_EQ(m, SensorModel::kAdxl203);
  }
  const auto* tcp = std::get_if<daq::ModbusTcpEndpoint>(&rig.table.link.endpoint);
  ASSERT_NE(tcp, nullptr);
  EXPECT_EQ(tcp->host, "192.168.10.20");
  EXPECT_EQ(tcp->port, 1502);
  EXPECT_EQ(rig.table.link.unit_id, 1);
  ASSERT_TRUE(rig.table.limits.has_value());
  EXPECT_NEAR(rig.table.limits->roll.max_rad, 90.0 * kDegToRad, 1e-15);
  EXPECT_NEAR(rig.table.limits->max_speed_rad_s, 20.0 * kDegToRad, 1e-15);
  // The mounting is exactly the library's z-y'-x'' rotation of the file's angles.
  EXPECT_TRUE(rig.R_BtoT.isApprox(mount_rotation_zyx(45.0 * kDegToRad, 0.0, 0.0), 1e-15));
  EXPECT_EQ(describe(rig.table.link), "tcp 192.168.10.20:1502 unit 1");
}

TEST(RigFile, ExampleCanRigReadsEveryField) {
  const RigFile rig = load_rig_file(kRigs / "bench-can.toml");
  EXPECT_EQ(rig.block.channel_count(), 6);
  EXPECT_EQ(rig.sensor_board.transport, BoardTransport::kCan);
  EXPECT_EQ(rig.sensor_board.interface, "can0");
  EXPECT_EQ(rig.sensor_board.base_id, 0x110U);
  for (const SensorModel m : rig.sensor_board.models) {
    EXPECT_EQ(m, SensorModel::kKx67);
  }
  const auto* rtu = std::get_if<daq::ModbusRtuEndpoint>(&rig.table.link.endpoint);
  ASSERT_NE(rtu, nullptr);
  EXPECT_EQ(rtu->path, "/dev/ttyUSB1");
  EXPECT_EQ(rtu->baud, 115200U);
  EXPECT_EQ(rig.table.link.unit_id, 3);
  EXPECT_FALSE(rig.table.limits.has_value());
  EXPECT_TRUE(rig.R_BtoT.isApprox(Mat3::Identity(), 1e-15));
}

TEST(RigFile, BlockPathIsRelativeToTheRigFile) {
  const std::filesystem::path dir =
      std::filesystem::temp_directory_path() / ("redlab-rigfile-" + std::to_string(::getpid()));
  std::filesystem::create_directories(dir / "rigs");
  std::filesystem::create_directories(dir / "blocks");
  std::filesystem::copy_file(std::filesystem::path(REDLAB_SOURCE_DIR) / "rig" / "blocks" / "cone6.toml",
                             dir / "blocks" / "mine.toml", std::filesystem::copy_options::overwrite_existing);
  {
    std::ofstream out(dir / "rigs" / "r.toml");
    out << "block = \"../blocks/mine.toml\"\n[sensor_board]\ntransport = \"serial\"\ndevice = \"/dev/ttyS0\"\n"
           "model = \"kx67\"\n"
        << kTcpTable;
  }
  const RigFile rig = load_rig_file(dir / "rigs" / "r.toml");
  EXPECT_EQ(rig.block.name(), "cone6-file");
  EXPECT_EQ(rig.name, "r");  // defaults to the file's stem
  std::filesystem::remove_all(dir);
}

TEST(RigFile, MissingBlockFileNamesRigLineAndBlockPath) {
  const std::string e = error_of("block = \"nope/none.toml\"\n" + kSerialHead.substr(kSerialHead.find('\n') + 1) + kTcpTable);
  expect_has(e, "lab-rig.toml:1: block:");
  expect_has(e, "none.toml");
  expect_has(e, "no such file");
}

TEST(RigFile, CalibrationKeyIsTopLevelAndRelativeToTheRigFile) {
  // Loading the calibration file itself is the session set-up's (tests/rig/test_calibration_file.cpp).
  const RigFile rig = parse_rig_toml("calibration = \"cals/octa.toml\"\n" + kSerialHead + kTcpTable, "lab-rig.toml", "/lab");
  EXPECT_EQ(rig.calibration, std::filesystem::path("/lab/cals/octa.toml"));
  EXPECT_EQ(rig.calibration_where, "lab-rig.toml:1");
  // After a table header the key belongs to that table: refused, saying where it belongs.
  const std::string e = error_of(kSerialHead + kTcpTable + "\n" + R"(calibration = "cal.toml")" "\n");
  expect_has(e, "lab-rig.toml:10: table.calibration: calibration is a top-level key");
  expect_has(error_of("calibration = 3\n" + kSerialHead + kTcpTable), "lab-rig.toml:1: calibration: expected a string");
}

TEST(RigFile, UnknownKeysAreErrorsWithFileLineAndField) {
  expect_has(error_of(kSerialHead + kTcpTable + "prot = 1502\n"), "lab-rig.toml:9: table.prot: unknown key");
  expect_has(error_of("blok = \"x\"\n" + kSerialHead + kTcpTable), "lab-rig.toml:1: blok: unknown key");
  expect_has(error_of(kSerialHead + "speed = 3\n" + kTcpTable), "lab-rig.toml:6: sensor_board.speed: unknown key");
  expect_has(error_of(kSerialHead + kTcpTable + "[mount]\nyaw = 3\n"), "lab-rig.toml:10: mount.yaw: unknown key");
}

TEST(RigFile, TransportAndEndpointMistakesAreNamed) {
  expect_has(error_of("block = \"n4-octa\"\n[sensor_board]\ntransport = \"usb\"\ndevice = \"x\"\nmodel = \"adxl203\"\n" + kTcpTable),
             "lab-rig.toml:3: sensor_board.transport: 'usb' is not a board transport");
  expect_has(error_of("block = \"n4-octa\"\n[sensor_board]\ntransport = \"serial\"\nmodel = \"adxl203\"\n" + kTcpTable),
             "sensor_board.device: missing");
  expect_has(error_of("block = \"n4-octa\"\n[sensor_board]\ntransport = \"can\"\ninterface = \"can0\"\ndevice = \"x\"\n"
                      "model = \"adxl203\"\n" + kTcpTable),
             "lab-rig.toml:5: sensor_board.device: is for transport = \"serial\"");
  expect_has(error_of(kSerialHead + "baud = 1000\n" + kTcpTable), "lab-rig.toml:6: sensor_board.baud: 1000 is not a supported line rate");
  expect_has(error_of("block = \"n4-octa\"\n[sensor_board]\ntransport = \"can\"\ninterface = \"can0\"\nbase_id = 0x105\n"
                      "model = \"adxl203\"\n" + kTcpTable),
             "lab-rig.toml:5: sensor_board.base_id: 261 is not a usable base identifier");
  expect_has(error_of(kSerialHead + "[table]\nmodbus = \"tcp\"\nhost = \"h\"\ndevice = \"/dev/ttyS1\"\n"),
             "lab-rig.toml:9: table.device: is for modbus = \"rtu\"");
  expect_has(error_of(kSerialHead + "[table]\nmodbus = \"tcp\"\nhost = \"h\"\nport = 70000\n"),
             "lab-rig.toml:9: table.port: 70000 is out of range");
  expect_has(error_of(kSerialHead + "[table]\nmodbus = \"rtu\"\ndevice = \"/dev/ttyS1\"\nunit = 0\n"),
             "lab-rig.toml:9: table.unit: 0 is out of range; give 1 … 247");
  expect_has(error_of(kSerialHead), "lab-rig.toml:1: table: missing");
}

TEST(RigFile, TheBoardsRateIsOptionalAndCheckedWithItsLine) {
  EXPECT_FALSE(parse_rig_toml(kSerialHead + kTcpTable, "lab-rig.toml", ".").sensor_board.rate_Hz.has_value());
  EXPECT_EQ(parse_rig_toml(kSerialHead + "rate_hz = 2000\n" + kTcpTable, "lab-rig.toml", ".").sensor_board.rate_Hz,
            std::optional<double>(2000.0));
  expect_has(error_of(kSerialHead + "rate_hz = 0\n" + kTcpTable),
             "lab-rig.toml:6: sensor_board.rate_hz: 0 is not a sample rate");
  expect_has(error_of(kSerialHead + "rate_hz = \"fast\"\n" + kTcpTable), "sensor_board.rate_hz: expected a number");
}

TEST(RigFile, SensorModelsMustMatchTheBlock) {
  const std::string head = "block = \"n4-octa\"\n[sensor_board]\ntransport = \"serial\"\ndevice = \"/dev/ttyUSB0\"\n";
  expect_has(error_of(head + "models = [\"adxl203\", \"adxl203\"]\n" + kTcpTable),
             "lab-rig.toml:5: sensor_board.models: 2 models given for a block of 4 sensors");
  expect_has(error_of(head + "models = [\"adxl203\", \"kx67\", \"adxl203\", \"adxl203\"]\n" + kTcpTable),
             "sensor 2 ('S2') is dual-axis, but a KX67-041 has one axis");
  expect_has(error_of(head + "model = \"adxl345\"\n" + kTcpTable),
             "lab-rig.toml:5: sensor_board.model: 'adxl345' is not a sensor model");
  expect_has(error_of(head + kTcpTable), "give exactly one of model");
}

TEST(RigFile, LimitsAreCheckedInTheFileAndAgainstTargets) {
  expect_has(error_of(kSerialHead + kTcpTable + "[table.limits]\nroll_deg = [10, -10]\npitch_deg = [-1, 1]\nmax_speed_deg_s = 5\n"),
             "lab-rig.toml:10: table.limits.roll_deg: min 10 must be below max -10");
  expect_has(error_of(kSerialHead + kTcpTable + "[table.limits]\nroll_deg = [-10, 10]\n"),
             "table.limits: give all of roll_deg");
  const RigFile rig = parse_rig_toml(kSerialHead + kTcpTable +
                                         "[table.limits]\nroll_deg = [-30, 30]\npitch_deg = [-45, 45]\nmax_speed_deg_s = 5\n",
                                     "lab-rig.toml", ".");
  EXPECT_TRUE(check_rig_limits(rig.table, rig.name, {29.0 * kDegToRad, -44.0 * kDegToRad}, 5.0 * kDegToRad).ok());
  const TableResult roll = check_rig_limits(rig.table, rig.name, {31.0 * kDegToRad, 0.0}, 1.0 * kDegToRad);
  EXPECT_EQ(roll.error, TableError::kOutOfLimits);
  expect_has(roll.message, "roll 31° is outside the limits of rig 'lab-rig' [-30°, 30°]");
  const TableResult speed = check_rig_limits(rig.table, rig.name, {0.0, 0.0}, 6.0 * kDegToRad);
  EXPECT_EQ(speed.error, TableError::kBadSpeed);
  expect_has(speed.message, "speed 6°/s is outside (0, 5°/s]");
}

TEST(RigFile, BadTomlAndMissingFileAreNamed) {
  expect_has(error_of("block = \n"), "lab-rig.toml:1:");
  expect_has(error_of("block = \n"), "not valid TOML");
  try {
    (void)load_rig_file("/nonexistent/rig.toml");
    FAIL() << "no error";
  } catch (const RigFileError& e) {
    expect_has(e.what(), "/nonexistent/rig.toml: cannot open the rig file (no such file)");
  }
}

}  // namespace
}  // namespace redlab::rig
