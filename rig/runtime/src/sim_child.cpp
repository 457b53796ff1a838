#include "redlab/rig/sim_child.hpp"

#include <fcntl.h>
#include <poll.h>
#include <signal.h>
#include <sys/prctl.h>
#include <sys/syscall.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cerrno>
#include <cstring>
#include <thread>

#include <fmt/format.h>

namespace redlab::rig {
namespace {

using Clock = std::chrono::steady_clock;

void close_fd(int& fd) noexcept {
  if (fd >= 0) {
    ::close(fd);
    fd = -1;
  }
}

void set_nonblocking(int fd) {
  const int flags = ::fcntl(fd, F_GETFL);
  if (flags < 0 || ::fcntl(fd, F_SETFL, flags | O_NONBLOCK) < 0) {
    throw SimChildError(fmt::format("cannot configure a pipe to the simulated rig: {}", std::strerror(errno)));
  }
}

int remaining_ms(Clock::time_point deadline) {
  const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(deadline - Clock::now()).count();
  return left < 0 ? 0 : static_cast<int>(left);
}

std::string describe_status(int status) {
  if (WIFEXITED(status)) {
    return fmt::format("exited with status {}", WEXITSTATUS(status));
  }
  if (WIFSIGNALED(status)) {
    return fmt::format("was killed by signal {} ({})", WTERMSIG(status), ::strsignal(WTERMSIG(status)));
  }
  return "stopped";
}

}  // namespace

SimChild::SimChild(const std::string& exe, const std::vector<std::string>& args,
                   std::chrono::milliseconds ready_timeout) {
  int in_pipe[2] = {-1, -1};
  int out_pipe[2] = {-1, -1};
  int err_pipe[2] = {-1, -1};
  if (::pipe2(in_pipe, O_CLOEXEC) != 0 || ::pipe2(out_pipe, O_CLOEXEC) != 0 || ::pipe2(err_pipe, O_CLOEXEC) != 0) {
    const int e = errno;
    for (int fd : {in_pipe[0], in_pipe[1], out_pipe[0], out_pipe[1], err_pipe[0], err_pipe[1]}) {
      if (fd >= 0) {
        ::close(fd);
      }
    }
    throw SimChildError(fmt::format("cannot create pipes for the simulated rig: {}", std::strerror(e)));
  }

  // Everything the child needs is built before fork(): after it, only async-signal-safe calls.
  std::vector<std::string> argv_text;
  argv_text.push_back("redlab");
  argv_text.push_back("sim");
  argv_text.insert(argv_text.end(), args.begin(), args.end());
  std::vector<char*> argv;
  for (std::string& a : argv_text) {
    argv.push_back(a.data());
  }
  argv.push_back(nullptr);
  const pid_t parent = ::getpid();

  const pid_t pid = ::fork();
  if (pid < 0) {
    const int e = errno;
    for (int fd : {in_pipe[0], in_pipe[1], out_pipe[0], out_pipe[1], err_pipe[0], err_pipe[1]}) {
      ::close(fd);
    }
    throw SimChildError(fmt::format("cannot start the simulated rig (fork): {}", std::strerror(e)));
  }
  if (pid == 0) {
    ::setpgid(0, 0);
    ::prctl(PR_SET_PDEATHSIG, SIGTERM);
    if (::getppid() != parent) {
      ::_exit(127);
    }
    struct sigaction dfl{};
    dfl.sa_handler = SIG_DFL;
    for (int sig : {SIGINT, SIGTERM, SIGHUP, SIGPIPE, SIGQUIT}) {
      ::sigaction(sig, &dfl, nullptr);
    }
    sigset_t none;
    sigemptyset(&none);
    ::sigprocmask(SIG_SETMASK, &none, nullptr);
    ::dup2(in_pipe[0], STDIN_FILENO);
    ::dup2(out_pipe[1], STDOUT_FILENO);
    ::dup2(err_pipe[1], STDERR_FILENO);
    ::execv(exe.c_str(), argv.data());
    const char msg[] = "redlab run: cannot execute the simulated rig (execv failed)\n";
    (void)!::write(STDERR_FILENO, msg, sizeof msg - 1);
    ::_exit(127);
  }

  pid_ = pid;
  // A pidfd becomes readable when the child exits: stop() waits on it with a timeout.
  pidfd_ = static_cast<int>(::syscall(SYS_pidfd_open, pid, 0));
  ::close(in_pipe[0]);
  ::close(out_pipe[1]);
  ::close(err_pipe[1]);
  stdin_fd_ = in_pipe[1];
  stdout_fd_ = out_pipe[0];
  stderr_fd_ = err_pipe[0];

  try {
    set_nonblocking(stdin_fd_);
    set_nonblocking(stdout_fd_);
    set_nonblocking(stderr_fd_);
    const Clock::time_point deadline = Clock::now() + ready_timeout;
    bool ready = false;
    std::vector<std::string> lines;
    std::vector<std::string> diagnostics;
    while (!ready) {
      pollfd fds[2] = {{stdout_fd_, POLLIN, 0}, {stderr_fd_, POLLIN, 0}};
      const int left = remaining_ms(deadline);
      if (left == 0) {
        throw SimChildError(fmt::format("the simulated rig did not print 'ready' within {} ms{}", ready_timeout.count(),
                                        stderr_buffer_.empty() ? "" : "; it said: " + stderr_buffer_));
      }
      const int n = ::poll(fds, 2, left);
      if (n < 0 && errno != EINTR) {
        throw SimChildError(fmt::format("waiting for the simulated rig: {}", std::strerror(errno)));
      }
      lines.clear();
      read_available(stderr_fd_, stderr_buffer_, diagnostics);
      read_available(stdout_fd_, stdout_buffer_, lines);
      for (const std::string& line : lines) {
        if (ready) {
          throw SimChildError("the simulated rig printed '" + line + "' after 'ready'; expected nothing until a command");
        }
        if (line == "ready") {
          ready = true;
        } else {
          parse_contract_line(line);
        }
      }
      std::string how;
      if (!ready && stdout_fd_ < 0) {
        // End of file on stdout: the child is gone (or closing); give it a moment to be reaped.
        wait_exit(std::chrono::milliseconds(1000));
        std::string said;
        for (const std::string& d : diagnostics) {
          said += "\n  " + d;
        }
        if (!stderr_buffer_.empty()) {
          said += "\n  " + stderr_buffer_;
        }
        throw SimChildError(fmt::format("the simulated rig {} before it was ready{}",
                                        reaped_ ? describe_status(exit_status_) : "closed its output",
                                        said.empty() ? "" : ":" + said));
      }
    }
    if (endpoints_.serial_device.empty() && endpoints_.can_interface.empty()) {
      throw SimChildError("the simulated rig printed 'ready' without a 'serial:' or 'can:' line");
    }
    if (endpoints_.modbus_port == 0 && endpoints_.modbus_rtu.empty()) {
      throw SimChildError("the simulated rig printed 'ready' without a 'modbus-tcp:' or 'modbus-rtu:' line");
    }
  } catch (...) {
    stop(std::chrono::milliseconds(500));
    throw;
  }
}

SimChild::~SimChild() { stop(); }

void SimChild::parse_contract_line(const std::string& line) {
  try {
    parse_contract_fields(line);
  } catch (const std::logic_error&) {  // std::stoul on a malformed number
    throw SimChildError("the simulated rig printed '" + line + "', whose number does not parse");
  }
}

void SimChild::parse_contract_fields(const std::string& line) {
  const auto value_of = [&](std::string_view key) -> std::string {
    return line.substr(key.size());
  };
  if (line.rfind("serial: ", 0) == 0) {
    endpoints_.serial_device = value_of("serial: ");
  } else if (line.rfind("can: ", 0) == 0) {
    const std::string rest = value_of("can: ");
    const std::size_t sp = rest.find(" base ");
    if (sp == std::string::npos) {
      throw SimChildError("the simulated rig printed '" + line + "'; expected 'can: IFACE base 0xNNN'");
    }
    endpoints_.can_interface = rest.substr(0, sp);
    endpoints_.can_base_id = static_cast<std::uint32_t>(std::stoul(rest.substr(sp + 6), nullptr, 0));
  } else if (line.rfind("modbus-tcp: ", 0) == 0) {
    const std::string rest = value_of("modbus-tcp: ");
    const std::size_t colon = rest.rfind(':');
    if (colon == std::string::npos) {
      throw SimChildError("the simulated rig printed '" + line + "'; expected 'modbus-tcp: HOST:PORT'");
    }
    endpoints_.modbus_host = rest.substr(0, colon);
    const unsigned long port = std::stoul(rest.substr(colon + 1));
    if (port == 0 || port > 65535) {
      throw SimChildError("the simulated rig printed '" + line + "'; the port is out of range");
    }
    endpoints_.modbus_port = static_cast<std::uint16_t>(port);
  } else if (line.rfind("modbus-rtu: ", 0) == 0) {
    endpoints_.modbus_rtu = value_of("modbus-rtu: ");
  } else {
    throw SimChildError("the simulated rig printed '" + line +
                        "', which is not part of its start-up contract (serial:/can:/modbus-tcp:/modbus-rtu:/ready)");
  }
}

void SimChild::read_available(int fd, std::string& buffer, std::vector<std::string>& lines) {
  if (fd < 0) {
    return;
  }
  char chunk[4096];
  for (;;) {
    const ssize_t n = ::read(fd, chunk, sizeof chunk);
    if (n > 0) {
      buffer.append(chunk, static_cast<std::size_t>(n));
      continue;
    }
    if (n < 0 && errno == EINTR) {
      continue;
    }
    if (n == 0) {
      // End of file: the child closed this stream (it exited).
      if (fd == stdout_fd_) {
        close_fd(stdout_fd_);
      } else if (fd == stderr_fd_) {
        close_fd(stderr_fd_);
      }
    }
    break;  // EAGAIN, EOF or an error
  }
  std::size_t start = 0;
  for (std::size_t nl = buffer.find('\n'); nl != std::string::npos; nl = buffer.find('\n', start)) {
    lines.push_back(buffer.substr(start, nl - start));
    start = nl + 1;
  }
  buffer.erase(0, start);
}

bool SimChild::send(std::string_view command, std::string& error) {
  if (stdin_fd_ < 0 || reaped_) {
    error = "the simulated rig is not running";
    return false;
  }
  std::string line(command);
  line.push_back('\n');
  std::size_t done = 0;
  while (done < line.size()) {
    const ssize_t n = ::write(stdin_fd_, line.data() + done, line.size() - done);
    if (n > 0) {
      done += static_cast<std::size_t>(n);
      continue;
    }
    if (n < 0 && errno == EINTR) {
      continue;
    }
    error = n < 0 && (errno == EAGAIN || errno == EWOULDBLOCK)
                ? "the simulated rig is not reading its commands (pipe full)"
                : fmt::format("cannot send to the simulated rig: {}", std::strerror(errno));
    return false;
  }
  return true;
}

void SimChild::poll(std::vector<std::string>& answers, std::vector<std::string>& diagnostics) {
  while (!pending_answers_.empty()) {
    answers.push_back(std::move(pending_answers_.front()));
    pending_answers_.pop_front();
  }
  read_available(stdout_fd_, stdout_buffer_, answers);
  read_available(stderr_fd_, stderr_buffer_, diagnostics);
}

std::string SimChild::request(std::string_view command, std::chrono::milliseconds timeout) {
  std::string error;
  if (!send(command, error)) {
    throw SimChildError(error);
  }
  const Clock::time_point deadline = Clock::now() + timeout;
  std::vector<std::string> lines;
  std::vector<std::string> ignored;
  for (;;) {
    read_available(stdout_fd_, stdout_buffer_, lines);
    read_available(stderr_fd_, stderr_buffer_, ignored);
    if (!lines.empty()) {
      for (std::size_t i = 1; i < lines.size(); ++i) {
        pending_answers_.push_back(lines[i]);
      }
      return lines.front();
    }
    if (stdout_fd_ < 0) {
      throw SimChildError("the simulated rig closed its output while answering '" + std::string(command) + "'");
    }
    const int left = remaining_ms(deadline);
    if (left == 0) {
      throw SimChildError(fmt::format("the simulated rig did not answer '{}' within {} ms", command, timeout.count()));
    }
    pollfd fd{stdout_fd_, POLLIN, 0};
    (void)::poll(&fd, 1, left);
  }
}

bool SimChild::exited(std::string& how) {
  if (!reaped_ && pid_ > 0) {
    int status = 0;
    const pid_t r = ::waitpid(pid_, &status, WNOHANG);
    if (r == pid_) {
      reaped_ = true;
      exit_status_ = status;
    }
  }
  if (reaped_) {
    how = describe_status(exit_status_);
  }
  return reaped_;
}

bool SimChild::wait_exit(std::chrono::milliseconds timeout) noexcept {
  const Clock::time_point deadline = Clock::now() + timeout;
  std::string how;
  while (!exited(how)) {
    const int left = remaining_ms(deadline);
    if (left == 0) {
      return false;
    }
    if (pidfd_ >= 0) {
      pollfd fd{pidfd_, POLLIN, 0};
      (void)::poll(&fd, 1, left);
    } else {
      // No pidfd (kernel before 5.3): waitpid has no timeout, so the exit is polled every 5 ms
      // within the bounded grace period.
      std::this_thread::sleep_for(std::chrono::milliseconds(5));
    }
  }
  return true;
}

void SimChild::stop(std::chrono::milliseconds grace) noexcept {
  if (pid_ > 0 && !reaped_) {
    std::string ignored;
    if (stdin_fd_ >= 0) {
      (void)send("quit", ignored);
    }
    if (!wait_exit(grace)) {
      ::kill(pid_, SIGTERM);
      if (!wait_exit(grace)) {
        ::kill(pid_, SIGKILL);
        wait_exit(std::chrono::milliseconds(5000));
      }
    }
  }
  close_fd(stdin_fd_);
  close_fd(stdout_fd_);
  close_fd(stderr_fd_);
  close_fd(pidfd_);
}

}  // namespace redlab::rig
