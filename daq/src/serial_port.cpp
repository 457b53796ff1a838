#include "redlab/daq/serial_port.hpp"

#include <fcntl.h>
#include <poll.h>
#include <sys/file.h>
#include <sys/ioctl.h>
#include <termios.h>
#include <unistd.h>

#include <algorithm>
#include <array>
#include <cerrno>
#include <string>
#include <utility>

#include "poll_timeout.hpp"

namespace redlab::daq {
namespace {

/// Closes a port descriptor, first clearing TIOCEXCL: on a pty the exclusive flag belongs to
/// the terminal, not to the descriptor, and outlives the close while the other side keeps the
/// master open, so without this a non-root user could never reopen a port it had closed.
void release(int fd) noexcept {
  if (fd < 0) return;
  ::ioctl(fd, TIOCNXCL);
  ::close(fd);  // also releases the flock
}

using Clock = Backoff::Clock;
using std::chrono::milliseconds;

struct BaudEntry {
  std::uint32_t rate;  // bits/s
  speed_t code;
};

constexpr std::array<BaudEntry, 13> kBauds{{{1'200, B1200},
                                            {2'400, B2400},
                                            {4'800, B4800},
                                            {9'600, B9600},
                                            {19'200, B19200},
                                            {38'400, B38400},
                                            {57'600, B57600},
                                            {115'200, B115200},
                                            {230'400, B230400},
                                            {460'800, B460800},
                                            {500'000, B500000},
                                            {576'000, B576000},
                                            {921'600, B921600}}};
constexpr std::size_t kBaudCount = kBauds.size();

constexpr std::array<std::uint32_t, kBaudCount> kBaudRates = [] {
  std::array<std::uint32_t, kBaudCount> rates{};
  for (std::size_t i = 0; i < kBaudCount; ++i) rates[i] = kBauds[i].rate;
  return rates;
}();

bool find_speed(std::uint32_t rate, speed_t& code) {
  for (const BaudEntry& b : kBauds) {
    if (b.rate == rate) {
      code = b.code;
      return true;
    }
  }
  return false;
}

std::string supported_list() {
  std::string list;
  for (std::uint32_t r : kBaudRates) list += (list.empty() ? "" : ", ") + std::to_string(r);
  return list;
}

/// Errnos by which a read or write says the device itself went away.
bool device_gone(int e) { return e == EIO || e == ENXIO || e == ENODEV || e == EPIPE || e == EBADF; }

}  // namespace

std::span<const std::uint32_t> supported_baud_rates() noexcept { return kBaudRates; }

SerialPort::SerialPort(SerialConfig config)
    : ByteTransport(config.path), config_{std::move(config)}, backoff_{config_.reopen} {}

SerialPort::~SerialPort() { close(); }

Error SerialPort::open_device() {
  speed_t speed{};
  if (!find_speed(config_.baud, speed)) {
    return make_error(TransportError::kUnsupportedBaud, 0, config_.path,
                      "baud rate " + std::to_string(config_.baud) + " is not supported",
                      "Use one of: " + supported_list() + ".");
  }
  const int fd = ::open(config_.path.c_str(), O_RDWR | O_NOCTTY | O_NONBLOCK | O_CLOEXEC);
  if (fd < 0) {
    const int e = errno;
    switch (e) {
      case ENOENT:
      case ENODEV:
      case ENXIO:
        return make_error(TransportError::kNoSuchDevice, e, config_.path, "cannot open serial port",
                          "Check that the adapter is plugged in and the path is right "
                          "(ls -l /dev/serial/by-id/).");
      case EACCES:
      case EPERM:
        return make_error(TransportError::kPermissionDenied, e, config_.path,
                          "cannot open serial port",
                          "Add the user to the group owning the device (usually dialout) and log in "
                          "again.");
      case EBUSY:
        return make_error(TransportError::kDeviceBusy, e, config_.path, "serial port is busy",
                          "Another program holds it exclusively; find it with fuser -v " +
                              config_.path + " and close it.");
      default:
        return make_error(TransportError::kIoFailed, e, config_.path, "cannot open serial port", "");
    }
  }
  auto fail = [fd](Error error) {
    ::close(fd);
    return error;
  };
  if (::isatty(fd) == 0) {
    return fail(make_error(TransportError::kNotATerminal, 0, config_.path,
                           "is not a serial terminal",
                           "Give the path of a tty device (e.g. /dev/ttyUSB0 or a pty)."));
  }
  if (config_.exclusive) {
    // flock() also excludes root, which TIOCEXCL does not; TIOCEXCL stops plain open()s by
    // programs that do not lock.
    if (::flock(fd, LOCK_EX | LOCK_NB) != 0) {
      const int e = errno;
      return fail(make_error(TransportError::kDeviceBusy, e == EWOULDBLOCK ? 0 : e, config_.path,
                             "serial port is already in use by another program or transport",
                             "Close the other user (fuser -v " + config_.path + " lists it)."));
    }
    if (::ioctl(fd, TIOCEXCL) != 0) {
      const int e = errno;
      return fail(make_error(TransportError::kConfigFailed, e, config_.path,
                             "cannot make the port exclusive (TIOCEXCL)", ""));
    }
  }
  termios tio{};
  if (::tcgetattr(fd, &tio) != 0) {
    const int e = errno;
    return fail(make_error(TransportError::kConfigFailed, e, config_.path, "tcgetattr failed", ""));
  }
  ::cfmakeraw(&tio);
  tio.c_cflag &= ~static_cast<tcflag_t>(CSIZE | PARENB | CSTOPB | CRTSCTS);
  tio.c_cflag |= CS8 | CLOCAL | CREAD;
  tio.c_iflag &= ~static_cast<tcflag_t>(IXON | IXOFF | IXANY);
  tio.c_cc[VMIN] = 0;
  tio.c_cc[VTIME] = 0;
  if (::cfsetispeed(&tio, speed) != 0 || ::cfsetospeed(&tio, speed) != 0 ||
      ::tcsetattr(fd, TCSANOW, &tio) != 0) {
    const int e = errno;
    return fail(make_error(TransportError::kConfigFailed, e, config_.path,
                           "cannot set raw 8N1 at " + std::to_string(config_.baud) + " baud",
                           "The driver refused these settings; try another baud rate."));
  }
  termios check{};
  if (::tcgetattr(fd, &check) != 0 || ::cfgetospeed(&check) != speed ||
      (check.c_cflag & CSIZE) != CS8) {
    return fail(make_error(TransportError::kConfigFailed, 0, config_.path,
                           "driver did not keep 8N1 at " + std::to_string(config_.baud) + " baud",
                           "The adapter may not support this rate; try another one."));
  }
  fd_ = fd;
  return {};
}

Error SerialPort::on_open() {
  counters_ = {};
  return open_device();
}

Error SerialPort::on_start() {
  if (fd_ < 0) {
    // Stopped while disconnected: one immediate attempt, no waiting.
    ++counters_.reopen_attempts;
    Error e = open_device();
    if (!e.ok()) return e;
    ++counters_.reconnects;
  }
  ::tcflush(fd_, TCIFLUSH);
  backoff_.reset(Clock::now());
  return {};
}

void SerialPort::on_stop() noexcept {}

void SerialPort::on_close() noexcept {
  release(fd_);
  fd_ = -1;
}

IoStatus SerialPort::lose_device(int sys_errno, std::string_view during) noexcept {
  release(fd_);
  fd_ = -1;
  ++counters_.disconnects;
  backoff_.reset(Clock::now());
  return record(make_error(TransportError::kDisconnected, sys_errno, config_.path,
                           std::string{"device went away during "} + std::string{during},
                           "Reopening with backoff (" + std::to_string(config_.reopen.min.count()) +
                               " to " + std::to_string(config_.reopen.max.count()) +
                               " ms); reconnect the adapter."),
                IoStatus::kDisconnected);
}

bool SerialPort::try_reconnect(Clock::time_point deadline) noexcept {
  return backoff_.retry_until(deadline, [this] {
    ++counters_.reopen_attempts;
    Error e = open_device();
    if (!e.ok()) {
      record(std::move(e));
      return false;
    }
    ++counters_.reconnects;
    return true;
  });
}

IoResult SerialPort::do_read(std::span<std::uint8_t> buffer, milliseconds timeout) noexcept {
  const auto deadline = Clock::now() + timeout;
  if (fd_ < 0 && !try_reconnect(deadline)) return {IoStatus::kDisconnected, 0};
  if (buffer.empty()) return {IoStatus::kOk, 0};
  for (;;) {
    pollfd p{fd_, POLLIN, 0};
    const int r = ::poll(&p, 1, detail::poll_timeout_ms(Clock::now(), deadline));
    if (r < 0) {
      if (errno == EINTR) continue;
      const int e = errno;
      return {record(make_error(TransportError::kIoFailed, e, config_.path, "poll failed", "")), 0};
    }
    if (r == 0) {
      if (timeout.count() == 0) return {IoStatus::kWouldBlock, 0};
      ++counters_.timeouts;
      return {IoStatus::kTimeout, 0};
    }
    if ((p.revents & POLLNVAL) != 0) return {lose_device(EBADF, "read"), 0};
    const ssize_t n = ::read(fd_, buffer.data(), buffer.size());
    if (n > 0) {
      counters_.bytes_read += static_cast<std::uint64_t>(n);
      return {IoStatus::kOk, static_cast<std::size_t>(n)};
    }
    if (n == 0) return {lose_device(0, "read (end of file)"), 0};
    const int e = errno;
    if (e == EINTR) continue;
    // A hang-up with nothing to read would make poll() return at once forever: the line is gone.
    if (e == EAGAIN && (p.revents & (POLLHUP | POLLERR)) != 0) return {lose_device(EIO, "read (hang-up)"), 0};
    if (e == EAGAIN) continue;
    if (device_gone(e)) return {lose_device(e, "read"), 0};
    return {record(make_error(TransportError::kIoFailed, e, config_.path, "read failed", "")), 0};
  }
}

IoResult SerialPort::do_write(std::span<const std::uint8_t> bytes, milliseconds timeout) noexcept {
  const auto deadline = Clock::now() + timeout;
  if (fd_ < 0 && !try_reconnect(deadline)) return {IoStatus::kDisconnected, 0};
  std::size_t done = 0;
  while (done < bytes.size()) {
    const ssize_t n = ::write(fd_, bytes.data() + done, bytes.size() - done);
    if (n > 0) {
      done += static_cast<std::size_t>(n);
      counters_.bytes_written += static_cast<std::uint64_t>(n);
      continue;
    }
    const int e = n < 0 ? errno : EAGAIN;
    if (e == EINTR) continue;
    if (device_gone(e)) return {lose_device(e, "write"), done};
    if (e != EAGAIN) {
      return {record(make_error(TransportError::kIoFailed, e, config_.path, "write failed", "")),
              done};
    }
    pollfd p{fd_, POLLOUT, 0};
    const int r = ::poll(&p, 1, detail::poll_timeout_ms(Clock::now(), deadline));
    if (r == 0) {
      if (timeout.count() == 0) return {IoStatus::kWouldBlock, done};
      ++counters_.timeouts;
      return {IoStatus::kTimeout, done};
    }
    if (r < 0 && errno != EINTR) {
      const int pe = errno;
      return {record(make_error(TransportError::kIoFailed, pe, config_.path, "poll failed", "")),
              done};
    }
    if (r > 0 && (p.revents & (POLLHUP | POLLERR | POLLNVAL)) != 0 && (p.revents & POLLOUT) == 0) {
      return {lose_device(EIO, "write"), done};
    }
  }
  return {IoStatus::kOk, done};
}

}  // namespace redlab::daq
