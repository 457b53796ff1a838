#include "run/dashboard.hpp"

#include <algorithm>
#include <initializer_list>

#include <fmt/format.h>

#include "redlab/estimators/fdi.hpp"
#include "run/table_text.hpp"

namespace redlab::app {
namespace {

constexpr const char* kBold = "\x1b[1m";
constexpr const char* kDim = "\x1b[2m";
constexpr const char* kRed = "\x1b[31m";
constexpr const char* kGreen = "\x1b[32m";
constexpr const char* kYellow = "\x1b[33m";
constexpr const char* kReset = "\x1b[0m";

/// How much a part of the screen matters when the rows run out: parts are taken in this order
/// (and in screen order within one priority) while they fit; kAlways parts are always shown.
enum Priority : int {
  kAlways = 0,     ///< title, the table with its column headers, the keys
  kImportant = 1,  ///< FDI state and mask, the link's first line, the table's state, errors
  kUseful = 2,     ///< the calibration line; the estimators while the readings panel is stacked
  kDetail = 3,     ///< alarms and events, the table's last message
  kCounters = 4,   ///< the link's other counters
  kSpacing = 5,    ///< blank lines between the sections
};

/// Log lines the link's other counters and the blank lines make room for (see render_dashboard).
constexpr std::size_t kRoomyLogRows = 8;

/// A part of the screen: consecutive lines that are shown or dropped together.
struct Part {
  std::vector<std::string> lines;
  Priority priority{kAlways};
};

const char* fdi_colour(estimators::FdiState s) {
  switch (s) {
    case estimators::FdiState::kMonitoring:
      return kGreen;
    case estimators::FdiState::kAlarm:
    case estimators::FdiState::kConfirmed:
      return kYellow;
    case estimators::FdiState::kIsolated:
    case estimators::FdiState::kBlind:
      return kRed;
  }
  return kReset;
}

/// End of the escape sequence that starts at text[i] (an ESC): ESC [ parameters final byte
/// (0x40–0x7E), or ESC and one more byte.
std::size_t escape_end(std::string_view text, std::size_t i) {
  if (i + 1 < text.size() && text[i + 1] == '[') {
    std::size_t j = i + 2;
    while (j < text.size() && !(text[j] >= 0x40 && text[j] <= 0x7e)) ++j;
    return std::min(j + 1, text.size());
  }
  return std::min(i + 2, text.size());
}

bool utf8_continuation(char c) { return (static_cast<unsigned char>(c) & 0xC0U) == 0x80U; }

/// The first of `variants` that fits in `columns` cells, else the last (which the frame cuts).
std::string first_fitting(std::initializer_list<std::string> variants, int columns) {
  for (const std::string& v : variants) {
    if (display_width(v) <= columns) return v;
  }
  return *(variants.end() - 1);
}

std::string pad_to(std::string text, int width) {
  const int w = display_width(text);
  if (w < width) text.append(static_cast<std::size_t>(width - w), ' ');
  return text;
}

/// `text` broken at spaces into lines of at most `columns` cells (a longer word is cut).
std::vector<std::string> wrap_words(const std::string& text, int columns) {
  std::vector<std::string> out;
  std::string line;
  std::size_t pos = 0;
  while (pos < text.size()) {
    std::size_t end = text.find(' ', pos);
    if (end == std::string::npos) end = text.size();
    const std::string word = text.substr(pos, end - pos);
    pos = end + 1;
    if (word.empty()) continue;
    if (!line.empty() && display_width(line) + 1 + display_width(word) > columns) {
      out.push_back(line);
      line.clear();
    }
    line += (line.empty() ? "" : " ") + word;
  }
  if (!line.empty()) out.push_back(line);
  return out;
}

/// Every row of the terminal placed and erased, then written with its line cut to the width:
/// the frame never makes the terminal wrap or scroll, whatever was on screen before.
std::string frame_of(const std::vector<std::string>& lines, int columns, int rows) {
  std::string frame;
  for (int r = 0; r < rows; ++r) {
    frame += fmt::format("\x1b[{};1H\x1b[2K", r + 1);
    if (static_cast<std::size_t>(r) < lines.size()) frame += fit_width(lines[static_cast<std::size_t>(r)], columns);
  }
  frame += "\x1b[H";
  return frame;
}

/// The first word pair of the title row.
const char* dashboard_title(const DashboardData& d) { return d.replay ? "RedLab replay" : "RedLab live"; }

std::string too_small_frame(const DashboardData& d) {
  const int columns = std::max(d.columns, 1);
  std::vector<std::string> lines;
  for (const std::string& paragraph :
       {fmt::format("{}: this terminal is {} × {} characters; the dashboard needs at least {} × {}.",
                    dashboard_title(d), d.columns, d.rows, kMinDashboardColumns, kMinDashboardRows),
        std::string("Enlarge the window (the dashboard redraws at once), or press q to quit.")}) {
    for (std::string& l : wrap_words(paragraph, columns)) lines.push_back(std::move(l));
  }
  return frame_of(lines, columns, std::max(d.rows, 1));
}

std::vector<std::string> estimator_lines(const DashboardData& d, bool truth_valid, const Vec3& truth_f_inB) {
  const rig::SessionSnapshot& ss = *d.session;
  std::vector<std::string> lines;
  lines.push_back(fmt::format("{}{:<15} {:>10} {:>10} {:>10}   {:>12}  {}{}", kBold, "estimator", "f_x m/s²",
                              "f_y m/s²", "f_z m/s²", "|error| m/s²", "status", kReset));
  if (ss.have_sample) {
    for (const estimators::BankEstimate& e : ss.sample.bank.estimators) {
      const Vec3& f = e.estimate.f_inB;
      std::string err = "-";
      if (truth_valid && e.status == estimators::Status::kOk) {
        err = fmt::format("{:.4f}", (f - truth_f_inB).norm());
      }
      lines.push_back(fmt::format("{:<15} {:>10.4f} {:>10.4f} {:>10.4f}   {:>12}  {}", e.name, f.x(), f.y(), f.z(),
                                  err, to_string(e.status)));
    }
  } else {
    lines.emplace_back("  (waiting for the first sample set)");
  }
  if (truth_valid) {
    lines.push_back(fmt::format("{:<15} {:>10.4f} {:>10.4f} {:>10.4f}   {:>12}  from the table", "truth",
                                truth_f_inB.x(), truth_f_inB.y(), truth_f_inB.z(), ""));
  } else {
    lines.push_back(fmt::format("{:<15} {}", "truth", "unknown: the table moves or is not homed (no errors counted)"));
  }
  return lines;
}

/// The readings panel: per channel the counts of the newest sample set, its reading in m/s² with
/// the calibration in force, what the channel's axis sees of the truth (axis · f_inB) and the
/// difference, and whether the channel is in the estimates.
std::vector<std::string> readings_lines(const DashboardData& d, bool truth_valid, const Vec3& truth_f_inB) {
  const rig::SessionSnapshot& ss = *d.session;
  const estimators::Block& block = *d.block;
  std::vector<std::string> lines;
  lines.push_back(fmt::format("{}readings{} of sample set {}   expected = axis · truth   (p hides)", kBold, kReset,
                              ss.have_sample ? fmt::format("{}", ss.sample.raw.seq) : std::string("-")));
  lines.push_back(fmt::format("{}{:<8} {:>8} {:>10} {:>10} {:>10}  {}{}", kBold, "channel", "counts", "m/s²",
                              "expected", "difference", "state", kReset));
  if (!ss.have_sample) {
    lines.emplace_back("  (waiting for the first sample set)");
    return lines;
  }
  const int channels = std::min({block.channel_count(), ss.sample.channel_count,
                                 static_cast<int>(ss.sample.raw.channel_count)});
  for (int c = 0; c < channels; ++c) {
    const double y_mps2 = ss.sample.y_mps2[static_cast<std::size_t>(c)];
    std::string expected = "-";
    std::string difference = "-";
    if (truth_valid) {
      const double e_mps2 = block.axis_inB(c).dot(truth_f_inB);
      expected = fmt::format("{:.4f}", e_mps2);
      difference = fmt::format("{:+.4f}", y_mps2 - e_mps2);
    }
    lines.push_back(fmt::format("{:<8} {:>8} {:>10.4f} {:>10} {:>10}  {}", block.channel_label(c),
                                ss.sample.raw.counts[static_cast<std::size_t>(c)], y_mps2, expected, difference,
                                ss.sample.mask.test(c) ? "in" : "excluded"));
  }
  return lines;
}

std::vector<std::string> fdi_lines(const DashboardData& d) {
  const estimators::Block& block = *d.block;
  const estimators::FdiResult& r = d.session->sample.bank.fdi;
  std::vector<std::string> lines;
  const std::string state = fmt::format("{}FDI{} {}{}{}", kBold, kReset, fdi_colour(r.state), to_string(r.state), kReset);
  const int dof = r.mask.count() - 3;
  lines.push_back(first_fitting(
      {fmt::format("{}  mode {}  parity |p|² {:8.2f}  threshold {:.2f} (d = {})  CUSUM {:.2f} / {:.2f}", state,
                   to_string(r.mode), r.statistic, r.threshold, dof, r.cusum, r.cusum_threshold),
       fmt::format("{}  |p|² {:.2f} / {:.2f} (d = {})  CUSUM {:.2f} / {:.2f}  mode {}", state, r.statistic,
                   r.threshold, dof, r.cusum, r.cusum_threshold, to_string(r.mode))},
      d.columns));
  std::string candidate = "-";
  if (r.candidate_sensor >= 0) {
    candidate = fmt::format("{} (GLR {:.1f} vs {:.1f}, {} samples in alarm)", block.sensor(r.candidate_sensor).name,
                            r.glr_best, r.glr_second, r.samples_in_alarm);
  }
  std::string excluded;
  for (int s = 0; s < block.sensor_count(); ++s) {
    bool any_working = false;
    for (const int c : block.sensor(s).channels) {
      any_working = any_working || r.mask.test(c);
    }
    if (!any_working) {
      excluded += (excluded.empty() ? "" : ", ") + block.sensor(s).name;
    }
  }
  lines.push_back(fmt::format("    mask {} ({}/{})  excluded: {}  candidate: {}", mask_text(r.mask, block),
                              r.mask.count(), block.channel_count(), excluded.empty() ? "none" : excluded, candidate));
  return lines;
}

std::string alarms_line(const DashboardData& d) {
  const estimators::Block& block = *d.block;
  std::string events;
  for (const rig::SessionEvent& ev : d.fdi_events) {
    if (!ev.fdi) continue;
    events += fmt::format("  {:.2f} s {}", ev.t_s, to_string(ev.fdi->kind));
    if (ev.fdi->sensor >= 0) {
      events += " " + block.sensor(ev.fdi->sensor).name;
    }
  }
  return fmt::format("    alarms {} (cleared {})  events:{}", d.session->stats.alarms, d.session->stats.alarms_cleared,
                     events.empty() ? " none" : events);
}

/// The link's counters as every summary prints them (rig::link_counters_text), the lost sets
/// first, folded at their double-space separators to the terminal's width.
std::vector<std::string> link_lines(const DashboardData& d) {
  const rig::LinkStats& l = d.session->link;
  const std::string text = rig::link_counters_text(l);
  std::vector<std::string> fields;
  fields.push_back(fmt::format("{}lost {}{}", l.sets_lost() > 0 ? kRed : "", l.sets_lost(), kReset));
  for (std::size_t pos = 0; pos < text.size();) {
    std::size_t next = text.find("  ", pos);
    if (next == std::string::npos) next = text.size();
    fields.push_back(text.substr(pos, next - pos));
    pos = next == text.size() ? next : next + 2;
  }
  const int width = std::max(d.columns - 6, 20);
  std::vector<std::string> lines;
  std::string line;
  const auto flush = [&] {
    lines.push_back(fmt::format("{}{}{}  {}", kBold, lines.empty() ? "link" : "    ", kReset, line));
    line.clear();
  };
  for (const std::string& field : fields) {
    if (!line.empty() && display_width(line) + 2 + display_width(field) > width) flush();
    line += (line.empty() ? "" : "  ") + field;
  }
  if (!line.empty()) flush();
  return lines;
}

/// Why sets were lost (rig::loss_cause_text), one cause a line, in red: "    sets lost: this PC
/// is overloaded (the reader fell 40 ms behind)"; none when nothing was lost.
std::vector<std::string> loss_cause_lines(const DashboardData& d) {
  const rig::ReaderTiming reader = d.session->have_sample ? d.session->sample.reader : rig::ReaderTiming{};
  const std::string causes = rig::loss_cause_text(d.session->link, reader, d.simulated);
  std::vector<std::string> lines;
  for (std::size_t pos = 0; pos < causes.size();) {
    std::size_t next = causes.find("; ", pos);
    if (next == std::string::npos) next = causes.size();
    lines.push_back(fmt::format("    {}{}{}{}", lines.empty() ? "sets lost: " : "           ", kRed,
                                causes.substr(pos, next - pos), kReset));
    pos = next == causes.size() ? next : next + 2;
  }
  return lines;
}

/// The reader's scheduling and lag: "    reader real-time (SCHED_FIFO 10), 0.1 ms behind (at most 2.3 ms)".
std::string reader_line(const DashboardData& d) {
  const rig::ReaderTiming& r = d.session->sample.reader;
  return fmt::format("    reader {}, {:.1f} ms behind (at most {:.1f} ms)", rig::reader_scheduling_text(r.scheduling),
                     static_cast<double>(r.lag_us) * 1e-3, static_cast<double>(r.lag_max_us) * 1e-3);
}

/// The table's state: one line when the terminal is wide enough, else the state and the angles
/// on two.
std::vector<std::string> table_lines(const DashboardData& d) {
  const rig::TableView& t = d.session->table;
  if (!t.have_status) {
    return {fmt::format("{}table{} {}  {}", kBold, kReset, t.endpoint, t.connected ? "connected" : "not connected")};
  }
  const rig::TableStatus& s = t.status;
  const std::string one = fmt::format("{}table{} {}  {}  actual {}  target {}  fault {}  e-stop {}", kBold, kReset,
                                      t.endpoint, table_state_word(s), angles_text(s.actual), angles_text(s.target),
                                      rig::to_string(s.fault), s.estop ? "latched" : "no");
  if (display_width(one) <= d.columns) return {one};
  return {fmt::format("{}table{} {}  fault {}  e-stop {}  {}", kBold, kReset, table_state_word(s),
                      rig::to_string(s.fault), s.estop ? "latched" : "no", t.endpoint),
          fmt::format("      actual {}  target {}", angles_text(s.actual), angles_text(s.target))};
}

std::string sensor_line(const DashboardData& d) {
  const estimators::Block& block = *d.block;
  const std::string& name = block.sensor(d.selected_sensor).name;
  const int n = d.selected_sensor + 1;
  const int count = block.sensor_count();
  if (!d.simulated && !d.software_faults) {
    const char* why_long =
        d.replay ? "(no faults: the recording's sets are replayed)" : "(faults need the simulated rig)";
    const char* why_short = d.replay ? "(no faults: a replay)" : "(no faults: not simulated)";
    return first_fitting({fmt::format("sensor [{}] {}   a: re-admit {}   A: re-admit every excluded sensor   1-{}: "
                                      "select a sensor   {}",
                                      n, name, name, count, why_long),
                          fmt::format("sensor [{}] {}:  a re-admit {}  A re-admit all  1-{} select  {}", n, name,
                                      name, count, why_short)},
                         d.columns);
  }
  // Faults on a real board's readings are marked as software ones.
  const char* how_long = d.simulated ? "" : "   (software faults on the board's readings)";
  const char* how_short = d.simulated ? "" : "  (software faults)";
  return first_fitting({fmt::format("sensor [{}] {}   f: inject {}   c: clear its faults   a: re-admit {}   A: "
                                    "re-admit every excluded sensor   1-{}: select a sensor{}",
                                    n, name, d.next_fault, name, count, how_long),
                        fmt::format("sensor [{}] {}:  f inject {}  c clear  a re-admit {}  A re-admit all  1-{} select{}",
                                    n, name, d.next_fault, name, count, how_short),
                        fmt::format("sensor [{}] {}:  f inject {}  c clear  a re-admit {}  A re-admit all  1-{} select",
                                    n, name, d.next_fault, name, count)},
                       d.columns);
}

std::string keys_line(const DashboardData& d) {
  if (d.replay) {
    return kDim +
           first_fitting({std::string("keys: p readings panel  q quit   (the table is played back: a recording cannot "
                                      "be moved)"),
                          std::string("q quit  p readings  (a recording cannot be moved)")},
                         d.columns) +
           kReset;
  }
  return kDim +
         first_fitting({std::string("keys: ←/→ roll −/+5°  ↑/↓ pitch +/−5°  h home  s stop  e e-stop  r reset  p "
                                    "readings panel  q quit"),
                        std::string("q quit  ←→ roll 5°  ↑↓ pitch 5°  h home  s stop  e e-stop  r reset  p readings")},
                       d.columns) +
         kReset;
}

}  // namespace

int display_width(std::string_view text) {
  int width = 0;
  for (std::size_t i = 0; i < text.size();) {
    if (text[i] == '\x1b') {
      i = escape_end(text, i);
      continue;
    }
    if (!utf8_continuation(text[i])) ++width;
    ++i;
  }
  return width;
}

std::string fit_width(std::string_view text, int columns) {
  std::string out;
  bool escapes = false;
  int width = 0;
  for (std::size_t i = 0; i < text.size();) {
    if (text[i] == '\x1b') {
      const std::size_t end = escape_end(text, i);
      out.append(text.substr(i, end - i));
      escapes = true;
      i = end;
      continue;
    }
    std::size_t end = i + 1;
    while (end < text.size() && utf8_continuation(text[end])) ++end;
    if (width < columns) {
      // A control character (a newline inside a message, a tab) would move the cursor: a space.
      const unsigned char c = static_cast<unsigned char>(text[i]);
      if (c < 0x20 || c == 0x7f) {
        out += ' ';
      } else {
        out.append(text.substr(i, end - i));
      }
      ++width;
    }
    i = end;
  }
  if (escapes) out += kReset;
  return out;
}

std::string mask_text(estimators::ChannelMask mask, const estimators::Block& block) {
  std::string out;
  for (int s = 0; s < block.sensor_count(); ++s) {
    if (s > 0) {
      out += ' ';
    }
    for (const int c : block.sensor(s).channels) {
      out += mask.test(c) ? '#' : '.';
    }
  }
  return out;
}

std::string render_dashboard(const DashboardData& d) {
  if (d.columns < kMinDashboardColumns || d.rows < kMinDashboardRows) return too_small_frame(d);
  const estimators::Block& block = *d.block;
  const rig::SessionSnapshot& ss = *d.session;
  const bool truth_valid = ss.truth.known && ss.truth.at_rest;
  const Vec3& truth_f_inB = ss.truth.f_inB;
  const Part blank{{""}, kSpacing};

  // The parts in screen order; the command log follows them.
  std::vector<Part> parts;
  parts.push_back({{fmt::format("{}{}{}  t = {:.1f} s  block {} ({} channels, {} sensors)  {}  {}", kBold,
                                dashboard_title(d), kReset, d.t_s, block.name(), block.channel_count(),
                                block.sensor_count(),
                                d.rate_Hz > 0.0 ? fmt::format("{:.0f} Hz", d.rate_Hz) : std::string("rate unknown"),
                                d.source)},
                   kAlways});
  parts.push_back({{fmt::format("calibration: {}", d.calibration)}, kUseful});
  parts.push_back(blank);
  std::vector<std::string> estimator_rows = estimator_lines(d, truth_valid, truth_f_inB);
  if (d.show_readings) {
    std::vector<std::string> readings = readings_lines(d, truth_valid, truth_f_inB);
    int left = 0;
    for (const std::string& l : estimator_rows) left = std::max(left, display_width(l));
    int right = 0;  // the title (the first line) may be cut
    for (std::size_t i = 1; i < readings.size(); ++i) right = std::max(right, display_width(readings[i]));
    if (d.columns >= left + 3 + right) {
      // Side by side: the estimators on the left, the readings on the right with the column
      // headers on one row and the panel's title under its channels.
      std::rotate(readings.begin(), readings.begin() + 1, readings.end());
      std::vector<std::string> both;
      for (std::size_t i = 0; i < std::max(estimator_rows.size(), readings.size()); ++i) {
        std::string l = i < estimator_rows.size() ? estimator_rows[i] : std::string();
        if (i < readings.size()) l = pad_to(std::move(l), left + 3) + readings[i];
        both.push_back(std::move(l));
      }
      parts.push_back({std::move(both), kAlways});
    } else {
      // Stacked: the readings stay, the estimators go first when the rows run out.
      parts.push_back({std::move(estimator_rows), kUseful});
      parts.push_back(blank);
      parts.push_back({std::move(readings), kAlways});
    }
  } else {
    parts.push_back({std::move(estimator_rows), kAlways});
  }
  parts.push_back(blank);
  if (ss.have_sample) parts.push_back({fdi_lines(d), kImportant});
  if (ss.have_stats) parts.push_back({{alarms_line(d)}, kDetail});
  parts.push_back(blank);
  if (ss.have_sample) {
    std::vector<std::string> link = link_lines(d);
    parts.push_back({{link.front()}, kImportant});
    if (std::vector<std::string> cause = loss_cause_lines(d); !cause.empty()) parts.push_back({std::move(cause), kImportant});
    link.erase(link.begin());
    link.push_back(reader_line(d));
    parts.push_back({std::move(link), kCounters});
  }
  parts.push_back({table_lines(d), kImportant});
  if (!ss.table.last_message.empty()) parts.push_back({{"      " + ss.table.last_message}, kDetail});
  parts.push_back(blank);
  {
    Part errors{{}, kImportant};
    for (const rig::ComponentView& c : ss.components) {
      if (c.state == rig::ComponentState::kError) {
        errors.lines.push_back(fmt::format("{}{}: {}{}", kRed, c.name, c.error, kReset));
      }
    }
    if (!errors.lines.empty()) parts.push_back(std::move(errors));
  }
  parts.push_back({{sensor_line(d)}, kImportant});
  parts.push_back({{keys_line(d)}, kAlways});

  // Which parts fit: every kAlways part, then the others by priority while rows are left, with
  // kMinLogRows kept for the log. The link's other counters and the blank lines also leave room
  // for up to kRoomyLogRows lines the log has.
  const int budget = d.rows - kMinLogRows;
  const int roomy_budget =
      d.rows - std::max(kMinLogRows, static_cast<int>(std::min<std::size_t>(d.messages.size(), kRoomyLogRows)));
  std::vector<bool> shown(parts.size(), false);
  int used = 0;
  for (int p = kAlways; p <= kSpacing; ++p) {
    for (std::size_t i = 0; i < parts.size(); ++i) {
      const int size = static_cast<int>(parts[i].lines.size());
      const int limit = p >= kCounters ? roomy_budget : budget;
      if (parts[i].priority == p && (p == kAlways || used + size <= limit)) {
        shown[i] = true;
        used += size;
      }
    }
  }
  std::vector<std::string> lines;
  for (std::size_t i = 0; i < parts.size(); ++i) {
    if (!shown[i]) continue;
    for (const std::string& l : parts[i].lines) lines.push_back(l);
  }
  // The parts that are always shown fit at the minimum size (the largest, a readings panel of
  // kMaxChannels channels, takes 18 rows); should they not, the log still keeps its rows.
  if (static_cast<int>(lines.size()) > budget) lines.resize(static_cast<std::size_t>(std::max(budget, 1)));

  // The command log: its newest lines, in the rows left.
  const std::size_t log_rows = static_cast<std::size_t>(d.rows) - lines.size();
  const std::size_t first = d.messages.size() > log_rows ? d.messages.size() - log_rows : 0;
  for (std::size_t i = first; i < d.messages.size(); ++i) lines.push_back("  " + d.messages[i]);
  return frame_of(lines, d.columns, d.rows);
}

}  // namespace redlab::app
