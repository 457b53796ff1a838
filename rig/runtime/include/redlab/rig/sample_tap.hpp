#pragma once
/// Every processed set, for a consumer that needs all of them, not just the newest: the
/// calibration wizard and the noise capture (and the recorder) take the raw sets (SampleTap),
/// the window's charts a compact trace of each set's results (TraceTap, trace_tap.hpp). A tap is
/// a bounded single-producer single-consumer queue filled by the pipeline's processing thread
/// with each set it processed, in order; its consumer pops from its own thread. Tap<T, N> and
/// Taps<TapT> are the one machinery both kinds use.
///
/// Promises:
///   - A tap never slows acquisition: a full tap refuses the value and counts it in dropped(). A
///     consumer that sees dropped() grow knows its record has a hole (the sequence numbers say
///     where).
///   - SampleTap's sets are the board's, as decoded (counts, seq, device and host times, status):
///     the conversion and the estimators do not touch them.
///   - Opening and closing are safe while the pipeline runs: Taps::close() returns only once the
///     processing thread can no longer be inside that tap's push.
///
/// Threads: push() by the processing thread only; pop(), dropped() and delivered() by the one
/// consumer (delivered and dropped are atomics and may be read from any thread).

#include <array>
#include <atomic>
#include <cstddef>
#include <cstdint>
#include <memory>
#include <mutex>
#include <thread>

#include "redlab/daq/raw_sample.hpp"
#include "redlab/rig/snapshot_channel.hpp"

namespace redlab::rig {

/// One tap of values of T (trivially copyable), holding up to kCapacityIn of them.
template <class T, std::size_t kCapacityIn>
class Tap {
 public:
  using Value = T;
  static constexpr std::size_t kCapacity = kCapacityIn;

  /// Consumer: the oldest value not yet taken; false when none is waiting.
  bool pop(T& out) noexcept { return queue_.try_pop(out); }
  /// Values refused because the tap was full.
  [[nodiscard]] std::uint64_t dropped() const noexcept { return dropped_.load(std::memory_order_acquire); }
  /// Values put into the tap so far.
  [[nodiscard]] std::uint64_t delivered() const noexcept { return delivered_.load(std::memory_order_acquire); }

  /// Producer (processing thread).
  void push(const T& v) noexcept {
    if (queue_.try_push(v)) {
      delivered_.fetch_add(1, std::memory_order_release);
    } else {
      dropped_.fetch_add(1, std::memory_order_release);
    }
  }

 private:
  SpscQueue<T, kCapacity> queue_;
  std::atomic<std::uint64_t> delivered_{0};
  std::atomic<std::uint64_t> dropped_{0};
};

/// The taps of one kind of one pipeline: a fixed number of slots the processing thread walks for
/// every set.
template <class TapT>
class Taps {
 public:
  static constexpr int kSlots = 8;

  /// Any thread: a new tap, receiving every value published from now on; null when all kSlots
  /// taps are open.
  std::shared_ptr<TapT> open() {
    const std::lock_guard<std::mutex> lock(owners_mutex_);
    for (std::size_t i = 0; i < static_cast<std::size_t>(kSlots); ++i) {
      auto& owner = owners_[i];
      if (owner) continue;
      owner = std::make_shared<TapT>();
      slots_[i].store(owner.get(), std::memory_order_seq_cst);
      open_.fetch_add(1, std::memory_order_seq_cst);
      return owner;
    }
    return nullptr;
  }

  /// Any thread: stops feeding `tap`. When it returns the processing thread no longer touches it.
  void close(const std::shared_ptr<TapT>& tap) noexcept {
    if (!tap) return;
    const std::lock_guard<std::mutex> lock(owners_mutex_);
    for (std::size_t i = 0; i < static_cast<std::size_t>(kSlots); ++i) {
      auto& owner = owners_[i];
      if (owner != tap) continue;
      slots_[i].store(nullptr, std::memory_order_seq_cst);
      open_.fetch_sub(1, std::memory_order_seq_cst);
      // Dekker's pattern with publish(): either publish() set `publishing_` before this load, and
      // we wait for that pass to end, or its next pass loads the slot after our store and sees null.
      while (publishing_.load(std::memory_order_seq_cst)) std::this_thread::yield();
      owner.reset();
      return;
    }
  }

  /// Processing thread: whether any tap is open, so that a value costly to make (a trace point)
  /// is made only for someone. A tap opened meanwhile gets the values from the next one on.
  [[nodiscard]] bool any_open() const noexcept { return open_.load(std::memory_order_relaxed) > 0; }

  /// Processing thread: hands `v` to every open tap. Lock-free, allocation-free.
  void publish(const typename TapT::Value& v) noexcept {
    publishing_.store(true, std::memory_order_seq_cst);
    for (auto& slot : slots_) {
      TapT* tap = slot.load(std::memory_order_seq_cst);
      if (tap != nullptr) tap->push(v);
    }
    publishing_.store(false, std::memory_order_release);
  }

 private:
  std::array<std::atomic<TapT*>, kSlots> slots_{};
  std::atomic<int> open_{0};
  /// True while publish() walks the slots (close() waits for it to clear after emptying a slot).
  std::atomic<bool> publishing_{false};
  std::mutex owners_mutex_;
  std::array<std::shared_ptr<TapT>, kSlots> owners_{};
};

/// Raw sets: 8 s at the simulator's fastest 2 kHz, so a consumer polling every 100 ms has 80
/// times the room it needs.
using SampleTap = Tap<daq::RawSample, 16'384>;
using SampleTaps = Taps<SampleTap>;

extern template class Tap<daq::RawSample, 16'384>;
extern template class Taps<SampleTap>;

}  // namespace redlab::rig
