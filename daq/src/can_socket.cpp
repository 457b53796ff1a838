#include "redlab/daq/can_socket.hpp"

#include <linux/can.h>
#include <linux/can/error.h>
#include <linux/can/raw.h>
#include <net/if.h>
#include <poll.h>
#include <sys/ioctl.h>
#include <sys/socket.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cstring>
#include <ctime>
#include <span>
#include <string>
#include <utility>
#include <vector>

#include "poll_timeout.hpp"

namespace redlab::daq {
namespace {

using Clock = Backoff::Clock;
using std::chrono::milliseconds;

static_assert(can_error::kTxTimeout == CAN_ERR_TX_TIMEOUT && can_error::kLostArbitration == CAN_ERR_LOSTARB &&
              can_error::kController == CAN_ERR_CRTL && can_error::kProtocol == CAN_ERR_PROT &&
              can_error::kTransceiver == CAN_ERR_TRX && can_error::kNoAck == CAN_ERR_ACK &&
              can_error::kBusOff == CAN_ERR_BUSOFF && can_error::kBusError == CAN_ERR_BUSERROR &&
              can_error::kRestarted == CAN_ERR_RESTARTED && can_error::kCounters == CAN_ERR_CNT &&
              can_error::kAll == CAN_ERR_MASK);
static_assert(can_controller::kRxOverflow == CAN_ERR_CRTL_RX_OVERFLOW &&
              can_controller::kTxOverflow == CAN_ERR_CRTL_TX_OVERFLOW &&
              can_controller::kRxWarning == CAN_ERR_CRTL_RX_WARNING &&
              can_controller::kTxWarning == CAN_ERR_CRTL_TX_WARNING &&
              can_controller::kRxPassive == CAN_ERR_CRTL_RX_PASSIVE &&
              can_controller::kTxPassive == CAN_ERR_CRTL_TX_PASSIVE &&
              can_controller::kActive == CAN_ERR_CRTL_ACTIVE);
static_assert(can_protocol::kBit == CAN_ERR_PROT_BIT && can_protocol::kForm == CAN_ERR_PROT_FORM &&
              can_protocol::kStuff == CAN_ERR_PROT_STUFF && can_protocol::kBit0 == CAN_ERR_PROT_BIT0 &&
              can_protocol::kBit1 == CAN_ERR_PROT_BIT1 && can_protocol::kOverload == CAN_ERR_PROT_OVERLOAD &&
              can_protocol::kActive == CAN_ERR_PROT_ACTIVE && can_protocol::kTx == CAN_ERR_PROT_TX);

constexpr int kPollSliceMs = 1;  // wait between retries while the transmit queue is full (ms)

bool interface_gone(int e) { return e == ENETDOWN || e == ENODEV || e == ENXIO || e == ENETUNREACH; }

struct Word {
  std::uint32_t bit;
  const char* text;
};

void append_words(std::string& out, std::uint32_t bits, std::span<const Word> words) {
  for (const Word& w : words) {
    if ((bits & w.bit) != 0) out.append(" ").append(w.text);
  }
}

}  // namespace

CanErrorEvent decode_error_frame(const CanFrame& frame) noexcept {
  CanErrorEvent ev;
  if (!frame.error) return ev;
  ev.classes = frame.id & CAN_ERR_MASK;
  if (ev.has(can_error::kLostArbitration)) ev.lost_arbitration_bit = frame.data[0];
  if (ev.has(can_error::kController)) ev.controller = frame.data[1];
  if (ev.has(can_error::kProtocol)) {
    ev.protocol = frame.data[2];
    ev.protocol_location = frame.data[3];
  }
  if (ev.has(can_error::kTransceiver)) ev.transceiver = frame.data[4];
  if (ev.has(can_error::kCounters)) {
    ev.tx_error_count = frame.data[6];
    ev.rx_error_count = frame.data[7];
  }
  return ev;
}

std::string describe(const CanErrorEvent& event) {
  static constexpr Word kClasses[] = {
      {can_error::kTxTimeout, "tx-timeout"}, {can_error::kLostArbitration, "lost-arbitration"},
      {can_error::kTransceiver, "transceiver"}, {can_error::kNoAck, "no-ack"},
      {can_error::kBusOff, "bus-off"}, {can_error::kBusError, "bus-error"},
      {can_error::kRestarted, "restarted"}};
  static constexpr Word kController[] = {
      {can_controller::kRxOverflow, "rx-overflow"}, {can_controller::kTxOverflow, "tx-overflow"},
      {can_controller::kRxWarning, "rx-warning"},   {can_controller::kTxWarning, "tx-warning"},
      {can_controller::kRxPassive, "rx-passive"},   {can_controller::kTxPassive, "tx-passive"},
      {can_controller::kActive, "active"}};
  static constexpr Word kProtocol[] = {
      {can_protocol::kBit, "bit"},     {can_protocol::kForm, "form"},
      {can_protocol::kStuff, "stuff"}, {can_protocol::kBit0, "bit0"},
      {can_protocol::kBit1, "bit1"},   {can_protocol::kOverload, "overload"},
      {can_protocol::kActive, "active"}, {can_protocol::kTx, "tx"}};
  std::string text;
  append_words(text, event.classes, kClasses);
  if (event.has(can_error::kController)) {
    text.append(text.empty() ? "" : ";").append(" controller:");
    if (event.controller == 0) text.append(" unspecified");
    append_words(text, event.controller, kController);
  }
  if (event.has(can_error::kProtocol)) {
    text.append(text.empty() ? "" : ";").append(" protocol:");
    if (event.protocol == 0) text.append(" unspecified");
    append_words(text, event.protocol, kProtocol);
    text.append(" at location 0x");
    static constexpr char kHex[] = "0123456789abcdef";
    text.push_back(kHex[event.protocol_location >> 4U]);
    text.push_back(kHex[event.protocol_location & 0xFU]);
  }
  if (event.has(can_error::kCounters)) {
    text.append(text.empty() ? "" : ";")
        .append(" tec ")
        .append(std::to_string(event.tx_error_count))
        .append(" rec ")
        .append(std::to_string(event.rx_error_count));
  }
  if (text.empty()) return "none";
  return text.substr(1);
}

TransportError to_kernel(const CanFrame& in, ::can_frame& out) noexcept {
  out = {};
  if (in.dlc > kCanMaxDlc) return TransportError::kInvalidArgument;
  if (in.error) {
    if (in.id > CAN_ERR_MASK) return TransportError::kInvalidArgument;
    out.can_id = CAN_ERR_FLAG | in.id;
  } else if (in.extended) {
    if (in.id > kCanExtendedIdMax) return TransportError::kInvalidArgument;
    out.can_id = CAN_EFF_FLAG | in.id;
  } else {
    if (in.id > kCanStandardIdMax) return TransportError::kInvalidArgument;
    out.can_id = in.id;
  }
  if (in.rtr) out.can_id |= CAN_RTR_FLAG;
  out.len = in.dlc;
  if (!in.rtr) std::copy_n(in.data.begin(), in.dlc, out.data);
  return TransportError::kNone;
}

CanFrame from_kernel(const ::can_frame& in) noexcept {
  CanFrame f;
  f.error = (in.can_id & CAN_ERR_FLAG) != 0;
  f.extended = !f.error && (in.can_id & CAN_EFF_FLAG) != 0;
  f.rtr = !f.error && (in.can_id & CAN_RTR_FLAG) != 0;
  f.id = f.error ? (in.can_id & CAN_ERR_MASK) : f.extended ? (in.can_id & CAN_EFF_MASK) : (in.can_id & CAN_SFF_MASK);
  f.dlc = std::min(in.len, kCanMaxDlc);
  if (!f.rtr) std::copy_n(in.data, f.dlc, f.data.begin());
  return f;
}

CanSocket::CanSocket(CanConfig config)
    : Transport("can:" + config.interface), config_{std::move(config)}, backoff_{config_.reopen} {}

CanSocket::~CanSocket() { close(); }

Error CanSocket::open_socket() {
  const std::string& name = config_.interface;
  if (name.empty() || name.size() >= IFNAMSIZ) {
    return make_error(TransportError::kInvalidArgument, 0, device(),
                      "interface name must have 1 to " + std::to_string(IFNAMSIZ - 1) + " characters",
                      "Give a name as listed by ip link, e.g. can0.");
  }
  std::vector<can_filter> filters;
  filters.reserve(config_.filters.size());
  for (const CanFilter& f : config_.filters) {
    const std::uint32_t id_max = f.extended ? kCanExtendedIdMax : kCanStandardIdMax;
    if (f.id > id_max) {
      return make_error(TransportError::kInvalidArgument, 0, device(),
                        "filter id " + std::to_string(f.id) + " exceeds the " +
                            (f.extended ? "29" : "11") + "-bit range",
                        "Fix the filter list in the configuration.");
    }
    can_filter k{};
    k.can_id = f.id | (f.extended ? CAN_EFF_FLAG : 0U);
    if (f.invert) k.can_id |= CAN_INV_FILTER;
    // CAN_EFF_FLAG in the mask makes a filter match only its own frame format.
    k.can_mask = (f.mask & id_max) | CAN_EFF_FLAG;
    filters.push_back(k);
  }

  const int fd = ::socket(PF_CAN, SOCK_RAW | SOCK_NONBLOCK | SOCK_CLOEXEC, CAN_RAW);
  if (fd < 0) {
    const int e = errno;
    if (e == EAFNOSUPPORT || e == EPROTONOSUPPORT) {
      return make_error(TransportError::kNoCanSupport, e, device(),
                        "this kernel has no SocketCAN raw sockets (AF_CAN/CAN_RAW)",
                        "Load the modules (modprobe can-raw) on a kernel built with CAN; "
                        "containers and VMs often lack them. The CAN tests run under "
                        "scripts/uml-run instead.");
    }
    return make_error(TransportError::kIoFailed, e, device(), "cannot create a CAN socket", "");
  }
  auto fail = [fd](Error error) {
    ::close(fd);
    return error;
  };
  ifreq ifr{};
  std::memcpy(ifr.ifr_name, name.c_str(), name.size() + 1);
  if (::ioctl(fd, SIOCGIFINDEX, &ifr) != 0) {
    const int e = errno;
    return fail(make_error(TransportError::kNoSuchDevice, e, device(),
                           "network interface " + name + " does not exist",
                           "Check ip link; plug in the adapter, or for a virtual bus run: ip link "
                           "add dev " + name + " type vcan && ip link set up " + name + "."));
  }
  const int ifindex = ifr.ifr_ifindex;
  if (::ioctl(fd, SIOCGIFFLAGS, &ifr) != 0) {
    const int e = errno;
    return fail(make_error(TransportError::kConfigFailed, e, device(), "cannot read interface flags", ""));
  }
  if ((ifr.ifr_flags & IFF_UP) == 0) {
    return fail(make_error(TransportError::kLinkDown, 0, device(), "interface " + name + " is down",
                           "Bring it up: ip link set " + name +
                               " up type can bitrate <bits/s> (a vcan needs only ip link set up " +
                               name + ")."));
  }
  auto option = [&](int level, int opt, const void* value, socklen_t size, const char* what) {
    if (::setsockopt(fd, level, opt, value, size) == 0) return Error{};
    const int e = errno;
    return make_error(TransportError::kConfigFailed, e, device(), std::string{"cannot set "} + what, "");
  };
  const int on = 1;
  const can_err_mask_t err_mask = config_.error_mask & CAN_ERR_MASK;
  Error e;
  if (!filters.empty()) {
    e = option(SOL_CAN_RAW, CAN_RAW_FILTER, filters.data(),
               static_cast<socklen_t>(filters.size() * sizeof(can_filter)), "CAN_RAW_FILTER");
  }
  if (e.ok()) e = option(SOL_CAN_RAW, CAN_RAW_ERR_FILTER, &err_mask, sizeof err_mask, "CAN_RAW_ERR_FILTER");
  if (e.ok()) e = option(SOL_SOCKET, SO_TIMESTAMPNS, &on, sizeof on, "SO_TIMESTAMPNS");
  if (e.ok()) e = option(SOL_SOCKET, SO_RXQ_OVFL, &on, sizeof on, "SO_RXQ_OVFL");
  if (e.ok() && config_.receive_buffer_bytes > 0) {
    e = option(SOL_SOCKET, SO_RCVBUF, &config_.receive_buffer_bytes, sizeof(int), "SO_RCVBUF");
  }
  if (!e.ok()) return fail(std::move(e));
  sockaddr_can addr{};
  addr.can_family = AF_CAN;
  addr.can_ifindex = ifindex;
  if (::bind(fd, reinterpret_cast<const sockaddr*>(&addr), sizeof addr) != 0) {
    const int be = errno;
    return fail(make_error(be == ENODEV ? TransportError::kNoSuchDevice : TransportError::kConfigFailed, be,
                           device(), "cannot bind to " + name,
                           be == ENODEV ? "It is not a CAN interface; pick one from ip -details link." : ""));
  }
  fd_ = fd;
  last_drop_count_ = 0;
  return {};
}

Error CanSocket::on_open() {
  counters_ = {};
  return open_socket();
}

Error CanSocket::on_start() {
  if (fd_ < 0) {
    ++counters_.reopen_attempts;
    Error e = open_socket();
    if (!e.ok()) return e;
    ++counters_.reconnects;
  }
  // Discard what queued before start(); the drop count stays cumulative.
  can_frame discard{};
  while (::recv(fd_, &discard, sizeof discard, MSG_DONTWAIT) > 0) {
  }
  backoff_.reset(Clock::now());
  return {};
}

void CanSocket::on_stop() noexcept {}

void CanSocket::on_close() noexcept {
  if (fd_ >= 0) ::close(fd_);
  fd_ = -1;
}

IoStatus CanSocket::lose_socket(int sys_errno, std::string_view during) noexcept {
  ::close(fd_);
  fd_ = -1;
  ++counters_.disconnects;
  backoff_.reset(Clock::now());
  return record(make_error(TransportError::kDisconnected, sys_errno, device(),
                           std::string{"interface went away or down during "} + std::string{during},
                           "Rebinding with backoff (" + std::to_string(config_.reopen.min.count()) + " to " +
                               std::to_string(config_.reopen.max.count()) +
                               " ms) once the interface is back and up."),
                IoStatus::kDisconnected);
}

bool CanSocket::try_reconnect(Clock::time_point deadline) noexcept {
  return backoff_.retry_until(deadline, [this] {
    ++counters_.reopen_attempts;
    Error e = open_socket();
    if (!e.ok()) {
      record(std::move(e));
      return false;
    }
    ++counters_.reconnects;
    return true;
  });
}

IoStatus CanSocket::receive(CanReceived& out, milliseconds timeout) noexcept {
  if (require_running("receive()") != IoStatus::kOk) return IoStatus::kError;
  timeout = clamp_timeout(timeout);
  const auto deadline = Clock::now() + timeout;
  if (fd_ < 0 && !try_reconnect(deadline)) return IoStatus::kDisconnected;

  can_frame cf{};
  iovec iov{&cf, sizeof cf};
  // Room for one timespec and one drop counter, each in its own cmsg.
  alignas(cmsghdr) char control[CMSG_SPACE(sizeof(timespec)) + CMSG_SPACE(sizeof(std::uint32_t))];
  short last_events = 0;  // revents of the previous poll(), 0 before the first
  for (;;) {
    msghdr msg{};
    msg.msg_iov = &iov;
    msg.msg_iovlen = 1;
    msg.msg_control = control;
    msg.msg_controllen = sizeof control;
    const ssize_t n = ::recvmsg(fd_, &msg, MSG_DONTWAIT);
    if (n < 0) {
      const int e = errno;
      if (e == EINTR) continue;
      if (interface_gone(e)) return lose_socket(e, "receive");
      if (e != EAGAIN) {
        return record(make_error(TransportError::kIoFailed, e, device(), "recvmsg failed", ""));
      }
      // An error condition that recvmsg does not clear would make poll() return at once forever.
      if ((last_events & (POLLERR | POLLHUP)) != 0 && (last_events & POLLIN) == 0) {
        return lose_socket(EIO, "receive (socket error without data)");
      }
      pollfd p{fd_, POLLIN, 0};
      const int r = ::poll(&p, 1, detail::poll_timeout_ms(Clock::now(), deadline));
      if (r < 0 && errno != EINTR) {
        const int pe = errno;
        return record(make_error(TransportError::kIoFailed, pe, device(), "poll failed", ""));
      }
      if (r == 0) {
        if (timeout.count() == 0) return IoStatus::kWouldBlock;
        ++counters_.timeouts;
        return IoStatus::kTimeout;
      }
      if (r > 0 && (p.revents & POLLNVAL) != 0) return lose_socket(EBADF, "receive");
      last_events = r > 0 ? p.revents : 0;
      continue;  // readable or an error pending: recvmsg tells which
    }
    if (static_cast<std::size_t>(n) != sizeof cf) continue;  // not a classic frame (CAN FD is off)

    out.kernel_time_ns = 0;
    out.dropped_before = 0;
    for (cmsghdr* c = CMSG_FIRSTHDR(&msg); c != nullptr; c = CMSG_NXTHDR(&msg, c)) {
      if (c->cmsg_level != SOL_SOCKET) continue;
      if (c->cmsg_type == SO_TIMESTAMPNS) {
        timespec ts{};
        std::memcpy(&ts, CMSG_DATA(c), sizeof ts);
        out.kernel_time_ns = static_cast<std::int64_t>(ts.tv_sec) * 1'000'000'000 + ts.tv_nsec;
      } else if (c->cmsg_type == SO_RXQ_OVFL) {
        std::uint32_t drops = 0;
        std::memcpy(&drops, CMSG_DATA(c), sizeof drops);
        out.dropped_before = drops - last_drop_count_;  // cumulative in the kernel; wraps at 2³²
        last_drop_count_ = drops;
        counters_.queue_drops += out.dropped_before;
      }
    }
    if (out.kernel_time_ns == 0) ++counters_.missing_timestamps;
    out.frame = from_kernel(cf);
    if (out.frame.error) {
      out.error_event = decode_error_frame(out.frame);
      ++counters_.error_frames;
      if (out.error_event.has(can_error::kBusOff)) ++counters_.bus_off;
      if (out.error_event.has(can_error::kController)) ++counters_.controller_problems;
      if (out.error_event.has(can_error::kProtocol)) ++counters_.protocol_violations;
    } else {
      out.error_event = {};
      ++counters_.frames_received;
    }
    return IoStatus::kOk;
  }
}

IoStatus CanSocket::send(const CanFrame& frame, milliseconds timeout) noexcept {
  if (require_running("send()") != IoStatus::kOk) return IoStatus::kError;
  can_frame cf{};
  if (frame.error || to_kernel(frame, cf) != TransportError::kNone) {
    return record(make_error(TransportError::kInvalidArgument, 0, device(),
                             "refusing to send frame id " + std::to_string(frame.id) + " dlc " +
                                 std::to_string(frame.dlc),
                             "Ids must fit 11 or 29 bits, dlc at most 8, and error frames come "
                             "only from the controller."));
  }
  timeout = clamp_timeout(timeout);
  const auto deadline = Clock::now() + timeout;
  if (fd_ < 0 && !try_reconnect(deadline)) return IoStatus::kDisconnected;
  for (;;) {
    const ssize_t n = ::send(fd_, &cf, sizeof cf, MSG_DONTWAIT);
    if (n == static_cast<ssize_t>(sizeof cf)) {
      ++counters_.frames_sent;
      return IoStatus::kOk;
    }
    const int e = n < 0 ? errno : EIO;
    if (e == EINTR) continue;
    if (interface_gone(e)) return lose_socket(e, "send");
    if (e != EAGAIN && e != ENOBUFS) {
      return record(make_error(TransportError::kIoFailed, e, device(), "send failed", ""));
    }
    // EAGAIN: socket buffer full, POLLOUT tells when it drains. ENOBUFS: the interface queue is
    // full, which poll does not signal; retry in short slices.
    const auto now = Clock::now();
    if (now >= deadline) {
      if (timeout.count() == 0) return IoStatus::kWouldBlock;
      ++counters_.timeouts;
      return IoStatus::kTimeout;
    }
    pollfd p{fd_, POLLOUT, 0};
    const int left_ms = detail::poll_timeout_ms(now, deadline);
    const int slice = e == ENOBUFS ? std::min(kPollSliceMs, left_ms) : left_ms;
    if (e == ENOBUFS) {
      ::poll(nullptr, 0, slice);
    } else {
      ::poll(&p, 1, slice);
    }
  }
}

}  // namespace redlab::daq
