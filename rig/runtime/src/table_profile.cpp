#include "redlab/rig/table_profile.hpp"

#include <algorithm>
#include <cmath>
#include <stdexcept>
#include <utility>

#include <fmt/format.h>

#include "redlab/estimators/number_text.hpp"
#include "redlab/rig/table_text.hpp"

namespace redlab::rig {

namespace {
/// Degrees rounded to the table's register resolution (0.001°), as the command text shows them.
std::string degrees_text(double rad) { return estimators::number_text(std::round(rad * kRadToDeg * 1e3) / 1e3); }
}  // namespace

bool table_holds(const TableView& view, const TableAngles& target) noexcept {
  if (!view.connected || !view.have_status) return false;
  const TableStatus& s = view.status;
  if (!s.homed || s.moving || !s.in_position || s.estop || s.fault != TableFault::kNone) return false;
  const auto near = [](double a, double b) { return std::abs(a - b) <= kPositionTolerance_rad; };
  return near(s.target.roll_rad, target.roll_rad) && near(s.target.pitch_rad, target.pitch_rad) &&
         near(s.actual.roll_rad, target.roll_rad) && near(s.actual.pitch_rad, target.pitch_rad);
}

SessionCommand move_command(const TableAngles& angles, std::optional<double> speed_rad_s) {
  SessionCommand c;
  c.kind = SessionCommand::Kind::kTable;
  c.text = "move " + degrees_text(angles.roll_rad) + " " + degrees_text(angles.pitch_rad);
  if (speed_rad_s) c.text += " " + degrees_text(*speed_rad_s);
  c.table.kind = TableRequest::Kind::kMove;
  c.table.angles = angles;
  c.table.speed_rad_s = speed_rad_s;
  c.table.label = c.text;
  return c;
}

TableProfilePlayer::TableProfilePlayer(std::vector<PlanPosition> positions) : positions_(std::move(positions)) {
  if (positions_.empty()) throw std::invalid_argument("a table profile needs at least one position");
  status_.count = static_cast<int>(positions_.size());
}

std::string TableProfilePlayer::prefix() const {
  const PlanPosition& p = positions_[static_cast<std::size_t>(status_.position)];
  return fmt::format("profile: {}/{} '{}'", status_.position + 1, status_.count, p.name);
}

void TableProfilePlayer::submit_move(Session& session, std::vector<std::string>& messages) {
  const PlanPosition& p = positions_[static_cast<std::size_t>(status_.position)];
  move_id_ = session.submit(move_command(p.angles, p.speed_rad_s));
  move_accepted_ = false;
  left_reported_ = false;
  status_.phase = Phase::kMoving;
  status_.message = fmt::format("{}: moving to {}", prefix(), angles_text(p.angles));
  messages.push_back(status_.message);
}

void TableProfilePlayer::step(Session& session, const SessionSnapshot& snap, std::vector<std::string>& messages) {
  switch (status_.phase) {
    case Phase::kStarting:
      // A table still homing (the simulated rig homes at start-up) or not homed would refuse the
      // move: the profile starts once it is homed and idle.
      if (!snap.table.have_status || !snap.table.status.homed || snap.table.status.moving) {
        if (!waiting_reported_ && !session.config().table.home_on_start && snap.table.have_status &&
            !snap.table.status.homed && !snap.table.status.homing) {
          waiting_reported_ = true;
          messages.push_back("profile: waiting for the table to be homed (home it: the h key, or --at 0:home)");
        }
        return;
      }
      submit_move(session, messages);
      return;
    case Phase::kMoving: {
      const PlanPosition& p = positions_[static_cast<std::size_t>(status_.position)];
      if (!move_accepted_) {
        const std::optional<CommandOutcome> o = session.outcome(move_id_);
        if (!o || o->status == CommandStatus::kPending) return;
        if (o->status != CommandStatus::kOk) {
          status_.phase = Phase::kFailed;
          status_.message = fmt::format("{}: {} {}: {}; the profile stops here", prefix(), o->command,
                                        to_string(o->status), o->text);
          messages.push_back(status_.message);
          return;
        }
        move_accepted_ = true;
      }
      if (!table_holds(snap.table, p.angles)) return;
      status_.phase = Phase::kDwelling;
      dwell_end_s_ = snap.t_s + p.dwell_s;
      status_.dwell_left_s = p.dwell_s;
      status_.message = fmt::format("{}: in position, holding {} s", prefix(), estimators::number_text(p.dwell_s));
      messages.push_back(status_.message);
      return;
    }
    case Phase::kDwelling: {
      const PlanPosition& p = positions_[static_cast<std::size_t>(status_.position)];
      status_.dwell_left_s = std::max(0.0, dwell_end_s_ - snap.t_s);
      if (!left_reported_ && snap.table.have_status && !table_holds(snap.table, p.angles)) {
        left_reported_ = true;
        messages.push_back(fmt::format("{}: the table left the position ({}) during the dwell", prefix(),
                                       table_state_word(snap.table.status)));
      }
      if (snap.t_s < dwell_end_s_) return;
      ++status_.position;
      if (status_.position == status_.count) {
        status_.phase = Phase::kDone;
        status_.dwell_left_s = 0.0;
        status_.message = fmt::format("profile: done, {} positions played", status_.count);
        messages.push_back(status_.message);
        return;
      }
      submit_move(session, messages);
      return;
    }
    case Phase::kDone:
    case Phase::kFailed:
      return;
  }
}

}  // namespace redlab::rig
