#pragma once
/// Reading raw samples recorded by other tools, so that their recordings can be calibrated
/// (`redlab calibrate --table-free --from FILE`): plain text or CSV, one sample per line.
///
/// ## The format
/// - Each data line is one sample: the time in seconds, then one column per channel, in the
///   block's channel order. The channels' units are whatever the file has (ADC counts, volts):
///   the calibration only needs them consistent; they are not converted.
/// - Separator: if the first line that is not blank or a comment contains a comma, fields are
///   separated by commas (spaces around them are ignored, and an empty field is an error);
///   otherwise by runs of spaces and tabs. Every line uses the same separator.
/// - `#` starts a comment that runs to the end of the line; blank lines are ignored; lines may end
///   in CRLF; a UTF-8 byte-order mark at the start is skipped.
/// - Optional header: if a field of the first content line is not a number, that line names the
///   columns (time first). A field may be enclosed in double quotes, which are removed (a quoted
///   field cannot contain the separator).
/// - Numbers: decimal or scientific notation with a '.' decimal point (as C's strtod in the "C"
///   locale), optionally signed; nan and inf are refused.
/// - Time must increase strictly from line to line. The sample rate is 1 / the median interval;
///   an interval further than SampleFileOptions::max_interval_deviation from the median (a gap,
///   a repeated time stamp's neighbour, a change of rate) is refused, naming its line.
///
/// ## Errors
/// Every refusal is a SampleFileError whose what() starts with "FILE:LINE:COLUMN: " (1-based,
/// the column counted in bytes of the line; "FILE: " when no line is to blame), says what is
/// wrong with which column or channel, and what to do. The first problem is reported.
///
/// Set-up code: allocates, throws; reads the whole file into memory (8 bytes per value).

#include <filesystem>
#include <stdexcept>
#include <string>
#include <string_view>
#include <vector>

#include <Eigen/Core>

namespace redlab::rig {

/// A sample file that cannot be used. what() names file:line:column and says what to change.
class SampleFileError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

struct SampleFileOptions {
  /// Largest allowed |Δt − Δt_median| / Δt_median of any interval between successive samples
  /// (dimensionless, > 0). 0.5 refuses a single dropped sample (Δt twice the median) and
  /// accepts the jitter of host time stamps; +inf accepts any increasing times.
  double max_interval_deviation{0.5};
};

/// A recording read from a sample file.
struct SampleRecording {
  std::string source;                      ///< the file name given, for messages
  std::string time_name;                   ///< header of the time column ("" without a header)
  std::vector<std::string> channel_names;  ///< from the header, else "ch1", "ch2", …
  std::vector<double> time_s;              ///< time of each sample (s), strictly increasing
  /// channels × samples: row i is channel i, column t the sample at time_s[t] (the file's units).
  Eigen::MatrixXd samples;
  std::vector<int> line;                   ///< the file line of each sample (1-based)
  double sample_rate_Hz{0.0};              ///< 1 / median interval (Hz)
  double median_interval_s{0.0};
  /// RMS and largest |Δt − median| / median over the intervals (dimensionless).
  double interval_jitter_rms{0.0};
  double interval_deviation_max{0.0};

  int channel_count() const { return static_cast<int>(samples.rows()); }
  int sample_count() const { return static_cast<int>(samples.cols()); }
};

/// Parses a sample file's text. `source_name` is used in messages (usually the path).
SampleRecording parse_sample_text(std::string_view text, const std::string& source_name,
                                  const SampleFileOptions& options = {});

/// Reads and parses a sample file. A missing or unreadable file is a SampleFileError too.
SampleRecording load_sample_file(const std::filesystem::path& path, const SampleFileOptions& options = {});

}  // namespace redlab::rig
