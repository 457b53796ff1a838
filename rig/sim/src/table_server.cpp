#include "redlab/rig/table_server.hpp"

#include <fcntl.h>
#include <modbus/modbus.h>
#include <netdb.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <poll.h>
#include <sys/socket.h>
#include <unistd.h>

#include <algorithm>
#include <array>
#include <atomic>
#include <cerrno>
#include <cstddef>
#include <cstring>
#include <mutex>
#include <span>
#include <sstream>
#include <thread>
#include <vector>

#include "redlab/rig/table_registers.hpp"

namespace redlab::rig {

namespace {

using Clock = std::chrono::steady_clock;
namespace reg = table_map;

/// A failed server start: "<what> <where>: <errno text>. <advice>".
[[noreturn]] void fail(const std::string& what, int sys_errno, const std::string& advice) {
  std::string msg = "tilt table server: " + what;
  if (sys_errno != 0) msg += std::string(": ") + std::strerror(sys_errno);
  msg += ". " + advice;
  throw TableServerError(msg);
}

void set_timeout(int (*setter)(modbus_t*, uint32_t, uint32_t), modbus_t* ctx,
                 std::chrono::milliseconds t) {
  const auto ms = std::max<std::chrono::milliseconds::rep>(t.count(), 1);
  setter(ctx, static_cast<uint32_t>(ms / 1000), static_cast<uint32_t>((ms % 1000) * 1000));
}

std::uint16_t be16(const std::uint8_t* p) {
  return static_cast<std::uint16_t>((std::uint16_t{p[0]} << 8U) | std::uint16_t{p[1]});
}

bool serial_device_lost(int e) { return e == EIO || e == ENXIO || e == ENODEV || e == EBADF; }

/// Unit id a Modbus TCP master uses to address the device behind the socket itself.
constexpr std::uint8_t kTcpDirectUnit = 0xFF;

/// Delay between attempts to reopen a serial device that went away (ms).
constexpr std::chrono::milliseconds kRtuReopenDelay{500};

/// MBAP header: transaction id, protocol id, length, unit id (bytes).
constexpr std::size_t kMbapSize = 7;
/// Largest MBAP length buffered whole: the unit id and the largest PDU Modbus allows (253 bytes),
/// so that header and PDU fill MODBUS_TCP_MAX_ADU_LENGTH (260). A longer request is read to its
/// end and dropped, and only its header and function code are kept to answer it.
constexpr std::size_t kMaxBufferedMbapLength = MODBUS_TCP_MAX_ADU_LENGTH - kMbapSize + 1;

/// One TCP connection and the request being received on it, framed by the MBAP length field
/// (rig/docs/tilt-table-modbus.md "Framing").
struct TcpClient {
  int fd{-1};
  std::array<std::uint8_t, MODBUS_TCP_MAX_ADU_LENGTH> adu{};  ///< MBAP header and PDU received so far
  std::size_t have{0};                  ///< bytes of adu filled
  std::size_t discard{0};               ///< bytes of an over-long request still to read and drop
  Clock::time_point last_byte{};        ///< arrival of the latest byte of an unfinished request

  [[nodiscard]] std::size_t mbap_length() const { return be16(adu.data() + 4); }
  [[nodiscard]] bool oversize() const { return have >= kMbapSize && mbap_length() > kMaxBufferedMbapLength; }
  /// Bytes of adu the request being received fills: the header, then the whole request (or, for
  /// an over-long one, its header and function code).
  [[nodiscard]] std::size_t wanted() const {
    if (have < kMbapSize) return kMbapSize;
    return oversize() ? kMbapSize + 1 : kMbapSize - 1 + mbap_length();
  }
  [[nodiscard]] bool in_request() const { return have > 0 || discard > 0; }
};

}  // namespace

struct TableServer::Impl {
  explicit Impl(TableServerConfig c) : config(std::move(c)), model(config.model), regs(model) {}

  TableServerConfig config;
  mutable std::mutex mutex;  // guards model and regs
  TableModel model;
  reg::TableRegisterFile regs;

  int listen_fd{-1};
  std::uint16_t bound_port{0};
  std::vector<TcpClient> clients;
  modbus_t* tcp_ctx{nullptr};  // TCP backend that builds and sends replies, on each client's socket in turn
  modbus_t* rtu_ctx{nullptr};
  Clock::time_point rtu_reopen_at{};
  modbus_mapping_t* mapping{nullptr};
  int wake[2]{-1, -1};
  std::thread thread;
  std::atomic<bool> stop_requested{false};
  std::atomic<bool> running{false};

  void open_tcp();
  bool open_rtu(bool throw_on_failure);
  void close_rtu() noexcept;
  void close_all() noexcept;
  void loop();
  void accept_client();
  void serve_client(TcpClient& client);
  bool consume(TcpClient& client, std::span<const std::uint8_t> bytes);
  void answer(TcpClient& client);
  void serve_rtu();
  void handle(modbus_t* ctx, const std::uint8_t* req, int length, bool tcp, bool oversize = false);
  void refresh_mapping();
};

void TableServer::Impl::open_tcp() {
  addrinfo hints{};
  hints.ai_family = AF_UNSPEC;
  hints.ai_socktype = SOCK_STREAM;
  hints.ai_flags = AI_PASSIVE | AI_NUMERICHOST | AI_NUMERICSERV;
  addrinfo* found = nullptr;
  const std::string port = std::to_string(config.tcp_port);
  const std::string where = config.tcp_address + ":" + port;
  if (const int rc = ::getaddrinfo(config.tcp_address.c_str(), port.c_str(), &hints, &found); rc != 0) {
    fail("invalid listening address " + where + " (" + ::gai_strerror(rc) + ")", 0,
         "Give a numeric IPv4 or IPv6 address such as 127.0.0.1.");
  }
  const int fd = ::socket(found->ai_family, SOCK_STREAM | SOCK_CLOEXEC | SOCK_NONBLOCK, 0);
  if (fd < 0) {
    const int e = errno;
    ::freeaddrinfo(found);
    fail("cannot create a socket for " + where, e, "Check the system's socket limits.");
  }
  const int yes = 1;
  ::setsockopt(fd, SOL_SOCKET, SO_REUSEADDR, &yes, sizeof yes);
  if (::bind(fd, found->ai_addr, found->ai_addrlen) != 0 || ::listen(fd, kMaxTcpClients) != 0) {
    const int e = errno;
    ::freeaddrinfo(found);
    ::close(fd);
    fail("cannot listen on " + where, e,
         e == EADDRINUSE ? "Another program (or another table server) holds the port; stop it or "
                           "choose another port."
                         : "Check the address and that the port is allowed (ports below 1024 need "
                           "privileges).");
  }
  ::freeaddrinfo(found);
  sockaddr_storage bound{};
  socklen_t len = sizeof bound;
  ::getsockname(fd, reinterpret_cast<sockaddr*>(&bound), &len);
  bound_port = bound.ss_family == AF_INET6
                   ? ntohs(reinterpret_cast<const sockaddr_in6*>(&bound)->sin6_port)
                   : ntohs(reinterpret_cast<const sockaddr_in*>(&bound)->sin_port);
  listen_fd = fd;
  // Never connects and never receives (requests are framed by serve_client): it builds the
  // replies, MBAP header included, and sends them on the client socket set before each one.
  tcp_ctx = modbus_new_tcp("127.0.0.1", bound_port);
  if (tcp_ctx == nullptr) fail("cannot create the Modbus TCP context", errno, "Out of memory?");
  modbus_set_error_recovery(tcp_ctx, MODBUS_ERROR_RECOVERY_NONE);
}

bool TableServer::Impl::open_rtu(bool throw_on_failure) {
  const TableServerRtu& r = *config.rtu;
  modbus_t* ctx = modbus_new_rtu(r.path.c_str(), static_cast<int>(r.baud), r.parity, r.data_bits,
                                 r.stop_bits);
  if (ctx == nullptr) {
    if (throw_on_failure) {
      fail("invalid serial settings for " + r.path, errno,
           "Use parity N/E/O, 5-8 data bits, 1-2 stop bits and a standard baud rate.");
    }
    return false;
  }
  modbus_set_slave(ctx, config.unit_id);
  modbus_set_error_recovery(ctx, MODBUS_ERROR_RECOVERY_NONE);
  set_timeout(&modbus_set_byte_timeout, ctx, config.byte_timeout);
  set_timeout(&modbus_set_indication_timeout, ctx, config.tick);
  if (modbus_connect(ctx) != 0) {
    const int e = errno;
    modbus_free(ctx);
    if (throw_on_failure) {
      fail("cannot open serial device " + r.path, e,
           "Check the path (ls -l /dev/serial/by-id/ or the pty name) and permissions.");
    }
    return false;
  }
  modbus_flush(ctx);
  rtu_ctx = ctx;
  return true;
}

void TableServer::Impl::close_rtu() noexcept {
  if (rtu_ctx != nullptr) {
    modbus_close(rtu_ctx);
    modbus_free(rtu_ctx);
    rtu_ctx = nullptr;
  }
}

void TableServer::Impl::close_all() noexcept {
  for (const TcpClient& c : clients) ::close(c.fd);
  clients.clear();
  if (tcp_ctx != nullptr) {
    modbus_set_socket(tcp_ctx, -1);  // the client sockets are ours, already closed
    modbus_free(tcp_ctx);
    tcp_ctx = nullptr;
  }
  if (listen_fd >= 0) ::close(listen_fd);
  listen_fd = -1;
  close_rtu();
  if (mapping != nullptr) modbus_mapping_free(mapping);
  mapping = nullptr;
  for (int& fd : wake) {
    if (fd >= 0) ::close(fd);
    fd = -1;
  }
}

void TableServer::Impl::refresh_mapping() {
  (void)regs.read_holding(0, {mapping->tab_registers, reg::holding::kCount});
  (void)regs.read_input(0, {mapping->tab_input_registers, reg::input::kCount});
}

/// Answers one complete request. `length` is what the framing delivered: for TCP the MBAP header
/// and PDU, for RTU (libmodbus's framing) the address, PDU and CRC. `oversize`: a TCP request
/// longer than Modbus allows, of which only the header and function code were kept.
void TableServer::Impl::handle(modbus_t* ctx, const std::uint8_t* req, int length, bool tcp, bool oversize) {
  const int offset = modbus_get_header_length(ctx);
  if (length < offset + 1) return;
  const std::uint8_t unit = req[offset - 1];
  const std::uint8_t function = req[offset];
  // Broadcasts (0) get no reply and change nothing. RTU: libmodbus already dropped other
  // addresses. TCP: 0xFF means "the device at this address" (Modbus TCP convention); any other
  // unit gets an immediate exception instead of a silent timeout.
  if (unit == 0) return;
  if (unit != config.unit_id && !(tcp && unit == kTcpDirectUnit)) {
    if (tcp) modbus_reply_exception(ctx, req, reg::exception::kGatewayTargetFailed);
    return;
  }
  // Function code and data (bytes). Every function served has a fixed format, so a PDU of any
  // other length (trailing bytes, bytes missing) is the "implied length is incorrect" of
  // exception 0x03 in the Modbus specification.
  const auto pdu_length = static_cast<std::size_t>(std::max(length - offset - (tcp ? 0 : 2), 0));  // RTU: no CRC
  const auto field = [&](int at) { return be16(req + offset + at); };

  std::lock_guard lock(mutex);
  std::uint8_t ex = 0;
  switch (function) {
    case MODBUS_FC_READ_HOLDING_REGISTERS:
    case MODBUS_FC_READ_INPUT_REGISTERS: {
      const std::uint16_t quantity = pdu_length == 5 ? field(3) : 0;
      if (oversize || quantity < 1 || quantity > MODBUS_MAX_READ_REGISTERS) {
        ex = reg::exception::kIllegalDataValue;
        break;
      }
      std::array<std::uint16_t, MODBUS_MAX_READ_REGISTERS> scratch{};
      const std::span<std::uint16_t> out{scratch.data(), quantity};
      ex = function == MODBUS_FC_READ_HOLDING_REGISTERS ? regs.read_holding(field(1), out)
                                                        : regs.read_input(field(1), out);
      break;
    }
    case MODBUS_FC_WRITE_SINGLE_REGISTER: {
      if (oversize || pdu_length != 5) {
        ex = reg::exception::kIllegalDataValue;
        break;
      }
      const std::uint16_t value[1] = {field(3)};  // FC 0x06 carries the value where others carry a count
      ex = regs.write(field(1), value);
      break;
    }
    case MODBUS_FC_WRITE_MULTIPLE_REGISTERS: {
      const std::uint16_t quantity = pdu_length >= 6 ? field(3) : 0;
      const std::size_t byte_count = pdu_length >= 6 ? req[offset + 5] : 0;
      if (oversize || quantity < 1 || quantity > MODBUS_MAX_WRITE_REGISTERS || byte_count != 2U * quantity ||
          pdu_length != 6 + byte_count) {
        ex = reg::exception::kIllegalDataValue;
        break;
      }
      std::array<std::uint16_t, MODBUS_MAX_WRITE_REGISTERS> values{};
      for (std::size_t i = 0; i < quantity; ++i) values[i] = be16(req + offset + 6 + 2 * i);
      ex = regs.write(field(1), {values.data(), quantity});
      break;
    }
    default:
      ex = reg::exception::kIllegalFunction;  // whatever data follows the function code
      break;
  }
  if (ex != 0) {
    modbus_reply_exception(ctx, req, ex);
    return;
  }
  // Valid and applied: let libmodbus build the normal reply from a fresh image, then restore the
  // image (libmodbus stores written values verbatim; the command register reads back differently).
  refresh_mapping();
  modbus_reply(ctx, req, length, mapping);
  refresh_mapping();
}

void TableServer::Impl::accept_client() {
  const int fd = ::accept4(listen_fd, nullptr, nullptr, SOCK_CLOEXEC);
  if (fd < 0) return;  // EAGAIN or a connection reset before accept: nothing to do
  if (clients.size() >= static_cast<std::size_t>(kMaxTcpClients)) {
    ::close(fd);
    return;
  }
  const int yes = 1;
  ::setsockopt(fd, IPPROTO_TCP, TCP_NODELAY, &yes, sizeof yes);
  // A client that stops reading cannot block the server loop for longer than a byte timeout.
  const auto ms = config.byte_timeout.count();
  timeval tv{static_cast<time_t>(ms / 1000), static_cast<suseconds_t>((ms % 1000) * 1000)};
  ::setsockopt(fd, SOL_SOCKET, SO_SNDTIMEO, &tv, sizeof tv);
  TcpClient c;
  c.fd = fd;
  clients.push_back(c);
}

void TableServer::Impl::serve_client(TcpClient& client) {
  // One read per wake-up, without waiting: a client that sends slowly (or stops half-way)
  // never holds up the loop, the model or the other clients.
  std::uint8_t chunk[MODBUS_TCP_MAX_ADU_LENGTH];
  const ssize_t n = ::recv(client.fd, chunk, sizeof chunk, MSG_DONTWAIT);
  if (n < 0 && (errno == EAGAIN || errno == EWOULDBLOCK || errno == EINTR)) return;
  if (n <= 0 || !consume(client, {chunk, static_cast<std::size_t>(n)})) {
    // End of stream, reset, or a header that cannot be framed: a TCP stream cannot be
    // resynchronised, so the connection ends.
    ::close(client.fd);
    client.fd = -1;
    return;
  }
  client.last_byte = Clock::now();
}

/// Frames `bytes` by the MBAP length: the 7-byte header, then exactly length − 1 more bytes.
/// Answers each request they complete, in order. False when a header cannot be framed (protocol
/// id not 0, or a length without a function code).
bool TableServer::Impl::consume(TcpClient& client, std::span<const std::uint8_t> bytes) {
  while (!bytes.empty()) {
    if (client.discard > 0) {
      const std::size_t k = std::min(client.discard, bytes.size());
      client.discard -= k;
      bytes = bytes.subspan(k);
      if (client.discard == 0) answer(client);
      continue;
    }
    const std::size_t want = client.wanted();
    const std::size_t k = std::min(want - client.have, bytes.size());
    std::copy_n(bytes.begin(), k, client.adu.begin() + static_cast<std::ptrdiff_t>(client.have));
    client.have += k;
    bytes = bytes.subspan(k);
    if (client.have < want) continue;  // bytes is empty: the rest comes later
    if (client.have == kMbapSize) {
      if (be16(client.adu.data() + 2) != 0 || client.mbap_length() < 2) return false;
      continue;  // the header is sound: now the PDU
    }
    if (client.oversize()) {
      client.discard = client.mbap_length() - 2;  // everything after the function code
      continue;
    }
    answer(client);
  }
  return true;
}

/// Answers the request in client.adu and makes room for the next one.
void TableServer::Impl::answer(TcpClient& client) {
  modbus_set_socket(tcp_ctx, client.fd);
  handle(tcp_ctx, client.adu.data(), static_cast<int>(client.have), true, client.oversize());
  modbus_set_socket(tcp_ctx, -1);
  client.have = 0;
}

void TableServer::Impl::serve_rtu() {
  std::uint8_t req[MODBUS_RTU_MAX_ADU_LENGTH];
  const int rc = modbus_receive(rtu_ctx, req);
  if (rc > 0) {
    handle(rtu_ctx, req, rc, false);
  } else if (rc < 0) {
    if (serial_device_lost(errno)) {
      close_rtu();
      rtu_reopen_at = Clock::now() + kRtuReopenDelay;
    } else {
      modbus_flush(rtu_ctx);  // CRC error or a partial frame: drop it and resynchronise
    }
  }
}

void TableServer::Impl::loop() {
  auto last = Clock::now();
  auto next_tick = last + config.tick;
  std::vector<pollfd> fds;
  fds.reserve(3 + kMaxTcpClients);
  while (!stop_requested.load(std::memory_order_acquire)) {
    if (config.rtu && rtu_ctx == nullptr && Clock::now() >= rtu_reopen_at && !open_rtu(false)) {
      rtu_reopen_at = Clock::now() + kRtuReopenDelay;
    }
    fds.clear();
    fds.push_back({wake[0], POLLIN, 0});
    const bool can_accept = listen_fd >= 0 && clients.size() < static_cast<std::size_t>(kMaxTcpClients);
    fds.push_back({can_accept ? listen_fd : -1, POLLIN, 0});
    fds.push_back({rtu_ctx != nullptr ? modbus_get_socket(rtu_ctx) : -1, POLLIN, 0});
    for (const TcpClient& c : clients) fds.push_back({c.fd, POLLIN, 0});

    const auto now = Clock::now();
    const auto wait = std::chrono::ceil<std::chrono::milliseconds>(std::max(next_tick - now, Clock::duration{0}));
    ::poll(fds.data(), fds.size(), static_cast<int>(wait.count()));
    if ((fds[0].revents & POLLIN) != 0) break;

    const auto t = Clock::now();
    if (t >= next_tick) {
      std::lock_guard lock(mutex);
      model.step(std::chrono::duration<double>(t - last).count());
      last = t;
      next_tick = std::max(next_tick + config.tick, t);
    }
    for (std::size_t i = 0; i < clients.size(); ++i) {
      TcpClient& c = clients[i];
      if ((fds[3 + i].revents & (POLLIN | POLLHUP | POLLERR)) != 0) serve_client(c);
      if (c.fd >= 0 && c.in_request() && Clock::now() - c.last_byte > config.byte_timeout) {
        ::close(c.fd);  // a request left unfinished: the stream cannot be resynchronised
        c.fd = -1;
      }
    }
    clients.erase(std::remove_if(clients.begin(), clients.end(), [](const TcpClient& c) { return c.fd < 0; }),
                  clients.end());
    if ((fds[2].revents & (POLLIN | POLLHUP | POLLERR)) != 0 && rtu_ctx != nullptr) serve_rtu();
    if ((fds[1].revents & POLLIN) != 0) accept_client();
  }
}

TableServer::TableServer(TableServerConfig config) : impl_(std::make_unique<Impl>(std::move(config))) {}

TableServer::~TableServer() { stop(); }

void TableServer::start() {
  Impl& s = *impl_;
  if (s.running.load()) return;
  if (s.config.tcp_address.empty() && !s.config.rtu) {
    fail("nothing to serve", 0, "Configure a TCP address, an RTU device, or both.");
  }
  if (s.config.unit_id < 1 || s.config.unit_id > 247) {
    fail("unit id " + std::to_string(s.config.unit_id) + " is out of range", 0, "Use 1-247.");
  }
  if (s.config.tick <= std::chrono::milliseconds{0} || s.config.byte_timeout <= std::chrono::milliseconds{0}) {
    fail("tick and byte timeout must be positive", 0, "Use e.g. tick 10 ms, byte timeout 50 ms.");
  }
  try {
    if (::pipe2(s.wake, O_CLOEXEC | O_NONBLOCK) != 0) fail("cannot create the wake-up pipe", errno, "Check fd limits.");
    s.mapping = modbus_mapping_new(0, 0, reg::holding::kCount, reg::input::kCount);
    if (s.mapping == nullptr) fail("cannot allocate the register mapping", errno, "Out of memory?");
    {
      std::lock_guard lock(s.mutex);
      s.refresh_mapping();
    }
    if (!s.config.tcp_address.empty()) s.open_tcp();
    if (s.config.rtu) s.open_rtu(true);
  } catch (...) {
    s.close_all();
    throw;
  }
  s.stop_requested.store(false);
  s.running.store(true);
  s.thread = std::thread([&s] { s.loop(); });
}

void TableServer::stop() noexcept {
  Impl& s = *impl_;
  if (!s.running.load()) return;
  s.stop_requested.store(true, std::memory_order_release);
  const char byte = 1;
  [[maybe_unused]] const auto n = ::write(s.wake[1], &byte, 1);
  if (s.thread.joinable()) s.thread.join();
  s.close_all();
  s.running.store(false);
}

bool TableServer::running() const noexcept { return impl_->running.load(); }

std::uint16_t TableServer::tcp_port() const noexcept { return impl_->bound_port; }

std::string TableServer::describe() const {
  const Impl& s = *impl_;
  std::ostringstream os;
  const char* sep = "";
  if (!s.config.tcp_address.empty()) {
    os << "tcp " << s.config.tcp_address << ':' << (s.bound_port != 0 ? s.bound_port : s.config.tcp_port);
    sep = ", ";
  }
  if (s.config.rtu) {
    os << sep << "rtu " << s.config.rtu->path << ' ' << s.config.rtu->baud << ' ' << s.config.rtu->data_bits
       << s.config.rtu->parity << s.config.rtu->stop_bits;
  }
  os << " unit " << s.config.unit_id;
  return os.str();
}

void TableServer::with_model(const std::function<void(TableModel&)>& fn) {
  std::lock_guard lock(impl_->mutex);
  fn(impl_->model);
}

TableStatus TableServer::status() const {
  std::lock_guard lock(impl_->mutex);
  return impl_->model.status();
}

}  // namespace redlab::rig
