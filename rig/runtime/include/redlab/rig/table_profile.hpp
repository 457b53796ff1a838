#pragma once
/// A table profile played through a Session: the positions of a plan file (plan_file.hpp), each
/// moved to and then held for its dwell, in order. `redlab run --profile FILE` drives one, for
/// repeatable group runs; the window will drive the same player.
///
/// How: the player submits a move command (session_command.hpp) for the next position, waits
/// for its outcome and for the table to report itself in position at that target (the session's
/// snapshot), holds it for the dwell, then moves on. The dwell is timed on the session clock from
/// the first snapshot that shows the table in position. A move that is refused or fails ends the
/// profile (kFailed) with the reason; a table that leaves the position during a dwell (another
/// master, a key, an e-stop) is reported once and the dwell goes on — a profile repeats
/// positions, it does not guard them (the calibration wizard does).
///
/// Threads: the object belongs to the caller's thread, which calls step() on its own timer
/// (a dashboard frame, a GUI timer); step() never blocks and never sleeps.

#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include "redlab/rig/plan_file.hpp"
#include "redlab/rig/session.hpp"

namespace redlab::rig {

/// Angle within which a table's target and actual angles count as the commanded ones (rad):
/// ten counts of the angle registers (0.001° each), above the table's settle tolerance.
inline constexpr double kPositionTolerance_rad = 0.01 * kDegToRad;

/// True when the table, as `view` shows it, is homed, not moving, in position, and holding
/// `target` (within kPositionTolerance_rad on both axes), without e-stop or fault.
bool table_holds(const TableView& view, const TableAngles& target) noexcept;

/// The Session command that moves the table to `angles` (rad) at `speed_rad_s` (the link's
/// default when nullopt); its text is the command's text form, "move 0 -90 [SPEED]" in degrees.
SessionCommand move_command(const TableAngles& angles, std::optional<double> speed_rad_s);

class TableProfilePlayer {
 public:
  enum class Phase : std::uint8_t {
    kStarting,  ///< nothing sent yet: waits for the table to be homed and idle
    kMoving,    ///< the move to `position` was submitted; waiting for the table to be there
    kDwelling,  ///< holding `position` until its dwell is over
    kDone,      ///< every position played
    kFailed,    ///< a move was refused or failed (message says which and why)
  };
  struct Status {
    Phase phase{Phase::kStarting};
    int position{0};        ///< 0-based, the one moved to or held (== count when done)
    int count{0};
    double dwell_left_s{0.0};  ///< kDwelling: seconds of the dwell still to go
    std::string message;       ///< the latest thing worth showing
  };

  /// Throws std::invalid_argument for an empty profile.
  explicit TableProfilePlayer(std::vector<PlanPosition> positions);

  /// Advances the profile: submits the next move, notices arrival, ends dwells. Appends a line to
  /// `messages` for each step worth showing ("profile: 2/6 '+x up': moving to roll 0°, pitch
  /// -90°", "profile: 2/6 '+x up': in position, holding 5 s", "profile: done"). `snap` is the
  /// session's snapshot of this frame.
  void step(Session& session, const SessionSnapshot& snap, std::vector<std::string>& messages);

  [[nodiscard]] const Status& status() const noexcept { return status_; }
  [[nodiscard]] bool finished() const noexcept {
    return status_.phase == Phase::kDone || status_.phase == Phase::kFailed;
  }
  [[nodiscard]] const std::vector<PlanPosition>& positions() const noexcept { return positions_; }

 private:
  std::string prefix() const;
  void submit_move(Session& session, std::vector<std::string>& messages);

  std::vector<PlanPosition> positions_;
  Status status_;
  std::uint64_t move_id_{0};
  bool move_accepted_{false};
  double dwell_end_s_{0.0};
  bool left_reported_{false};
  bool waiting_reported_{false};
};

}  // namespace redlab::rig
