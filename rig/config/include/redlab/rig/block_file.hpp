#pragma once
/// Reading block definitions from TOML files (the file format is documented in
/// rig/docs/block-file.md), and resolving a command-line block argument.

#include <filesystem>
#include <fstream>
#include <sstream>
#include <stdexcept>
#include <string>
#include <string_view>
#include <system_error>

#include "redlab/estimators/block.hpp"

namespace redlab::rig {

/// A block file that cannot be used. what() names the file, the line and the field, and says
/// what to change.
class BlockFileError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

/// Parses a block from TOML text. `source_name` is used in messages (usually the path).
estimators::Block parse_block_toml(std::string_view text, const std::string& source_name);

/// Reads and parses a block file.
estimators::Block load_block_file(const std::filesystem::path& path);

/// A block named inside another file (a rig or study file): a preset spec, or a block file
/// path relative to `base_dir`, the naming file's directory.
estimators::Block resolve_block_relative(std::string_view spec, const std::filesystem::path& base_dir);

/// The whole text of a configuration file. Throws `Error` (a std::runtime_error) naming the path,
/// whether it is missing, a directory or unreadable, and `what_to_do`: "PATH: cannot open the KIND
/// file (no such file); WHAT_TO_DO", "PATH: is a directory, not a KIND file; WHAT_TO_DO".
template <class Error>
std::string read_config_file(const std::filesystem::path& path, std::string_view kind,
                             std::string_view what_to_do);

/// A block argument as a user types it: a preset spec ("n4-octa:30", "cone:6") or a path to a
/// TOML file. Throws BlockError / BlockFileError with a message fit for the terminal.
estimators::Block resolve_block(std::string_view spec_or_path);

template <class Error>
std::string read_config_file(const std::filesystem::path& path, std::string_view kind,
                             std::string_view what_to_do) {
  std::error_code ec;
  if (std::filesystem::is_directory(path, ec)) {
    throw Error(path.string() + ": is a directory, not a " + std::string(kind) + " file; " + std::string(what_to_do));
  }
  std::ifstream in(path, std::ios::binary);
  if (!in) {
    throw Error(path.string() + ": cannot open the " + std::string(kind) + " file (" +
                (std::filesystem::exists(path) ? "permission denied?" : "no such file") + "); " +
                std::string(what_to_do));
  }
  std::ostringstream text;
  text << in.rdbuf();
  return text.str();
}

}  // namespace redlab::rig
