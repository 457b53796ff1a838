#pragma once
/// What every report `redlab` writes shares (the study's, app/study/report.hpp, and the session
/// report's, app/report/session_report_writer.hpp): numbers for Markdown tables and for CSV
/// cells, the estimators' display names, the output directory, and files written whole or not
/// at all (a temporary name, then a rename).

#include <array>
#include <filesystem>
#include <string>

#include "redlab/estimators/estimator_bank.hpp"

namespace redlab::app {

/// Display names of the bank's estimators, in bank order, with the brief's equation numbers.
extern const std::array<const char*, estimators::kBankEstimatorCount> kEstimatorDisplayNames;

/// A number for a Markdown table: three significant digits ("1.23e-05"), "n/a" for NaN, "∞".
std::string report_number(double x);

/// A CSV number: full precision (it reads back as the same double), empty for NaN (spreadsheets
/// read an empty cell as missing), "inf"/"-inf".
std::string csv_number(double x);

/// A CSV text cell, quoted when it holds a comma, a quote or a newline.
std::string csv_field(const std::string& s);

/// A command-line argument in single quotes when it needs them, for the "reproduce with" lines.
std::string shell_quoted(const std::string& s);

/// Creates `dir` (and its parents) when missing. Throws std::runtime_error naming it when it
/// cannot be made or a file of that name is in the way.
void make_report_dir(const std::filesystem::path& dir);

/// Writes `text` to `path` through `path`.tmp and a rename, so a reader sees the old file or the
/// whole new one. Throws std::runtime_error naming the file and the reason (the temporary file is
/// removed).
void write_report_file(const std::filesystem::path& path, const std::string& text);

}  // namespace redlab::app
