#pragma once
/// The bench session: the one runtime every front end drives (the terminal dashboard of
/// `redlab run`, the window, the calibration wizard, the recorder). It owns the components —
/// the simulated rig (optional), the sensor-board link and the tilt-table link (component.hpp) —
/// and brings them up in dependency order (rig, board, table) and down in reverse.
///
/// Promises:
///   - It stays usable when one component fails: a table that cannot be reached leaves the
///     sensors streaming; each component's state and error are in every snapshot, and the
///     Session recovers those whose policy says so (component.hpp, rig/runtime/README.md).
///   - Commands go in through one queue (submit(), any thread) and each gets exactly one outcome:
///     ok, refused with the reason, or failed (CommandOutcome; also an event).
///   - Telemetry comes out as snapshots that never tear (snapshot(), any thread): the newest
///     sample set with all estimates and the FDI state, the run statistics, the link counters,
///     the table, and the components.
///   - Events have one time base, the session clock (seconds since start(), from
///     CLOCK_MONOTONIC): each is stamped where and when it happened — an isolation at its sample
///     set's host time, a move's start when the table accepted it and its end at the poll that
///     saw it in position, a refusal when it was refused. The log (events_since()) is in time
///     order: events are held for kEventHold before they are released, so a source that reports
///     a little later still lands in order.
///   - The truth follows the sample's time (run_stats.hpp, table_link.hpp).
///   - No consumer can stall acquisition: the processing thread only writes lock-free structures
///     (snapshot channels, an event queue); consumers copy from them on their own threads.
///
/// Threads: the pipeline's reader and processing threads, the table thread, and the Session's
/// control thread, which executes commands, collects outcomes and events, checks the components'
/// health and recovers them. start()/stop() belong to one owning thread; everything else may be
/// called from any thread once start() has returned. The control thread waits for a device in two
/// places only, both bounded: the answer of a simulated-rig child (2.5 s at most) and a table's
/// reconnection attempt while the table is in error (the link's connect timeout, 1 s by default,
/// every 2 s); commands queued meanwhile run right after.

#include <atomic>
#include <chrono>
#include <condition_variable>
#include <cstdint>
#include <deque>
#include <functional>
#include <map>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <thread>
#include <variant>
#include <vector>

#include "redlab/daq/serial_port.hpp"
#include "redlab/rig/faulted_source.hpp"
#include "redlab/rig/live_pipeline.hpp"
#include "redlab/rig/run_stats.hpp"
#include "redlab/rig/sample_tap.hpp"
#include "redlab/rig/sample_source.hpp"
#include "redlab/rig/sensor_link.hpp"
#include "redlab/rig/session_command.hpp"
#include "redlab/rig/sim_component.hpp"
#include "redlab/rig/table_link.hpp"
#include "redlab/rig/trace_tap.hpp"

namespace redlab::rig {

class ReplayFeed;

/// How long events wait before they enter the log, so that late reporters stay in time order.
inline constexpr std::chrono::milliseconds kEventHold{250};

/// Where the simulated rig runs, when the session has one.
struct SimProcessSpec {
  std::string exe;                ///< runs as `exe sim args...`, e.g. "/proc/self/exe"
  std::vector<std::string> args;  ///< after `sim`, e.g. {"--block", "n4-octa", "--modbus-port", "0"}
};

struct SessionConfig {
  explicit SessionConfig(LivePipeline::Config pipeline_in) : pipeline(std::move(pipeline_in)) {}
  /// The pipeline: block, conversion, noise, bank options, nominal period. Its on_snapshot is
  /// the Session's own.
  LivePipeline::Config pipeline;
  /// The simulated rig, in a child process or in this one; none for a real rig. With one, the
  /// board is read from its pty and the table reached at its Modbus TCP port.
  std::variant<std::monostate, SimProcessSpec, SimRigConfig> sim;
  /// A real board: serial or CAN (ignored with a simulated rig).
  std::variant<daq::SerialConfig, CanSourceConfig> board{daq::SerialConfig{}};
  /// The table (its endpoint is replaced by the simulated rig's, when there is one).
  TableLinkConfig table;
  /// One line each, for views and summaries.
  std::string source_text;
  std::string calibration_text;
  /// Sample rate the board is configured for (Hz); 0 when not known.
  double rate_Hz{0.0};
  /// A real board's channels for software faults (faulted_source.hpp; used with no simulated rig
  /// and no replay): rig_session_config() fills them from the rig file's sensor models. Empty:
  /// derived from the pipeline's conversion and noise, without the sensors' rails (no dead-rail).
  std::vector<ReadingChannel> reading_channels;
  /// Seed of the software faults' noise and dropout draws.
  std::uint64_t software_fault_seed{1};
  /// A recorded session played back instead of a board and a table (replay_source.hpp;
  /// session_replay.hpp makes the whole config): the pipeline reads the recorded sets, the
  /// table's track is fed the recorded polls, and the session clock is the recording's (events,
  /// commands and snapshots are stamped on it). Needs no simulated rig (one given is ignored);
  /// null for a live bench. A feed is one replay: give each Session a config of its own.
  std::shared_ptr<ReplayFeed> replay;
  /// Called on the processing thread with every processed set's snapshot, after the Session's
  /// own bookkeeping (statistics, taps): all six estimates and the detector's result of every
  /// set, for a consumer that must see each one (a test comparing a replay with its live run).
  /// It delays the next set, so it must not block, lock or allocate. Null: none.
  std::function<void(const PipelineSnapshot&)> on_processed;
};

enum class CommandStatus : std::uint8_t { kPending, kOk, kRefused, kFailed };
/// "pending", "ok", "refused", "failed".
const char* to_string(CommandStatus status) noexcept;

struct CommandOutcome {
  std::uint64_t id{0};
  CommandStatus status{CommandStatus::kPending};
  std::string command;  ///< the command's text
  std::string text;     ///< what happened, or why not
  double submitted_s{0.0};
  double done_s{0.0};
};

struct SessionEvent {
  enum class Kind : std::uint8_t {
    kCommand,    ///< a command's outcome (command_id, status; source: who carried it out)
    kTable,      ///< the table by itself: in position, link lost or restored, start-up homing
    kFdi,        ///< the fault detector: confirmed, isolated, blind (fdi)
    kComponent,  ///< a component changed state: failed, recovered
    kSim,        ///< a line the simulated rig wrote by itself
  };
  std::uint64_t seq{0};  ///< position in the log, from 1
  double t_s{0.0};       ///< session clock
  Kind kind{Kind::kCommand};
  std::string source;    ///< "table", "simulated rig", "fdi", "sensor board", …
  std::string text;
  std::uint64_t command_id{0};
  CommandStatus status{CommandStatus::kOk};
  std::optional<FdiEvent> fdi;
};

struct ComponentView {
  std::string name;
  ComponentState state{ComponentState::kUnconfigured};
  std::string error;
};

/// Everything a view shows, at one instant.
struct SessionSnapshot {
  double t_s{0.0};                ///< session clock when taken
  bool have_sample{false};
  PipelineSnapshot sample{};      ///< newest processed sample set (estimates, FDI, raw, link)
  bool have_stats{false};
  RunStatsView stats{};           ///< counters up to a recent sample set
  LinkStats link{};               ///< current link counters
  TableView table{};
  TableTruth truth{};             ///< the table at its newest poll
  std::vector<ComponentView> components;  ///< simulated rig (if any), sensor board, tilt table
  std::uint64_t events{0};        ///< events in the log so far
};

class Session {
 public:
  explicit Session(SessionConfig config);
  ~Session();
  Session(const Session&) = delete;
  Session& operator=(const Session&) = delete;

  /// Starts the session clock and brings the components up in order. Returns kOk when all came
  /// up; kFailed naming each component that did not, one line each (the others run: a failed table leaves the
  /// sensors streaming). A simulated rig that fails stops the bring-up there.
  Transition start();
  /// Stops the control thread and brings the components down in reverse order; pending commands
  /// are refused and every held event enters the log. Idempotent.
  void stop() noexcept;

  /// Queues a command; returns its id (> 0). Never blocks on a device.
  std::uint64_t submit(SessionCommand command);
  /// The outcome of command `id` so far (kPending until done); nullopt for an unknown id.
  [[nodiscard]] std::optional<CommandOutcome> outcome(std::uint64_t id) const;
  /// Waits up to `timeout` for command `id` to be done; returns its outcome (kPending on timeout).
  CommandOutcome wait(std::uint64_t id, std::chrono::milliseconds timeout) const;

  void snapshot(SessionSnapshot& out) const;
  /// Appends the events with seq > `after` to `out`; returns the newest seq (== after if none).
  std::uint64_t events_since(std::uint64_t after, std::vector<SessionEvent>& out) const;

  /// Seconds on the session clock (0 before start()); in a replay, the recorded session time of
  /// the newest set processed.
  [[nodiscard]] double now_s() const noexcept;
  /// Session seconds of a CLOCK_MONOTONIC time.
  [[nodiscard]] double to_session_s(std::int64_t monotonic_ns) const noexcept;
  [[nodiscard]] const estimators::Block& block() const noexcept { return config_.pipeline.block; }
  [[nodiscard]] const SessionConfig& config() const noexcept { return config_; }
  [[nodiscard]] bool simulated() const noexcept { return sim_ != nullptr; }
  /// True when fault, clear and noise act on the board's readings in software (a real board, not
  /// a replay): faulted_source.hpp. A session takes them when simulated() or software_faults().
  [[nodiscard]] bool software_faults() const noexcept { return software_faults_ != nullptr; }
  /// The simulated rig component (null without one).
  [[nodiscard]] SimRigComponent* sim() noexcept { return sim_.get(); }
  [[nodiscard]] const SensorLink* sensors() const noexcept { return sensors_.get(); }
  [[nodiscard]] const TableLink* table() const noexcept { return table_.get(); }
  /// The final run statistics (after stop()).
  [[nodiscard]] RunStatsView final_stats() const;

  /// A tap receiving every raw sample set processed from now on (sample_tap.hpp); null when
  /// SampleTaps::kSlots taps are open. Any thread, also before start().
  std::shared_ptr<SampleTap> open_tap() { return taps_->open(); }
  /// Stops feeding `tap` (any thread).
  void close_tap(const std::shared_ptr<SampleTap>& tap) noexcept { taps_->close(tap); }
  /// A tap receiving the trace point of every set processed from now on (trace_tap.hpp: the six
  /// estimates, the truth when known, the detector, the readings), for the window's charts; null
  /// when TraceTaps::kSlots are open. Any thread, also before start().
  std::shared_ptr<TraceTap> open_trace_tap() { return traces_->open(); }
  /// Stops feeding `tap` (any thread).
  void close_trace_tap(const std::shared_ptr<TraceTap>& tap) noexcept { traces_->close(tap); }
  /// The table's state at a sample set's host time (CLOCK_MONOTONIC ns), interpolated between
  /// its polls (table_link.hpp): known = false until the poll after it has arrived, or when
  /// there is no table. Any thread once start() has returned.
  [[nodiscard]] TableTruth truth_at(std::int64_t host_time_ns) const noexcept;

 private:
  struct Staged {
    std::int64_t time_ns;
    SessionEvent event;
  };
  void control_loop();
  void execute(std::uint64_t id, SessionCommand& c);
  /// Records command `id`'s outcome once; `source` names who carried it out ("table", "simulated
  /// rig", "session").
  void finish(std::uint64_t id, CommandStatus status, std::string text, std::int64_t time_ns,
              const char* source = "session");
  void stage(std::int64_t time_ns, SessionEvent e);
  void release_events(std::int64_t up_to_ns);
  void collect();
  void check_components();
  void bring_up(Component& c, std::vector<std::string>& failures);
  Component* component_named(const std::string& which);
  /// CLOCK_MONOTONIC now, or the replay's clock in a replay: the time events are stamped with.
  [[nodiscard]] std::int64_t clock_ns() const noexcept;

  SessionConfig config_;
  std::atomic<std::int64_t> t0_ns_{0};
  std::unique_ptr<SimRigComponent> sim_;
  /// Software faults on a real board's readings (null with a simulated rig or in a replay).
  std::shared_ptr<SoftwareFaults> software_faults_;
  std::unique_ptr<SensorLink> sensors_;
  std::unique_ptr<TableLink> table_;
  std::unique_ptr<RunStats> stats_;
  std::unique_ptr<SampleTaps> taps_{std::make_unique<SampleTaps>()};
  std::unique_ptr<TraceTaps> traces_{std::make_unique<TraceTaps>()};

  // Commands (submit → control thread) and their outcomes.
  mutable std::mutex command_mutex_;
  mutable std::condition_variable command_done_;
  std::condition_variable wake_;
  std::deque<std::pair<std::uint64_t, SessionCommand>> commands_;
  std::map<std::uint64_t, CommandOutcome> outcomes_;
  std::uint64_t next_id_{1};
  bool stop_requested_{false};
  bool running_{false};

  // Table outcomes from the table thread, collected by the control thread.
  std::mutex table_mutex_;
  std::vector<TableOutcome> table_outcomes_;

  // Staged (control thread only) and released events.
  std::vector<Staged> staged_;
  mutable std::mutex log_mutex_;
  std::vector<SessionEvent> log_;

  std::map<std::string, std::int64_t> error_since_ns_;  ///< control thread: when a component failed
  std::thread control_;
};

/// The SessionCommand for a dashboard key or a window button, from its text (parse_session_command
/// with the session's block).
SessionCommand session_command(const Session& session, std::string_view text);

}  // namespace redlab::rig
