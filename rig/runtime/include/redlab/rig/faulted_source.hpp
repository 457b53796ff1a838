#pragma once
/// Software faults on a real board's readings in the live pipeline: a session without a
/// simulated rig takes the simulated rig's fault commands (`fault SENSOR KIND [VALUE]`,
/// `clear [SENSOR]`, `noise FACTOR`) and applies them to the board's counts before the pipeline
/// sees them (the transforms and what each kind does: reading_faults.hpp).
///
///   SoftwareFaults       the commands, on the Session's control thread: it edits the plan
///                        (ReadingFaultPlan) and publishes it whole, lock-free (SnapshotChannel).
///   FaultedSampleSource  a SampleSource around the board's own: on the reader thread, at each
///                        read(), it takes the newest plan if one was published since, and applies
///                        it to every set it passes on.
///
/// Marked as such: every outcome text starts with kSoftwareFaultMark ("software fault on the
/// board's readings"), its event's source is kSoftwareFaultSource, and every set delivered while
/// a software fault acts carries the kFaultInjected status bit (the bit the simulated board sets
/// for its own faults).
///
/// What a recording keeps: the sets as the pipeline saw them, i.e. the faulted counts (the tap is
/// fed from the pipeline's snapshots), with the kFaultInjected bit, and the fault commands in its
/// event log with their marking. A replay then replays what the live pipeline saw, bit for bit,
/// without re-applying anything (a replay session has no software faults: its sets already carry
/// them). The board's true counts on a faulted channel are not kept; a recording made to compare
/// with and without a fault records a stretch without one.
///
/// Threads: SoftwareFaults::apply() on one thread (the Session's control thread); latest() and
/// version() from any thread. A FaultedSampleSource is owned by one thread at a time, like every
/// SampleSource; its read() never allocates or throws.

#include <chrono>
#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "redlab/estimators/block.hpp"
#include "redlab/rig/reading_faults.hpp"
#include "redlab/rig/sample_source.hpp"
#include "redlab/rig/sim_component.hpp"
#include "redlab/rig/snapshot_channel.hpp"

namespace redlab::rig {

/// Source of the Session events of software faults.
inline constexpr const char* kSoftwareFaultSource = "software fault";
/// How every outcome text of a software fault begins.
inline constexpr const char* kSoftwareFaultMark = "software fault on the board's readings";

class SoftwareFaults {
 public:
  /// `channels`: one per block channel (reading_channels()); `seed` fixes the noise and dropout
  /// draws. Throws std::invalid_argument when the channel count is not the block's.
  SoftwareFaults(const estimators::Block& block, std::vector<ReadingChannel> channels, std::uint64_t seed);

  /// Carries out a fault, clear or noise command (SimCommand's sensor is 0-based) and publishes
  /// the new plan. ok: "software fault on the board's readings: S2 bias-step 1 (channels 2, 3),
  /// from the next sample set"; refused (nothing changed) with the reason after the mark.
  /// Control thread only.
  SimOutcome apply(const SimCommand& c);

  /// Copies the newest plan (any thread, lock-free); false before the first one.
  bool latest(ReadingFaultPlan& out) const noexcept { return published_.latest(out); }
  /// Plans published so far (any thread): a change means latest() has a new one.
  [[nodiscard]] std::uint64_t version() const noexcept { return published_.count(); }

  [[nodiscard]] const std::vector<ReadingChannel>& channels() const noexcept { return channels_; }
  [[nodiscard]] std::uint64_t seed() const noexcept { return seed_; }

 private:
  SimOutcome refused(const std::string& why) const;
  bool publish();

  estimators::Block block_;
  std::vector<ReadingChannel> channels_;
  std::uint64_t seed_;
  ReadingFaultPlan master_{};  ///< the control thread's plan
  /// One reader (the source) marks at most one buffer: with four, a publish always finds a free one.
  SnapshotChannel<ReadingFaultPlan, 4> published_;
};

class FaultedSampleSource final : public SampleSource {
 public:
  /// Wraps `board` (not null, kClosed). `nominal_period_s` (> 0) is a bias ramp's step when the
  /// board's clock does not advance. Throws std::invalid_argument for a null source or faults.
  FaultedSampleSource(std::unique_ptr<SampleSource> board, std::shared_ptr<const SoftwareFaults> faults,
                      double nominal_period_s);

  [[nodiscard]] daq::Error open() override { return board_->open(); }
  [[nodiscard]] daq::Error start() override { return board_->start(); }
  void stop() noexcept override { board_->stop(); }
  void close() noexcept override { board_->close(); }
  /// The board's read(), each set passed through the plan in force (taken anew when a newer one
  /// was published since the last read()).
  [[nodiscard]] SourceStatus read(std::chrono::milliseconds timeout, daq::SampleSink sink,
                                  std::size_t* delivered = nullptr) noexcept override;

  [[nodiscard]] SourceCounters counters() const noexcept override { return board_->counters(); }
  [[nodiscard]] daq::TransportState state() const noexcept override { return board_->state(); }
  [[nodiscard]] const std::string& device() const noexcept override { return board_->device(); }
  [[nodiscard]] const daq::Error& last_error() const noexcept override { return board_->last_error(); }
  [[nodiscard]] bool waits_for_room() const noexcept override { return board_->waits_for_room(); }

  /// The transforms (their plan in force), for inspection while the source is not being read.
  [[nodiscard]] const ReadingFaults& transforms() const noexcept { return transforms_; }

 private:
  std::unique_ptr<SampleSource> board_;
  std::shared_ptr<const SoftwareFaults> faults_;
  ReadingFaults transforms_;
  ReadingFaultPlan incoming_{};  ///< latest()'s copy (a member: 4 kB off the reader's stack)
  std::uint64_t seen_version_{0};
};

}  // namespace redlab::rig
