#pragma once
/// The tilt-table link: a Component that owns the rig::TableController on a thread of its own (so
/// the libmodbus context belongs to that thread alone), polls the table's status every poll
/// period, and executes the move/home/stop/e-stop/reset requests the Session queues. Nobody else
/// ever waits for Modbus: requests are queued under a mutex held for a push, the view is copied
/// under a mutex held for a copy, and the polled states the processing thread needs are
/// published lock-free (TableTrack).
///
/// Time: every polled state is stamped on CLOCK_MONOTONIC (the session clock and the clock of
/// RawSample::host_time_ns) at the midpoint of its request and reply. Every outcome and event is
/// stamped at the moment it happened on this thread: a move's start when the table accepted it,
/// its end at the first poll that says in position.
///
/// Truth (TableTrack::truth_at): the table's attitude at a sample's time is interpolated between
/// the two polls that bracket it. The table counts as at rest at that time only when both polls
/// say homed and in position, without e-stop or fault, with the same actual angles (within two
/// counts of the angle registers, 0.002°), and the poll before them says so too: a move started
/// by another Modbus master between two polls is never taken for rest, and the table, its mount
/// and the sensors' output filters have been still for at least one poll period. A sample newer
/// than the latest poll waits for the next one.
///
/// Lifecycle (component.hpp): configure() checks the configuration; activate() connects once
/// (bounded by the link's connect timeout) and starts the thread — a table that cannot be
/// reached fails the activation. Recovery: once active, a lost connection is retried by the
/// thread itself once a second (events "link lost" / "link restored"); a failed activation is
/// retried by the Session every 2 s. Played back (TableLinkConfig::replay), activate() starts
/// nothing and the link stays active: there is nothing to lose.

#include <array>
#include <atomic>
#include <chrono>
#include <condition_variable>
#include <cstdint>
#include <deque>
#include <functional>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <thread>
#include <vector>

#include "redlab/estimators/types.hpp"
#include "redlab/rig/component.hpp"
#include "redlab/rig/rig_file.hpp"
#include "redlab/rig/table_controller.hpp"

namespace redlab::rig {

class ReplayFeed;

/// One thing to make the table do.
struct TableRequest {
  enum class Kind : std::uint8_t { kMove, kMoveBy, kHome, kStop, kEStop, kReset };
  Kind kind{Kind::kStop};
  TableAngles angles{};               ///< kMove: target; kMoveBy: step from the current target (rad)
  std::optional<double> speed_rad_s;  ///< kMove/kMoveBy: speed, else the controller's default
  std::string label;                  ///< what to call it in messages ("move 10 5", "key ←")
  std::uint64_t command_id{0};        ///< the Session command it carries out (0: none)
};

/// How a request ended.
enum class TableOutcomeKind : std::uint8_t {
  kOk,
  kRefused,  ///< the table or the limits refused it (limits, speed, state, e-stop, fault)
  kFailed,   ///< the link failed, or no reply in time (the outcome on the table is unknown)
};

/// The outcome of one executed request, or an event the link saw by itself.
struct TableOutcome {
  std::uint64_t command_id{0};  ///< 0 for events (link lost, move ended, start-up homing)
  TableOutcomeKind kind{TableOutcomeKind::kOk};
  std::string label;            ///< the request's label, or what reports the event ("start-up", "link")
  std::string text;             ///< what happened
  std::int64_t time_ns{0};      ///< CLOCK_MONOTONIC when it happened
};

/// What a view shows about the table.
struct TableView {
  bool connected{false};
  bool have_status{false};
  TableStatus status{};
  std::optional<TableLimits> limits;  ///< published by the device
  std::string endpoint;
  std::string last_message;  ///< outcome of the latest request or link problem
  bool last_failed{false};   ///< last_message reports a refusal or failure
  std::uint64_t polls{0};
  std::uint64_t poll_failures{0};
  std::uint64_t requests_done{0};
  std::uint64_t requests_failed{0};
};

/// The table's state at one instant, as the truth needs it.
struct TableTruth {
  bool known{false};     ///< bracketing polls exist
  bool at_rest{false};   ///< both polls at rest with the same angles
  TableAngles angles{};  ///< interpolated actual angles (rad)
  Vec3 f_inB{Vec3::Zero()};  ///< specific force a resting block measures at those angles (m/s²)
};

/// One entry of a TableTrack, as the truth uses it: what the recorder writes out for every poll
/// (the session file's `table_polls`) and what a replay pushes back (TableTrack::push(TablePoll)).
struct TablePoll {
  std::int64_t time_ns{0};  ///< the poll's stamp: CLOCK_MONOTONIC (ns) at the midpoint of request and reply
  bool gap{false};          ///< the link was down: no state, no truth across it
  bool at_rest{false};      ///< homed, in position, not moving or homing, no e-stop or fault
  double roll_rad{0.0};     ///< actual angles (rad); 0 for a gap
  double pitch_rad{0.0};
};

/// The recent polled states, written by one thread (the table thread; in a replay, the pipeline's
/// processing thread) and read lock-free by any thread.
class TableTrack {
 public:
  static constexpr int kCapacity = 128;  ///< 6.4 s of polls at 50 ms

  /// `offsets`: the table's offsets a calibration found (estimators/table_offsets.hpp); the truth
  /// then takes the vertical as the outer axis sees it.
  explicit TableTrack(const Mat3& R_BtoT, const estimators::TableOffsets& offsets = {})
      : R_BtoT_(R_BtoT), offsets_(offsets) {}

  /// Table thread: appends one poll (its time must not go backwards).
  void push(std::int64_t time_ns, const TableStatus& status) noexcept;
  /// Table thread: the link is down; samples after `time_ns` have no truth until a new poll.
  void push_gap(std::int64_t time_ns) noexcept;
  /// The writer: appends an entry as a recording holds it (its time, flags and angles exactly);
  /// the specific force is computed from the angles as push() does.
  void push(const TablePoll& poll) noexcept;
  /// Entries pushed so far (polls and gaps).
  [[nodiscard]] std::uint64_t count() const noexcept { return count_.load(std::memory_order_acquire); }
  /// Entry `index` (0-based, < count()) into `out`. False when it is no longer held (more than
  /// kCapacity − 1 newer ones were pushed: lapped()) or was being rewritten at that moment.
  bool poll(std::uint64_t index, TablePoll& out) const noexcept;
  /// True when entry `index` has been overwritten by newer ones.
  [[nodiscard]] bool lapped(std::uint64_t index) const noexcept {
    return count() - index > static_cast<std::uint64_t>(kCapacity - 1);
  }
  /// Time of the newest poll (CLOCK_MONOTONIC ns), or INT64_MIN before the first.
  [[nodiscard]] std::int64_t newest_ns() const noexcept { return newest_ns_.load(std::memory_order_acquire); }
  /// The table at `time_ns`: interpolated between the bracketing polls (see the header comment).
  /// known = false when `time_ns` is newer than the newest poll, older than the oldest kept, or
  /// falls on a gap.
  [[nodiscard]] TableTruth truth_at(std::int64_t time_ns) const noexcept;
  /// The table at its newest poll (for display).
  [[nodiscard]] TableTruth newest() const noexcept;

 private:
  struct Entry {
    std::atomic<std::uint32_t> seq{0};
    std::atomic<std::int64_t> time_ns{0};
    std::atomic<double> roll_rad{0.0};
    std::atomic<double> pitch_rad{0.0};
    std::atomic<double> f_x{0.0};  ///< the resting specific force at those angles (m/s²)
    std::atomic<double> f_y{0.0};
    std::atomic<double> f_z{0.0};
    std::atomic<std::uint8_t> flags{0};  ///< bit 0: at rest; bit 1: gap (link down)
  };
  struct Poll {
    std::int64_t time_ns{0};
    double roll_rad{0.0};
    double pitch_rad{0.0};
    Vec3 f_inB{Vec3::Zero()};
    std::uint8_t flags{0};
  };
  bool read(std::uint64_t index, Poll& out) const noexcept;
  void write(std::int64_t time_ns, double roll, double pitch, std::uint8_t flags) noexcept;

  Mat3 R_BtoT_;
  estimators::TableOffsets offsets_;
  std::array<Entry, kCapacity> entries_{};
  std::atomic<std::uint64_t> count_{0};
  std::atomic<std::int64_t> newest_ns_{INT64_MIN};
};

struct TableLinkConfig {
  TableControllerConfig controller{};
  /// How the block is mounted on the table (v_inT = R_BtoT·v_inB).
  Mat3 R_BtoT{Mat3::Identity()};
  /// The table's offsets from the calibration file in use (its [table_offsets]; zero without):
  /// the truth's specific force at the table's angles is R_BtoTᵀ·R_TtoWᵀ·g·v(β)
  /// (static_specific_force_inB with offsets), the frame the calibrated axes were fitted in.
  estimators::TableOffsets offsets{};
  /// A rig file's table section: its software limits are checked before any move is sent.
  std::optional<RigTable> rig_table;
  std::string rig_name{"simulated rig"};
  /// Start a homing run once connected if the table is not homed (the simulated rig powers up
  /// unhomed).
  bool home_on_start{false};
  std::chrono::milliseconds poll_period{50};
  /// Called on the table thread with every outcome and event, at the moment it happened. Must not
  /// block (the Session pushes it into its event queue).
  std::function<void(TableOutcome)> on_outcome;
  /// Set: the table is played back from a recording (replay_source.hpp) instead of reached over
  /// Modbus. The link then connects to nothing and runs no thread: its track is fed with the
  /// recorded polls by the replay (on the pipeline's processing thread, each up to the sample set
  /// being processed), its view shows the recorded table state at the replay's clock, and every
  /// request is refused (a recording cannot be moved).
  std::shared_ptr<ReplayFeed> replay;
};

class TableLink final : public Component {
 public:
  explicit TableLink(TableLinkConfig config);
  ~TableLink() override;

  [[nodiscard]] RecoveryPolicy recovery() const noexcept override;

  /// Queues a request; never blocks on the table. While not active the request is refused at once
  /// through on_outcome.
  void request(TableRequest r);
  [[nodiscard]] TableView view() const;
  [[nodiscard]] const TableTrack& track() const noexcept { return track_; }

 private:
  Transition on_configure() override;
  Transition on_activate() override;
  void on_deactivate() noexcept override;
  void on_cleanup() noexcept override;

  void loop();
  void execute(const TableRequest& r);
  void report(std::uint64_t id, TableOutcomeKind kind, const std::string& label, std::string text,
              std::int64_t time_ns);
  void poll_once();
  /// CLOCK_MONOTONIC now, or the replay's clock when played back.
  [[nodiscard]] std::int64_t now_ns() const noexcept;

  TableLinkConfig config_;
  TableTrack track_;
  std::unique_ptr<TableController> controller_;  ///< owned by the thread once it runs

  mutable std::mutex mutex_;
  std::condition_variable wake_;
  std::deque<TableRequest> requests_;
  TableView view_;
  bool stop_requested_{false};
  std::thread thread_;

  // Thread state
  bool connected_{false};
  bool homed_once_{false};
  bool was_moving_{false};
};

/// Maps a controller error to how a request ended: the table refused it, or the link failed.
TableOutcomeKind outcome_kind(TableError error) noexcept;

}  // namespace redlab::rig
