#pragma once
/// One writer publishes values of T; any number of readers copy the newest one, never torn, and
/// the writer never waits for them. The live pipeline publishes its snapshots through one, the
/// Session its run statistics.
///
/// How: the value lives in kBuffers buffers. A reader marks the buffer it copies from (a hazard
/// count) and checks that it is still the published one; the writer writes only unmarked buffers
/// other than the published one. A slow reader misses values but slows nothing. If every spare
/// buffer is marked at once (more than kBuffers − 2 readers copying at the same instant) a value
/// is not published and publish() returns false.
///
/// Threading: publish() from one thread at a time; latest() from any thread. Both are lock-free
/// and never allocate (T's copy assignment must not either).

#include <array>
#include <atomic>
#include <cstdint>

namespace redlab::rig {

template <class T, int kBuffers = 8>
class SnapshotChannel {
  static_assert(kBuffers >= 3, "one published buffer, one being written, one for a reader at least");

 public:
  /// Publishes a copy of `value`; false if every spare buffer was being read.
  bool publish(const T& value) noexcept {
    const int current = latest_.load(std::memory_order_seq_cst);
    for (int i = 0; i < kBuffers; ++i) {
      Buffer& b = buffers_[static_cast<std::size_t>(i)];
      if (i == current || b.readers.load(std::memory_order_seq_cst) != 0) continue;
      b.value = value;
      latest_.store(i, std::memory_order_seq_cst);
      published_.fetch_add(1, std::memory_order_release);
      return true;
    }
    return false;
  }

  /// Copies the newest value into `out`; false (out untouched) before the first publish().
  bool latest(T& out) const noexcept {
    for (;;) {
      const int i = latest_.load(std::memory_order_seq_cst);
      if (i < 0) return false;
      const Buffer& b = buffers_[static_cast<std::size_t>(i)];
      b.readers.fetch_add(1, std::memory_order_seq_cst);
      if (latest_.load(std::memory_order_seq_cst) == i) {
        out = b.value;
        b.readers.fetch_sub(1, std::memory_order_release);
        return true;
      }
      b.readers.fetch_sub(1, std::memory_order_release);
    }
  }

  /// Values published so far.
  [[nodiscard]] std::uint64_t count() const noexcept { return published_.load(std::memory_order_acquire); }

 private:
  struct Buffer {
    mutable std::atomic<int> readers{0};
    T value{};
  };
  std::array<Buffer, kBuffers> buffers_{};
  std::atomic<int> latest_{-1};
  std::atomic<std::uint64_t> published_{0};
};

/// A bounded single-producer single-consumer queue of trivially copyable values: the producer
/// never blocks (a full queue refuses the value and the producer counts it), the consumer polls.
template <class T, std::size_t kCapacity>
class SpscQueue {
 public:
  bool try_push(const T& v) noexcept {
    const std::uint64_t h = head_.load(std::memory_order_relaxed);
    if (h - tail_.load(std::memory_order_acquire) >= kCapacity) return false;
    slots_[h % kCapacity] = v;
    head_.store(h + 1, std::memory_order_release);
    return true;
  }
  bool try_pop(T& out) noexcept {
    const std::uint64_t t = tail_.load(std::memory_order_relaxed);
    if (t == head_.load(std::memory_order_acquire)) return false;
    out = slots_[t % kCapacity];
    tail_.store(t + 1, std::memory_order_release);
    return true;
  }
  [[nodiscard]] bool empty() const noexcept {
    return tail_.load(std::memory_order_acquire) == head_.load(std::memory_order_acquire);
  }

 private:
  std::array<T, kCapacity> slots_{};
  alignas(64) std::atomic<std::uint64_t> head_{0};
  alignas(64) std::atomic<std::uint64_t> tail_{0};
};

}  // namespace redlab::rig
