#pragma once
/// What every TOML file RedLab writes shares (calibration files, noise files, plan files): values
/// in a text that reads back bit for bit, and a write that never leaves half a file.

#include <filesystem>
#include <stdexcept>
#include <string>
#include <string_view>

namespace redlab::rig {

/// A TOML float holding exactly `x` (finite): the shortest round-trip text, always with a '.' or
/// an exponent so that it reads back as a float.
std::string toml_float(double x);
/// A TOML basic string: quotes and backslashes escaped, control characters as \uXXXX.
std::string toml_string(std::string_view s);

/// Why a file could not be written. what() says what failed and what to do, without the path
/// (the caller names the file and its kind).
class FileWriteError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

/// Writes `text` to `path` atomically: a temporary file in the same folder, fsync, rename over
/// the target. On any failure (no such folder, no permission, a full disk) the temporary file is
/// removed, the target is untouched, and FileWriteError is thrown.
void write_file_atomically(const std::filesystem::path& path, std::string_view text);

}  // namespace redlab::rig
