#pragma once
// The bench window as `redlab gui` opens it: the BenchWindow's frame and 3D view, with the live
// charts and the calibration pages under the 3D view and the panels (connection, table,
// estimators, fault detection, fault injection, recording) in its side dock, each wired to the
// window's Session, CommandPort, ViewSelection and style. GUI thread only.

#include <memory>

#include "redlab/rig/recorder.hpp"
#include "redlab/rig/session.hpp"
#include "window/bench_window.hpp"
#include "window/command_port.hpp"

namespace redlab::gui {

struct BenchViewsOptions {
  /// What the recording panel knows of the bench (rig file, calibration file, seed, command line).
  rig::RecordingInfo recording;
  /// Without the charts (a benchmark's baseline: the same scene with the charts hidden).
  bool charts{true};
  /// Without the calibration pages.
  bool wizard{true};
  /// The Session is a replay (SessionConfig::replay): no calibration pages and no fault injection
  /// (the recorded table takes no commands and the recorded sets carry their faults), and no
  /// recording panel (a seek backward replaces the Session, which would cut a recording short).
  bool replay{false};
};

/// Adds the charts, the calibration pages and the panels to `window` (over `session`, which
/// must outlive it; `port` sends the panels' commands).
void add_bench_views(BenchWindow& window, rig::Session& session, CommandPort& port,
                     const BenchViewsOptions& options = {});

}  // namespace redlab::gui
