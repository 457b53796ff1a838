#pragma once
/// The one error path of every `redlab` subcommand. A subcommand's body throws a CommandError (or
/// lets a library exception through); run_subcommand() prints "redlab NAME: message" on stderr
/// and ends the process with the exit status below. The statuses are documented once, in
/// app/docs/exit-codes.md; every command page links there.

#include <functional>
#include <stdexcept>
#include <string>

#include <CLI/CLI.hpp>

namespace redlab::app {

/// Exit statuses of every subcommand (app/docs/exit-codes.md).
enum ExitCode : int {
  kExitOk = 0,
  /// The command ran but did not fully succeed: samples were lost, a scheduled command failed,
  /// the table refused a command, or a computation failed.
  kExitFailure = 1,
  /// The command line cannot be carried out: an unknown subcommand or option, a bad value, or a
  /// file named on the command line that is missing or malformed (block, rig, study files).
  kExitUsage = 2,
  /// A device or link failed: no connection, a lost link, no reply in time, the simulated rig died.
  kExitLink = 3,
  /// `redlab table move --wait`: the wait ran out before the table was in position.
  kExitNotInPosition = 4,
  /// Stopped by SIGINT, SIGTERM or SIGHUP (128 + SIGINT).
  kExitInterrupted = 130,
};

/// An error that ends a subcommand with `code`; what() says what was wrong and what to do.
class CommandError : public std::runtime_error {
 public:
  CommandError(ExitCode code, const std::string& message) : std::runtime_error(message), code_(code) {}
  [[nodiscard]] ExitCode code() const noexcept { return code_; }

 private:
  ExitCode code_;
};

/// A mistake in the command line or in a file it names (exit 2).
class UsageError : public CommandError {
 public:
  explicit UsageError(const std::string& message) : CommandError(kExitUsage, message) {}
};

/// A device, link or simulated rig that failed (exit 3).
class LinkError : public CommandError {
 public:
  explicit LinkError(const std::string& message) : CommandError(kExitLink, message) {}
};

/// Runs `body` as subcommand `name`'s callback. A CommandError prints its message and exits with
/// its code; std::invalid_argument (a value the libraries refused) and the errors of files named
/// on the command line (estimators::BlockError, rig::BlockFileError, rig::RigFileError,
/// rig::StudyFileError) count as usage errors, and so does a
/// rig::SessionFileError for a session file that exists or is not a readable session (one that
/// cannot be written exits 1); any other exception exits 1. A body that returns
/// a non-zero code exits with it, without a message (the body printed its own summary). CLI11's
/// own exceptions pass through untouched. "Exits" means: prints "redlab NAME: message" on stderr
/// and throws CLI::RuntimeError(code), which main() returns.
void run_subcommand(const std::string& name, const std::function<ExitCode()>& body);

}  // namespace redlab::app
