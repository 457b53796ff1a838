// `redlab table` as a user runs it, against a simulated table (rig::TableServer) served by this
// test process on an ephemeral loopback port, and over Modbus RTU through a pty "null-modem
// cable". Checks exit codes, what is printed, and what the table actually did.
#include <gtest/gtest.h>

#include "redlab_cli.hpp"
#include <fcntl.h>
#include <poll.h>
#include <pty.h>
#include <sys/wait.h>
#include <termios.h>
#include <unistd.h>

#include <array>
#include <atomic>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <string>
#include <thread>

#include "redlab/rig/table_server.hpp"

namespace redlab::rig {
namespace {

using RunResult = redlab::test::CliResult;

RunResult run(const std::string& args) { return redlab::test::run_cli(REDLAB_BINARY, args); }

void expect_has(const std::string& text, const std::string& part) {
  EXPECT_NE(text.find(part), std::string::npos) << "missing '" << part << "' in:\n" << text;
}

/// Settle tolerance plus half a register count: how close "in position" reads back (rad).
double position_tolerance(const TableModelConfig& c) { return c.settle_tolerance_rad + 0.5 * 0.001 * kDegToRad; }

class TableCli : public ::testing::Test {
 protected:
  void SetUp() override {
    TableServerConfig c;
    c.tcp_port = 0;
    c.model.limits.roll = {-60.0 * kDegToRad, 60.0 * kDegToRad};
    c.model.limits.max_speed_rad_s = 90.0 * kDegToRad;
    server_ = std::make_unique<TableServer>(c);
    server_->start();
    link_ = "--port " + std::to_string(server_->tcp_port());
  }
  std::unique_ptr<TableServer> server_;
  std::string link_;
};

TEST_F(TableCli, StatusPrintsStateAnglesAndPublishedLimits) {
  const RunResult r = run("table status " + link_);
  EXPECT_EQ(r.exit_code, 0) << r.err;
  expect_has(r.out, "table: tcp 127.0.0.1:" + std::to_string(server_->tcp_port()) + " unit 1");
  expect_has(r.out, "state: not-homed");
  expect_has(r.out, "actual: roll 0.000° pitch 0.000°");
  expect_has(r.out, "limits: roll [-60.000°, 60.000°] pitch [-185.000°, 185.000°] speed 90.00°/s");
}

TEST_F(TableCli, MoveBeforeHomingIsRefusedWithTheReason) {
  const RunResult r = run("table move 10 5 " + link_);
  EXPECT_EQ(r.exit_code, 1);
  expect_has(r.err, "not homed");
}

TEST_F(TableCli, HomeThenMoveAndWaitReachesTheTarget) {
  RunResult r = run("table home --wait 20 " + link_);
  ASSERT_EQ(r.exit_code, 0) << r.err;
  expect_has(r.out, "homing started");
  expect_has(r.out, "in position:");
  // Options may come before or after the action, and negative angles are plain arguments.
  r = run("table " + link_ + " move 20 -7.5 --speed 60 --wait 20");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  expect_has(r.out, "move accepted: roll 20.000° pitch -7.500° at 60.00°/s");
  // The printed angles are within the settle tolerance (0.005°) of the target; the exact check is below.
  expect_has(r.out, "in position: roll ");
  const TableStatus s = server_->status();
  const double tol = position_tolerance(TableModelConfig{});
  EXPECT_NEAR(s.actual.roll_rad, 20.0 * kDegToRad, tol);
  EXPECT_NEAR(s.actual.pitch_rad, -7.5 * kDegToRad, tol);
  EXPECT_TRUE(s.in_position);
}

TEST_F(TableCli, TargetOutsideTheDeviceLimitsIsRefusedBeforeSending) {
  ASSERT_EQ(run("table home --wait 20 " + link_).exit_code, 0);
  const TableStatus before = server_->status();
  const RunResult r = run("table move 75 0 " + link_);
  EXPECT_EQ(r.exit_code, 1);
  expect_has(r.err, "roll");
  expect_has(r.err, "out-of-limits");
  EXPECT_EQ(server_->status().target, before.target);  // nothing was sent
}

TEST_F(TableCli, EmergencyStopLatchesUntilReset) {
  ASSERT_EQ(run("table home --wait 20 " + link_).exit_code, 0);
  RunResult r = run("table estop " + link_);
  ASSERT_EQ(r.exit_code, 0) << r.err;
  expect_has(r.out, "emergency stop latched");
  EXPECT_TRUE(server_->status().estop);
  r = run("table move 5 5 " + link_);
  EXPECT_EQ(r.exit_code, 1);
  expect_has(r.err, "e-stop");
  r = run("table status " + link_);
  expect_has(r.out, "state: e-stop");
  ASSERT_EQ(run("table reset " + link_).exit_code, 0);
  EXPECT_FALSE(server_->status().estop);
  EXPECT_EQ(run("table move 5 5 --wait 20 " + link_).exit_code, 0);
}

TEST_F(TableCli, StopCancelsAMoveInProgress) {
  ASSERT_EQ(run("table home --wait 20 " + link_).exit_code, 0);
  // 50° at 1°/s takes 50 s: the stop arrives long before the table could get there.
  ASSERT_EQ(run("table move 50 0 --speed 1 " + link_).exit_code, 0);
  const RunResult r = run("table stop " + link_);
  ASSERT_EQ(r.exit_code, 0) << r.err;
  expect_has(r.out, "stopped");
  const TableStatus s = server_->status();
  EXPECT_FALSE(s.moving);
  EXPECT_LT(s.actual.roll_rad, 45.0 * kDegToRad);
}

TEST_F(TableCli, WaitThatRunsOutExitsFour) {
  ASSERT_EQ(run("table home --wait 20 " + link_).exit_code, 0);
  const RunResult r = run("table move 50 0 --speed 1 --wait 0.3 " + link_);
  EXPECT_EQ(r.exit_code, 4);
  expect_has(r.err, "move:");
}

TEST_F(TableCli, RigFileSuppliesTheEndpointAndItsOwnLimits) {
  ASSERT_EQ(run("table home --wait 20 " + link_).exit_code, 0);
  const std::string path = testing::TempDir() + "table_cli_rig.toml";
  {
    std::ofstream out(path);
    out << "name = \"cli-bench\"\nblock = \"n4-octa\"\n[sensor_board]\ntransport = \"serial\"\ndevice = \"/dev/null\"\n"
           "model = \"adxl203\"\n[table]\nmodbus = \"tcp\"\nhost = \"127.0.0.1\"\nport = "
        << server_->tcp_port()
        << "\n[table.limits]\nroll_deg = [-30, 30]\npitch_deg = [-30, 30]\nmax_speed_deg_s = 20\n";
  }
  RunResult r = run("table status --rig '" + path + "'");
  EXPECT_EQ(r.exit_code, 0) << r.err;
  // 40° is inside the table's ±60° but outside the rig's ±30°.
  r = run("table move 40 0 --rig '" + path + "'");
  EXPECT_EQ(r.exit_code, 1);
  expect_has(r.err, "roll 40° is outside the limits of rig 'cli-bench' [-30°, 30°]");
  r = run("table move 10 0 --speed 25 --rig '" + path + "'");
  EXPECT_EQ(r.exit_code, 1);
  expect_has(r.err, "speed 25°/s");
  EXPECT_EQ(run("table move 10 0 --wait 20 --rig '" + path + "'").exit_code, 0);
  std::remove(path.c_str());
}

TEST(TableCliErrors, NoTableNamesTheEndpointAndExitsThree) {
  // Port 1 on loopback: nothing listens there for an unprivileged test.
  const RunResult r = run("table status --port 1");
  EXPECT_EQ(r.exit_code, 3);
  expect_has(r.err, "127.0.0.1:1");
}

TEST(TableCliErrors, BadOptionsAreUsageErrors) {
  RunResult r = run("table status --rig /nonexistent/rig.toml");
  EXPECT_EQ(r.exit_code, 2);
  expect_has(r.err, "/nonexistent/rig.toml: cannot open the rig file");
  r = run("table move 1 2 --wait -1 --port 1");
  EXPECT_EQ(r.exit_code, 2);
  expect_has(r.err, "--wait -1 is out of range");
  r = run("table status --baud 9600");  // CLI11's RequiresError: usage too
  EXPECT_EQ(r.exit_code, 2);
  expect_has(r.err, "--rtu");
  r = run("table status --unit 300");
  EXPECT_EQ(r.exit_code, 2);
  expect_has(r.err, "--unit 300");
  r = run("table");
  EXPECT_EQ(r.exit_code, 2);
  r = run("table --rig /nonexistent/rig.toml --host 127.0.0.1 status");  // CLI11's ExcludesError
  EXPECT_EQ(r.exit_code, 2);
}

/// Two pty pairs joined master to master: a null-modem cable between end_a() and end_b().
class PtyCable {
 public:
  PtyCable() {
    for (auto& e : ends_) {
      char name[128];
      if (openpty(&e.master, &e.slave, name, nullptr, nullptr) != 0) {
        return;
      }
      termios t{};
      tcgetattr(e.slave, &t);
      cfmakeraw(&t);
      tcsetattr(e.slave, TCSANOW, &t);
      fcntl(e.master, F_SETFL, O_NONBLOCK);
      e.path = name;
    }
    relay_ = std::thread([this] {
      std::uint8_t buf[512];
      while (!stop_) {
        pollfd p[2] = {{ends_[0].master, POLLIN, 0}, {ends_[1].master, POLLIN, 0}};
        if (poll(p, 2, 10) <= 0) {
          continue;
        }
        for (int i = 0; i < 2; ++i) {
          if ((p[i].revents & POLLIN) == 0) {
            continue;
          }
          const ssize_t n = read(ends_[i].master, buf, sizeof buf);
          if (n > 0) {
            (void)!write(ends_[1 - i].master, buf, static_cast<std::size_t>(n));
          }
        }
      }
    });
  }
  ~PtyCable() {
    stop_ = true;
    if (relay_.joinable()) {
      relay_.join();
    }
    for (auto& e : ends_) {
      close(e.master);
      close(e.slave);
    }
  }
  bool ok() const { return !ends_[0].path.empty() && !ends_[1].path.empty(); }
  const std::string& end_a() const { return ends_[0].path; }
  const std::string& end_b() const { return ends_[1].path; }

 private:
  struct End {
    int master{-1};
    int slave{-1};
    std::string path;
  };
  std::array<End, 2> ends_;
  std::atomic<bool> stop_{false};
  std::thread relay_;
};

TEST(TableCliRtu, StatusAndHomeOverModbusRtu) {
  PtyCable cable;
  ASSERT_TRUE(cable.ok()) << "openpty failed";
  TableServerConfig c;
  c.tcp_address.clear();
  c.rtu = TableServerRtu{cable.end_b()};
  c.unit_id = 7;
  TableServer server(c);
  server.start();
  RunResult r = run("table status --rtu " + cable.end_a() + " --unit 7");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  expect_has(r.out, "table: rtu " + cable.end_a() + " 115200 unit 7");
  expect_has(r.out, "state: not-homed");
  r = run("table home --wait 20 --rtu " + cable.end_a() + " --unit 7");
  EXPECT_EQ(r.exit_code, 0) << r.err;
  EXPECT_TRUE(server.status().homed);
}

}  // namespace
}  // namespace redlab::rig
