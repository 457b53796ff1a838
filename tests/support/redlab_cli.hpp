#pragma once
// Runs the built `redlab` binary as a user would, for the command-line tests: `redlab ARGS`
// through the shell, stdin from /dev/null, stdout and stderr captured apart, and the exit status.
#include <sys/wait.h>
#include <unistd.h>

#include <array>
#include <cstdio>
#include <filesystem>
#include <string>

#include <gtest/gtest.h>

namespace redlab::test {

struct CliResult {
  int exit_code{-1};  ///< the exit status, or −1 if the process did not exit normally
  std::string out;    ///< stdout
  std::string err;    ///< stderr
};

/// A new, empty folder for one test: NAME_PID under GTest's temporary directory (the process id,
/// so that the same test run twice at once does not share it).
inline std::filesystem::path fresh_dir(const std::string& name) {
  const std::filesystem::path d = std::filesystem::path(testing::TempDir()) / (name + "_" + std::to_string(::getpid()));
  std::filesystem::remove_all(d);
  std::filesystem::create_directories(d);
  return d;
}

/// `p` in single quotes, for a command line.
inline std::string q(const std::filesystem::path& p) { return "'" + p.string() + "'"; }

/// Fails the test, showing `text`, unless `part` is in it.
inline void expect_has(const std::string& text, const std::string& part) {
  EXPECT_NE(text.find(part), std::string::npos) << "missing '" << part << "' in:\n" << text;
}

inline std::string read_stream(std::FILE* f) {
  std::string text;
  std::array<char, 4096> buf{};
  std::size_t n = 0;
  while ((n = std::fread(buf.data(), 1, buf.size(), f)) > 0) text.append(buf.data(), n);
  return text;
}

/// `binary args`, where args is shell syntax (quote what needs it).
inline CliResult run_cli(const std::string& binary, const std::string& args) {
  std::string err_path = testing::TempDir() + "redlab_cli_XXXXXX";
  const int fd = mkstemp(err_path.data());
  EXPECT_GE(fd, 0) << err_path;
  CliResult r;
  if (fd < 0) return r;
  close(fd);
  const std::string cmd = "'" + binary + "' " + args + " </dev/null 2>'" + err_path + "'";
  std::FILE* pipe = popen(cmd.c_str(), "r");
  EXPECT_NE(pipe, nullptr) << cmd;
  if (pipe != nullptr) {
    r.out = read_stream(pipe);
    const int status = pclose(pipe);
    r.exit_code = WIFEXITED(status) ? WEXITSTATUS(status) : -1;
  }
  if (std::FILE* err = std::fopen(err_path.c_str(), "r")) {
    r.err = read_stream(err);
    std::fclose(err);
  }
  std::remove(err_path.c_str());
  return r;
}

}  // namespace redlab::test
