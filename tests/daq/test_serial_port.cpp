// SerialPort over real pseudo-terminals: the transport opens the slave side through a symlink
// (as it would open /dev/serial/by-id/…), the test plays the device on the master side.
// Unplugging is closing the master; plugging back in is a new pty with the symlink re-pointed.

#include <fcntl.h>
#include <poll.h>
#include <pty.h>
#include <sys/ioctl.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <termios.h>
#include <unistd.h>

#include <gtest/gtest.h>

#include <array>
#include <cerrno>
#include <chrono>
#include <cstdint>
#include <cstdio>
#include <filesystem>
#include <memory>
#include <span>
#include <string>
#include <vector>

#include "redlab/daq/serial_codec.hpp"
#include "redlab/daq/serial_port.hpp"

namespace redlab::daq {
namespace {

using namespace std::chrono_literals;
using Clock = std::chrono::steady_clock;

/// One pty pair whose slave is reachable through `link`. Both ends close on destruction.
class FakeDevice {
 public:
  explicit FakeDevice(const std::filesystem::path& link) : link_(link) {
    termios raw{};
    ::cfmakeraw(&raw);
    std::array<char, 128> name{};
    if (::openpty(&master_, &slave_, name.data(), &raw, nullptr) != 0) {
      ADD_FAILURE() << "openpty failed";
      return;
    }
    slave_path_ = name.data();
    // Re-point the link atomically, as udev or socat's link= do.
    const std::filesystem::path tmp = link.string() + ".new";
    std::filesystem::remove(tmp);
    std::filesystem::create_symlink(slave_path_, tmp);
    std::filesystem::rename(tmp, link);
  }
  ~FakeDevice() {
    unplug();
    close_slave();
  }
  FakeDevice(const FakeDevice&) = delete;
  FakeDevice& operator=(const FakeDevice&) = delete;

  /// The test's own slave descriptor keeps the pty configured until the transport holds it;
  /// dropping it leaves the transport as the only slave user.
  void close_slave() {
    if (slave_ >= 0) ::close(slave_);
    slave_ = -1;
  }
  /// The link goes first, as udev removes a by-id link: left dangling, it would name /dev/pts/N,
  /// which openpty in a test running beside this one may be handed next.
  void unplug() {
    if (master_ < 0) return;
    std::error_code ec;
    if (std::filesystem::read_symlink(link_, ec) == slave_path_) std::filesystem::remove(link_, ec);
    ::close(master_);
    master_ = -1;
  }
  int slave() const { return slave_; }
  const std::string& slave_path() const { return slave_path_; }

  void send(const std::vector<std::uint8_t>& bytes) const {
    std::size_t done = 0;
    const auto deadline = Clock::now() + 5s;
    while (done < bytes.size() && Clock::now() < deadline) {
      const ssize_t n = ::write(master_, bytes.data() + done, bytes.size() - done);
      if (n > 0) {
        done += static_cast<std::size_t>(n);
      } else {
        pollfd p{master_, POLLOUT, 0};
        ::poll(&p, 1, 10);
      }
    }
    ASSERT_EQ(done, bytes.size()) << "device side could not write within 5 s";
  }

  std::vector<std::uint8_t> receive(std::size_t count) const {
    std::vector<std::uint8_t> got;
    std::array<std::uint8_t, 4096> buf{};
    const auto deadline = Clock::now() + 5s;
    while (got.size() < count && Clock::now() < deadline) {
      pollfd p{master_, POLLIN, 0};
      if (::poll(&p, 1, 50) <= 0) continue;
      const ssize_t n = ::read(master_, buf.data(), std::min(buf.size(), count - got.size()));
      if (n > 0) got.insert(got.end(), buf.begin(), buf.begin() + n);
    }
    return got;
  }

 private:
  std::filesystem::path link_;
  int master_{-1};
  int slave_{-1};
  std::string slave_path_;
};

/// A per-test directory for the device symlink.
class SerialPortTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = std::filesystem::temp_directory_path() /
           ("redlab-serial-" + std::to_string(::getpid()) + "-" +
            ::testing::UnitTest::GetInstance()->current_test_info()->name());
    std::filesystem::remove_all(dir_);
    std::filesystem::create_directories(dir_);
    link_ = dir_ / "ttyRIG";
  }
  void TearDown() override { std::filesystem::remove_all(dir_); }

  std::filesystem::path dir_;
  std::filesystem::path link_;
};

std::vector<std::uint8_t> pattern(std::size_t n, std::uint32_t seed) {
  std::vector<std::uint8_t> v(n);
  std::uint32_t x = seed;
  for (auto& b : v) {
    x = x * 1664525U + 1013904223U;  // LCG: every byte value appears, including 0x00, 0x11, 0x13
    b = static_cast<std::uint8_t>(x >> 24U);
  }
  return v;
}

/// Reads until `count` bytes arrived or 5 s passed; returns them.
std::vector<std::uint8_t> read_all(SerialPort& port, std::size_t count) {
  std::vector<std::uint8_t> got;
  std::array<std::uint8_t, 256> buf{};
  const auto deadline = Clock::now() + 5s;
  while (got.size() < count && Clock::now() < deadline) {
    const IoResult r = port.read(buf, 100ms);
    if (r.status == IoStatus::kOk) got.insert(got.end(), buf.begin(), buf.begin() + static_cast<long>(r.size));
    if (r.status == IoStatus::kError || r.status == IoStatus::kDisconnected) break;
  }
  return got;
}

TEST_F(SerialPortTest, BytesArriveIntactInBothDirectionsAtEachBaudRate) {
  for (const std::uint32_t baud : {9'600U, 115'200U, 460'800U, 921'600U}) {
    SCOPED_TRACE(baud);
    FakeDevice dev(link_);
    SerialPort port({.path = link_.string(), .baud = baud});
    ASSERT_TRUE(port.open().ok()) << port.last_error().message;
    ASSERT_TRUE(port.start().ok()) << port.last_error().message;

    // The termios settings are shared by every descriptor of the pty: check what the port set.
    termios tio{};
    ASSERT_EQ(::tcgetattr(dev.slave(), &tio), 0);
    speed_t expected{};
    switch (baud) {
      case 9'600U: expected = B9600; break;
      case 115'200U: expected = B115200; break;
      case 460'800U: expected = B460800; break;
      default: expected = B921600; break;
    }
    EXPECT_EQ(::cfgetospeed(&tio), expected);
    EXPECT_EQ(tio.c_cflag & CSIZE, static_cast<tcflag_t>(CS8));
    EXPECT_EQ(tio.c_cflag & (PARENB | CSTOPB), 0U);
    EXPECT_EQ(tio.c_lflag & (ICANON | ECHO), 0U);
    dev.close_slave();

    // 3000 bytes exceed one pty buffer chunk, so several reads must concatenate correctly.
    const auto in = pattern(3'000, baud);
    dev.send(in);
    EXPECT_EQ(read_all(port, in.size()), in);

    const auto out = pattern(2'000, baud + 1);
    const IoResult w = port.write(out, 2s);
    EXPECT_EQ(w.status, IoStatus::kOk);
    EXPECT_EQ(w.size, out.size());
    EXPECT_EQ(dev.receive(out.size()), out);
    EXPECT_EQ(port.counters().bytes_read, in.size());
    EXPECT_EQ(port.counters().bytes_written, out.size());
  }
}

TEST_F(SerialPortTest, ReadTimesOutWithinItsBoundWhenTheDeviceIsSilent) {
  FakeDevice dev(link_);
  SerialPort port({.path = link_.string()});
  ASSERT_TRUE(port.open().ok()) << port.last_error().message;
  ASSERT_TRUE(port.start().ok());
  std::array<std::uint8_t, 64> buf{};

  const auto t0 = Clock::now();
  const IoResult r = port.read(buf, 50ms);
  const auto waited = Clock::now() - t0;
  EXPECT_EQ(r.status, IoStatus::kTimeout);
  EXPECT_EQ(r.size, 0U);
  // It must have waited (poll rounds up, never down) and must not hang: the upper bound is loose
  // because this machine is shared, the point is "returns", not "returns fast".
  EXPECT_GE(waited, 50ms);
  EXPECT_LT(waited, 5s);
  EXPECT_EQ(port.counters().timeouts, 1U);

  EXPECT_EQ(port.read(buf, 0ms).status, IoStatus::kWouldBlock);
}

TEST_F(SerialPortTest, StartDiscardsInputThatQueuedWhileOpen) {
  FakeDevice dev(link_);
  SerialPort port({.path = link_.string()});
  ASSERT_TRUE(port.open().ok()) << port.last_error().message;
  dev.send({1, 2, 3});
  // Wait until the line discipline holds the three bytes: FIONREAD on the test's own slave
  // descriptor counts the tty's input queue, which the transport's descriptor shares. A fixed
  // sleep raced a loaded machine; the deadline only bounds a hang.
  int queued = 0;
  const auto deadline = Clock::now() + 5s;
  while (Clock::now() < deadline) {
    ASSERT_EQ(::ioctl(dev.slave(), FIONREAD, &queued), 0) << "FIONREAD: errno " << errno;
    if (queued >= 3) break;
    ::usleep(1'000);
  }
  ASSERT_EQ(queued, 3) << "the bytes sent before start() never reached the slave's input queue";
  ASSERT_TRUE(port.start().ok());
  dev.send({9});
  EXPECT_EQ(read_all(port, 1), std::vector<std::uint8_t>{9});
}

TEST_F(SerialPortTest, AFrameTheBoardSendsTwiceIsDecodedOnceAndCountedAsADuplicate) {
  FakeDevice dev(link_);
  SerialPort port({.path = link_.string()});
  ASSERT_TRUE(port.open().ok()) << port.last_error().message;
  ASSERT_TRUE(port.start().ok()) << port.last_error().message;
  dev.close_slave();

  // A board streaming sets 0..9 of 8 channels, 16 bit, that sends set 4 twice (firmware that
  // retransmits, an adapter that replays a USB packet) and set 7 twice with other readings.
  const auto wire_of = [](std::uint32_t seq, std::int32_t offset) {
    RawSample s;
    s.seq = seq;
    s.device_time_us = 500ULL * seq;
    s.channel_count = 8;
    for (int c = 0; c < 8; ++c) s.counts[static_cast<std::size_t>(c)] = 1000 * c - 3000 + offset;
    std::array<std::uint8_t, serial::kMaxWireFrameSize> buf{};
    const serial::EncodeResult r = serial::encode_frame(s, serial::SampleWidth::k16, buf);
    EXPECT_EQ(r.status, serial::EncodeStatus::kOk);
    return std::vector<std::uint8_t>(buf.begin(), buf.begin() + static_cast<long>(r.size));
  };
  std::vector<std::uint8_t> stream{0x00};
  for (std::uint32_t seq = 0; seq < 10; ++seq) {
    const std::vector<std::uint8_t> f = wire_of(seq, static_cast<std::int32_t>(seq));
    stream.insert(stream.end(), f.begin(), f.end());
    if (seq == 4) stream.insert(stream.end(), f.begin(), f.end());
    if (seq == 7) {
      const std::vector<std::uint8_t> other = wire_of(seq, 99);
      stream.insert(stream.end(), other.begin(), other.end());
    }
  }
  dev.send(stream);

  serial::SerialDecoder decoder;
  std::vector<std::uint32_t> seqs;
  std::array<std::uint8_t, 256> buf{};
  const auto deadline = Clock::now() + 5s;
  while (port.counters().bytes_read < stream.size() && Clock::now() < deadline) {
    const IoResult r = port.read(buf, 100ms);
    if (r.status != IoStatus::kOk) continue;
    decoder.feed(std::span<const std::uint8_t>(buf.data(), r.size), 0, [&](const RawSample& s) { seqs.push_back(s.seq); });
  }
  ASSERT_EQ(port.counters().bytes_read, stream.size());
  EXPECT_EQ(seqs, (std::vector<std::uint32_t>{0, 1, 2, 3, 4, 5, 6, 7, 7, 8, 9}));
  EXPECT_EQ(decoder.counters().duplicate_frames, 1U);
  EXPECT_EQ(decoder.counters().sequence_restarts, 1U);  // the second 7 differs: a restart, delivered
  EXPECT_EQ(decoder.counters().sequence_gaps, 0U);
  EXPECT_EQ(decoder.counters().frames_ok, 11U);
}

TEST_F(SerialPortTest, ClosingTheMasterReportsDisconnectedAndANewPtyAtTheSamePathIsReopened) {
  auto dev = std::make_unique<FakeDevice>(link_);
  constexpr auto kMin = 20ms;
  SerialPort port({.path = link_.string(), .baud = 115'200, .reopen = {kMin, 160ms}});
  ASSERT_TRUE(port.open().ok()) << port.last_error().message;
  ASSERT_TRUE(port.start().ok());
  dev->close_slave();
  dev->send({0xAA});
  ASSERT_EQ(read_all(port, 1), std::vector<std::uint8_t>{0xAA});

  dev->unplug();
  std::array<std::uint8_t, 64> buf{};
  const IoResult lost = port.read(buf, 1s);
  EXPECT_EQ(lost.status, IoStatus::kDisconnected);
  EXPECT_EQ(port.last_error().code, TransportError::kDisconnected);
  EXPECT_NE(port.last_error().message.find(link_.string()), std::string::npos) << port.last_error().message;
  EXPECT_EQ(port.counters().disconnects, 1U);
  EXPECT_FALSE(port.connected());
  dev.reset();  // the old pty is gone, and with it the link

  // Calls with timeout 0 in a tight loop must not hammer the device: the backoff allows at most
  // one attempt per kMin (plus the immediate first one).
  const auto t0 = Clock::now();
  int calls = 0;
  for (; calls < 20'000; ++calls) {
    ASSERT_EQ(port.read(buf, 0ms).status, IoStatus::kDisconnected);
  }
  const auto spent = Clock::now() - t0;
  const auto allowed = 2 + spent / kMin;
  EXPECT_LE(port.counters().reopen_attempts, static_cast<std::uint64_t>(allowed));
  EXPECT_GE(port.counters().reopen_attempts, 1U);
  EXPECT_EQ(port.last_error().code, TransportError::kNoSuchDevice) << port.last_error().message;

  // A bounded call while absent waits at most its own timeout.
  const auto t1 = Clock::now();
  EXPECT_EQ(port.read(buf, 100ms).status, IoStatus::kDisconnected);
  EXPECT_LT(Clock::now() - t1, 5s);

  // Plug a new device in at the same path: the port reopens it and data flows again.
  dev = std::make_unique<FakeDevice>(link_);
  dev->close_slave();
  const auto payload = pattern(500, 7);
  bool reconnected = false;
  const auto deadline = Clock::now() + 5s;
  while (!reconnected && Clock::now() < deadline) {
    const IoResult r = port.read(buf, 50ms);
    reconnected = port.connected();
    EXPECT_NE(r.status, IoStatus::kError) << port.last_error().message;
  }
  ASSERT_TRUE(reconnected) << port.last_error().message;
  EXPECT_EQ(port.counters().reconnects, 1U);
  dev->send(payload);
  EXPECT_EQ(read_all(port, payload.size()), payload);
}

TEST_F(SerialPortTest, SecondOpenOfTheSamePortFailsAsBusyNamingTheDevice) {
  FakeDevice dev(link_);
  SerialPort first({.path = link_.string()});
  ASSERT_TRUE(first.open().ok()) << first.last_error().message;
  SerialPort second({.path = link_.string()});
  const Error e = second.open();
  EXPECT_EQ(e.code, TransportError::kDeviceBusy);
  EXPECT_NE(e.message.find(link_.string()), std::string::npos) << e.message;
  EXPECT_EQ(second.state(), TransportState::kClosed);

  first.close();
  EXPECT_TRUE(second.open().ok()) << second.last_error().message;
}

// TIOCEXCL is a property of the terminal, not of the descriptor: on a pty it survives the
// port's close while the board keeps the master open. Root ignores it, so the check runs as an
// unprivileged user: a child process drops to uid/gid 65534 (nobody) and opens, closes and
// reopens the port. Without TIOCNXCL before close the reopen fails with EBUSY.
TEST_F(SerialPortTest, AnUnprivilegedUserCanReopenAPortItClosed) {
  FakeDevice dev(link_);
  ASSERT_EQ(::chmod(dev.slave_path().c_str(), 0666), 0);
  ASSERT_EQ(::chmod(dir_.c_str(), 0755), 0);
  const pid_t child = ::fork();
  ASSERT_GE(child, 0);
  if (child == 0) {
    if (::geteuid() == 0 && (::setgid(65534) != 0 || ::setuid(65534) != 0)) ::_exit(3);
    SerialPort port({.path = link_.string()});
    if (!port.open().ok()) ::_exit(4);
    port.close();
    ::_exit(port.open().ok() ? 0 : 5);
  }
  int status = 0;
  ASSERT_EQ(::waitpid(child, &status, 0), child);
  ASSERT_TRUE(WIFEXITED(status));
  EXPECT_EQ(WEXITSTATUS(status), 0) << "3: could not drop privileges, 4: first open failed, "
                                       "5: reopen after close failed (TIOCEXCL left set)";
}

TEST_F(SerialPortTest, UnsupportedBaudIsRejectedWithTheDeviceAndTheSupportedList) {
  FakeDevice dev(link_);
  SerialPort port({.path = link_.string(), .baud = 123'456});
  const Error e = port.open();
  EXPECT_EQ(e.code, TransportError::kUnsupportedBaud);
  EXPECT_NE(e.message.find(link_.string()), std::string::npos) << e.message;
  EXPECT_NE(e.message.find("123456"), std::string::npos) << e.message;
  EXPECT_NE(e.message.find("921600"), std::string::npos) << e.message;
  EXPECT_NE(e.message.find("9600"), std::string::npos) << e.message;
}

TEST_F(SerialPortTest, MissingDeviceAndNonTerminalAreReportedWithThePath) {
  SerialPort missing({.path = (dir_ / "ttyNONE").string()});
  Error e = missing.open();
  EXPECT_EQ(e.code, TransportError::kNoSuchDevice);
  EXPECT_EQ(e.sys_errno, ENOENT);
  EXPECT_NE(e.message.find("ttyNONE"), std::string::npos) << e.message;

  const auto file = dir_ / "plain-file";
  std::FILE* f = std::fopen(file.c_str(), "w");
  ASSERT_NE(f, nullptr);
  std::fclose(f);
  SerialPort not_tty({.path = file.string()});
  e = not_tty.open();
  EXPECT_EQ(e.code, TransportError::kNotATerminal);
  EXPECT_NE(e.message.find("plain-file"), std::string::npos) << e.message;
}

TEST_F(SerialPortTest, HotPathCallsOutsideRunningFailWithWrongState) {
  FakeDevice dev(link_);
  SerialPort port({.path = link_.string()});
  std::array<std::uint8_t, 8> buf{};
  EXPECT_EQ(port.read(buf, 10ms).status, IoStatus::kError);
  EXPECT_EQ(port.last_error().code, TransportError::kWrongState);
  ASSERT_TRUE(port.open().ok());
  EXPECT_EQ(port.write(buf, 10ms).status, IoStatus::kError);
  EXPECT_EQ(port.last_error().code, TransportError::kWrongState);
  EXPECT_EQ(port.open().code, TransportError::kWrongState);
  ASSERT_TRUE(port.start().ok());
  EXPECT_EQ(port.state(), TransportState::kRunning);
  port.stop();
  EXPECT_EQ(port.state(), TransportState::kOpen);
  EXPECT_EQ(port.read(buf, 10ms).status, IoStatus::kError);
  port.close();
  EXPECT_EQ(port.state(), TransportState::kClosed);
  EXPECT_EQ(port.start().code, TransportError::kWrongState);
}

TEST(Backoff, DoublesFromMinToMaxAndResetsAfterSuccess) {
  Backoff b({.min = std::chrono::milliseconds{10}, .max = std::chrono::milliseconds{35}});
  const auto t0 = Backoff::Clock::time_point{} + std::chrono::hours{1};
  b.reset(t0);
  EXPECT_TRUE(b.due(t0));
  b.failed(t0);
  EXPECT_EQ(b.next_attempt(), t0 + 10ms);
  b.failed(t0 + 10ms);
  EXPECT_EQ(b.next_attempt(), t0 + 30ms);
  b.failed(t0 + 30ms);
  EXPECT_EQ(b.next_attempt(), t0 + 65ms);  // 35 ms cap reached
  b.failed(t0 + 65ms);
  EXPECT_EQ(b.next_attempt(), t0 + 100ms);
  EXPECT_FALSE(b.due(t0 + 99ms));
  b.reset(t0 + 200ms);
  EXPECT_EQ(b.delay(), 10ms);
}

TEST(TransportErrors, CodesLieOutsideTheErrnoRangeAndEachHasText) {
  for (int c = kDaqErrorBase + 1; c <= kDaqErrorBase + 13; ++c) {
    const auto code = static_cast<TransportError>(c);
    EXPECT_GT(c, 4095);  // errno values stay below 4096 on Linux
    EXPECT_STRNE(strerror(code), "unknown daq error") << c;
  }
  EXPECT_STREQ(strerror(static_cast<TransportError>(kDaqErrorBase + 99)), "unknown daq error");
  const Error e = make_error(TransportError::kDeviceBusy, EBUSY, "/dev/ttyX", "open failed", "Close it.");
  EXPECT_EQ(e.message, "/dev/ttyX: open failed: Device or resource busy. Close it.");
}

}  // namespace
}  // namespace redlab::daq
