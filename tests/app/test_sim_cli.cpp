// `redlab sim` as a parent process runs it: the built binary with pipes on stdin and stdout, its
// output contract parsed line by line, the sensor board read through the --link symlink with
// daq::SerialPort, commands sent on stdin, and the unplug/replug of a restarted sim seen by one
// SerialPort object. Every wait is bounded.
#include <fcntl.h>
#include <poll.h>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <gtest/gtest.h>

#include <array>
#include <chrono>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <functional>
#include <optional>
#include <span>
#include <string>
#include <thread>
#include <vector>

#include "redlab/daq/serial_codec.hpp"
#include "redlab/daq/serial_port.hpp"
#include "redlab/rig/table_controller.hpp"

namespace {

using namespace std::chrono_literals;
using Clock = std::chrono::steady_clock;
namespace fs = std::filesystem;
namespace daq = redlab::daq;
namespace rig = redlab::rig;

/// `redlab sim ARGS...` with stdin and stdout on pipes and stderr in a file.
class SimProcess {
 public:
  explicit SimProcess(const std::vector<std::string>& args, const fs::path& stderr_path) : err_path_(stderr_path) {
    int in[2];
    int out[2];
    if (::pipe2(in, O_CLOEXEC) != 0 || ::pipe2(out, O_CLOEXEC) != 0) {
      ADD_FAILURE() << "pipe2 failed";
      return;
    }
    std::vector<std::string> argv_s = {REDLAB_BINARY, "sim"};
    argv_s.insert(argv_s.end(), args.begin(), args.end());
    std::vector<char*> argv;
    for (std::string& a : argv_s) argv.push_back(a.data());
    argv.push_back(nullptr);
    pid_ = ::fork();
    if (pid_ == 0) {
      const int err = ::open(err_path_.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0600);
      ::dup2(in[0], STDIN_FILENO);
      ::dup2(out[1], STDOUT_FILENO);
      if (err >= 0) ::dup2(err, STDERR_FILENO);
      ::execv(argv[0], argv.data());
      ::_exit(127);
    }
    ::close(in[0]);
    ::close(out[1]);
    stdin_ = in[1];
    stdout_ = out[0];
  }
  ~SimProcess() {
    if (pid_ > 0 && !exit_code_) {
      ::kill(pid_, SIGKILL);
      int status = 0;
      ::waitpid(pid_, &status, 0);
    }
    close_stdin();
    if (stdout_ >= 0) ::close(stdout_);
  }
  SimProcess(const SimProcess&) = delete;
  SimProcess& operator=(const SimProcess&) = delete;

  /// The next stdout line, or nullopt if none completes within `timeout` (or stdout ended).
  std::optional<std::string> line(std::chrono::milliseconds timeout = 10s) {
    const auto deadline = Clock::now() + timeout;
    for (;;) {
      const std::size_t nl = buffer_.find('\n');
      if (nl != std::string::npos) {
        std::string l = buffer_.substr(0, nl);
        buffer_.erase(0, nl + 1);
        return l;
      }
      const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(deadline - Clock::now());
      if (left <= 0ms || stdout_ < 0) return std::nullopt;
      pollfd p{stdout_, POLLIN, 0};
      if (::poll(&p, 1, static_cast<int>(left.count())) <= 0) continue;
      char buf[512];
      const ssize_t n = ::read(stdout_, buf, sizeof buf);
      if (n <= 0) return std::nullopt;  // the process closed stdout
      buffer_.append(buf, static_cast<std::size_t>(n));
    }
  }
  /// Sends one command line and returns the one reply line.
  std::string command(const std::string& text) {
    const std::string l = text + "\n";
    EXPECT_EQ(::write(stdin_, l.data(), l.size()), static_cast<ssize_t>(l.size()));
    return line().value_or("<no reply>");
  }
  void close_stdin() {
    if (stdin_ >= 0) ::close(stdin_);
    stdin_ = -1;
  }
  void signal(int sig) const { ::kill(pid_, sig); }
  /// Exit code once the process ended within `timeout` (-1: killed by a signal).
  std::optional<int> wait_exit(std::chrono::milliseconds timeout = 10s) {
    const auto deadline = Clock::now() + timeout;
    while (!exit_code_ && Clock::now() < deadline) {
      int status = 0;
      const pid_t r = ::waitpid(pid_, &status, WNOHANG);
      if (r == pid_) {
        exit_code_ = WIFEXITED(status) ? WEXITSTATUS(status) : -1;
      } else {
        // Child state has no pollable descriptor here; look again shortly (bounded by deadline).
        std::this_thread::sleep_for(10ms);
      }
    }
    return exit_code_;
  }
  std::string stderr_text() const {
    std::string text;
    if (std::FILE* f = std::fopen(err_path_.c_str(), "r")) {
      char buf[1024];
      std::size_t n = 0;
      while ((n = std::fread(buf, 1, sizeof buf, f)) > 0) text.append(buf, n);
      std::fclose(f);
    }
    return text;
  }

 private:
  fs::path err_path_;
  pid_t pid_{-1};
  int stdin_{-1};
  int stdout_{-1};
  std::string buffer_;
  std::optional<int> exit_code_;
};

/// The lines `redlab sim` promises before `ready` (app/docs/sim.md "Output contract").
struct Contract {
  std::string serial;
  std::string modbus_host;
  std::uint16_t modbus_port{0};
};

std::optional<Contract> read_contract(SimProcess& sim) {
  Contract c;
  const std::optional<std::string> serial = sim.line();
  const std::optional<std::string> tcp = sim.line();
  const std::optional<std::string> ready = sim.line();
  if (!serial || !tcp || !ready) {
    ADD_FAILURE() << "the contract lines did not arrive; stderr: " << sim.stderr_text();
    return std::nullopt;
  }
  EXPECT_EQ(serial->rfind("serial: ", 0), 0U) << *serial;
  EXPECT_EQ(tcp->rfind("modbus-tcp: ", 0), 0U) << *tcp;
  EXPECT_EQ(*ready, "ready");
  c.serial = serial->substr(8);
  const std::string endpoint = tcp->substr(12);
  const std::size_t colon = endpoint.rfind(':');
  if (colon == std::string::npos) return std::nullopt;
  c.modbus_host = endpoint.substr(0, colon);
  c.modbus_port = static_cast<std::uint16_t>(std::stoi(endpoint.substr(colon + 1)));
  return c;
}

/// Reads a serial device and decodes it.
class Board {
 public:
  explicit Board(const std::string& path) : port_({.path = path, .baud = 115'200, .reopen = {20ms, 200ms}}) {}
  daq::SerialPort& port() { return port_; }
  daq::serial::SerialDecoder& decoder() { return decoder_; }

  /// Reads until `n` frames were decoded or `timeout`; returns the frames. Stops early (with
  /// what it has) on a disconnection if `stop_on_disconnect`.
  std::vector<daq::RawSample> frames(int n, std::chrono::milliseconds timeout = 10s) {
    std::vector<daq::RawSample> out;
    const auto deadline = Clock::now() + timeout;
    std::array<std::uint8_t, 4096> buf{};
    while (static_cast<int>(out.size()) < n && Clock::now() < deadline) {
      const daq::IoResult r = port_.read(buf, 50ms);
      if (r.status == daq::IoStatus::kDisconnected) ++disconnects_seen_;
      if (r.status != daq::IoStatus::kOk) continue;
      decoder_.feed(std::span<const std::uint8_t>(buf.data(), r.size), 0, [&](const daq::RawSample& s) {
        if (static_cast<int>(out.size()) < n) out.push_back(s);
      });
    }
    return out;
  }
  /// Reads until the port reports the device gone, or `timeout`.
  bool wait_disconnect(std::chrono::milliseconds timeout) {
    const auto deadline = Clock::now() + timeout;
    std::array<std::uint8_t, 4096> buf{};
    while (Clock::now() < deadline) {
      const daq::IoResult r = port_.read(buf, 50ms);
      if (r.status == daq::IoStatus::kDisconnected) return true;
      if (r.status == daq::IoStatus::kOk) {
        decoder_.feed(std::span<const std::uint8_t>(buf.data(), r.size), 0, [](const daq::RawSample&) {});
      }
    }
    return false;
  }
  int disconnects_seen() const { return disconnects_seen_; }

 private:
  daq::SerialPort port_;
  daq::serial::SerialDecoder decoder_;
  int disconnects_seen_{0};
};

class SimCli : public testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::path(testing::TempDir()) / ("redlab_sim_cli_" + std::to_string(::getpid()));
    fs::create_directories(dir_);
    link_ = dir_ / "board";
    fs::remove(link_);
  }
  void TearDown() override { fs::remove_all(dir_); }
  fs::path err(const std::string& name) const { return dir_ / (name + ".stderr"); }

  fs::path dir_;
  fs::path link_;
};

/// The count KEY=N in a `status` reply ("ok sent=… dropped=… late=… …"); nullopt if absent.
std::optional<std::uint64_t> sim_status_count(const std::string& reply, const std::string& key) {
  const std::size_t at = reply.find(" " + key + "=");
  if (at == std::string::npos) return std::nullopt;
  return std::stoull(reply.substr(at + key.size() + 2));
}

/// The sets the running sim counted as not sent: dropped (the pty was full) plus late (its
/// thread fell more than 1 s behind and skipped deadlines). Each used up its sequence number,
/// so it is a gap the reader sees; a loaded machine may cause both (app/docs/sim.md, status).
std::uint64_t sim_sets_not_sent(SimProcess& sim) {
  const std::string status = sim.command("status");
  const std::optional<std::uint64_t> dropped = sim_status_count(status, "dropped");
  const std::optional<std::uint64_t> late = sim_status_count(status, "late");
  EXPECT_TRUE(dropped && late) << status;
  return dropped.value_or(0) + late.value_or(0);
}

std::uint32_t seq_of_reply(const std::string& reply) {
  const std::size_t at = reply.rfind("from seq ");
  return at == std::string::npos ? 0U : static_cast<std::uint32_t>(std::stoul(reply.substr(at + 9)));
}

TEST_F(SimCli, PrintsTheContractStreamsAndAnswersEveryCommand) {
  SimProcess sim({"--modbus-port", "0", "--link", link_.string()}, err("sim"));
  const std::optional<Contract> c = read_contract(sim);
  ASSERT_TRUE(c);
  EXPECT_EQ(c->serial.rfind("/dev/pts/", 0), 0U) << c->serial;
  EXPECT_EQ(c->modbus_host, "127.0.0.1");
  EXPECT_NE(c->modbus_port, 0);
  EXPECT_EQ(fs::read_symlink(link_).string(), c->serial);

  Board board(link_.string());
  ASSERT_TRUE(board.port().open().ok()) << board.port().last_error().message;
  ASSERT_TRUE(board.port().start().ok());
  const std::vector<daq::RawSample> first = board.frames(100);
  ASSERT_EQ(first.size(), 100U);
  EXPECT_EQ(first.front().channel_count, 8);  // the default block n4-octa

  const std::string stuck = sim.command("fault 2 stuck");
  EXPECT_EQ(stuck.rfind("ok", 0), 0U) << stuck;
  const std::uint32_t from = seq_of_reply(stuck);
  EXPECT_GT(from, 0U) << stuck;
  std::vector<daq::RawSample> after;
  for (int tries = 0; tries < 100 && after.size() < 50; ++tries) {
    for (const daq::RawSample& s : board.frames(10)) {
      if (s.seq >= from) after.push_back(s);
    }
  }
  ASSERT_GE(after.size(), 50U);
  for (const daq::RawSample& s : after) {
    EXPECT_EQ(s.counts[2], after.front().counts[2]);  // sensor 2 = channels 3 and 4 (1-based)
    EXPECT_EQ(s.counts[3], after.front().counts[3]);
    EXPECT_NE(s.status & daq::status_bit::kFaultInjected, 0);
  }

  for (const char* bad : {"bogus", "fault 9 stuck", "fault 2 bias-step", "fault 2 stuck 3", "fault 2 melt",
                          "fault 1 dropout 1.5", "noise -1", "clear 0", ""}) {
    const std::string reply = sim.command(bad);
    EXPECT_EQ(reply.rfind("error: ", 0), 0U) << "'" << bad << "' → " << reply;
  }
  for (const char* good : {"fault 1 bias-step 0.5", "fault 3 bias-ramp 0.01", "fault 4 dead-zero", "fault 4 dead-rail",
                           "fault 1 noise 3", "fault 1 scale 1.02", "fault 3 dropout 0.1", "noise 2"}) {
    const std::string reply = sim.command(good);
    EXPECT_EQ(reply.rfind("ok", 0), 0U) << "'" << good << "' → " << reply;
  }
  const std::string status = sim.command("status");
  EXPECT_EQ(status.rfind("ok ", 0), 0U) << status;
  EXPECT_NE(status.find("faults=1:bias-step:0.5;1:noise:3;1:scale:1.02;2:stuck"), std::string::npos) << status;
  EXPECT_NE(status.find("noise=2"), std::string::npos) << status;
  EXPECT_NE(status.find("rate_Hz=500"), std::string::npos) << status;
  EXPECT_EQ(sim.command("clear 2").rfind("ok", 0), 0U);
  EXPECT_EQ(sim.command("clear").rfind("ok", 0), 0U);
  EXPECT_NE(sim.command("status").find("faults=none"), std::string::npos);

  // The table answers on the printed Modbus endpoint.
  rig::TableControllerConfig tc;
  tc.link.endpoint = daq::ModbusTcpEndpoint{c->modbus_host, c->modbus_port};
  rig::TableController table(tc);
  ASSERT_TRUE(table.connect().ok());
  rig::TableStatus ts;
  EXPECT_TRUE(table.poll_status(ts).ok());
  table.disconnect();

  // EOF on stdin does not stop the sim.
  sim.close_stdin();
  EXPECT_EQ(board.frames(100).size(), 100U);
  EXPECT_FALSE(sim.wait_exit(100ms));

  sim.signal(SIGINT);
  EXPECT_EQ(sim.wait_exit(), 0) << sim.stderr_text();
  EXPECT_FALSE(fs::exists(fs::symlink_status(link_)));  // the link went with the sim
}

TEST_F(SimCli, ASerialPortFollowsTheLinkAcrossASimRestart) {
  auto sim = std::make_unique<SimProcess>(std::vector<std::string>{"--modbus-port", "0", "--link", link_.string()},
                                          err("sim1"));
  ASSERT_TRUE(read_contract(*sim));
  Board board(link_.string());
  ASSERT_TRUE(board.port().open().ok()) << board.port().last_error().message;
  ASSERT_TRUE(board.port().start().ok());
  // 2 s of sets, so that the restarted sim's numbers are well below the old ones.
  const std::vector<daq::RawSample> before = board.frames(1000);
  ASSERT_EQ(before.size(), 1000U);
  const daq::serial::DecoderCounters c0 = board.decoder().counters();
  // Every set missing from what was read is one the sim counted as not sent (its counters only
  // grow, so asking after the reading bounds what the reading saw). Unloaded both are 0.
  EXPECT_LE(c0.missing_sets, sim_sets_not_sent(*sim));
  EXPECT_EQ(c0.crc_errors, 0U);
  EXPECT_EQ(c0.malformed, 0U);

  // Unplug: SIGTERM stops the sim cleanly, the pty master closes, the port notices.
  sim->signal(SIGTERM);
  EXPECT_EQ(sim->wait_exit(), 0) << sim->stderr_text();
  EXPECT_TRUE(board.wait_disconnect(5s));
  EXPECT_EQ(board.port().counters().disconnects, 1U);
  EXPECT_FALSE(fs::exists(fs::symlink_status(link_)));

  // Replug: a new sim at the same --link; the same SerialPort reopens it.
  sim = std::make_unique<SimProcess>(std::vector<std::string>{"--modbus-port", "0", "--link", link_.string()},
                                     err("sim2"));
  ASSERT_TRUE(read_contract(*sim));
  const std::vector<daq::RawSample> again = board.frames(100, 10s);
  ASSERT_EQ(again.size(), 100U) << "frames did not flow again after the restart";
  EXPECT_GE(board.port().counters().reconnects, 1U);
  const daq::serial::DecoderCounters c1 = board.decoder().counters();
  // The new sim counts from 0 again: a restart, not a gap of ~2³² sets.
  EXPECT_EQ(c1.sequence_restarts, c0.sequence_restarts + 1);
  // Not a wrap-around "gap" of ~4e9 sets: what the decoder counts as missing since c0 is the
  // two sims' own losses (none unloaded, a few hundred after a stall of a second); a million
  // is far above any such loss and far below a wrap.
  EXPECT_LT(c1.missing_sets - c0.missing_sets, 1'000'000U);
  EXPECT_LT(again.front().seq, before.back().seq);
  // The new stream is whole but for sets the new sim counted as not sent.
  const std::uint64_t span = again.back().seq - again.front().seq + 1;
  EXPECT_LE(span - again.size(), sim_sets_not_sent(*sim)) << "seq " << again.front().seq << " to " << again.back().seq;

  sim->signal(SIGTERM);
  EXPECT_EQ(sim->wait_exit(), 0) << sim->stderr_text();
}

/// A block file whose two axes span only a plane.
std::string bad_block_file() {
  const std::string path = testing::TempDir() + "sim_cli_bad_block.toml";
  std::ofstream(path) << "[[sensor]]\naxis = [1, 0, 0]\n[[sensor]]\naxis = [0, 1, 0]\n";
  return path;
}

TEST_F(SimCli, BadOptionsAreRefusedWithTheOptionAndWhatToDo) {
  struct Case {
    std::vector<std::string> args;
    int exit_code;
    std::string message;
  };
  const std::vector<Case> cases = {
      {{"--rate", "5"}, 2, "--rate 5 is out of range 10..2000"},
      {{"--rate", "2500"}, 2, "--rate 2500 is out of range"},
      {{"--block", "no-such-block"}, 2, "no-such-block"},
      {{"--modbus-port", "70000"}, 2, "--modbus-port 70000"},
      {{"--can", "vcan0", "--can-base-id", "0x105"}, 2, "--can-base-id 0x105"},
      {{"--can", "vcan0", "--link", "x"}, 2, "--link"},
      // A block file that exists but is malformed: usage (2), as under every subcommand.
      {{"--block", bad_block_file()}, 2, "sim_cli_bad_block.toml"},
  };
  int k = 0;
  for (const Case& c : cases) {
    std::vector<std::string> args = c.args;
    if (c.args[0] != "--modbus-port") args.insert(args.end(), {"--modbus-port", "0"});
    SimProcess sim(args, err("bad" + std::to_string(k++)));
    EXPECT_FALSE(sim.line(5s)) << "printed a contract line for " << c.args[1];
    EXPECT_EQ(sim.wait_exit(), c.exit_code) << c.args[1];
    EXPECT_NE(sim.stderr_text().find(c.message), std::string::npos) << sim.stderr_text();
  }
}

TEST_F(SimCli, APortInUseNamesThePortAndSuggestsAnother) {
  SimProcess first({"--modbus-port", "0"}, err("first"));
  const std::optional<Contract> c = read_contract(first);
  ASSERT_TRUE(c);
  SimProcess second({"--modbus-port", std::to_string(c->modbus_port)}, err("second"));
  EXPECT_EQ(second.wait_exit(), 1);
  const std::string text = second.stderr_text();
  EXPECT_NE(text.find(std::to_string(c->modbus_port)), std::string::npos) << text;
  EXPECT_NE(text.find("--modbus-port"), std::string::npos) << text;
  EXPECT_EQ(first.command("quit").rfind("ok", 0), 0U);
  EXPECT_EQ(first.wait_exit(), 0);
}

TEST_F(SimCli, ACanInterfaceTheKernelLacksIsAClearError) {
  // On these hosts AF_CAN is absent (or vcan9 does not exist): either way the message names the
  // interface and the sim exits with status 1 before printing any contract line.
  SimProcess sim({"--modbus-port", "0", "--can", "vcan9"}, err("can"));
  EXPECT_FALSE(sim.line(5s));
  EXPECT_EQ(sim.wait_exit(), 1);
  EXPECT_NE(sim.stderr_text().find("vcan9"), std::string::npos) << sim.stderr_text();
}

TEST_F(SimCli, BindingBeyondLoopbackWarnsThatModbusHasNoAuthentication) {
  SimProcess sim({"--modbus-port", "0", "--bind", "0.0.0.0"}, err("bind"));
  const std::optional<Contract> c = read_contract(sim);
  ASSERT_TRUE(c);
  EXPECT_EQ(c->modbus_host, "0.0.0.0");
  EXPECT_EQ(sim.command("quit"), "ok quit");
  EXPECT_EQ(sim.wait_exit(), 0);
  EXPECT_NE(sim.stderr_text().find("no authentication"), std::string::npos) << sim.stderr_text();
}

}  // namespace
