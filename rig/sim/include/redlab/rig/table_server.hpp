#pragma once
/// The simulated tilt table as a Modbus server (slave): a TableModel advanced on the wall clock in
/// the server's own thread, served over Modbus TCP and/or Modbus RTU with the register map of
/// rig/docs/tilt-table-modbus.md (table_registers.hpp).
///
/// Security: Modbus has no authentication, so TCP binds to 127.0.0.1 unless another address is
/// configured explicitly.
///
/// Framing: a TCP request is framed by its MBAP length field, never by its function code: the
/// server reads the 7-byte MBAP header, then exactly length − 1 more bytes, without blocking, and
/// answers each request in full (a PDU of the wrong length for its function gets exception 0x03,
/// an unsupported function 0x01, whatever data they carry), so the connection stays in step for
/// the next request. A header that cannot be framed (protocol id not 0, length 0 or 1), or a
/// request left unfinished for longer than `byte_timeout`, closes that connection. RTU requests
/// are framed by libmodbus (modbus_receive), as the line carries no length. The rules are
/// rig/docs/tilt-table-modbus.md "Framing".
///
/// Threading: start() spawns one thread that owns the libmodbus contexts, steps the model every
/// `tick` and answers requests (framing → TableRegisterFile → modbus_reply / modbus_reply_exception).
/// stop() asks it to finish and joins; it returns within one tick plus one byte timeout, however
/// many clients are connected or half-way through a request. with_model() runs a function on the
/// model under the server's lock (fault injection, the simulator reading the true state).
///
/// Up to kMaxTcpClients TCP connections are served at once; further ones wait in the listen queue.

#include <chrono>
#include <cstdint>
#include <functional>
#include <memory>
#include <optional>
#include <stdexcept>
#include <string>

#include "redlab/rig/table_model.hpp"

namespace redlab::rig {

inline constexpr int kMaxTcpClients = 8;

/// Serial line of the RTU side.
struct TableServerRtu {
  std::string path;             ///< serial device or pty slave to serve on
  std::uint32_t baud{115'200};  ///< bits/s
  char parity{'N'};             ///< 'N', 'E' or 'O'
  int data_bits{8};
  int stop_bits{1};
};

struct TableServerConfig {
  /// TCP listening address; empty `tcp_address` disables TCP. Loopback by default.
  std::string tcp_address{"127.0.0.1"};
  std::uint16_t tcp_port{1502};  ///< 0 picks a free port (read it back with tcp_port())
  std::optional<TableServerRtu> rtu;  ///< also (or only) serve on a serial line
  int unit_id{1};                     ///< the unit id (slave address) the table answers to
  std::chrono::milliseconds tick{10};  ///< model step and longest wait of the server loop
  std::chrono::milliseconds byte_timeout{50};  ///< longest pause allowed inside one request
  TableModelConfig model{};
};

/// start() failures: what() names the address or device and says what to do.
class TableServerError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

class TableServer {
 public:
  explicit TableServer(TableServerConfig config);
  ~TableServer();  ///< stops
  TableServer(const TableServer&) = delete;
  TableServer& operator=(const TableServer&) = delete;

  /// Binds/opens the configured links and starts the server thread. Throws TableServerError.
  void start();
  /// Stops the thread and closes every socket and the serial device. Idempotent.
  void stop() noexcept;
  [[nodiscard]] bool running() const noexcept;

  /// The TCP port actually bound (after start(); useful with tcp_port 0), 0 without TCP.
  [[nodiscard]] std::uint16_t tcp_port() const noexcept;
  /// e.g. "tcp 127.0.0.1:1502, rtu /dev/pts/3 unit 1".
  [[nodiscard]] std::string describe() const;

  /// Runs `fn` on the model under the server's lock; keep it short (it delays the server loop).
  void with_model(const std::function<void(TableModel&)>& fn);
  [[nodiscard]] TableStatus status() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace redlab::rig
