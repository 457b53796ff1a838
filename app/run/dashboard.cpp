#include "run/dashboard.hpp"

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

}  // namespace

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
  std::vector<std::string> lines;
  const auto add = [&](std::string s) { lines.push_back(std::move(s)); };
  const estimators::Block& block = *d.block;
  const rig::SessionSnapshot& ss = *d.session;
  const bool have_snapshot = ss.have_sample;
  const rig::PipelineSnapshot& snapshot = ss.sample;
  const bool truth_valid = ss.truth.known && ss.truth.at_rest;
  const Vec3& truth_f_inB = ss.truth.f_inB;

  add(fmt::format("{}RedLab live{}  {}  block {} ({} channels, {} sensors)  {:.0f} Hz  t = {:.1f} s", kBold, kReset,
                  d.source, block.name(), block.channel_count(), block.sensor_count(), d.rate_Hz, d.t_s));
  add(fmt::format("calibration: {}", d.calibration));
  add("");

  add(fmt::format("{}{:<15} {:>10} {:>10} {:>10}   {:>12}  {}{}", kBold, "estimator", "f_x m/s²", "f_y m/s²",
                  "f_z m/s²", "|error| m/s²", "status", kReset));
  if (have_snapshot) {
    for (const estimators::BankEstimate& e : snapshot.bank.estimators) {
      const Vec3& f = e.estimate.f_inB;
      std::string err = "-";
      if (truth_valid && e.status == estimators::Status::kOk) {
        err = fmt::format("{:.4f}", (f - truth_f_inB).norm());
      }
      add(fmt::format("{:<15} {:>10.4f} {:>10.4f} {:>10.4f}   {:>12}  {}", e.name, f.x(), f.y(), f.z(), err,
                      to_string(e.status)));
    }
  } else {
    add("  (waiting for the first sample set)");
  }
  if (truth_valid) {
    add(fmt::format("{:<15} {:>10.4f} {:>10.4f} {:>10.4f}   {:>12}  from the table's angles", "truth",
                    truth_f_inB.x(), truth_f_inB.y(), truth_f_inB.z(), ""));
  } else {
    add(fmt::format("{:<15} {}", "truth", "unknown while the table moves or is not homed (errors not counted)"));
  }
  add("");

  if (have_snapshot) {
    const estimators::FdiResult& r = snapshot.bank.fdi;
    add(fmt::format("{}FDI{} {}{}{}  mode {}  parity |p|² {:8.2f}  threshold {:.2f} (d = {})  CUSUM {:.2f} / {:.2f}",
                    kBold, kReset, fdi_colour(r.state), to_string(r.state), kReset, to_string(r.mode), r.statistic,
                    r.threshold, r.mask.count() - 3, r.cusum, r.cusum_threshold));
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
    add(fmt::format("    mask {} ({}/{})  excluded: {}  candidate: {}", mask_text(r.mask, block), r.mask.count(),
                    block.channel_count(), excluded.empty() ? "none" : excluded, candidate));
  }
  if (ss.have_stats) {
    std::string events;
    for (const rig::SessionEvent& ev : d.fdi_events) {
      if (!ev.fdi) continue;
      events += fmt::format("  {:.2f} s {}", ev.t_s, to_string(ev.fdi->kind));
      if (ev.fdi->sensor >= 0) {
        events += " " + block.sensor(ev.fdi->sensor).name;
      }
    }
    add(fmt::format("    alarms {} (cleared {})  events:{}", ss.stats.alarms, ss.stats.alarms_cleared,
                    events.empty() ? " none" : events));
  }
  add("");

  if (have_snapshot) {
    // The counters as every summary prints them (rig::link_counters_text), folded at their
    // double-space separators to the terminal's width.
    const rig::LinkStats& l = ss.link;
    const std::string text = rig::link_counters_text(l);
    const std::size_t width = d.columns > 20 ? static_cast<std::size_t>(d.columns) - 6 : 74;
    std::string line;
    bool first = true;
    const auto flush = [&] {
      add(fmt::format("{}{}{}  {}", kBold, first ? "link" : "    ", kReset, line));
      first = false;
      line.clear();
    };
    for (std::size_t pos = 0; pos < text.size();) {
      std::size_t next = text.find("  ", pos);
      if (next == std::string::npos) next = text.size();
      const std::string field = text.substr(pos, next - pos);
      if (!line.empty() && line.size() + 2 + field.size() > width) flush();
      line += (line.empty() ? "" : "  ") + field;
      pos = next == text.size() ? next : next + 2;
    }
    if (!line.empty()) flush();
    add(fmt::format("      lost {}{}{}", l.sets_lost() > 0 ? kRed : "", l.sets_lost(), kReset));
  }
  {
    const rig::TableView& t = ss.table;
    if (t.have_status) {
      const rig::TableStatus& s = t.status;
      add(fmt::format("{}table{} {}  {}  actual {}  target {}  fault {}  e-stop {}", kBold, kReset, t.endpoint,
                      table_state_word(s), angles_text(s.actual), angles_text(s.target), rig::to_string(s.fault),
                      s.estop ? "latched" : "no"));
    } else {
      add(fmt::format("{}table{} {}  {}", kBold, kReset, t.endpoint, t.connected ? "connected" : "not connected"));
    }
    if (!t.last_message.empty()) {
      add(fmt::format("      {}", t.last_message));
    }
  }
  add("");
  for (const rig::ComponentView& c : ss.components) {
    if (c.state == rig::ComponentState::kError) {
      add(fmt::format("{}{}: {}{}", kRed, c.name, c.error, kReset));
    }
  }
  add(fmt::format("sensor [{}] {}   f: inject {}   c: clear its faults   a: re-admit excluded sensors",
                  d.selected_sensor + 1, block.sensor(d.selected_sensor).name, d.next_fault));
  add(fmt::format("{}keys: ←/→ roll −/+5°  ↑/↓ pitch +/−5°  h home  s stop  e e-stop  r reset  1-9 sensor  f fault  c "
                  "clear  a re-admit  q quit{}",
                  kDim, kReset));
  for (const std::string& m : d.messages) {
    add("  " + m);
  }

  std::string frame = "\x1b[H";
  int row = 0;
  for (const std::string& l : lines) {
    if (row >= d.rows - 1) {
      break;
    }
    frame += l;
    frame += "\x1b[K\r\n";
    ++row;
  }
  frame += "\x1b[J";
  return frame;
}

}  // namespace redlab::app
