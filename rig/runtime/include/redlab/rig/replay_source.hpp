#pragma once
/// Replay: a recorded session (a session file, session_file.hpp) played through the very Session
/// and LivePipeline a live rig goes through (DESIGN.md, "live and replay take the same path").
/// Three parts share one ReplayFeed:
///   - ReplaySampleSource is the pipeline's SampleSource: the recorded sample sets, field for
///     field (seq, device time, host time, status, temperature, counts), in recording order,
///     paced by their recorded host times (ReplayPacing::speed) or as fast as the pipeline takes
///     them (ReplayPacing::fast). Unlike a live board it can wait, so it says waits_for_room()
///     and the pipeline's reader waits for room in its ring instead of dropping: a replay never
///     loses a set, at any speed.
///   - The tilt table is played back (TableLinkConfig::replay): its TableTrack is fed the
///     recorded polls with their recorded stamps, each on the pipeline's processing thread just
///     before the first set at or after its time is processed (ReplayFeed::processed()), so
///     TableTrack::truth_at() and RunStats find the polls a live session had found.
///   - The replay clock is the host time of the newest set processed, on the recording's
///     CLOCK_MONOTONIC; the Session takes it as its clock, with the recording's
///     session_clock_zero_ns as the origin, so replayed events carry the recorded session times.
///
/// With the same pipeline settings (SessionEstimation in the file) every estimate, every FDI
/// result and the run statistics come out bit for bit as in the live session: the pipeline is
/// deterministic in the sets, their device times (dt) and their host times (the truth).
///
/// A player's controls (the window's replay panel) act on the feed from any thread, through
/// atomics the reader thread reads at each read(): pause() stops the source handing out sets (the
/// pipeline drains what it has, so the replay clock, hence the session clock, stops at the last
/// set handed out) and resume() goes on with the very next set, with no gap and no duplicate;
/// set_speed() and set_fast() change the pacing from the next set on (the pacing restarts from
/// the set due next, so a change never makes a burst or a wait). pause_before(t) replays as fast
/// as the pipeline takes them up to the last set before session time t, then pauses with the
/// first set at or after t next: that is a seek forward. A seek backward is a new replay (a new
/// Session from SessionReplay::session_config()) paused before t: the estimators have memory (a
/// Kalman filter's state), so the only exact way to stand at t is to have processed every set
/// before it, and the sets after a seek are then processed bit for bit as in an unpaused run.
///
/// Threads: the source belongs to the pipeline's reader thread (it reads the file there, in
/// chunks of kReplayChunk sets, allocating nothing once its buffer is reserved); processed() and
/// feed_rest() belong to the processing thread (the track's only writer in a replay); the rest of
/// the feed, the controls included, may be used from any thread (atomics and data fixed at
/// construction).

#include <atomic>
#include <chrono>
#include <cstddef>
#include <cstdint>
#include <limits>
#include <filesystem>
#include <memory>
#include <string>
#include <vector>

#include "redlab/daq/raw_sample.hpp"
#include "redlab/rig/sample_source.hpp"
#include "redlab/rig/table_link.hpp"

namespace redlab::rig {

class SessionFileReader;
struct RecordedTableState;

/// Sets the source reads from the file at once (and the most one read() hands out).
inline constexpr std::size_t kReplayChunk = 4096;

/// How fast a replay goes.
struct ReplayPacing {
  /// Recorded seconds per wall-clock second (> 0): 1 is real time, 10 ten times faster. The sets
  /// are handed out when their recorded host time (from the first set replayed) divided by the
  /// speed has passed, so bursts and link gaps replay as they happened.
  double speed{1.0};
  /// As fast as the pipeline takes them (speed is ignored); back-pressure keeps every set.
  bool fast{false};
};

/// Where the replay stands (any thread).
struct ReplayProgress {
  std::uint64_t total{0};      ///< sets in the file when the replay was prepared
  std::uint64_t delivered{0};  ///< handed to the pipeline
  std::uint64_t processed{0};  ///< through the estimators
  bool at_end{false};          ///< the source found no set after the last one delivered
};

/// What a replay shares between its source, its table and the Session (see the header comment).
class ReplayFeed {
 public:
  /// `polls`: the recorded table polls in time order (the truth); `table_states`: the recorded
  /// table states (the view); `total_sets`: the sets the file holds; `zero_ns`: its
  /// session_clock_zero_ns. Set-up code (allocates).
  ReplayFeed(std::filesystem::path path, ReplayPacing pacing, std::int64_t zero_ns, std::uint64_t total_sets,
             std::vector<TablePoll> polls, std::vector<RecordedTableState> table_states);
  ~ReplayFeed();
  ReplayFeed(const ReplayFeed&) = delete;
  ReplayFeed& operator=(const ReplayFeed&) = delete;

  [[nodiscard]] const std::filesystem::path& path() const noexcept { return path_; }
  /// The pacing now (set_speed(), set_fast() change it; the construction's at first).
  [[nodiscard]] ReplayPacing pacing() const noexcept;

  // The player's controls (any thread; see the header comment).
  /// Stops handing out sets after the one being handed out (if any).
  void pause() noexcept;
  /// Goes on with the next set (and cancels a pause_before() not reached yet).
  void resume() noexcept;
  /// True while paused (by pause(), or by pause_before() having reached its time).
  [[nodiscard]] bool paused() const noexcept { return paused_.load(std::memory_order_acquire); }
  /// Recorded seconds per wall-clock second from the next set on. False (and nothing changes)
  /// for a speed that is not finite and > 0.
  bool set_speed(double speed) noexcept;
  /// As fast as the pipeline takes the sets (true) or paced at the speed (false).
  void set_fast(bool fast) noexcept;
  /// Runs as fast as the pipeline takes the sets (whatever the pacing) until the next set to hand
  /// out is the first at or after session time `t_s` (s; host time − session_clock_zero_ns), then
  /// pauses before it. Unpauses until then. A time at or before the next set's pauses at once.
  void pause_before(double t_s) noexcept;
  /// The pending pause_before() time as a host time (ns), or INT64_MAX when none is pending.
  [[nodiscard]] std::int64_t pause_before_ns() const noexcept { return pause_before_ns_.load(std::memory_order_acquire); }
  /// Changes whenever a control changes the pacing or pauses or resumes: the source restarts its
  /// pacing from the next set when it sees a new value.
  [[nodiscard]] std::uint64_t control_epoch() const noexcept { return epoch_.load(std::memory_order_acquire); }
  /// Reader thread: the source stopped before the first set at or after `target_ns`, the
  /// pause_before_ns() it read; pauses unless resume() or another pause_before() came since.
  void reached_pause_time(std::int64_t target_ns) noexcept;
  /// The recording's CLOCK_MONOTONIC at session time 0 (ns): the replayed Session's origin.
  [[nodiscard]] std::int64_t session_clock_zero_ns() const noexcept { return zero_ns_; }
  /// The replay clock: the host time of the newest set processed (the origin before the first).
  [[nodiscard]] std::int64_t now_ns() const noexcept { return now_ns_.load(std::memory_order_acquire); }
  [[nodiscard]] ReplayProgress progress() const noexcept;
  /// Every set of the file has been handed out and processed.
  [[nodiscard]] bool finished() const noexcept;
  /// The recorded table state at the replay clock, as a live TableLink's view (any thread).
  [[nodiscard]] TableView table_view() const;

  /// The played-back TableLink's track, which the recorded polls are fed into (its constructor).
  void attach(TableTrack& track) noexcept { track_ = &track; }
  /// Processing thread, once per processed set, before the set's statistics are taken: feeds the
  /// polls stamped at or before `host_time_ns` and moves the clock there.
  void processed(std::int64_t host_time_ns) noexcept;
  /// Processing stopped (the Session stopping): feeds the polls left, as the live track had them
  /// when its statistics were finished — all of them when the replay reached the end, else up to
  /// the first one after the last set processed (what that set's truth needs).
  void feed_rest() noexcept;

  // The source's side (reader thread).
  /// The row after which the next set is read: a source made again (recover sensors) goes on there.
  [[nodiscard]] std::uint64_t next_row() const noexcept { return next_row_.load(std::memory_order_acquire); }
  /// After each read(): `sets` more were handed to the pipeline.
  void delivered(std::uint64_t sets) noexcept;
  void reached_end() noexcept { at_end_.store(true, std::memory_order_release); }

 private:
  void feed_until(std::int64_t time_ns, bool one_more) noexcept;

  std::filesystem::path path_;
  std::int64_t zero_ns_;
  std::uint64_t total_sets_;
  std::vector<TablePoll> polls_;
  std::vector<RecordedTableState> table_states_;
  TableTrack* track_{nullptr};
  // Written by the processing thread (one cache line) and by the reader thread (another), so that
  // the two never write the same line per set.
  alignas(64) std::size_t next_poll_{0};
  std::atomic<std::int64_t> now_ns_;
  std::atomic<std::uint64_t> processed_{0};
  alignas(64) std::atomic<std::uint64_t> next_row_{0};
  std::atomic<std::uint64_t> delivered_{0};
  std::atomic<bool> at_end_{false};
  // The controls (written by any thread, read by the reader at each read()).
  alignas(64) std::atomic<double> speed_;
  std::atomic<bool> fast_;
  std::atomic<bool> paused_{false};
  std::atomic<std::int64_t> pause_before_ns_{INT64_MAX};
  std::atomic<std::uint64_t> epoch_{0};
};

/// The recorded sets as a SampleSource (lifecycle and statuses of sample_source.hpp). open()
/// opens the file read-only (SessionFileReader; an error names the file); read() hands out the
/// sets that are due (ReplayPacing), at most kReplayChunk per call, waiting at most `timeout`
/// for the next one; past the last set it waits the timeout and returns kTimeout (the feed says
/// at_end). A file that cannot be read further (damaged) is kError with last_error() naming it.
/// Counters: frames (sets handed out), and the sequence gaps, missed sets and restarts the
/// recorded sequence numbers show.
class ReplaySampleSource final : public SampleSource {
 public:
  explicit ReplaySampleSource(std::shared_ptr<ReplayFeed> feed);
  ~ReplaySampleSource() override;

  [[nodiscard]] daq::Error open() override;
  [[nodiscard]] daq::Error start() override;
  void stop() noexcept override;
  void close() noexcept override;
  [[nodiscard]] SourceStatus read(std::chrono::milliseconds timeout, daq::SampleSink sink,
                                  std::size_t* delivered = nullptr) noexcept override;

  [[nodiscard]] SourceCounters counters() const noexcept override { return counters_; }
  [[nodiscard]] daq::TransportState state() const noexcept override { return state_; }
  [[nodiscard]] const std::string& device() const noexcept override { return device_; }
  [[nodiscard]] const daq::Error& last_error() const noexcept override { return error_; }
  /// A recording can wait: the pipeline applies back-pressure instead of dropping.
  [[nodiscard]] bool waits_for_room() const noexcept override { return true; }

 private:
  /// Reads the next chunk into buffer_; false on a read error (error_ set).
  bool refill() noexcept;
  /// When `x` is due (wall clock), relative to the first set since start().
  [[nodiscard]] std::chrono::steady_clock::time_point due(const daq::RawSample& x) const noexcept;

  std::shared_ptr<ReplayFeed> feed_;
  std::string device_;
  std::unique_ptr<SessionFileReader> reader_;
  std::vector<daq::RawSample> buffer_;
  std::size_t next_{0};
  daq::TransportState state_{daq::TransportState::kClosed};
  daq::Error error_{};
  SourceCounters counters_{};
  detail::SequenceBridge bridge_;
  bool have_origin_{false};
  std::chrono::steady_clock::time_point origin_wall_{};
  std::int64_t origin_host_ns_{0};
  /// The feed's control_epoch() the pacing origin was taken at, and the speed then.
  std::uint64_t epoch_seen_{0};
  double speed_{1.0};
};

}  // namespace redlab::rig
