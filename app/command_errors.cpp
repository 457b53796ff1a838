#include "command_errors.hpp"

#include <cstdio>
#include <exception>

#include "redlab/estimators/block.hpp"
#include "redlab/rig/block_file.hpp"
#include "redlab/rig/rig_file.hpp"
#include "redlab/rig/session_file.hpp"
#include "redlab/rig/study_file.hpp"

namespace redlab::app {
namespace {

[[noreturn]] void fail(const std::string& name, ExitCode code, const char* message) {
  std::fprintf(stderr, "redlab %s: %s\n", name.c_str(), message);
  std::fflush(stderr);
  throw CLI::RuntimeError(code);
}

}  // namespace

void run_subcommand(const std::string& name, const std::function<ExitCode()>& body) {
  ExitCode code = kExitOk;
  try {
    code = body();
  } catch (const CLI::Error&) {
    throw;  // already an exit status (or a parse error) for main()
  } catch (const CommandError& e) {
    fail(name, e.code(), e.what());
  } catch (const estimators::BlockError& e) {
    fail(name, kExitUsage, e.what());  // a preset spec or a block file named on the command line
  } catch (const rig::BlockFileError& e) {
    fail(name, kExitUsage, e.what());
  } catch (const rig::RigFileError& e) {
    fail(name, kExitUsage, e.what());
  } catch (const rig::StudyFileError& e) {
    fail(name, kExitUsage, e.what());
  } catch (const rig::SessionFileError& e) {
    // A session file named on the command line that exists (without --force) or is not a readable
    // session is a usage error; one that cannot be written is a failure.
    using P = rig::SessionFileError::Problem;
    const P p = e.problem();
    const bool usage = p == P::kExists || p == P::kNotFound || p == P::kNotSqlite || p == P::kNotSession ||
                       p == P::kNewerSchema || p == P::kDamaged;
    fail(name, usage ? kExitUsage : kExitFailure, e.what());
  } catch (const std::invalid_argument& e) {
    fail(name, kExitUsage, e.what());
  } catch (const std::exception& e) {
    fail(name, kExitFailure, e.what());
  }
  if (code != kExitOk) {
    throw CLI::RuntimeError(code);
  }
}

}  // namespace redlab::app
