#pragma once
/// Every raw sample set, for a consumer that needs all of them, not just the newest: the
/// calibration wizard and the noise capture (and the recorder). A tap is a bounded
/// single-producer single-consumer queue filled by the pipeline's processing thread with each
/// set it processed, in order; its consumer pops from its own thread.
///
/// Promises:
///   - A tap never slows acquisition: a full tap refuses the set and counts it in dropped(). A
///     consumer that sees dropped() grow knows its record has a hole (the sequence numbers say
///     where).
///   - Sets are the board's, as decoded (counts, seq, device and host times, status): the
///     conversion and the estimators do not touch them.
///   - Opening and closing are safe while the pipeline runs: SampleTaps::close() returns only
///     once the processing thread can no longer be inside that tap's push.
///
/// Threads: push() by the processing thread only; pop(), dropped() and delivered() by the one
/// consumer (delivered and dropped are atomics and may be read from any thread).

#include <array>
#include <atomic>
#include <cstddef>
#include <cstdint>
#include <memory>
#include <mutex>

#include "redlab/daq/raw_sample.hpp"
#include "redlab/rig/snapshot_channel.hpp"

namespace redlab::rig {

class SampleTap {
 public:
  /// Sets a tap holds: 8 s at the simulator's fastest 2 kHz, so a consumer polling every 100 ms
  /// has 80 times the room it needs.
  static constexpr std::size_t kCapacity = 16'384;

  /// Consumer: the oldest set not yet taken; false when none is waiting.
  bool pop(daq::RawSample& out) noexcept { return queue_.try_pop(out); }
  /// Sets refused because the tap was full.
  [[nodiscard]] std::uint64_t dropped() const noexcept { return dropped_.load(std::memory_order_acquire); }
  /// Sets put into the tap so far.
  [[nodiscard]] std::uint64_t delivered() const noexcept { return delivered_.load(std::memory_order_acquire); }

  /// Producer (processing thread).
  void push(const daq::RawSample& s) noexcept {
    if (queue_.try_push(s)) {
      delivered_.fetch_add(1, std::memory_order_release);
    } else {
      dropped_.fetch_add(1, std::memory_order_release);
    }
  }

 private:
  SpscQueue<daq::RawSample, kCapacity> queue_;
  std::atomic<std::uint64_t> delivered_{0};
  std::atomic<std::uint64_t> dropped_{0};
};

/// The taps of one pipeline: a fixed number of slots the processing thread walks for every set.
class SampleTaps {
 public:
  static constexpr int kSlots = 8;

  /// Any thread: a new tap, receiving every set processed from now on; null when all kSlots
  /// taps are open.
  std::shared_ptr<SampleTap> open();
  /// Any thread: stops feeding `tap`. When it returns the processing thread no longer touches it.
  void close(const std::shared_ptr<SampleTap>& tap) noexcept;
  /// Processing thread: hands `s` to every open tap. Lock-free, allocation-free.
  void publish(const daq::RawSample& s) noexcept;

 private:
  std::array<std::atomic<SampleTap*>, kSlots> slots_{};
  /// True while publish() walks the slots (close() waits for it to clear after emptying a slot).
  std::atomic<bool> publishing_{false};
  std::mutex owners_mutex_;
  std::array<std::shared_ptr<SampleTap>, kSlots> owners_{};
};

}  // namespace redlab::rig
