// The dashboard's frame (app/run/dashboard.hpp) fed to a small model of a terminal written for this
// test: a grid of cells with the cursor movements the dashboard may use. Writing past the last
// column (the terminal would wrap) and moving below the last row (it would scroll) are counted,
// so each test asserts that the frame fits, and then what is on screen at 80×24 and 160×48.
#include <gtest/gtest.h>

#include <cmath>
#include <string>
#include <string_view>
#include <vector>

#include <fmt/format.h>

#include "redlab/estimators/block.hpp"
#include "run/dashboard.hpp"

namespace redlab::app {
namespace {

/// A VT100 subset: printable UTF-8 text, CR, LF, and CSI H (cursor position), K (erase in line),
/// J (erase in display) and m (colours, ignored). Anything else is counted in `unknown`.
class TerminalModel {
 public:
  TerminalModel(int columns, int rows) : columns_(columns), rows_(rows) {
    cells_.assign(static_cast<std::size_t>(rows), std::vector<std::string>(static_cast<std::size_t>(columns), "#"));
  }

  void feed(std::string_view bytes) {
    for (std::size_t i = 0; i < bytes.size();) {
      const char c = bytes[i];
      if (c == '\x1b') {
        i = csi(bytes, i);
      } else if (c == '\r') {
        col_ = 0;
        ++i;
      } else if (c == '\n') {
        line_feed();
        ++i;
      } else {
        std::size_t end = i + 1;
        while (end < bytes.size() && (static_cast<unsigned char>(bytes[end]) & 0xC0U) == 0x80U) ++end;
        put(std::string(bytes.substr(i, end - i)));
        i = end;
      }
    }
  }

  /// The screen's rows, trailing blanks removed.
  [[nodiscard]] std::vector<std::string> rows() const {
    std::vector<std::string> out;
    for (const std::vector<std::string>& r : cells_) {
      std::string line;
      for (const std::string& cell : r) line += cell;
      line.erase(line.find_last_not_of(' ') + 1);
      out.push_back(line);
    }
    return out;
  }

  int wraps{0};    ///< characters written past the last column
  int scrolls{0};  ///< line feeds on the last row
  int unknown{0};  ///< sequences the model does not know

 private:
  void line_feed() {
    if (row_ + 1 >= rows_) {
      ++scrolls;
      cells_.erase(cells_.begin());
      cells_.emplace_back(static_cast<std::size_t>(columns_), " ");
    } else {
      ++row_;
    }
  }
  void put(std::string ch) {
    if (col_ >= columns_) {  // deferred wrap, as xterm and tmux do it
      ++wraps;
      col_ = 0;
      line_feed();
    }
    cells_[static_cast<std::size_t>(row_)][static_cast<std::size_t>(col_)] = std::move(ch);
    ++col_;
  }
  void erase(int row, int from, int to) {
    for (int c = from; c < to; ++c) cells_[static_cast<std::size_t>(row)][static_cast<std::size_t>(c)] = " ";
  }
  std::size_t csi(std::string_view b, std::size_t i) {
    if (i + 1 >= b.size() || b[i + 1] != '[') {
      ++unknown;
      return i + 1;
    }
    std::size_t j = i + 2;
    std::vector<int> params{0};
    bool any = false;
    while (j < b.size() && ((b[j] >= '0' && b[j] <= '9') || b[j] == ';')) {
      if (b[j] == ';') {
        params.push_back(0);
      } else {
        params.back() = params.back() * 10 + (b[j] - '0');
        any = true;
      }
      ++j;
    }
    if (j >= b.size()) {
      ++unknown;
      return j;
    }
    const char final = b[j];
    const int p0 = params[0];
    switch (final) {
      case 'H':
        row_ = std::max(1, p0) - 1;
        col_ = std::max(1, params.size() > 1 ? params[1] : 1) - 1;
        if (row_ >= rows_ || col_ >= columns_) ++unknown;
        row_ = std::min(row_, rows_ - 1);
        col_ = std::min(col_, columns_ - 1);
        break;
      case 'K':
        if (p0 == 2) {
          erase(row_, 0, columns_);
        } else if (p0 == 0) {
          erase(row_, std::min(col_, columns_ - 1), columns_);
        } else {
          ++unknown;
        }
        break;
      case 'J':
        if (p0 == 0) {
          erase(row_, std::min(col_, columns_ - 1), columns_);
          for (int r = row_ + 1; r < rows_; ++r) erase(r, 0, columns_);
        } else if (p0 == 2) {
          for (int r = 0; r < rows_; ++r) erase(r, 0, columns_);
        } else {
          ++unknown;
        }
        break;
      case 'm':
        break;
      default:
        ++unknown;
    }
    (void)any;
    return j + 1;
  }

  int columns_;
  int rows_;
  int row_{0};
  int col_{0};
  std::vector<std::vector<std::string>> cells_;
};

/// A session at rest on a level table: every estimate at the truth, readings as a perfect unit on
/// each axis gives them, a homed table, and a log of `messages` lines "log line K".
struct Bench {
  explicit Bench(const std::string& preset, int messages = 30) : block(estimators::make_preset(preset)) {
    static constexpr const char* kNames[] = {"no-redundancy", "least-squares", "max-likelihood",
                                             "bayesian",      "kalman",        "neural-net"};
    snap.have_sample = true;
    snap.truth.known = true;
    snap.truth.at_rest = true;
    snap.truth.f_inB = Vec3(0.0, 0.0, kG_mps2);
    for (std::size_t k = 0; k < snap.sample.bank.estimators.size(); ++k) {
      snap.sample.bank.estimators[k].name = kNames[k];
      snap.sample.bank.estimators[k].status = estimators::Status::kOk;
      snap.sample.bank.estimators[k].estimate.f_inB = snap.truth.f_inB;
    }
    const int n = block.channel_count();
    snap.sample.channel_count = n;
    snap.sample.raw.channel_count = static_cast<std::uint8_t>(n);
    snap.sample.raw.seq = 4321;
    for (int c = 0; c < n; ++c) {
      snap.sample.raw.counts[static_cast<std::size_t>(c)] = 40000 + c;
      snap.sample.y_mps2[static_cast<std::size_t>(c)] = block.axis_inB(c).dot(snap.truth.f_inB) + 0.001 * c;
    }
    snap.sample.mask = block.all_channels();
    estimators::FdiResult& fdi = snap.sample.bank.fdi;
    fdi.state = estimators::FdiState::kMonitoring;
    fdi.mode = estimators::FdiMode::kDetectAndIsolate;
    fdi.mask = block.all_channels();
    fdi.statistic = 4.2;
    fdi.threshold = 20.52;
    fdi.cusum = 1.5;
    fdi.cusum_threshold = 10.12;
    snap.have_stats = true;
    snap.link.frames = 12345;
    snap.link.sets_processed = 12345;
    snap.table.connected = true;
    snap.table.have_status = true;
    snap.table.endpoint = "tcp 127.0.0.1:40000 unit 1";
    snap.table.status.homed = true;
    snap.table.status.in_position = true;
    snap.table.last_message = "table: in position at roll 0.000° pitch 0.000°";
    data.source = "simulated rig (pid 4242, serial /dev/pts/9, modbus 127.0.0.1:40000)";
    data.calibration = "nominal conversion";
    data.block = &block;
    data.rate_Hz = 100.0;
    data.t_s = 12.3;
    data.session = &snap;
    data.next_fault = "bias-step 1.0";
    for (int k = 1; k <= messages; ++k) data.messages.push_back(fmt::format("log line {}", k));
  }

  /// The frame drawn at columns × rows over a screen full of '#'.
  TerminalModel draw(int columns, int rows) {
    data.columns = columns;
    data.rows = rows;
    TerminalModel t(columns, rows);
    t.feed(render_dashboard(data));
    return t;
  }

  static constexpr double kG_mps2 = 9.80665;  ///< standard gravity (m/s²)
  estimators::Block block;
  rig::SessionSnapshot snap;
  DashboardData data;
};

int row_starting(const std::vector<std::string>& rows, std::string_view prefix) {
  for (std::size_t r = 0; r < rows.size(); ++r) {
    if (rows[r].rfind(prefix, 0) == 0) return static_cast<int>(r);
  }
  return -1;
}

int row_containing(const std::vector<std::string>& rows, std::string_view text) {
  for (std::size_t r = 0; r < rows.size(); ++r) {
    if (rows[r].find(text) != std::string::npos) return static_cast<int>(r);
  }
  return -1;
}

std::string joined(const std::vector<std::string>& rows) {
  std::string all;
  for (const std::string& r : rows) all += r + "\n";
  return all;
}

/// The rows at the bottom are the newest log lines, oldest first; returns how many there are.
int log_rows_at_bottom(const std::vector<std::string>& rows, int newest) {
  int n = 0;
  for (int r = static_cast<int>(rows.size()) - 1; r >= 0; --r, ++n) {
    if (rows[static_cast<std::size_t>(r)] != fmt::format("  log line {}", newest - n)) break;
  }
  return n;
}

TEST(Dashboard, EightyByTwentyFourKeepsTitleHeadersAndLogWithoutWrappingOrScrolling) {
  Bench b("n4-octa");
  const TerminalModel t = b.draw(80, 24);
  EXPECT_EQ(t.wraps, 0);
  EXPECT_EQ(t.scrolls, 0);
  EXPECT_EQ(t.unknown, 0);
  const std::vector<std::string> rows = t.rows();
  ASSERT_EQ(rows.size(), 24U);
  EXPECT_EQ(row_starting(rows, "RedLab live  t = 12.3 s  block n4-octa:45"), 0) << joined(rows);
  EXPECT_GE(row_starting(rows, "estimator "), 0) << joined(rows);
  for (const char* name : {"no-redundancy", "least-squares", "max-likelihood", "bayesian", "kalman", "neural-net",
                           "truth", "FDI monitoring", "    mask ## ## ## ## (8/8)", "link  lost 0", "table in-position",
                           "sensor [1] S1", "q quit"}) {
    EXPECT_GE(row_starting(rows, name), 0) << name << "\n" << joined(rows);
  }
  EXPECT_GE(log_rows_at_bottom(rows, 30), kMinLogRows) << joined(rows);
  // Every cell of the screen was written: nothing of what was there before (the '#'s) is left.
  EXPECT_EQ(joined(rows).find("##########"), std::string::npos) << joined(rows);
}

TEST(Dashboard, OneSixtyByFortyEightShowsEverythingWithTheReadingsBesideTheEstimators) {
  Bench b("n4-octa");
  b.data.show_readings = true;
  const TerminalModel t = b.draw(160, 48);
  EXPECT_EQ(t.wraps, 0);
  EXPECT_EQ(t.scrolls, 0);
  EXPECT_EQ(t.unknown, 0);
  const std::vector<std::string> rows = t.rows();
  EXPECT_EQ(row_starting(rows, "RedLab live"), 0);
  const int header = row_starting(rows, "estimator ");
  ASSERT_GE(header, 0) << joined(rows);
  EXPECT_NE(rows[static_cast<std::size_t>(header)].find("channel"), std::string::npos) << joined(rows);
  for (const char* label : {"S1.a", "S1.b", "S2.a", "S2.b", "S3.a", "S3.b", "S4.a", "S4.b"}) {
    EXPECT_GE(row_containing(rows, label), 0) << label;
  }
  for (const char* text : {"calibration: nominal conversion", "alarms 0 (cleared 0)", "      table: in position",
                           "keys: ←/→ roll", "A: re-admit every excluded sensor"}) {
    EXPECT_GE(row_containing(rows, text), 0) << text << "\n" << joined(rows);
  }
  // The link's counters fold to the width; all of them are there, the last one included.
  EXPECT_GE(row_containing(rows, "CAN frames 0"), 0) << joined(rows);
  EXPECT_GE(log_rows_at_bottom(rows, 30), 8) << joined(rows);
}

TEST(Dashboard, BelowEightyByTwentyFourTheScreenSaysWhatItNeeds) {
  Bench b("n4-octa");
  for (const auto& [columns, rows] : {std::pair{79, 24}, std::pair{80, 23}, std::pair{40, 10}}) {
    const TerminalModel t = b.draw(columns, rows);
    EXPECT_EQ(t.wraps, 0) << columns << "×" << rows;
    EXPECT_EQ(t.scrolls, 0) << columns << "×" << rows;
    std::string text;
    for (const std::string& r : t.rows()) text += r + " ";
    EXPECT_NE(text.find(fmt::format("this terminal is {} × {} characters;", columns, rows)), std::string::npos)
        << text;
    EXPECT_NE(text.find("needs at least 80 × 24."), std::string::npos) << text;
    EXPECT_EQ(text.find("estimator"), std::string::npos) << text;
  }
}

TEST(Dashboard, ReadingsPanelAtEightyByTwentyFourKeepsItsHeaderEveryChannelAndTheLog) {
  Bench b("n4-octa");
  b.data.show_readings = true;
  const TerminalModel t = b.draw(80, 24);
  EXPECT_EQ(t.wraps, 0);
  EXPECT_EQ(t.scrolls, 0);
  const std::vector<std::string> rows = t.rows();
  EXPECT_EQ(row_starting(rows, "RedLab live"), 0);
  const int header = row_starting(rows, "channel ");
  ASSERT_GE(header, 0) << joined(rows);
  for (int c = 0; c < 8; ++c) {
    EXPECT_EQ(rows[static_cast<std::size_t>(header + 1 + c)].rfind(b.block.channel_label(c), 0), 0U) << joined(rows);
  }
  EXPECT_GE(log_rows_at_bottom(rows, 30), kMinLogRows) << joined(rows);
}

TEST(Dashboard, ReadingsOfSixteenChannelsFitTheSmallestScreen) {
  // kMaxChannels = 16 channels is the largest panel: title, header and 16 rows.
  Bench b("cone:16");
  b.data.show_readings = true;
  const TerminalModel t = b.draw(80, 24);
  EXPECT_EQ(t.wraps, 0);
  EXPECT_EQ(t.scrolls, 0);
  const std::vector<std::string> rows = t.rows();
  EXPECT_EQ(row_starting(rows, "RedLab live"), 0);
  EXPECT_GE(row_starting(rows, "channel "), 0) << joined(rows);
  EXPECT_GE(row_starting(rows, "S16 "), 0) << joined(rows);
  EXPECT_GE(log_rows_at_bottom(rows, 30), kMinLogRows) << joined(rows);
}

TEST(Dashboard, ReadingsShowCountsMetresPerSecondSquaredAndWhatTheAxisSeesOfTheTruth) {
  Bench b("n4-octa");
  b.data.show_readings = true;
  b.snap.sample.mask = b.block.all_channels().minus(b.block.channels_of(1));
  const std::vector<std::string> rows = b.draw(100, 30).rows();
  // Every axis of the half-octahedron lies on the 54.74° cone about z, so on a level table each
  // sees g·cos(54.74°) = g/√3 of the truth: 5.6619 m/s².
  const double expected_mps2 = Bench::kG_mps2 / std::sqrt(3.0);
  for (int c = 0; c < 8; ++c) {
    const int r = row_starting(rows, b.block.channel_label(c) + " ");
    ASSERT_GE(r, 0) << joined(rows);
    const std::string& row = rows[static_cast<std::size_t>(r)];
    const std::string want = fmt::format("{:<8} {:>8} {:>10.4f} {:>10.4f} {:>+10.4f}  {}", b.block.channel_label(c),
                                         40000 + c, expected_mps2 + 0.001 * c, expected_mps2, 0.001 * c,
                                         c == 2 || c == 3 ? "excluded" : "in");
    EXPECT_EQ(row, want);
  }
  // Without a truth (the table moves) there is nothing to expect.
  b.snap.truth.at_rest = false;
  const std::vector<std::string> moving = b.draw(100, 30).rows();
  const int r = row_starting(moving, "S1.a ");
  ASSERT_GE(r, 0);
  EXPECT_EQ(moving[static_cast<std::size_t>(r)],
            fmt::format("{:<8} {:>8} {:>10.4f} {:>10} {:>10}  in", "S1.a", 40000, expected_mps2, "-", "-"));
}

TEST(Dashboard, AFailedComponentAndLongLogLinesStayInTheirRows) {
  Bench b("n4-octa");
  b.snap.components.push_back({"tilt table", rig::ComponentState::kError,
                               "cannot connect to tcp 127.0.0.1:40000 unit 1: Connection refused; retried every 2 s"});
  b.data.messages.push_back(std::string(300, 'x') + "\nsecond line");
  const TerminalModel t = b.draw(80, 24);
  EXPECT_EQ(t.wraps, 0);
  EXPECT_EQ(t.scrolls, 0);
  const std::vector<std::string> rows = t.rows();
  EXPECT_GE(row_starting(rows, "tilt table: cannot connect"), 0) << joined(rows);
  EXPECT_EQ(rows.back(), "  " + std::string(78, 'x'));
}

// Issue 8 §5: a loss names its cause, so that a student knows whether it is the PC or the rig. The
// figures are rig::ReaderTiming's as the reader publishes them; the words are rig::loss_cause_text's.
TEST(Dashboard, LostSetsWithALateReaderBlameThisPcAndSayHowFarBehindItFell) {
  Bench b("n4-octa");
  b.snap.link.sequence_gaps = 1;
  b.snap.link.sets_missed = 120;
  b.snap.sample.reader.lag_at_loss_us = 40'400;  // shown rounded to whole ms
  b.snap.sample.reader.lag_max_us = 40'400;
  const TerminalModel t = b.draw(80, 24);
  EXPECT_EQ(t.wraps, 0);
  EXPECT_EQ(t.scrolls, 0);
  const std::vector<std::string> rows = t.rows();
  EXPECT_GE(row_starting(rows, "link  lost 120"), 0) << joined(rows);
  EXPECT_GE(row_starting(rows, "    sets lost: this PC is overloaded (the reader fell 40 ms behind)"), 0)
      << joined(rows);
  EXPECT_EQ(row_containing(rows, "skipped"), -1) << joined(rows);
}

TEST(Dashboard, LostSetsWithDamagedFramesAndAReaderOnTimeBlameTheLinkNotThePc) {
  Bench b("n4-octa");
  b.snap.link.crc_errors = 3;
  b.snap.link.sequence_gaps = 3;
  b.snap.link.sets_missed = 3;
  b.snap.sample.reader.lag_at_loss_us = 300;  // 0.3 ms: on time
  b.data.simulated = false;
  const std::vector<std::string> rows = b.draw(100, 30).rows();
  EXPECT_GE(row_starting(rows, "    sets lost: the link damaged frames (crc errors 3, malformed 0, oversize 0)"), 0)
      << joined(rows);
  EXPECT_EQ(row_containing(rows, "overloaded"), -1) << joined(rows);
}

TEST(Dashboard, GapsWithNothingDamagedAndTheReaderOnTimeBlameTheSenderAndNoLossSaysNothing) {
  Bench b("n4-octa");
  EXPECT_EQ(row_containing(b.draw(100, 30).rows(), "sets lost:"), -1);
  b.snap.link.sequence_gaps = 1;
  b.snap.link.sets_missed = 7;
  b.data.simulated = false;
  EXPECT_GE(row_starting(b.draw(100, 30).rows(), "    sets lost: the board skipped them while the reader was on time"),
            0);
  b.data.simulated = true;
  EXPECT_GE(row_starting(b.draw(100, 30).rows(), "    sets lost: the simulated rig skipped them"), 0);
}

TEST(Dashboard, TheLinkCountersSayWhichSchedulingTheReaderGotAndItsLag) {
  Bench b("n4-octa");
  b.snap.sample.reader.scheduling = {rig::ReaderPriority::kRealtime, 1, 10, 0};  // SCHED_FIFO is 1 on Linux
  b.snap.sample.reader.lag_us = 120;
  b.snap.sample.reader.lag_max_us = 2'345;
  std::vector<std::string> rows = b.draw(160, 48).rows();
  EXPECT_GE(row_starting(rows, "    reader real-time (SCHED_FIFO 10), 0.1 ms behind (at most 2.3 ms)"), 0)
      << joined(rows);
  b.snap.sample.reader.scheduling = {rig::ReaderPriority::kNotPermitted, 0, 0, 1};
  rows = b.draw(160, 48).rows();
  EXPECT_GE(row_starting(rows, "    reader normal priority (no RLIMIT_RTPRIO; see app/docs/run.md)"), 0)
      << joined(rows);
}

TEST(Dashboard, FitWidthCountsCellsNotBytesAndKeepsColoursOff) {
  EXPECT_EQ(display_width("f_x m/s²"), 8);
  EXPECT_EQ(display_width("\x1b[1mFDI\x1b[0m ←/→"), 7);
  EXPECT_EQ(fit_width("plain", 10), "plain");
  EXPECT_EQ(fit_width("m/s² ok", 4), "m/s²");
  EXPECT_EQ(fit_width("\x1b[31mred text\x1b[0m", 3), "\x1b[31mred\x1b[0m\x1b[0m");
  EXPECT_EQ(fit_width("a\tb\nc", 5), "a b c");
}

}  // namespace
}  // namespace redlab::app
