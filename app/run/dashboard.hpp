#pragma once
// The terminal dashboard of `redlab run`: one full screen of text with ANSI sequences, built
// from a Session snapshot (estimates, FDI, link, table, truth, statistics) and the latest FDI
// events of the session's log. Pure formatting: no I/O, no state; the caller draws the string
// (RawTerminal::draw) about ten times a second.

#include <deque>
#include <string>
#include <vector>

#include "redlab/estimators/block.hpp"
#include "redlab/rig/live_pipeline.hpp"
#include "redlab/rig/session.hpp"

namespace redlab::app {

struct DashboardData {
  std::string source;        ///< "simulated rig (pid 123)" or "rig bench-A"
  std::string calibration;   ///< which calibration is in force
  const estimators::Block* block{nullptr};
  double rate_Hz{0.0};
  double t_s{0.0};
  const rig::SessionSnapshot* session{nullptr};
  std::vector<rig::SessionEvent> fdi_events;  ///< the latest few, oldest first
  int selected_sensor{0};         ///< 0-based
  std::string next_fault;         ///< what `f` injects next, e.g. "bias-step 1.0"
  std::deque<std::string> messages;  ///< newest last
  int columns{100};
  int rows{40};
};

std::string render_dashboard(const DashboardData& d);

/// "■■□□■■■■"-style text of a mask over `channels` channels ('#' working, '.' excluded), with
/// the sensors' boundaries marked by spaces.
std::string mask_text(estimators::ChannelMask mask, const estimators::Block& block);

}  // namespace redlab::app
