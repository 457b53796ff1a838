#pragma once
// The simulated rig as a child process of `redlab run`: this binary again (/proc/self/exe) as
// `redlab sim ...`, with pipes on its stdin, stdout and stderr. Parses the stdout contract of
// `redlab sim` (app/docs/sim.md: "serial: …" / "can: …", "modbus-tcp: …", optional
// "modbus-rtu: …", then "ready"), forwards control commands line by line and collects the
// one-line answers without ever blocking the caller.
//
// Lifetime: the child runs in a process group of its own (so a Ctrl-C on the terminal reaches
// `redlab run` only, which then stops the child in order) and gets SIGTERM if `redlab run` dies
// (PR_SET_PDEATHSIG). stop() (and the destructor) asks it to quit, then escalates to SIGTERM and
// SIGKILL with bounded waits, and always reaps it.
//
// Threading: one owner thread. Nothing here allocates per sample; this is control-path code.

#include <sys/types.h>

#include <chrono>
#include <cstdint>
#include <deque>
#include <memory>
#include <stdexcept>
#include <string>
#include <string_view>
#include <vector>

namespace redlab::rig {

/// Could not start the child or it broke the contract; what() says what happened and what to do.
class SimChildError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

/// The endpoints the child printed.
struct SimEndpoints {
  std::string serial_device;    ///< "serial: PATH"
  std::string can_interface;    ///< "can: IFACE base 0xNNN"
  std::uint32_t can_base_id{0};
  std::string modbus_host;      ///< "modbus-tcp: HOST:PORT"
  std::uint16_t modbus_port{0};
  std::string modbus_rtu;       ///< "modbus-rtu: PATH"
};

class SimChild {
 public:
  /// Starts `exe sim <args...>` and reads its contract up to "ready" within `ready_timeout`.
  /// Throws SimChildError (with the child's stderr) if it exits, times out or prints something
  /// the contract does not allow; the child is stopped and reaped before the throw.
  SimChild(const std::string& exe, const std::vector<std::string>& args, std::chrono::milliseconds ready_timeout);
  ~SimChild();
  SimChild(const SimChild&) = delete;
  SimChild& operator=(const SimChild&) = delete;

  [[nodiscard]] const SimEndpoints& endpoints() const noexcept { return endpoints_; }
  [[nodiscard]] pid_t pid() const noexcept { return pid_; }

  /// Queues one command line (no newline) for the child's stdin. Returns false with `error`
  /// set when the child is gone or its stdin pipe is full.
  bool send(std::string_view command, std::string& error);
  /// Collects, without waiting, the complete stdout lines that arrived (answers to commands in
  /// order) into `answers`, and stderr lines into `diagnostics`.
  void poll(std::vector<std::string>& answers, std::vector<std::string>& diagnostics);
  /// Sends `command` and waits up to `timeout` for its answer line; returns the line, or throws
  /// SimChildError. For set-up and tests; the live loop uses send()/poll().
  std::string request(std::string_view command, std::chrono::milliseconds timeout);

  /// True once the child has exited; `how` says how ("exited with status 3", "killed by signal 9").
  bool exited(std::string& how);
  /// Asks the child to quit ("quit" on stdin), waits up to `grace`; then SIGTERM and up to
  /// `grace` again; then SIGKILL. Always reaps. Idempotent.
  void stop(std::chrono::milliseconds grace = std::chrono::milliseconds(2000)) noexcept;

 private:
  void read_available(int fd, std::string& buffer, std::vector<std::string>& lines);
  bool wait_exit(std::chrono::milliseconds timeout) noexcept;
  void parse_contract_line(const std::string& line);
  void parse_contract_fields(const std::string& line);

  pid_t pid_{-1};
  bool reaped_{false};
  int exit_status_{0};
  int stdin_fd_{-1};
  int stdout_fd_{-1};
  int stderr_fd_{-1};
  int pidfd_{-1};
  std::string stdout_buffer_;
  std::string stderr_buffer_;
  std::deque<std::string> pending_answers_;
  SimEndpoints endpoints_;
};

}  // namespace redlab::rig
