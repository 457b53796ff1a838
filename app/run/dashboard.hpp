#pragma once
// The terminal dashboard of `redlab run` (and of `redlab replay --dashboard`): one full screen of
// text with ANSI sequences, built from a Session snapshot (estimates, FDI, link, table, truth,
// statistics, the newest sample set's readings) and the latest events of the session's log. Pure
// formatting: no I/O, no state; the caller draws the string (RawTerminal::draw) about ten times a
// second and at once after the terminal's size changed.
//
// Layout promises (app/docs/run.md, "The dashboard"):
//   - The frame is laid out for d.columns × d.rows and places every row itself (cursor
//     positioning, each row erased and written once), so it never wraps and never scrolls:
//     every line is cut to d.columns character cells.
//   - The title (row 1), the column headers of the table shown and the command log (at least
//     kMinLogRows of its newest lines, at the bottom) are always on screen; the other parts are
//     dropped, least useful first, when the rows run out.
//   - Below kMinDashboardColumns × kMinDashboardRows the frame only says that the terminal is
//     too small and what it needs.

#include <deque>
#include <string>
#include <string_view>
#include <vector>

#include "redlab/estimators/block.hpp"
#include "redlab/rig/live_pipeline.hpp"
#include "redlab/rig/session.hpp"

namespace redlab::app {

/// The smallest terminal the dashboard lays out for (character cells).
inline constexpr int kMinDashboardColumns = 80;
inline constexpr int kMinDashboardRows = 24;
/// Lines of the command log that always stay on screen.
inline constexpr int kMinLogRows = 3;

struct DashboardData {
  std::string source;        ///< "simulated rig (pid 123)" or "rig bench-A"; a replay: its file, date and pace
  /// A recorded session played back (`redlab replay --dashboard`): the title says "RedLab replay",
  /// and the keys line leaves out the table's keys (a recording cannot be moved).
  bool replay{false};
  std::string calibration;   ///< which calibration is in force
  const estimators::Block* block{nullptr};
  double rate_Hz{0.0};
  double t_s{0.0};
  const rig::SessionSnapshot* session{nullptr};
  std::vector<rig::SessionEvent> fdi_events;  ///< the latest few, oldest first
  int selected_sensor{0};         ///< 0-based
  bool simulated{true};           ///< the fault keys (f, c) act on a simulated rig
  bool software_faults{false};    ///< or on a real board's readings, in software (marked as such)
  std::string next_fault;         ///< what `f` injects next on the selected sensor, e.g. "bias-step 1.0"
  bool show_readings{false};      ///< the per-channel readings panel (`p`)
  std::deque<std::string> messages;  ///< the command log, newest last; the newest that fit are shown
  int columns{100};
  int rows{40};
};

std::string render_dashboard(const DashboardData& d);

/// "## .. ## ##"-style text of a mask ('#' working, '.' excluded), with the sensors' boundaries
/// marked by spaces.
std::string mask_text(estimators::ChannelMask mask, const estimators::Block& block);

/// Width of `text` on a terminal, in character cells: an escape sequence (ESC [ … final byte)
/// takes none, every other UTF-8 code point one (the dashboard's text has no wide characters).
int display_width(std::string_view text);

/// `text` cut to at most `columns` cells (display_width), its escape sequences kept; it ends with
/// a colour reset when it holds any escape sequence, so a cut never leaves a colour on.
std::string fit_width(std::string_view text, int columns);

}  // namespace redlab::app
