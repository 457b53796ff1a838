// ModbusClient against a minimal libmodbus server run in the test (the libmodbus
// unit-test-server pattern), over loopback TCP and over RTU on a pty pair.
#include <gtest/gtest.h>

#include <fcntl.h>
#include <linux/sockios.h>
#include <modbus/modbus.h>
#include <netinet/in.h>
#include <poll.h>
#include <pty.h>
#include <sys/ioctl.h>
#include <sys/socket.h>
#include <termios.h>
#include <unistd.h>

#include <array>
#include <atomic>
#include <chrono>
#include <cstdint>
#include <ostream>
#include <string>
#include <string_view>
#include <thread>
#include <vector>

#include "redlab/daq/modbus_client.hpp"

namespace redlab::daq {

// Readable gtest output for statuses ("timeout" rather than a byte dump).
void PrintTo(IoStatus s, std::ostream* os) { *os << to_string(s); }

namespace {

using namespace std::chrono_literals;
using Clock = std::chrono::steady_clock;

constexpr int kUnit = 7;
constexpr int kRegisters = 32;

/// Register i holds 1000 + i, so a reply from the wrong address is recognisable.
void fill_pattern(modbus_mapping_t* m) {
  for (int i = 0; i < kRegisters; ++i) m->tab_registers[i] = static_cast<std::uint16_t>(1000 + i);
}

/// A libmodbus server thread on loopback TCP or on a serial path. `delay_next_reply_ms` makes
/// it sleep before answering the next request only (then resets to 0). `replies` counts the
/// replies sent; over TCP it counts one only once the client's stack has acknowledged every
/// byte of it, so the reply is then waiting in the client's socket (tests wait on this event
/// rather than sleeping for "long enough").
class TestServer {
 public:
  /// TCP on 127.0.0.1:`port` (0 = any free port).
  static std::unique_ptr<TestServer> tcp(std::uint16_t port = 0) {
    auto s = std::unique_ptr<TestServer>(new TestServer());
    s->ctx_ = modbus_new_tcp("127.0.0.1", port);
    s->listen_fd_ = modbus_tcp_listen(s->ctx_, 1);
    if (s->listen_fd_ < 0) return nullptr;
    sockaddr_in addr{};
    socklen_t len = sizeof addr;
    getsockname(s->listen_fd_, reinterpret_cast<sockaddr*>(&addr), &len);
    s->port_ = ntohs(addr.sin_port);
    s->start();
    return s;
  }
  static std::unique_ptr<TestServer> rtu(const std::string& path) {
    auto s = std::unique_ptr<TestServer>(new TestServer());
    s->ctx_ = modbus_new_rtu(path.c_str(), 115200, 'N', 8, 1);
    modbus_set_slave(s->ctx_, kUnit);
    if (modbus_connect(s->ctx_) != 0) return nullptr;
    s->serial_ = true;
    s->start();
    return s;
  }
  ~TestServer() { stop(); }

  std::uint16_t port() const { return port_; }
  std::atomic<int> delay_next_reply_ms{0};
  std::atomic<int> requests{0};
  std::atomic<int> replies{0};

  /// Closes every socket: to the client the server has vanished.
  void stop() {
    if (!thread_.joinable()) return;
    stop_ = true;
    thread_.join();
    if (client_fd_ >= 0) close(client_fd_);
    if (listen_fd_ >= 0) close(listen_fd_);
    if (serial_) modbus_close(ctx_);
    modbus_free(ctx_);
    modbus_mapping_free(mapping_);
  }

 private:
  TestServer() : mapping_(modbus_mapping_new(0, 0, kRegisters, kRegisters)) { fill_pattern(mapping_); }

  void start() {
    modbus_set_indication_timeout(ctx_, 0, 100'000);
    thread_ = std::thread([this] { loop(); });
  }

  void loop() {
    std::uint8_t req[MODBUS_MAX_ADU_LENGTH];
    while (!stop_) {
      int fd = serial_ ? modbus_get_socket(ctx_) : (client_fd_ >= 0 ? client_fd_ : listen_fd_);
      pollfd p{fd, POLLIN, 0};
      if (poll(&p, 1, 10) <= 0) continue;
      if (!serial_ && client_fd_ < 0) {
        client_fd_ = accept(listen_fd_, nullptr, nullptr);
        continue;
      }
      if (!serial_) modbus_set_socket(ctx_, client_fd_);
      const int rc = modbus_receive(ctx_, req);
      if (rc > 0) {
        ++requests;
        if (const int d = delay_next_reply_ms.exchange(0); d > 0) {
          std::this_thread::sleep_for(std::chrono::milliseconds(d));
        }
        modbus_reply(ctx_, req, rc, mapping_);
        if (!serial_) wait_until_acknowledged();
        ++replies;
      } else if (rc < 0 && !serial_) {
        close(client_fd_);
        client_fd_ = -1;
      }
    }
  }

  /// SIOCOUTQ is what the peer has not acknowledged yet; 0 means the reply sits in its
  /// receive queue. Bounded so that a vanished client cannot hang the server thread.
  void wait_until_acknowledged() const {
    const auto deadline = Clock::now() + 5s;
    int unacked = 0;
    while (Clock::now() < deadline && ::ioctl(client_fd_, SIOCOUTQ, &unacked) == 0 && unacked > 0) {
      std::this_thread::sleep_for(1ms);
    }
  }

  modbus_t* ctx_{nullptr};
  modbus_mapping_t* mapping_;
  int listen_fd_{-1};
  int client_fd_{-1};
  bool serial_{false};
  std::uint16_t port_{0};
  std::atomic<bool> stop_{false};
  std::thread thread_;
};

/// Two pty pairs joined master-to-master by a relay thread: a null-modem cable whose two ends
/// are the slave paths end_a() and end_b().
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
    relay_ = std::thread([this] { relay(); });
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
  /// Bytes waiting in end A's input queue (FIONREAD on the cable's own slave descriptor, which
  /// shares the tty's queue with whoever opened end_a()); -1 if the ioctl fails.
  int queued_at_a() const {
    int n = 0;
    return ::ioctl(ends_[0].slave, FIONREAD, &n) == 0 ? n : -1;
  }

 private:
  struct End {
    int master{-1};
    int slave{-1};
    std::string path;
  };
  void relay() {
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
  }
  std::array<End, 2> ends_;
  std::atomic<bool> stop_{false};
  std::thread relay_;
};

ModbusConfig tcp_config(std::uint16_t port) {
  ModbusConfig c;
  c.endpoint = ModbusTcpEndpoint{"127.0.0.1", port};
  c.unit_id = kUnit;
  c.byte_timeout = 20ms;
  c.connect_timeout = 500ms;
  c.reconnect = {20ms, 160ms};
  return c;
}

ModbusConfig rtu_config(const std::string& path) {
  ModbusConfig c;
  c.endpoint = ModbusRtuEndpoint{path};
  c.unit_id = kUnit;
  c.byte_timeout = 20ms;
  return c;
}

/// A port nobody listens on: bind an ephemeral one and release it.
std::uint16_t unused_port() {
  auto s = TestServer::tcp();
  const std::uint16_t p = s->port();
  s->stop();
  return p;
}

double ms_since(Clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
}

/// Polls `done` every millisecond until it holds or `limit` passes; returns its last value.
/// The limit only bounds a hang: a loaded machine may take long, the test waits for the event.
template <class Condition>
bool wait_for(Condition done, std::chrono::milliseconds limit = 10s) {
  const auto deadline = Clock::now() + limit;
  while (!done()) {
    if (Clock::now() >= deadline) return done();
    std::this_thread::sleep_for(1ms);
  }
  return true;
}

/// Upper bound on how long a call that should return may take on a loaded, shared machine:
/// far above any timeout used here, so exceeding it means a hang, not a slow scheduler.
constexpr double kHangMs = 5'000.0;
/// Timeout of a call that must be answered: the server answers at once, but a loaded machine may
/// schedule its thread late; the tests are about what the answer is, not how fast it comes.
constexpr auto kReplyWithin = 5s;

TEST(ModbusClient, ReadsAndWritesRegistersOverLoopbackTcp) {
  auto server = TestServer::tcp();
  ASSERT_NE(server, nullptr);
  ModbusClient client(tcp_config(server->port()));
  ASSERT_TRUE(client.open().ok()) << client.last_error().message;
  ASSERT_TRUE(client.start().ok());
  std::array<std::uint16_t, 4> regs{};
  ASSERT_EQ(client.read_holding_registers(3, regs, kReplyWithin), IoStatus::kOk) << client.last_error().message;
  EXPECT_EQ(regs, (std::array<std::uint16_t, 4>{1003, 1004, 1005, 1006}));
  const std::array<std::uint16_t, 2> values{42, 43};
  ASSERT_EQ(client.write_registers(10, values, kReplyWithin), IoStatus::kOk);
  ASSERT_EQ(client.write_register(12, 44, kReplyWithin), IoStatus::kOk);
  std::array<std::uint16_t, 3> back{};
  ASSERT_EQ(client.read_holding_registers(10, back, kReplyWithin), IoStatus::kOk);
  EXPECT_EQ(back, (std::array<std::uint16_t, 3>{42, 43, 44}));
  EXPECT_EQ(client.counters().requests, 4U);
  EXPECT_EQ(client.counters().replies, 4U);
}

TEST(ModbusClient, OpenFailsNamingTheEndpointWhenNobodyListens) {
  const std::uint16_t port = unused_port();
  ModbusClient client(tcp_config(port));
  const auto t0 = Clock::now();
  const Error e = client.open();
  EXPECT_LT(ms_since(t0), 5 * 500.0);  // bounded by connect_timeout (refused at once on loopback)
  EXPECT_EQ(e.code, TransportError::kNoSuchDevice);
  EXPECT_NE(e.message.find("127.0.0.1:" + std::to_string(port)), std::string::npos) << e.message;
  EXPECT_NE(e.message.find("Is the Modbus server running"), std::string::npos) << e.message;
  EXPECT_EQ(client.state(), TransportState::kClosed);
}

TEST(ModbusClient, ExceptionReplyIsAnErrorCarryingTheExceptionCode) {
  auto server = TestServer::tcp();
  ASSERT_NE(server, nullptr);
  ModbusClient client(tcp_config(server->port()));
  ASSERT_TRUE(client.open().ok());
  ASSERT_TRUE(client.start().ok());
  std::array<std::uint16_t, 4> regs{};
  EXPECT_EQ(client.read_holding_registers(kRegisters - 2, regs, kReplyWithin), IoStatus::kError);
  EXPECT_EQ(client.last_exception(), MODBUS_EXCEPTION_ILLEGAL_DATA_ADDRESS);
  EXPECT_EQ(modbus_error(client.last_error()), ModbusError::kIllegalDataAddress);
  EXPECT_NE(client.last_error().message.find("illegal data address"), std::string::npos);
  EXPECT_EQ(client.counters().exceptions, 1U);
  // The link is fine afterwards.
  EXPECT_EQ(client.read_holding_registers(0, regs, kReplyWithin), IoStatus::kOk);
  EXPECT_EQ(client.last_exception(), 0);
}

TEST(ModbusClient, InvalidRegisterCountIsRefusedWithoutSending) {
  auto server = TestServer::tcp();
  ASSERT_NE(server, nullptr);
  ModbusClient client(tcp_config(server->port()));
  ASSERT_TRUE(client.open().ok());
  ASSERT_TRUE(client.start().ok());
  std::vector<std::uint16_t> too_many(kModbusMaxReadRegisters + 1);
  EXPECT_EQ(client.read_input_registers(0, too_many, kReplyWithin), IoStatus::kError);
  EXPECT_EQ(client.last_error().code, TransportError::kInvalidArgument);
  EXPECT_EQ(client.counters().requests, 0U);
}

TEST(ModbusClient, CallFromAnotherThreadIsRefusedNamingThreads) {
  auto server = TestServer::tcp();
  ASSERT_NE(server, nullptr);
  ModbusClient client(tcp_config(server->port()));
  ASSERT_TRUE(client.open().ok());
  ASSERT_TRUE(client.start().ok());
  IoStatus other = IoStatus::kOk;
  std::thread t([&] {
    std::array<std::uint16_t, 1> r{};
    other = client.read_holding_registers(0, r, kReplyWithin);
  });
  t.join();
  EXPECT_EQ(other, IoStatus::kError);
  EXPECT_EQ(client.last_error().code, TransportError::kWrongState);
  EXPECT_NE(client.last_error().message.find("thread"), std::string::npos);
  EXPECT_EQ(server->requests.load(), 0);
}

TEST(ModbusClient, LateTcpReplyAfterATimeoutDoesNotShiftTheNextTransaction) {
  auto server = TestServer::tcp();
  ASSERT_NE(server, nullptr);
  ModbusClient client(tcp_config(server->port()));
  ASSERT_TRUE(client.open().ok());
  ASSERT_TRUE(client.start().ok());
  server->delay_next_reply_ms = 300;
  std::array<std::uint16_t, 2> regs{};
  const auto t0 = Clock::now();
  EXPECT_EQ(client.read_holding_registers(0, regs, 100ms), IoStatus::kTimeout);
  const double waited = ms_since(t0);
  EXPECT_GE(waited, 90.0);  // it waited its timeout (poll may round, 10 % margin)
  EXPECT_LT(waited, kHangMs);
  EXPECT_NE(client.last_error().message.find("no reply within"), std::string::npos);
  // The late reply to address 0 is acknowledged by our stack, so it is in our socket now.
  ASSERT_TRUE(wait_for([&] { return server->replies.load() >= 1; })) << "the server never replied";
  ASSERT_EQ(client.read_holding_registers(20, regs, kReplyWithin), IoStatus::kOk) << client.last_error().message;
  EXPECT_EQ(regs, (std::array<std::uint16_t, 2>{1020, 1021}));
  EXPECT_EQ(client.counters().timeouts, 1U);
  EXPECT_EQ(client.counters().flushes, 1U);
}

TEST(ModbusClient, VanishedServerGivesDisconnectedNamingTheEndpointWithinTheTimeout) {
  auto server = TestServer::tcp();
  ASSERT_NE(server, nullptr);
  const std::uint16_t port = server->port();
  ModbusClient client(tcp_config(port));
  ASSERT_TRUE(client.open().ok());
  ASSERT_TRUE(client.start().ok());
  std::array<std::uint16_t, 1> r{};
  ASSERT_EQ(client.read_holding_registers(0, r, kReplyWithin), IoStatus::kOk);
  server->stop();

  const auto t0 = Clock::now();
  EXPECT_EQ(client.read_holding_registers(0, r, 200ms), IoStatus::kDisconnected);
  EXPECT_LT(ms_since(t0), kHangMs);  // it returns; how fast depends on the scheduler
  const std::string& msg = client.last_error().message;
  EXPECT_NE(msg.find("127.0.0.1:" + std::to_string(port)), std::string::npos) << msg;
  EXPECT_NE(msg.find("check that the server runs"), std::string::npos) << msg;
  EXPECT_FALSE(client.connected());
  EXPECT_EQ(client.counters().disconnects, 1U);
}

TEST(ModbusClient, ReconnectsWithBoundedBackoffAfterTheServerRestarts) {
  auto server = TestServer::tcp();
  ASSERT_NE(server, nullptr);
  const std::uint16_t port = server->port();
  ModbusClient client(tcp_config(port));
  ASSERT_TRUE(client.open().ok());
  ASSERT_TRUE(client.start().ok());
  server->stop();

  // Hammer the client with 10 ms calls while nobody listens, until it has made kAttempts
  // reconnect attempts. Backoff 20 ms doubling to 160 ms spaces attempts 1..6 by at least
  // 20 + 40 + 80 + 160 + 160 = 460 ms however fast we call; a loaded machine only stretches
  // the gaps, so the bound is a lower one. A call makes at most one attempt: it starts before
  // the attempt and its 10 ms deadline comes before the next one is due (20 ms or more later).
  constexpr std::uint64_t kAttempts = 6;
  constexpr double kMinSpanMs = 20.0 + 40.0 + 80.0 + 160.0 + 160.0;
  std::array<std::uint16_t, 1> r{};
  int calls_between_attempts = 0;
  Clock::time_point first_attempt_call{};
  Clock::time_point last_attempt_done{};
  const auto t0 = Clock::now();
  while (client.counters().reconnect_attempts < kAttempts && ms_since(t0) < 4 * kHangMs) {
    const std::uint64_t before = client.counters().reconnect_attempts;
    const auto c0 = Clock::now();
    EXPECT_EQ(client.read_holding_registers(0, r, 10ms), IoStatus::kDisconnected);
    EXPECT_LT(ms_since(c0), kHangMs);
    const std::uint64_t after = client.counters().reconnect_attempts;
    EXPECT_LE(after - before, 1U);
    if (before == 0 && after == 1) first_attempt_call = c0;
    if (after > before) last_attempt_done = Clock::now();
    if (before >= 1 && after == before) ++calls_between_attempts;
  }
  ASSERT_EQ(client.counters().reconnect_attempts, kAttempts) << "the client stopped retrying";
  // The call interval brackets the attempts, so it is at least their spacing.
  const double span_ms = std::chrono::duration<double, std::milli>(last_attempt_done - first_attempt_call).count();
  EXPECT_GE(span_ms, kMinSpanMs);
  // Calls give up at their own deadline instead of sleeping until the next attempt is due: a
  // client that waited would make an attempt in every call, leaving none in between. Unloaded
  // there are about 40 such calls (gaps of 20-160 ms at 10 ms a call); 3 survives calls
  // stretched fivefold by the scheduler.
  EXPECT_GE(calls_between_attempts, 3);
  // The delay is capped: the last failure scheduled the next attempt at most 160 ms ahead.
  const std::string& msg = client.last_error().message;
  const std::size_t at = msg.find("next attempt in ");
  ASSERT_NE(at, std::string::npos) << msg;
  const int next_ms = std::stoi(msg.substr(at + std::string_view{"next attempt in "}.size()));
  EXPECT_GE(next_ms, 0) << msg;
  EXPECT_LE(next_ms, 160) << msg;

  auto restarted = TestServer::tcp(port);
  ASSERT_NE(restarted, nullptr) << "port " << port << " was taken meanwhile";
  const std::uint64_t attempts_before = client.counters().reconnect_attempts;
  IoStatus s = IoStatus::kDisconnected;
  const auto t1 = Clock::now();
  while (s != IoStatus::kOk && ms_since(t1) < kHangMs) s = client.read_holding_registers(5, r, 1s);
  ASSERT_EQ(s, IoStatus::kOk) << client.last_error().message;
  EXPECT_EQ(r[0], 1005);
  // The server listens once tcp() returns, so the first attempt after the restart succeeds: one
  // attempt, one reconnect. How soon it comes is the 160 ms cap checked above.
  EXPECT_EQ(client.counters().reconnect_attempts - attempts_before, 1U);
  EXPECT_EQ(client.counters().reconnects, 1U);
}

TEST(ModbusClient, ReadsAndWritesRegistersOverRtuOnAPtyPair) {
  PtyCable cable;
  ASSERT_TRUE(cable.ok());
  auto server = TestServer::rtu(cable.end_b());
  ASSERT_NE(server, nullptr);
  ModbusClient client(rtu_config(cable.end_a()));
  ASSERT_TRUE(client.open().ok()) << client.last_error().message;
  ASSERT_TRUE(client.start().ok());
  EXPECT_NE(client.device().find(cable.end_a()), std::string::npos);
  std::array<std::uint16_t, 3> regs{};
  ASSERT_EQ(client.read_holding_registers(7, regs, kReplyWithin), IoStatus::kOk) << client.last_error().message;
  EXPECT_EQ(regs, (std::array<std::uint16_t, 3>{1007, 1008, 1009}));
  ASSERT_EQ(client.write_register(1, 77, kReplyWithin), IoStatus::kOk);
  std::array<std::uint16_t, 1> one{};
  ASSERT_EQ(client.read_holding_registers(1, one, kReplyWithin), IoStatus::kOk);
  EXPECT_EQ(one[0], 77);
}

TEST(ModbusClient, LateRtuReplyAfterATimeoutIsFlushedNotTakenForTheNextReply) {
  // RTU has no transaction id: a stale reply with the same function and length would be accepted
  // as the answer to the next request unless the client flushes after the timeout.
  PtyCable cable;
  ASSERT_TRUE(cable.ok());
  auto server = TestServer::rtu(cable.end_b());
  ASSERT_NE(server, nullptr);
  ModbusClient client(rtu_config(cable.end_a()));
  ASSERT_TRUE(client.open().ok());
  ASSERT_TRUE(client.start().ok());
  server->delay_next_reply_ms = 300;
  std::array<std::uint16_t, 2> regs{};
  const auto t0 = Clock::now();
  EXPECT_EQ(client.read_holding_registers(0, regs, 100ms), IoStatus::kTimeout);
  const double waited = ms_since(t0);
  EXPECT_GE(waited, 90.0);
  EXPECT_LT(waited, kHangMs);
  // Wait until the late reply (slave, function, byte count, 2 registers, CRC: 9 bytes) sits in
  // our end's input queue: it crosses the relay thread after the server sends it.
  ASSERT_TRUE(wait_for([&] { return server->replies.load() >= 1 && cable.queued_at_a() >= 9; }))
      << "the late reply never reached the client's end (queued " << cable.queued_at_a() << ")";
  ASSERT_EQ(client.read_holding_registers(20, regs, kReplyWithin), IoStatus::kOk) << client.last_error().message;
  EXPECT_EQ(regs, (std::array<std::uint16_t, 2>{1020, 1021}));
  ASSERT_EQ(client.read_holding_registers(24, regs, kReplyWithin), IoStatus::kOk);
  EXPECT_EQ(regs, (std::array<std::uint16_t, 2>{1024, 1025}));  // and nothing shifted later
}

TEST(ModbusClient, OpenOfAMissingSerialDeviceSaysWhatToCheck) {
  ModbusClient client(rtu_config("/dev/redlab-no-such-tty"));
  const Error e = client.open();
  EXPECT_EQ(e.code, TransportError::kNoSuchDevice);
  EXPECT_NE(e.message.find("/dev/redlab-no-such-tty"), std::string::npos) << e.message;
  EXPECT_NE(e.message.find("Check the cable and the path"), std::string::npos) << e.message;
}

}  // namespace
}  // namespace redlab::daq
