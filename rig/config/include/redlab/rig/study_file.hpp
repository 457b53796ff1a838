#pragma once
/// Study definitions in TOML (the format is documented in rig/docs/study-file.md), the built-in
/// studies that reproduce the brief's comparisons (rig/studies/*.toml, compiled in), and the
/// thread pool that spreads a study's runs over the cores.

#include <filesystem>
#include <span>
#include <stdexcept>
#include <string>
#include <string_view>

#include "redlab/estimators/study.hpp"

namespace redlab::rig {

/// A study file that cannot be used. what() names the file, the line and the field, and says
/// what to change.
class StudyFileError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

/// Parses a study from TOML text. `source_name` is used in messages (usually the path); block
/// files named in the study are looked up relative to `base_dir`. The study's name is its `name`
/// key, or `default_name` without one (a file's stem: a copy of a study is named after its file);
/// with neither it is refused. The result has passed redlab::validate(); its errors are rethrown
/// as StudyFileError naming the source.
estimators::StudyDefinition parse_study_toml(std::string_view text, const std::string& source_name,
                                 const std::filesystem::path& base_dir = ".", const std::string& default_name = "");

/// Reads and parses a study file; without a `name` key the study is named after the file's stem.
estimators::StudyDefinition load_study_file(const std::filesystem::path& path);

/// A study shipped with RedLab.
struct BuiltinStudy {
  std::string_view name;   ///< e.g. "ml-vs-ls"
  std::string title;       ///< its title line
  std::string_view toml;   ///< the definition, as in rig/studies/<name>.toml
};

/// The built-in studies, in a fixed order.
std::span<const BuiltinStudy> builtin_studies();

/// A study argument as a user types it: a built-in name or a path to a TOML file. Throws
/// StudyFileError listing the built-in names when it is neither.
estimators::StudyDefinition resolve_study(std::string_view name_or_path);

/// A ParallelFor on `threads` worker threads (≥ 1; 1 runs on the calling thread). Tasks are
/// handed out one at a time from a shared counter, so uneven tasks still fill every thread.
estimators::ParallelFor thread_parallel_for(int threads);

}  // namespace redlab::rig
