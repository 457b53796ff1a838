// `redlab table` as a user runs it, against a simulated table (rig::TableServer) served by this
// test process on an ephemeral loopback port, and over Modbus RTU through a pty "null-modem
// cable". Checks exit codes, what is printed, and what the table actually did.
#include <gtest/gtest.h>

#include "redlab_cli.hpp"
#include <arpa/inet.h>
#include <fcntl.h>
#include <netinet/in.h>
#include <poll.h>
#include <pty.h>
#include <signal.h>
#include <sys/socket.h>
#include <sys/wait.h>
#include <termios.h>
#include <unistd.h>

#include <array>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <optional>
#include <string>
#include <thread>
#include <vector>

#include "redlab/rig/table_controller.hpp"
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

/// `redlab ARGS...` as a child process: stdin from /dev/null, stdout on a pipe read line by line,
/// stderr in a file. For tests that act while it runs. Killed (and reaped) when it goes out of scope.
class RedlabProcess {
 public:
  RedlabProcess(const std::vector<std::string>& args, std::string stderr_path) : err_path_(std::move(stderr_path)) {
    int out[2];
    if (pipe2(out, O_CLOEXEC) != 0) {
      ADD_FAILURE() << "pipe2 failed";
      return;
    }
    std::vector<std::string> argv_s{REDLAB_BINARY};
    argv_s.insert(argv_s.end(), args.begin(), args.end());
    std::vector<char*> argv;
    for (std::string& a : argv_s) argv.push_back(a.data());
    argv.push_back(nullptr);
    pid_ = fork();
    if (pid_ == 0) {
      const int in = open("/dev/null", O_RDONLY);
      const int err = open(err_path_.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0600);
      if (in >= 0) dup2(in, STDIN_FILENO);
      dup2(out[1], STDOUT_FILENO);
      if (err >= 0) dup2(err, STDERR_FILENO);
      execv(argv[0], argv.data());
      _exit(127);
    }
    close(out[1]);
    stdout_ = out[0];
  }
  ~RedlabProcess() {
    if (pid_ > 0 && !exit_code_) {
      kill(pid_, SIGKILL);  // also ends a stopped process
      waitpid(pid_, nullptr, 0);
    }
    if (stdout_ >= 0) close(stdout_);
    std::remove(err_path_.c_str());
  }
  RedlabProcess(const RedlabProcess&) = delete;
  RedlabProcess& operator=(const RedlabProcess&) = delete;

  /// The next stdout line, or nullopt if none completes within `timeout` (or stdout ended).
  std::optional<std::string> line(std::chrono::milliseconds timeout = std::chrono::seconds(10)) {
    const auto deadline = std::chrono::steady_clock::now() + timeout;
    for (;;) {
      if (const std::size_t nl = buffer_.find('\n'); nl != std::string::npos) {
        std::string l = buffer_.substr(0, nl);
        buffer_.erase(0, nl + 1);
        return l;
      }
      const auto left =
          std::chrono::duration_cast<std::chrono::milliseconds>(deadline - std::chrono::steady_clock::now());
      pollfd p{stdout_, POLLIN, 0};
      if (left.count() <= 0 || poll(&p, 1, static_cast<int>(left.count())) <= 0) return std::nullopt;
      char buf[512];
      const ssize_t n = read(stdout_, buf, sizeof buf);
      if (n <= 0) return std::nullopt;
      buffer_.append(buf, static_cast<std::size_t>(n));
    }
  }
  /// Stops the process (SIGSTOP) and returns once it really is stopped, like a hung device.
  void freeze() const {
    kill(pid_, SIGSTOP);
    int status = 0;
    waitpid(pid_, &status, WUNTRACED);
  }
  void thaw() const { kill(pid_, SIGCONT); }
  /// The exit status once the process ended within `timeout` (-1: killed by a signal).
  std::optional<int> wait_exit(std::chrono::milliseconds timeout) {
    const auto deadline = std::chrono::steady_clock::now() + timeout;
    while (!exit_code_ && std::chrono::steady_clock::now() < deadline) {
      int status = 0;
      if (waitpid(pid_, &status, WNOHANG) == pid_) {
        exit_code_ = WIFEXITED(status) ? WEXITSTATUS(status) : -1;
      } else {
        // A child's exit has no pollable descriptor here; look again shortly (bounded by deadline).
        std::this_thread::sleep_for(std::chrono::milliseconds(2));
      }
    }
    return exit_code_;
  }
  std::string stderr_text() const {
    std::ifstream in(err_path_);
    return {std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>()};
  }

 private:
  std::string err_path_;
  pid_t pid_{-1};
  int stdout_{-1};
  std::string buffer_;
  std::optional<int> exit_code_;
};

TEST(TableCliHungTable, ASimFrozenMidMoveEndsTheWaitWithExitThreeWithinOneRequest) {
  const std::string tmp = testing::TempDir() + "table_cli_hung_" + std::to_string(getpid());
  RedlabProcess sim({"sim", "--modbus-port", "0"}, tmp + "_sim.stderr");
  std::string port;
  for (std::optional<std::string> l = sim.line(); l && *l != "ready"; l = sim.line()) {
    if (l->rfind("modbus-tcp: ", 0) == 0) port = l->substr(l->rfind(':') + 1);
  }
  ASSERT_FALSE(port.empty()) << "no modbus-tcp line from redlab sim; stderr:\n" << sim.stderr_text();
  ASSERT_EQ(run("table home --wait 20 --port " + port).exit_code, 0);

  // 50° at 1°/s takes 50 s: the table is still moving when the sim freezes, long before --wait 20 ends.
  RedlabProcess move({"table", "move", "50", "0", "--speed", "1", "--wait", "20", "--port", port},
                     tmp + "_move.stderr");
  // Mid-move: the test's own master sees the table moving towards the command's target.
  TableControllerConfig watch_config;
  watch_config.link.endpoint = daq::ModbusTcpEndpoint{"127.0.0.1", static_cast<std::uint16_t>(std::stoi(port))};
  TableController watch(watch_config);
  ASSERT_TRUE(watch.connect().ok());
  TableStatus s;
  const auto give_up = std::chrono::steady_clock::now() + std::chrono::seconds(10);
  while (!(watch.poll_status(s).ok() && s.moving && std::abs(s.target.roll_rad - 50.0 * kDegToRad) < 1e-3) &&
         std::chrono::steady_clock::now() < give_up) {
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }
  ASSERT_TRUE(s.moving) << "the move never started; stderr:\n" << move.stderr_text();
  sim.freeze();  // SIGSTOP: the kernel keeps the connection up, but nothing answers
  const auto t0 = std::chrono::steady_clock::now();
  const std::optional<int> code = move.wait_exit(std::chrono::seconds(30));
  const double waited_ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
  sim.thaw();

  // table.md: while waiting, the status is polled every 50 ms and each request is bounded by
  // 300 ms; the first request with no reply ends the command with exit 3. So the command ends at
  // most one poll period plus one request after the freeze: 350 ms. 2 s more covers a loaded
  // machine scheduling two processes late; it is still far from --wait's 20 s, after which the
  // command used to end with exit 4, "not in position".
  constexpr double kPollPeriodMs = 50.0;
  constexpr double kRequestTimeoutMs = 300.0;
  constexpr double kSchedulingSlackMs = 2000.0;
  ASSERT_TRUE(code.has_value()) << "still running 30 s after the freeze";
  EXPECT_EQ(*code, 3) << move.stderr_text();
  EXPECT_LT(waited_ms, kPollPeriodMs + kRequestTimeoutMs + kSchedulingSlackMs);
  const std::string err = move.stderr_text();
  expect_has(err, "redlab table: move: the table stopped answering while waiting");
  expect_has(err, "127.0.0.1:" + port);
  expect_has(err, "no reply within");
  expect_has(err, "redlab table status");
}

/// The part of a one-shot table command's link failure that must not be there: the daq client's
/// advice for a link it keeps retrying, while `redlab table` tries once and exits.
void expect_no_retry_advice(const std::string& err) {
  for (const char* advice : {"backoff", "Reconnecting", "reconnecting"}) {
    EXPECT_EQ(err.find(advice), std::string::npos) << "'" << advice << "' in the message of a one-shot command:\n"
                                                    << err;
  }
}

TEST(TableCliErrors, NoTableNamesTheEndpointAndExitsThree) {
  // Port 1 on loopback: nothing listens there for an unprivileged test.
  const RunResult r = run("table status --port 1");
  EXPECT_EQ(r.exit_code, 3);
  // Opening the link failed: the daq layer's advice is about the cause, and stays.
  expect_has(r.err, "redlab table: the tilt table at tcp 127.0.0.1:1 unit 1 could not be reached: cannot connect: "
                    "Connection refused. Is the Modbus server running and listening there? Start it, or fix the "
                    "host and port; the command was not retried (link)");
  expect_no_retry_advice(r.err);
}

/// A loopback TCP listener on an ephemeral port that accepts connections and then either closes
/// each at once (a server that goes away mid-request) or holds it without a byte (a hung one).
class BadModbusServer {
 public:
  explicit BadModbusServer(bool close_at_once) : close_at_once_(close_at_once) {
    fd_ = ::socket(AF_INET, SOCK_STREAM | SOCK_CLOEXEC, 0);
    sockaddr_in a{};
    a.sin_family = AF_INET;
    a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    a.sin_port = 0;
    socklen_t len = sizeof a;
    EXPECT_EQ(::bind(fd_, reinterpret_cast<sockaddr*>(&a), sizeof a), 0);
    EXPECT_EQ(::listen(fd_, 8), 0);
    EXPECT_EQ(::getsockname(fd_, reinterpret_cast<sockaddr*>(&a), &len), 0);
    port_ = ntohs(a.sin_port);
    thread_ = std::thread([this] { serve(); });
  }
  ~BadModbusServer() {
    stop_ = true;
    thread_.join();
    for (const int c : held_) ::close(c);
    ::close(fd_);
  }
  BadModbusServer(const BadModbusServer&) = delete;
  BadModbusServer& operator=(const BadModbusServer&) = delete;
  [[nodiscard]] int port() const { return port_; }

 private:
  void serve() {
    while (!stop_) {
      pollfd p{fd_, POLLIN, 0};
      if (::poll(&p, 1, 50) <= 0) continue;
      const int c = ::accept4(fd_, nullptr, nullptr, SOCK_CLOEXEC);
      if (c < 0) continue;
      if (close_at_once_) {
        ::close(c);  // the request then finds the connection closed, or reset
      } else {
        held_.push_back(c);
      }
    }
  }
  bool close_at_once_;
  int fd_{-1};
  int port_{0};
  std::atomic<bool> stop_{false};
  std::vector<int> held_;
  std::thread thread_;
};

TEST(TableCliErrors, AServerThatDropsTheConnectionIsUnreachableWithoutTheLongRunningClientsAdvice) {
  // The daq client words a lost connection for a client that stays ("Reconnecting with backoff");
  // `redlab table` is one request and an exit, so it says the table could not be reached, what
  // failed and what to check.
  BadModbusServer server(true);
  const std::string port = std::to_string(server.port());
  for (const char* action : {"status", "home --wait 5", "estop"}) {
    const RunResult r = run(std::string("table ") + action + " --port " + port);
    EXPECT_EQ(r.exit_code, 3) << action << ": " << r.err;
    expect_has(r.err, "redlab table: the tilt table at tcp 127.0.0.1:" + port + " unit 1 could not be reached: "
                      "reading the register map: connection lost during read input registers");
    expect_has(r.err, "Check that the table (or `redlab sim`) is running and serves Modbus TCP there");
    expect_has(r.err, "the command was not retried (link)");
    expect_no_retry_advice(r.err);
  }
}

TEST(TableCliErrors, AServerThatNeverAnswersIsUnreachableWithinOneRequest) {
  BadModbusServer server(false);
  const std::string port = std::to_string(server.port());
  const auto t0 = std::chrono::steady_clock::now();
  const RunResult r = run("table status --port " + port);
  const double took_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  EXPECT_EQ(r.exit_code, 3) << r.err;
  expect_has(r.err, "redlab table: the tilt table at tcp 127.0.0.1:" + port + " unit 1 could not be reached: "
                    "reading the register map: read input registers (FC 0x04) at 0x0000 x25: no reply within");
  expect_has(r.err, "the command was not retried (timeout)");
  expect_no_retry_advice(r.err);
  // One request is bounded by 300 ms (table.md); 5 s covers a loaded machine starting a process
  // and still tells a single request from a command that keeps retrying.
  EXPECT_LT(took_s, 5.0);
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
