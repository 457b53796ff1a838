#include "redlab/rig/sample_tap.hpp"

#include <thread>

namespace redlab::rig {

std::shared_ptr<SampleTap> SampleTaps::open() {
  const std::lock_guard<std::mutex> lock(owners_mutex_);
  for (int i = 0; i < kSlots; ++i) {
    auto& owner = owners_[static_cast<std::size_t>(i)];
    if (owner) continue;
    owner = std::make_shared<SampleTap>();
    slots_[static_cast<std::size_t>(i)].store(owner.get(), std::memory_order_seq_cst);
    return owner;
  }
  return nullptr;
}

void SampleTaps::close(const std::shared_ptr<SampleTap>& tap) noexcept {
  if (!tap) return;
  const std::lock_guard<std::mutex> lock(owners_mutex_);
  for (int i = 0; i < kSlots; ++i) {
    auto& owner = owners_[static_cast<std::size_t>(i)];
    if (owner != tap) continue;
    slots_[static_cast<std::size_t>(i)].store(nullptr, std::memory_order_seq_cst);
    // Dekker's pattern with publish(): either publish() set `publishing_` before this load, and
    // we wait for that pass to end, or its next pass loads the slot after our store and sees null.
    while (publishing_.load(std::memory_order_seq_cst)) std::this_thread::yield();
    owner.reset();
    return;
  }
}

void SampleTaps::publish(const daq::RawSample& s) noexcept {
  publishing_.store(true, std::memory_order_seq_cst);
  for (auto& slot : slots_) {
    SampleTap* tap = slot.load(std::memory_order_seq_cst);
    if (tap != nullptr) tap->push(s);
  }
  publishing_.store(false, std::memory_order_release);
}

}  // namespace redlab::rig
