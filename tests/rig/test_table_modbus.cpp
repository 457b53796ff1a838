// The tilt table end to end: TableController → ModbusClient → Modbus TCP on loopback or RTU on a
// pty pair → TableServer → TableRegisterFile → TableModel. Plus the register file on its own.
#include <gtest/gtest.h>

#include <arpa/inet.h>
#include <fcntl.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <poll.h>
#include <pty.h>
#include <signal.h>
#include <sys/socket.h>
#include <sys/prctl.h>
#include <sys/wait.h>
#include <termios.h>
#include <unistd.h>

#include <array>
#include <atomic>
#include <chrono>
#include <cstdint>
#include <optional>
#include <ostream>
#include <string>
#include <thread>
#include <vector>

#include "redlab/rig/table_controller.hpp"
#include "redlab/rig/table_registers.hpp"
#include "redlab/rig/table_server.hpp"

namespace redlab::rig {

// Readable gtest output for errors ("timeout" rather than a byte dump).
void PrintTo(TableError e, std::ostream* os) { *os << to_string(e); }

namespace {

using namespace std::chrono_literals;
using Clock = std::chrono::steady_clock;
namespace reg = table_map;

constexpr auto kRequestTimeout = 200ms;

/// A brisk table so that moves take well under a second of wall time.
TableModelConfig fast_table(bool homed = true) {
  TableModelConfig c;
  c.limits.max_speed_rad_s = 120.0 * kDegToRad;
  c.home_speed_rad_s = 120.0 * kDegToRad;
  c.settle_time_constant_s = 0.03;
  c.in_position_dwell_s = 0.05;
  c.start_homed = homed;
  return c;
}

TableServerConfig tcp_server_config(bool homed = true) {
  TableServerConfig c;
  c.tcp_port = 0;  // any free port: tests may run in parallel
  c.model = fast_table(homed);
  return c;
}

TableControllerConfig controller_for_tcp(std::uint16_t port) {
  TableControllerConfig c;
  c.link.endpoint = daq::ModbusTcpEndpoint{"127.0.0.1", port};
  c.link.byte_timeout = 20ms;
  c.link.connect_timeout = 500ms;
  c.link.reconnect = {20ms, 200ms};
  c.request_timeout = kRequestTimeout;
  c.poll_period = 20ms;
  c.default_speed_rad_s = 100.0 * kDegToRad;
  return c;
}

double ms_since(Clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
}

/// Settle tolerance plus half a register count: how close "in position" must read back (rad).
double position_tolerance(const TableModelConfig& c) {
  return c.settle_tolerance_rad + 0.5 * reg::kAngleLsb_deg * kDegToRad;
}

/// Two pty pairs joined master-to-master: a null-modem cable between end_a() and end_b().
class PtyCable {
 public:
  PtyCable() {
    for (auto& e : ends_) {
      char name[128];
      if (openpty(&e.master, &e.slave, name, nullptr, nullptr) != 0) return;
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
        if (poll(p, 2, 10) <= 0) continue;
        for (int i = 0; i < 2; ++i) {
          if ((p[i].revents & POLLIN) == 0) continue;
          const ssize_t n = read(ends_[i].master, buf, sizeof buf);
          if (n > 0) (void)!write(ends_[1 - i].master, buf, static_cast<std::size_t>(n));
        }
      }
    });
  }
  ~PtyCable() {
    stop_ = true;
    if (relay_.joinable()) relay_.join();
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

/// A table server in a child process, so that it can be frozen (SIGSTOP) or killed (SIGKILL)
/// like a crashed or hung rig. The child dies with the test process.
class ChildServer {
 public:
  explicit ChildServer(std::uint16_t port = 0) {
    int fds[2];
    if (pipe(fds) != 0) return;
    pid_ = fork();
    if (pid_ == 0) {
      close(fds[0]);
      prctl(PR_SET_PDEATHSIG, SIGKILL);
      std::uint16_t bound = 0;
      try {
        TableServerConfig c = tcp_server_config();
        c.tcp_port = port;
        TableServer server(c);
        server.start();
        bound = server.tcp_port();
        (void)!write(fds[1], &bound, sizeof bound);
        for (;;) pause();
      } catch (...) {
        (void)!write(fds[1], &bound, sizeof bound);
      }
      _exit(1);
    }
    close(fds[1]);
    pollfd p{fds[0], POLLIN, 0};
    if (poll(&p, 1, 5000) == 1) (void)!read(fds[0], &port_, sizeof port_);
    close(fds[0]);
  }
  ~ChildServer() { kill_now(); }
  std::uint16_t port() const { return port_; }
  /// Returns once the child has really stopped (signal delivery is asynchronous).
  void freeze() const {
    kill(pid_, SIGSTOP);
    int status = 0;
    waitpid(pid_, &status, WUNTRACED);
  }
  void thaw() const { kill(pid_, SIGCONT); }
  void kill_now() {
    if (pid_ <= 0) return;
    kill(pid_, SIGKILL);
    waitpid(pid_, nullptr, 0);
    pid_ = -1;
  }

 private:
  pid_t pid_{-1};
  std::uint16_t port_{0};
};

/// A Modbus TCP master written from the specification alone: raw MBAP frames over a loopback
/// socket, so that a test can send what libmodbus's client never would (an independent master,
/// a diagnostics request, a frame of the wrong length).
class RawTcpMaster {
 public:
  /// One reply: the MBAP transaction id and unit id, and the PDU (function code and data).
  struct Reply {
    std::uint16_t tid{0};
    std::uint8_t unit{0};
    std::vector<std::uint8_t> pdu;
  };

  explicit RawTcpMaster(std::uint16_t port) {
    fd_ = socket(AF_INET, SOCK_STREAM | SOCK_CLOEXEC, 0);
    sockaddr_in a{};
    a.sin_family = AF_INET;
    a.sin_port = htons(port);
    a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    if (fd_ >= 0 && connect(fd_, reinterpret_cast<const sockaddr*>(&a), sizeof a) != 0) {
      close(fd_);
      fd_ = -1;
    }
    const int yes = 1;
    if (fd_ >= 0) setsockopt(fd_, IPPROTO_TCP, TCP_NODELAY, &yes, sizeof yes);
  }
  ~RawTcpMaster() {
    if (fd_ >= 0) close(fd_);
  }
  RawTcpMaster(const RawTcpMaster&) = delete;
  RawTcpMaster& operator=(const RawTcpMaster&) = delete;
  bool ok() const { return fd_ >= 0; }

  /// The MBAP header (transaction `tid`, protocol 0, length 1 + pdu.size() unless `length` says
  /// otherwise, `unit`) followed by `pdu`, as one byte string.
  static std::vector<std::uint8_t> frame(std::uint16_t tid, const std::vector<std::uint8_t>& pdu,
                                         std::optional<std::uint16_t> length = std::nullopt,
                                         std::uint8_t unit = 1) {
    const std::uint16_t len = length.value_or(static_cast<std::uint16_t>(pdu.size() + 1));
    std::vector<std::uint8_t> f{static_cast<std::uint8_t>(tid >> 8U), static_cast<std::uint8_t>(tid & 0xFFU), 0, 0,
                                static_cast<std::uint8_t>(len >> 8U), static_cast<std::uint8_t>(len & 0xFFU), unit};
    f.insert(f.end(), pdu.begin(), pdu.end());
    return f;
  }
  /// Writes `bytes` in one send (one TCP segment on loopback).
  bool send_bytes(const std::vector<std::uint8_t>& bytes) const {
    return send(fd_, bytes.data(), bytes.size(), MSG_NOSIGNAL) == static_cast<ssize_t>(bytes.size());
  }
  bool send_request(std::uint16_t tid, const std::vector<std::uint8_t>& pdu) const { return send_bytes(frame(tid, pdu)); }

  /// The next reply, framed by its MBAP length; nullopt if none completes within `timeout` or the
  /// server closed the connection.
  std::optional<Reply> reply(std::chrono::milliseconds timeout = 2s) {
    std::vector<std::uint8_t> header;
    if (!read_exactly(7, header, timeout)) return std::nullopt;
    const std::size_t length = (std::size_t{header[4]} << 8U) | header[5];
    if (length < 2) return std::nullopt;
    Reply r;
    r.tid = static_cast<std::uint16_t>((header[0] << 8U) | header[1]);
    r.unit = header[6];
    if (!read_exactly(length - 1, r.pdu, timeout)) return std::nullopt;
    return r;
  }
  /// True once the server has closed the connection (end of stream) within `timeout`, with
  /// nothing sent before the close.
  bool closed_by_server(std::chrono::milliseconds timeout = 3s) const {
    pollfd p{fd_, POLLIN, 0};
    if (poll(&p, 1, static_cast<int>(timeout.count())) != 1) return false;
    std::uint8_t b = 0;
    return recv(fd_, &b, 1, 0) == 0;
  }

 private:
  bool read_exactly(std::size_t n, std::vector<std::uint8_t>& out, std::chrono::milliseconds timeout) {
    const auto deadline = Clock::now() + timeout;
    out.resize(n);
    std::size_t have = 0;
    while (have < n) {
      const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(deadline - Clock::now());
      pollfd p{fd_, POLLIN, 0};
      if (left <= 0ms || poll(&p, 1, static_cast<int>(left.count())) != 1) return false;
      const ssize_t got = recv(fd_, out.data() + have, n - have, 0);
      if (got <= 0) return false;  // closed or reset
      have += static_cast<std::size_t>(got);
    }
    return true;
  }
  int fd_{-1};
};

/// The PDU of read input registers 0x0000 x1 (MAP_VERSION), and of its reply.
const std::vector<std::uint8_t> kReadMapVersion{0x04, 0x00, 0x00, 0x00, 0x01};
const std::vector<std::uint8_t> kMapVersionReply{0x04, 0x02, 0x00, reg::kMapVersion};

/// Exception reply PDU for `function`: function | 0x80, then the code.
std::vector<std::uint8_t> exception_pdu(std::uint8_t function, std::uint8_t code) {
  return {static_cast<std::uint8_t>(function | 0x80U), code};
}

/// `a`, then `b` appended.
std::vector<std::uint8_t> cat(std::vector<std::uint8_t> a, const std::vector<std::uint8_t>& b) {
  a.insert(a.end(), b.begin(), b.end());
  return a;
}

/// The next request on the same connection is answered: the connection survived what came before.
void expect_next_request_answered(RawTcpMaster& m, std::uint16_t tid) {
  ASSERT_TRUE(m.send_request(tid, kReadMapVersion));
  const std::optional<RawTcpMaster::Reply> r = m.reply();
  ASSERT_TRUE(r.has_value()) << "no reply to the request after it (tid " << tid << "): the connection was dropped";
  EXPECT_EQ(r->tid, tid);
  EXPECT_EQ(r->pdu, kMapVersionReply);
}

/// Sends `bytes`, expects one reply with transaction `tid` and `pdu`, then a normal request answered.
void expect_answer_then_next(RawTcpMaster& m, const std::vector<std::uint8_t>& bytes, std::uint16_t tid,
                             const std::vector<std::uint8_t>& pdu) {
  ASSERT_TRUE(m.send_bytes(bytes));
  const std::optional<RawTcpMaster::Reply> r = m.reply();
  ASSERT_TRUE(r.has_value()) << "no reply to tid " << tid;
  EXPECT_EQ(r->tid, tid);
  EXPECT_EQ(r->unit, 1);
  EXPECT_EQ(r->pdu, pdu);
  expect_next_request_answered(m, static_cast<std::uint16_t>(tid + 1));
}

// ---------------------------------------------------------------- register file (no transport)

TEST(TableRegisterFile, StatusRoundTripsThroughTheInputRegisters) {
  TableStatus s;
  s.actual = {12.3456 * kDegToRad, -170.0011 * kDegToRad};
  s.rate = {-3.21 * kDegToRad, 45.67 * kDegToRad};
  s.target = {12.5 * kDegToRad, -170.0 * kDegToRad};
  s.in_position = false;
  s.moving = true;
  s.homed = true;
  s.fault = TableFault::kStall;
  s.fault_axis = TableAxis::kPitch;
  s.last_rejection = TableCommandResult::kFaultLatched;
  s.steps = 0x12345;
  std::array<std::uint16_t, reg::input::kCount> image{};
  reg::encode_inputs(s, TableLimits{}, image);
  EXPECT_EQ(image[reg::input::kMapVersion], 1);
  EXPECT_EQ(image[reg::input::kStatus],
            reg::status_bit::kMoving | reg::status_bit::kHomed | reg::status_bit::kStall | reg::status_bit::kFault);
  // High word first: −170.001° = −170001 m° = 0xFFFD67EF.
  EXPECT_EQ(image[reg::input::kActualPitch], 0xFFFD);
  EXPECT_EQ(image[reg::input::kActualPitch + 1], 0x67EF);
  const TableStatus d = reg::decode_status(std::span<const std::uint16_t, reg::input::kStatusBlockCount>(
      image.data(), reg::input::kStatusBlockCount));
  const double lsb = reg::kAngleLsb_deg * kDegToRad;
  EXPECT_NEAR(d.actual.roll_rad, s.actual.roll_rad, lsb / 2);
  EXPECT_NEAR(d.actual.pitch_rad, s.actual.pitch_rad, lsb / 2);
  EXPECT_NEAR(d.rate.roll_rad_s, s.rate.roll_rad_s, 0.005 * kDegToRad);
  EXPECT_NEAR(d.rate.pitch_rad_s, s.rate.pitch_rad_s, 0.005 * kDegToRad);
  EXPECT_NEAR(d.target.pitch_rad, s.target.pitch_rad, lsb / 2);
  EXPECT_TRUE(d.moving && d.homed && !d.in_position && !d.estop);
  EXPECT_EQ(d.fault, TableFault::kStall);
  EXPECT_EQ(d.fault_axis, TableAxis::kPitch);
  EXPECT_EQ(d.last_rejection, TableCommandResult::kFaultLatched);
  EXPECT_EQ(d.steps, 0x2345U);  // the heartbeat is the low 16 bits
}

TEST(TableRegisterFile, PublishedLimitsRoundInwardToWholeCounts) {
  TableLimits l;
  l.roll = {-10.00049 * kDegToRad, 20.00099 * kDegToRad};
  const TableLimits p = reg::published_limits(l);
  EXPECT_EQ(reg::angle_to_counts(p.roll.min_rad), -10000);
  EXPECT_EQ(reg::angle_to_counts(p.roll.max_rad), 20000);
  EXPECT_TRUE(l.roll.contains(p.roll.min_rad));
  EXPECT_TRUE(l.roll.contains(p.roll.max_rad));
  // Limits that are whole counts stay put, and their decoded doubles are accepted by the model.
  const TableLimits d = reg::published_limits(TableLimits{});
  EXPECT_EQ(reg::angle_to_counts(d.pitch.max_rad), 185000);
  EXPECT_EQ(reg::speed_to_counts(d.max_speed_rad_s), 3000);
  EXPECT_EQ(TableLimits{}.check({d.roll.max_rad, d.pitch.min_rad}, d.max_speed_rad_s),
            TableCommandResult::kAccepted);
}

TEST(TableRegisterFile, WritesAreValidatedBeforeAnythingChanges) {
  TableModel model(fast_table());
  reg::TableRegisterFile regs(model);
  std::array<std::uint16_t, reg::holding::kCount> block{};
  reg::encode_move({10.0 * kDegToRad, 0.0}, 5.0 * kDegToRad, block);

  // Half of an int32 pair, either end of the request.
  EXPECT_EQ(regs.write(reg::holding::kTargetRoll + 1, std::span(block).subspan(1, 3)),
            reg::exception::kIllegalDataAddress);
  EXPECT_EQ(regs.write(reg::holding::kTargetRoll, std::span(block).first(1)), reg::exception::kIllegalDataAddress);
  // Outside the map.
  EXPECT_EQ(regs.write(reg::holding::kCommand, std::array<std::uint16_t, 2>{1, 1}), reg::exception::kIllegalDataAddress);
  // Target beyond the 100° roll limit, speed 0, speed above the maximum, unknown command.
  std::array<std::uint16_t, 2> pair{};
  reg::put_int32(pair, 0, reg::angle_to_counts(100.001 * kDegToRad));
  EXPECT_EQ(regs.write(reg::holding::kTargetRoll, pair), reg::exception::kIllegalDataValue);
  EXPECT_EQ(regs.write(reg::holding::kSpeed, std::array<std::uint16_t, 1>{0}), reg::exception::kIllegalDataValue);
  EXPECT_EQ(regs.write(reg::holding::kSpeed, std::array<std::uint16_t, 1>{12001}), reg::exception::kIllegalDataValue);
  EXPECT_EQ(regs.write(reg::holding::kCommand, std::array<std::uint16_t, 1>{99}), reg::exception::kIllegalDataValue);
  EXPECT_FALSE(model.status().moving);
  std::array<std::uint16_t, reg::holding::kCount> hold{};
  ASSERT_EQ(regs.read_holding(0, hold), 0);
  EXPECT_EQ(reg::get_int32(hold, reg::holding::kTargetRoll), 0);  // nothing was stored

  // The whole block at once: staged and executed.
  EXPECT_EQ(regs.write(0, block), 0);
  EXPECT_TRUE(model.status().moving);
  ASSERT_EQ(regs.read_holding(0, hold), 0);
  EXPECT_EQ(reg::get_int32(hold, reg::holding::kTargetRoll), 10000);
  EXPECT_EQ(hold[reg::holding::kCommand], static_cast<std::uint16_t>(reg::Command::kMove));
}

TEST(TableRegisterFile, CommandsRefusedInTheCurrentStateGiveServerDeviceFailure) {
  TableModel model(fast_table(/*homed=*/false));
  reg::TableRegisterFile regs(model);
  const std::array<std::uint16_t, 1> move{static_cast<std::uint16_t>(reg::Command::kMove)};
  EXPECT_EQ(regs.write(reg::holding::kCommand, move), reg::exception::kServerDeviceFailure);
  std::array<std::uint16_t, reg::input::kCount> in{};
  ASSERT_EQ(regs.read_input(0, in), 0);
  EXPECT_EQ(in[reg::input::kRejectReason], static_cast<std::uint16_t>(TableCommandResult::kNotHomed));
  EXPECT_EQ(regs.read_input(reg::input::kCount - 1, std::span(in).first(2)), reg::exception::kIllegalDataAddress);
}

// ---------------------------------------------------------------- over Modbus TCP

TEST(TableOverModbusTcp, ServerBindsToLoopbackByDefault) {
  EXPECT_EQ(TableServerConfig{}.tcp_address, "127.0.0.1");
  EXPECT_EQ(TableServerConfig{}.tcp_port, reg::kDefaultTcpPort);
}

TEST(TableOverModbusTcp, HomesThenMovesAndArrivesAtTheTarget) {
  TableServer server(tcp_server_config(/*homed=*/false));
  server.start();
  TableController table(controller_for_tcp(server.tcp_port()));
  ASSERT_TRUE(table.connect().ok());
  ASSERT_TRUE(table.limits().has_value());
  EXPECT_NEAR(table.limits()->roll.max_rad, 100.0 * kDegToRad, 1e-9);

  TableResult r = table.move_to({0.1, 0.1});
  EXPECT_EQ(r.error, TableError::kRefused);
  EXPECT_NE(r.message.find("not homed"), std::string::npos) << r.message;

  ASSERT_TRUE(table.home().ok());
  ASSERT_TRUE(table.wait_in_position(3s).ok());
  TableStatus s;
  ASSERT_TRUE(table.poll_status(s).ok());
  EXPECT_TRUE(s.homed);

  const TableAngles target{12.345 * kDegToRad, -23.456 * kDegToRad};
  r = table.move_and_wait(target, 3s);
  ASSERT_TRUE(r.ok()) << r.message;
  ASSERT_TRUE(table.poll_status(s).ok());
  EXPECT_TRUE(s.in_position);
  EXPECT_FALSE(s.moving);
  const double tol = position_tolerance(fast_table());
  EXPECT_NEAR(s.actual.roll_rad, target.roll_rad, tol);
  EXPECT_NEAR(s.actual.pitch_rad, target.pitch_rad, tol);
  // The wire agrees with the model's own state.
  EXPECT_NEAR(server.status().actual.pitch_rad, s.actual.pitch_rad, tol);
}

TEST(TableOverModbusTcp, LimitsAreRefusedBeforeSendingAndByTheServer) {
  TableServer server(tcp_server_config());
  server.start();
  TableController table(controller_for_tcp(server.tcp_port()));
  ASSERT_TRUE(table.connect().ok());
  const auto sent_before = table.link().counters().requests;
  TableResult r = table.move_to({120.0 * kDegToRad, 0.0});
  EXPECT_EQ(r.error, TableError::kOutOfLimits);
  EXPECT_NE(r.message.find("roll target 120.000°"), std::string::npos) << r.message;
  EXPECT_NE(r.message.find("[-100.000°, 100.000°]"), std::string::npos) << r.message;
  r = table.move_to({0.0, 0.0}, 500.0 * kDegToRad);
  EXPECT_EQ(r.error, TableError::kBadSpeed);
  EXPECT_EQ(table.link().counters().requests, sent_before);  // nothing went out

  // A master that skips the check gets exception 0x03 from the server.
  daq::ModbusClient raw(controller_for_tcp(server.tcp_port()).link);
  ASSERT_TRUE(raw.open().ok());
  ASSERT_TRUE(raw.start().ok());
  std::array<std::uint16_t, reg::holding::kCount> block{};
  reg::encode_move({0.0, 190.0 * kDegToRad}, 10.0 * kDegToRad, block);
  EXPECT_EQ(raw.write_registers(0, block, kRequestTimeout), daq::IoStatus::kError);
  EXPECT_EQ(raw.last_exception(), reg::exception::kIllegalDataValue);
  EXPECT_FALSE(server.status().moving);
}

TEST(TableOverModbusTcp, EmergencyStopHaltsMotionAndRefusesMovesUntilReset) {
  TableServer server(tcp_server_config());
  server.start();
  TableController table(controller_for_tcp(server.tcp_port()));
  ASSERT_TRUE(table.connect().ok());
  ASSERT_TRUE(table.move_to({80.0 * kDegToRad, 0.0}, 40.0 * kDegToRad).ok());
  std::this_thread::sleep_for(300ms);
  ASSERT_TRUE(table.emergency_stop().ok());
  TableStatus s1;
  ASSERT_TRUE(table.poll_status(s1).ok());
  EXPECT_TRUE(s1.estop);
  EXPECT_FALSE(s1.moving);
  EXPECT_GT(s1.actual.roll_rad, 2.0 * kDegToRad);   // it was moving
  EXPECT_LT(s1.actual.roll_rad, 70.0 * kDegToRad);  // and did not get there
  std::this_thread::sleep_for(200ms);
  TableStatus s2;
  ASSERT_TRUE(table.poll_status(s2).ok());
  EXPECT_EQ(s2.actual.roll_rad, s1.actual.roll_rad);  // frozen

  TableResult r = table.move_to({0.0, 0.0});
  EXPECT_EQ(r.error, TableError::kEStop);
  EXPECT_NE(r.message.find("emergency stop"), std::string::npos) << r.message;
  EXPECT_EQ(table.wait_in_position(1s).error, TableError::kEStop);

  ASSERT_TRUE(table.reset_faults().ok());
  r = table.move_and_wait({0.0, 5.0 * kDegToRad}, 3s);
  EXPECT_TRUE(r.ok()) << r.message;
}

TEST(TableOverModbusTcp, StopMakesTheWaitEndAsInterrupted) {
  TableServer server(tcp_server_config());
  server.start();
  TableController table(controller_for_tcp(server.tcp_port()));
  ASSERT_TRUE(table.connect().ok());
  ASSERT_TRUE(table.move_to({0.0, 90.0 * kDegToRad}, 30.0 * kDegToRad).ok());
  std::this_thread::sleep_for(100ms);
  ASSERT_TRUE(table.stop().ok());
  const auto t0 = Clock::now();
  const TableResult r = table.wait_in_position(3s);
  EXPECT_EQ(r.error, TableError::kInterrupted) << r.message;
  EXPECT_LT(ms_since(t0), 1000.0);  // not the full 3 s
}

TEST(TableOverModbusTcp, StallDuringAMoveIsReportedAsAFault) {
  TableServer server(tcp_server_config());
  server.start();
  server.with_model([](TableModel& m) { m.set_axis_jammed(TableAxis::kRoll, true); });
  TableController table(controller_for_tcp(server.tcp_port()));
  ASSERT_TRUE(table.connect().ok());
  ASSERT_TRUE(table.move_to({30.0 * kDegToRad, 0.0}).ok());
  const TableResult r = table.wait_in_position(3s);
  EXPECT_EQ(r.error, TableError::kFault);
  EXPECT_NE(r.message.find("stall on the roll axis"), std::string::npos) << r.message;
  EXPECT_NE(r.message.find("home the table"), std::string::npos) << r.message;
}

TEST(TableOverModbusTcp, OtherUnitIdsGetGatewayTargetFailedAndUnitFFIsTheTable) {
  TableServer server(tcp_server_config());
  server.start();
  daq::ModbusConfig c = controller_for_tcp(server.tcp_port()).link;
  c.unit_id = 9;
  daq::ModbusClient raw(c);
  ASSERT_TRUE(raw.open().ok());
  ASSERT_TRUE(raw.start().ok());
  std::array<std::uint16_t, 1> r{};
  // Answered, not timed out: the exception code can only come from a reply, and the client
  // counts a reply, not a timeout. The timeout is generous so that a loaded machine cannot turn
  // a slow answer into a timeout; how fast the answer comes is not what this test is about.
  EXPECT_EQ(raw.read_input_registers(0, r, 5s), daq::IoStatus::kError);
  EXPECT_EQ(raw.last_exception(), reg::exception::kGatewayTargetFailed);
  EXPECT_EQ(raw.counters().exceptions, 1U);
  EXPECT_EQ(raw.counters().timeouts, 0U);

  c.unit_id = 0xFF;  // Modbus TCP's "the device behind this socket"
  daq::ModbusClient direct(c);
  ASSERT_TRUE(direct.open().ok());
  ASSERT_TRUE(direct.start().ok());
  ASSERT_EQ(direct.read_input_registers(reg::input::kMapVersion, r, kRequestTimeout), daq::IoStatus::kOk);
  EXPECT_EQ(r[0], reg::kMapVersion);
}

TEST(TableOverModbusTcp, ServerStopsPromptlyWithClientsConnected) {
  TableServer server(tcp_server_config());
  server.start();
  TableController a(controller_for_tcp(server.tcp_port()));
  TableController b(controller_for_tcp(server.tcp_port()));
  ASSERT_TRUE(a.connect().ok());
  ASSERT_TRUE(b.connect().ok());
  const auto t0 = Clock::now();
  server.stop();
  EXPECT_LT(ms_since(t0), 500.0);  // one tick (10 ms) in practice; generous for loaded machines
  EXPECT_FALSE(server.running());
  TableStatus s;
  EXPECT_EQ(a.poll_status(s).error, TableError::kLink);
}

TEST(TableOverModbusTcp, FrozenServerTimesOutWithoutHangingAndRecoversWhenItResumes) {
  ChildServer child;
  ASSERT_NE(child.port(), 0);
  TableController table(controller_for_tcp(child.port()));
  ASSERT_TRUE(table.connect().ok());
  child.freeze();
  TableStatus s;
  const auto t0 = Clock::now();
  const TableResult r = table.poll_status(s);
  const double waited = ms_since(t0);
  child.thaw();
  EXPECT_EQ(r.error, TableError::kTimeout);
  EXPECT_NE(r.message.find("127.0.0.1:" + std::to_string(child.port())), std::string::npos) << r.message;
  EXPECT_LT(waited, 5.0 * kRequestTimeout.count());
  std::this_thread::sleep_for(300ms);  // the late reply arrives meanwhile and must be discarded
  ASSERT_TRUE(table.poll_status(s).ok());
  ASSERT_TRUE(table.move_and_wait({3.0 * kDegToRad, 4.0 * kDegToRad}, 3s).ok());
  ASSERT_TRUE(table.poll_status(s).ok());
  EXPECT_NEAR(s.actual.pitch_rad, 4.0 * kDegToRad, position_tolerance(fast_table()));
}

TEST(TableOverModbusTcp, KilledServerGivesAClearErrorInTimeThenReconnectsAfterRestart) {
  auto child = std::make_unique<ChildServer>();
  const std::uint16_t port = child->port();
  ASSERT_NE(port, 0);
  TableController table(controller_for_tcp(port));
  ASSERT_TRUE(table.connect().ok());
  ASSERT_TRUE(table.move_to({60.0 * kDegToRad, 0.0}, 30.0 * kDegToRad).ok());
  std::this_thread::sleep_for(100ms);
  child->kill_now();  // kill -9 mid-move

  TableStatus s;
  const auto t0 = Clock::now();
  const TableResult r = table.wait_in_position(10s);
  EXPECT_EQ(r.error, TableError::kLink);
  EXPECT_LT(ms_since(t0), 5.0 * kRequestTimeout.count());
  EXPECT_NE(r.message.find("127.0.0.1:" + std::to_string(port)), std::string::npos) << r.message;
  EXPECT_NE(r.message.find("check that the server runs"), std::string::npos) << r.message;

  // Restart on the same port (in-process this time): polling reconnects by itself.
  TableServerConfig c = tcp_server_config();
  c.tcp_port = port;
  TableServer restarted(c);
  restarted.start();
  TableResult p = table.poll_status(s);
  const auto t1 = Clock::now();
  while (!p.ok() && ms_since(t1) < 3000.0) p = table.poll_status(s);
  ASSERT_TRUE(p.ok()) << p.message;
  EXPECT_GE(table.link().counters().reconnects, 1U);
  EXPECT_LE(table.link().counters().reconnect_attempts, 10U);
  EXPECT_TRUE(table.move_and_wait({1.0 * kDegToRad, 0.0}, 3s).ok());
}

// ---------------------------------------------------------------- Modbus TCP framing (raw frames)
// Requests are framed by the MBAP length field, never by the function code: whatever a request
// holds, the server reads exactly its MBAP length, answers as the register map page says, and the
// connection stays in step for the next request.

TEST(TableModbusTcpFraming, DiagnosticsWithDataGetIllegalFunctionAndTheConnectionGoesOn) {
  TableServer server(tcp_server_config());
  server.start();
  RawTcpMaster m(server.tcp_port());
  ASSERT_TRUE(m.ok());
  // 0x08 sub-function 0x0000 (return query data) with two data bytes.
  expect_answer_then_next(m, RawTcpMaster::frame(0x0101, {0x08, 0x00, 0x00, 0x12, 0x34}), 0x0101,
                          exception_pdu(0x08, reg::exception::kIllegalFunction));
}

TEST(TableModbusTcpFraming, ReadDeviceIdentificationGetsIllegalFunctionAndTheConnectionGoesOn) {
  TableServer server(tcp_server_config());
  server.start();
  RawTcpMaster m(server.tcp_port());
  ASSERT_TRUE(m.ok());
  // 0x2B / MEI 0x0E, read device id code 1 (basic), object 0.
  expect_answer_then_next(m, RawTcpMaster::frame(0x0202, {0x2B, 0x0E, 0x01, 0x00}), 0x0202,
                          exception_pdu(0x2B, reg::exception::kIllegalFunction));
}

TEST(TableModbusTcpFraming, TrailingBytesInsideTheMbapLengthGetIllegalDataValue) {
  TableServer server(tcp_server_config());
  server.start();
  RawTcpMaster m(server.tcp_port());
  ASSERT_TRUE(m.ok());
  // A valid read with three more bytes that its MBAP length counts: not a read request's format.
  expect_answer_then_next(m, RawTcpMaster::frame(0x0303, cat(kReadMapVersion, {0xDE, 0xAD, 0xBE})), 0x0303,
                          exception_pdu(0x04, reg::exception::kIllegalDataValue));
  // The same for a write of one register (0x06), which must not be applied.
  expect_answer_then_next(m, RawTcpMaster::frame(0x0310, {0x06, 0x00, 0x05, 0x00, 0x01, 0x00}), 0x0310,
                          exception_pdu(0x06, reg::exception::kIllegalDataValue));
  // And bytes missing: a read whose quantity is cut off.
  expect_answer_then_next(m, RawTcpMaster::frame(0x0320, {0x04, 0x00, 0x00, 0x00}), 0x0320,
                          exception_pdu(0x04, reg::exception::kIllegalDataValue));
  EXPECT_FALSE(server.status().moving);
}

TEST(TableModbusTcpFraming, WriteMultipleWhoseByteCountDisagreesWithTheDataGetsIllegalDataValue) {
  TableServer server(tcp_server_config());
  server.start();
  RawTcpMaster m(server.tcp_port());
  ASSERT_TRUE(m.ok());
  // SPEED and COMMAND (2 registers): byte count 4, but only 2 data bytes present.
  expect_answer_then_next(m, RawTcpMaster::frame(0x0404, {0x10, 0x00, 0x04, 0x00, 0x02, 0x04, 0x00, 0x64}), 0x0404,
                          exception_pdu(0x10, reg::exception::kIllegalDataValue));
  // Byte count 2, but 4 data bytes present (a MOVE command among them: it must not run).
  expect_answer_then_next(m,
                          RawTcpMaster::frame(0x0410, {0x10, 0x00, 0x04, 0x00, 0x02, 0x02, 0x00, 0x64, 0x00, 0x01}),
                          0x0410, exception_pdu(0x10, reg::exception::kIllegalDataValue));
  EXPECT_FALSE(server.status().moving);
  // The correct request is applied (the first request on this connection that is).
  expect_answer_then_next(m,
                          RawTcpMaster::frame(0x0420, {0x10, 0x00, 0x04, 0x00, 0x02, 0x04, 0x00, 0x64, 0x00, 0x00}),
                          0x0420, {0x10, 0x00, 0x04, 0x00, 0x02});
}

TEST(TableModbusTcpFraming, AFullWriteOf124RegistersGetsIllegalDataValue) {
  TableServer server(tcp_server_config());
  server.start();
  RawTcpMaster m(server.tcp_port());
  ASSERT_TRUE(m.ok());
  // 124 registers (one above Modbus's 123): 6 + 248 = 254 PDU bytes, MBAP length 255, an ADU of
  // 261 bytes, one more than Modbus TCP allows. Still framed by its length and refused.
  std::vector<std::uint8_t> pdu{0x10, 0x00, 0x00, 0x00, 124, 248};
  pdu.resize(pdu.size() + 248, 0x00);
  expect_answer_then_next(m, RawTcpMaster::frame(0x0505, pdu), 0x0505,
                          exception_pdu(0x10, reg::exception::kIllegalDataValue));
  // Longer still (a 600-byte frame), and an unsupported function that long: read to their end.
  std::vector<std::uint8_t> big{0x03, 0x00, 0x00, 0x00, 0x01};
  big.resize(600, 0xA5);
  expect_answer_then_next(m, RawTcpMaster::frame(0x0510, big), 0x0510,
                          exception_pdu(0x03, reg::exception::kIllegalDataValue));
  big[0] = 0x17;  // read/write multiple registers: not served
  expect_answer_then_next(m, RawTcpMaster::frame(0x0520, big), 0x0520,
                          exception_pdu(0x17, reg::exception::kIllegalFunction));
  EXPECT_FALSE(server.status().moving);
}

TEST(TableModbusTcpFraming, RequestsArriveSplitOrBackToBackAndAreAnsweredInOrder) {
  TableServerConfig c = tcp_server_config();
  c.byte_timeout = 2000ms;  // the pause between the two halves below is far shorter, even on a loaded machine
  TableServer server(c);
  server.start();
  RawTcpMaster m(server.tcp_port());
  ASSERT_TRUE(m.ok());
  // Three requests in one segment: a bad one between two good ones.
  ASSERT_TRUE(m.send_bytes(cat(cat(RawTcpMaster::frame(0x0601, kReadMapVersion),
                                   RawTcpMaster::frame(0x0602, {0x08, 0x00, 0x00, 0xAA, 0x55})),
                               RawTcpMaster::frame(0x0603, kReadMapVersion))));
  const std::vector<std::vector<std::uint8_t>> expected{kMapVersionReply, exception_pdu(0x08, 1), kMapVersionReply};
  for (std::uint16_t i = 0; i < 3; ++i) {
    const std::optional<RawTcpMaster::Reply> r = m.reply();
    ASSERT_TRUE(r.has_value()) << "reply " << i;
    EXPECT_EQ(r->tid, 0x0601 + i);
    EXPECT_EQ(r->pdu, expected[i]);
  }
  // One request cut in the middle of its MBAP header, sent as two writes.
  const std::vector<std::uint8_t> f = RawTcpMaster::frame(0x0604, kReadMapVersion);
  ASSERT_TRUE(m.send_bytes({f.begin(), f.begin() + 4}));
  std::this_thread::sleep_for(20ms);
  ASSERT_TRUE(m.send_bytes({f.begin() + 4, f.end()}));
  const std::optional<RawTcpMaster::Reply> r = m.reply();
  ASSERT_TRUE(r.has_value());
  EXPECT_EQ(r->tid, 0x0604);
  EXPECT_EQ(r->pdu, kMapVersionReply);
}

TEST(TableModbusTcpFraming, AnMbapHeaderThatCannotBeFramedClosesTheConnection) {
  TableServer server(tcp_server_config());
  server.start();
  // Length 1 holds a unit id but no function code: nothing can be answered.
  RawTcpMaster a(server.tcp_port());
  ASSERT_TRUE(a.ok());
  ASSERT_TRUE(a.send_bytes(RawTcpMaster::frame(0x0701, {}, 1)));
  EXPECT_TRUE(a.closed_by_server());
  // Length 0, with a read behind it.
  RawTcpMaster b(server.tcp_port());
  ASSERT_TRUE(b.ok());
  ASSERT_TRUE(b.send_bytes(RawTcpMaster::frame(0x0702, kReadMapVersion, 0)));
  EXPECT_TRUE(b.closed_by_server());
  // A protocol id other than 0 is not Modbus.
  RawTcpMaster c(server.tcp_port());
  ASSERT_TRUE(c.ok());
  std::vector<std::uint8_t> f = RawTcpMaster::frame(0x0703, kReadMapVersion);
  f[3] = 0x01;
  ASSERT_TRUE(c.send_bytes(f));
  EXPECT_TRUE(c.closed_by_server());
  // Other connections are not affected.
  RawTcpMaster d(server.tcp_port());
  ASSERT_TRUE(d.ok());
  expect_next_request_answered(d, 0x0704);
}

TEST(TableModbusTcpFraming, ARequestLeftUnfinishedClosesTheConnectionAfterTheByteTimeout) {
  TableServerConfig c = tcp_server_config();
  c.byte_timeout = 100ms;
  TableServer server(c);
  server.start();
  RawTcpMaster m(server.tcp_port());
  ASSERT_TRUE(m.ok());
  const std::vector<std::uint8_t> f = RawTcpMaster::frame(0x0801, kReadMapVersion);
  ASSERT_TRUE(m.send_bytes({f.begin(), f.end() - 2}));  // the quantity's two bytes never come
  const auto t0 = Clock::now();
  EXPECT_TRUE(m.closed_by_server(5s));
  EXPECT_GE(ms_since(t0), 90.0);  // not before the byte timeout (a tick of slack for clock reads)
}

// ---------------------------------------------------------------- over Modbus RTU

TEST(TableOverModbusRtu, HomesMovesAndStopsOverAPtyPair) {
  PtyCable cable;
  ASSERT_TRUE(cable.ok());
  TableServerConfig sc;
  sc.tcp_address.clear();  // RTU only
  sc.rtu = TableServerRtu{cable.end_b()};
  sc.model = fast_table(/*homed=*/false);
  TableServer server(sc);
  server.start();

  TableControllerConfig cc = controller_for_tcp(0);
  cc.link.endpoint = daq::ModbusRtuEndpoint{cable.end_a()};
  TableController table(cc);
  const TableResult c = table.connect();
  ASSERT_TRUE(c.ok()) << c.message;
  EXPECT_EQ(table.move_to({0.0, 200.0 * kDegToRad}).error, TableError::kOutOfLimits);
  ASSERT_TRUE(table.home().ok());
  ASSERT_TRUE(table.wait_in_position(3s).ok());
  const TableAngles target{-20.0 * kDegToRad, 60.0 * kDegToRad};
  const TableResult r = table.move_and_wait(target, 5s);
  ASSERT_TRUE(r.ok()) << r.message;
  TableStatus s;
  ASSERT_TRUE(table.poll_status(s).ok());
  const double tol = position_tolerance(fast_table());
  EXPECT_NEAR(s.actual.roll_rad, target.roll_rad, tol);
  EXPECT_NEAR(s.actual.pitch_rad, target.pitch_rad, tol);

  ASSERT_TRUE(table.emergency_stop().ok());
  EXPECT_EQ(table.move_to({0.0, 0.0}).error, TableError::kEStop);
  ASSERT_TRUE(table.reset_faults().ok());
  EXPECT_TRUE(table.move_and_wait({0.0, 0.0}, 5s).ok());
}

}  // namespace
}  // namespace redlab::rig
