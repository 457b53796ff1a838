#include "redlab/rig/sample_file.hpp"

#include <algorithm>
#include <charconv>
#include <cmath>
#include <system_error>

#include "redlab/estimators/number_text.hpp"
#include "redlab/rig/block_file.hpp"

namespace redlab::rig {
namespace {

using estimators::number_text;

enum class Separator { kComma, kWhitespace };

/// One field of a line: its text (trimmed, quotes kept) and 1-based byte column.
struct Field {
  std::string_view text;
  int column{1};
};

bool is_blank(char c) { return c == ' ' || c == '\t'; }

std::string_view trim(std::string_view s, std::size_t& lead) {
  lead = 0;
  while (lead < s.size() && is_blank(s[lead])) {
    ++lead;
  }
  std::size_t end = s.size();
  while (end > lead && is_blank(s[end - 1])) {
    --end;
  }
  return s.substr(lead, end - lead);
}

void split(std::string_view content, Separator sep, std::vector<Field>& out) {
  out.clear();
  if (sep == Separator::kWhitespace) {
    std::size_t i = 0;
    while (i < content.size()) {
      while (i < content.size() && is_blank(content[i])) {
        ++i;
      }
      if (i == content.size()) {
        break;
      }
      const std::size_t start = i;
      while (i < content.size() && !is_blank(content[i])) {
        ++i;
      }
      out.push_back({content.substr(start, i - start), static_cast<int>(start) + 1});
    }
    return;
  }
  std::size_t start = 0;
  while (true) {
    const std::size_t comma = content.find(',', start);
    const std::string_view piece =
        content.substr(start, comma == std::string_view::npos ? std::string_view::npos : comma - start);
    std::size_t lead = 0;
    const std::string_view text = trim(piece, lead);
    out.push_back({text, static_cast<int>(start + lead) + 1});
    if (comma == std::string_view::npos) {
      return;
    }
    start = comma + 1;
  }
}

std::string_view unquote(std::string_view f) {
  if (f.size() >= 2 && f.front() == '"' && f.back() == '"') {
    return f.substr(1, f.size() - 2);
  }
  return f;
}

/// Parses a whole field as a number (non-finite values included: the caller refuses them).
bool parse_number(std::string_view f, double& value) {
  f = unquote(f);
  if (f.size() > 1 && f[0] == '+' && f[1] != '-' && f[1] != '+') {
    f.remove_prefix(1);
  }
  if (f.empty()) {
    return false;
  }
  const auto [ptr, ec] = std::from_chars(f.data(), f.data() + f.size(), value);
  return ec == std::errc() && ptr == f.data() + f.size();
}

class Parser {
 public:
  Parser(std::string_view text, const std::string& source, const SampleFileOptions& options)
      : text_(text), source_(source), options_(options) {}

  SampleRecording run() {
    if (!(options_.max_interval_deviation > 0.0)) {
      throw SampleFileError(source_ + ": max_interval_deviation = " + number_text(options_.max_interval_deviation) +
                            " must be positive (+inf accepts any increasing times)");
    }
    if (text_.substr(0, 3) == "\xEF\xBB\xBF") {
      text_.remove_prefix(3);
    }
    std::size_t pos = 0;
    int line_no = 0;
    while (pos < text_.size()) {
      std::size_t eol = text_.find('\n', pos);
      if (eol == std::string_view::npos) {
        eol = text_.size();
      }
      std::string_view line = text_.substr(pos, eol - pos);
      pos = eol + 1;
      ++line_no;
      if (!line.empty() && line.back() == '\r') {
        line.remove_suffix(1);
      }
      const std::size_t hash = line.find('#');
      const std::string_view content = hash == std::string_view::npos ? line : line.substr(0, hash);
      if (std::all_of(content.begin(), content.end(), is_blank)) {
        continue;
      }
      take_line(content, line_no);
    }
    return finish();
  }

 private:
  std::string where(int line, int column) const {
    return source_ + ":" + std::to_string(line) + ":" + std::to_string(column) + ": ";
  }

  /// "column 3 ('ay')", or "column 1 (time)".
  std::string column_name(std::size_t c) const {
    std::string name;
    if (c < header_.size()) {
      name = "'" + header_[c] + "'";
    } else {
      name = c == 0 ? "time" : "channel " + std::to_string(c);
    }
    return "column " + std::to_string(c + 1) + " (" + name + ")";
  }

  std::string columns_text(std::size_t n) const {
    return std::to_string(n) + (n == 1 ? " column" : " columns");
  }

  void take_line(std::string_view content, int line_no) {
    if (!separator_known_) {
      separator_ = content.find(',') != std::string_view::npos ? Separator::kComma : Separator::kWhitespace;
      separator_known_ = true;
      separator_line_ = line_no;
    }
    split(content, separator_, fields_);
    if (!header_decided_) {
      header_decided_ = true;
      double v = 0.0;
      const bool all_numbers =
          std::all_of(fields_.begin(), fields_.end(), [&](const Field& f) { return parse_number(f.text, v); });
      if (!all_numbers) {
        header_line_ = line_no;
        for (const Field& f : fields_) {
          if (unquote(f.text).empty()) {
            throw SampleFileError(where(line_no, f.column) + "empty column name in the header; name every column, "
                                                             "the time first");
          }
          header_.emplace_back(unquote(f.text));
        }
        return;
      }
    }
    if (separator_ == Separator::kComma) {
      for (std::size_t c = 0; c < fields_.size(); ++c) {
        const Field& f = fields_[c];
        if (f.text.empty()) {
          throw SampleFileError(where(line_no, f.column) + "empty field (" + column_name(c) +
                                "); every column of a sample needs a number");
        }
        if (std::any_of(f.text.begin(), f.text.end(), is_blank) && f.text.front() != '"') {
          throw SampleFileError(where(line_no, f.column) + "'" + std::string(f.text) + "' holds spaces: the file is " +
                                "comma-separated (line " + std::to_string(separator_line_) +
                                "), so separate every column with a comma");
        }
      }
    }
    if (columns_ == 0) {
      columns_ = fields_.size();
      first_data_line_ = line_no;
      if (header_line_ > 0 && header_.size() != columns_) {
        throw SampleFileError(where(line_no, 1) + columns_text(columns_) + ", but the header (line " +
                              std::to_string(header_line_) + ") names " + std::to_string(header_.size()) +
                              "; give one name per column, the time first");
      }
      if (columns_ < 2) {
        throw SampleFileError(where(line_no, 1) +
                              "only 1 column; a sample file has the time (s) and then one column per channel");
      }
    } else if (fields_.size() != columns_) {
      const int column = fields_.size() > columns_ ? fields_[columns_].column
                                                   : fields_.back().column + static_cast<int>(fields_.back().text.size());
      throw SampleFileError(where(line_no, column) + columns_text(fields_.size()) + ", expected " +
                            std::to_string(columns_) + " (the time and " + std::to_string(columns_ - 1) +
                            (columns_ == 2 ? " channel" : " channels") + ", as on line " +
                            std::to_string(first_data_line_) + ")");
    }
    for (std::size_t c = 0; c < columns_; ++c) {
      const Field& f = fields_[c];
      double v = 0.0;
      if (!parse_number(f.text, v)) {
        throw SampleFileError(where(line_no, f.column) + "'" + std::string(f.text) + "' is not a number (" +
                              column_name(c) + "); only the first content line may be a header");
      }
      if (!std::isfinite(v)) {
        throw SampleFileError(where(line_no, f.column) + "'" + std::string(f.text) + "' is not a finite number (" +
                              column_name(c) + "); remove or repair the sample");
      }
      if (c == 0) {
        if (!time_.empty() && !(v > time_.back())) {
          throw SampleFileError(where(line_no, f.column) + "time " + number_text(v) +
                                " s is not after the previous sample's " + number_text(time_.back()) + " s (line " +
                                std::to_string(lines_.back()) +
                                "); times must increase: sort the file or remove the repeated sample");
        }
        time_.push_back(v);
      } else {
        values_.push_back(v);
      }
    }
    lines_.push_back(line_no);
  }

  SampleRecording finish() {
    if (time_.empty()) {
      throw SampleFileError(source_ + ": no samples (only " +
                            std::string(header_line_ > 0 ? "a header, " : "") +
                            "comments and blank lines); a sample file has one line per sample: the time (s), then "
                            "one column per channel");
    }
    if (time_.size() < 2) {
      throw SampleFileError(where(lines_[0], 1) +
                            "only one sample; the sample rate needs at least two (and a calibration many more)");
    }
    SampleRecording rec;
    rec.source = source_;
    const std::size_t n = columns_ - 1;
    if (header_line_ > 0) {
      rec.time_name = header_[0];
      rec.channel_names.assign(header_.begin() + 1, header_.end());
    } else {
      for (std::size_t i = 0; i < n; ++i) {
        rec.channel_names.push_back("ch" + std::to_string(i + 1));
      }
    }
    std::vector<double> dt(time_.size() - 1);
    for (std::size_t k = 0; k + 1 < time_.size(); ++k) {
      dt[k] = time_[k + 1] - time_[k];
    }
    std::vector<double> sorted = dt;
    const std::size_t mid = sorted.size() / 2;
    std::nth_element(sorted.begin(), sorted.begin() + static_cast<std::ptrdiff_t>(mid), sorted.end());
    double median = sorted[mid];
    if (sorted.size() % 2 == 0) {
      median = 0.5 * (median + *std::max_element(sorted.begin(), sorted.begin() + static_cast<std::ptrdiff_t>(mid)));
    }
    double sum2 = 0.0;
    std::size_t worst = 0;
    for (std::size_t k = 0; k < dt.size(); ++k) {
      const double d = std::abs(dt[k] - median) / median;
      sum2 += d * d;
      if (d > std::abs(dt[worst] - median) / median) {
        worst = k;
      }
    }
    rec.median_interval_s = median;
    rec.sample_rate_Hz = 1.0 / median;
    rec.interval_jitter_rms = std::sqrt(sum2 / static_cast<double>(dt.size()));
    rec.interval_deviation_max = std::abs(dt[worst] - median) / median;
    if (rec.interval_deviation_max > options_.max_interval_deviation) {
      throw SampleFileError(where(lines_[worst + 1], 1) + "the time step from the previous sample (line " +
                            std::to_string(lines_[worst]) + ") is " + number_text(dt[worst]) +
                            " s, " + number_text(std::round(rec.interval_deviation_max * 1000.0) / 10.0) +
                            " % off the median step " + number_text(median) + " s (allowed " +
                            number_text(options_.max_interval_deviation * 100.0) +
                            " %): a gap or a change of rate; the still-interval detection needs a uniform rate, so "
                            "split the file there or resample it");
    }
    rec.time_s = std::move(time_);
    rec.line = std::move(lines_);
    rec.samples = Eigen::Map<const Eigen::MatrixXd>(values_.data(), static_cast<Eigen::Index>(n),
                                                    static_cast<Eigen::Index>(rec.time_s.size()));
    return rec;
  }

  std::string_view text_;
  const std::string& source_;
  const SampleFileOptions& options_;
  Separator separator_{Separator::kWhitespace};
  bool separator_known_{false};
  int separator_line_{0};
  bool header_decided_{false};
  int header_line_{0};
  std::vector<std::string> header_;
  std::size_t columns_{0};
  int first_data_line_{0};
  std::vector<Field> fields_;
  std::vector<double> time_;
  std::vector<double> values_;  // sample-major: the channels of one sample are contiguous
  std::vector<int> lines_;
};

}  // namespace

SampleRecording parse_sample_text(std::string_view text, const std::string& source_name,
                                  const SampleFileOptions& options) {
  return Parser(text, source_name, options).run();
}

SampleRecording load_sample_file(const std::filesystem::path& path, const SampleFileOptions& options) {
  return parse_sample_text(
      read_config_file<SampleFileError>(path, "sample", "give the path of a CSV or text file of raw samples"),
      path.string(), options);
}

}  // namespace redlab::rig
