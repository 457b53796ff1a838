#pragma once
/// A still capture: T seconds of consecutive raw sample sets with the tilt table at rest, for the
/// noise characterisation (`redlab noise`, estimators/noise.hpp). One more client of the Session
/// (session.hpp): it reads the table in the session's snapshots, takes every raw set from a
/// SampleTap (sample_tap.hpp) and the table's state at that set's time from Session::truth_at(),
/// with the calibration wizard's collection rules (calibration_wizard.hpp).
///
/// What it does, in order:
///   1. Waits until the table is homed, in position and idle, without e-stop or fault (the
///      session's snapshot). A table that is reachable and not homed is homed once
///      (StillCaptureOptions::home_table). While the table link is down or in error it says so
///      and keeps waiting, up to table_timeout_s.
///   2. Lead-in: lead_in_s of sets whose truth says the table was at rest (truth_at: the polls
///      that bracket the set and the one before them all at rest with the same angles). A set
///      whose truth is not yet known (the poll after it has not arrived) waits for the next poll.
///   3. Collects N = round(seconds · rate) consecutive sets, rate = the session's configured rate
///      (SessionConfig::rate_Hz), or when that is unknown the rate measured over the lead-in on the
///      board's clock. Every set must have its truth at rest at the lead-in's last angles (within
///      kPositionTolerance_rad), follow its predecessor's sequence number, and not carry the
///      saturated status bit; the tap must not drop a set.
///   4. Measures the sample rate from the capture's own device times: (N − 1)/(t_last − t_first)
///      on the board's clock (device_time_us), not the configured figure.
/// Anything else refuses the capture with a StillCaptureError naming what happened, when (the
/// set's sequence number and the time into the capture), and what to do. Samples are never
/// mixed across a disturbance: a capture is one still stretch or nothing.
///
/// Threads: capture_still() blocks the calling thread (it is a consumer: a front end's worker
/// thread, or a command-line tool's main thread) and owns its tap for the call. It calls
/// `progress` from that thread every StillCaptureOptions::period (at least 5 times a second);
/// returning false aborts the capture (StillCaptureProblem::kAborted). Acquisition never waits
/// for it: a consumer slower than the tap's 8 s of room loses sets, which refuses the capture.
/// Set-up and consumer code: allocates (the N-column matrix once, when collection starts).

#include <chrono>
#include <cstdint>
#include <functional>
#include <stdexcept>
#include <string>

#include <Eigen/Core>

#include "redlab/estimators/types.hpp"
#include "redlab/rig/session.hpp"

namespace redlab::rig {

struct StillCaptureOptions {
  /// Length of the capture (s), > 0; seconds · rate must be at least kMinStillSamples.
  double seconds{60.0};
  /// Sets at rest skipped before the capture starts (s, ≥ 0): the block's mechanical settling on
  /// a table that has just arrived. The truth rule already waits for three polls at rest.
  double lead_in_s{0.5};
  /// Longest wait for the table to be homed and in position, and then at rest by its truth (s).
  double table_timeout_s{30.0};
  /// No new sample set, or no new table poll for the sets waiting on their truth, for this long
  /// refuses the capture: the board link or the table's polls stopped (s).
  double stall_timeout_s{2.0};
  /// Home a table that is reachable, not homed and idle (once), as the calibration wizard does.
  bool home_table{true};
  /// Period of the loop that drains the tap, checks the session and calls `progress`; 1 … 200 ms.
  std::chrono::milliseconds period{50};
};

/// Fewest sets a capture may hold: estimators::estimate_noise needs 8, and a rate needs two.
inline constexpr long long kMinStillSamples = 16;

enum class StillCapturePhase : std::uint8_t {
  kWaitingForTable,  ///< step 1: the table is not yet homed, in position and idle
  kLeadIn,           ///< step 2: the table is in position; waiting for lead_in_s of sets at rest
  kCollecting,       ///< step 3
  kDone,
};
/// "waiting for the table", "lead-in", "collecting", "done".
const char* to_string(StillCapturePhase phase) noexcept;

/// What a front end shows, at one instant.
struct StillCaptureProgress {
  StillCapturePhase phase{StillCapturePhase::kWaitingForTable};
  long long collected{0};    ///< sets kept so far
  long long target{0};       ///< N (0 while waiting for the table when the rate is not known yet)
  double collected_s{0.0};   ///< collected / rate (s)
  double target_s{0.0};      ///< the capture's length (s)
  double waited_s{0.0};      ///< time spent in the current phase (s, host clock)
  std::string message;       ///< what it is doing or waiting for
};

/// Why a capture was refused.
enum class StillCaptureProblem : std::uint8_t {
  kAborted,        ///< the progress callback returned false
  kTableLink,      ///< the table could not be reached (its link is down or in error) in time
  kTableNotReady,  ///< reached, but not homed, in position and at rest in time (e-stop, fault, moving)
  kTableMoved,     ///< the table was not at rest at the capture's angles for a set of the capture
  kTruthLost,      ///< the table's polls stopped: a set's attitude is unknown
  kSamplesLost,    ///< a sequence gap, or a full tap dropped sets
  kSaturated,      ///< a set with the saturated status bit (a channel at a rail)
  kLinkFailed,     ///< the sensor board or simulated rig failed, no sets arrive, or a wrong channel count
  kNoTap,          ///< every one of the session's taps is open
};
/// "aborted", "table link", "table not ready", "table moved", "truth lost", "samples lost",
/// "saturated", "link failed", "no tap".
const char* to_string(StillCaptureProblem problem) noexcept;

/// A refused capture. what() says what happened and what to do.
class StillCaptureError : public std::runtime_error {
 public:
  StillCaptureError(StillCaptureProblem problem, const std::string& message)
      : std::runtime_error(message), problem_(problem) {}
  [[nodiscard]] StillCaptureProblem problem() const noexcept { return problem_; }

 private:
  StillCaptureProblem problem_;
};

/// A still capture of every channel of the session's block.
struct StillCapture {
  /// channels × N raw counts, consecutive sets in time order (counts).
  Eigen::MatrixXd counts;
  /// (N − 1) / (device time of the last set − of the first) (Hz): the board's own clock.
  double sample_rate_Hz{0.0};
  /// The session's configured rate (Hz); 0 when it is not known.
  double configured_rate_Hz{0.0};
  /// Device time from the first set to the last (s).
  double device_span_s{0.0};
  /// The table's angles during the capture (rad), at rest, the mean of the sets' truth.
  TableAngles table_angles{};
  /// The specific force a resting block measures there, in block axes (m/s²).
  Vec3 f_inB{Vec3::Zero()};
  std::uint32_t first_seq{0};  ///< sequence numbers of the first and last set
  std::uint32_t last_seq{0};
  double first_host_s{0.0};    ///< session time of the first and last set (s)
  double last_host_s{0.0};
};

/// Called every StillCaptureOptions::period with the progress; false aborts the capture.
using StillCaptureCallback = std::function<bool(const StillCaptureProgress&)>;

/// Captures options.seconds of still data from `session`, which must be started (it has a table
/// link then). Blocks the calling thread; see the header comment for the rules. Throws
/// StillCaptureError when the capture is refused, and std::invalid_argument for options that
/// cannot work (seconds not positive, period outside 1 … 200 ms, fewer than kMinStillSamples
/// sets) or a session that was not started.
StillCapture capture_still(Session& session, const StillCaptureOptions& options,
                           const StillCaptureCallback& progress = {});

}  // namespace redlab::rig
