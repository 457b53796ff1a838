#include "redlab/rig/faulted_source.hpp"

#include <stdexcept>
#include <utility>

#include <fmt/format.h>

#include "redlab/estimators/number_text.hpp"
#include "redlab/rig/sim_rig.hpp"

namespace redlab::rig {

SoftwareFaults::SoftwareFaults(const estimators::Block& block, std::vector<ReadingChannel> channels,
                               std::uint64_t seed)
    : block_(block), channels_(std::move(channels)), seed_(seed) {
  if (static_cast<int>(channels_.size()) != block_.channel_count()) {
    throw std::invalid_argument(fmt::format("software faults: {} reading channels for the {} channels of block '{}'",
                                            channels_.size(), block_.channel_count(), block_.name()));
  }
  master_.channel_count = block_.channel_count();
  (void)publish();  // the first plan: nothing in force
}

bool SoftwareFaults::publish() {
  // With one reader a free buffer always exists (see published_); the loop is the guarantee.
  for (int attempt = 0; attempt < 4; ++attempt) {
    if (published_.publish(master_)) return true;
  }
  return false;
}

SimOutcome SoftwareFaults::refused(const std::string& why) const {
  return SimOutcome{false, true, fmt::format("{}: {}", kSoftwareFaultMark, why)};
}

SimOutcome SoftwareFaults::apply(const SimCommand& c) {
  const ReadingFaultPlan before = master_;
  const bool sensor_command = c.kind == SimCommand::Kind::kFault || c.kind == SimCommand::Kind::kClear;
  if (sensor_command && (c.sensor < 0 || c.sensor >= block_.sensor_count())) {
    return refused(fmt::format("sensor index {} is not a sensor of this block (0 … {})", c.sensor,
                               block_.sensor_count() - 1));
  }
  std::string done;
  switch (c.kind) {
    case SimCommand::Kind::kFault: {
      const estimators::Sensor& sensor = block_.sensor(c.sensor);
      for (const int ch : sensor.channels) {
        if (const char* why = reading_fault_refusal(c.fault, channels_[static_cast<std::size_t>(ch)])) {
          return refused(fmt::format("{}: {}", sim_command_text(c), why));
        }
        if (master_.inject(ch, c.fault, channels_) != FaultStatus::kOk) {
          master_ = before;
          return refused(fmt::format("{}: the value is out of range for {} (rig/docs/sensor-models.md \"Faults\")",
                                     sim_command_text(c), fault_kind_name(c.fault.kind)));
        }
      }
      done = fmt::format("{} {}", sensor.name, sim_fault_text(c.fault));
      break;
    }
    case SimCommand::Kind::kClear:
      for (const int ch : block_.sensor(c.sensor).channels) (void)master_.clear(ch);
      done = block_.sensor(c.sensor).name + " cleared";
      break;
    case SimCommand::Kind::kClearAll:
      master_.clear_all();
      done = "every sensor cleared";
      break;
    case SimCommand::Kind::kNoise:
      if (master_.set_noise_factor(c.factor) != FaultStatus::kOk) {
        return refused(fmt::format("{}: a software fault adds noise to the board's readings and cannot take the "
                                   "board's own away: give a FACTOR >= 1",
                                   sim_command_text(c)));
      }
      done = c.factor == 1.0 ? std::string("noise back to the board's own on every channel")
                             : fmt::format("noise {} on every channel", estimators::number_text(c.factor));
      break;
  }
  if (!publish()) {
    master_ = before;
    return SimOutcome{false, false, fmt::format("{}: {}: the plan could not be handed to the reader; try again",
                                                kSoftwareFaultMark, sim_command_text(c))};
  }
  return SimOutcome{true, false, fmt::format("{}: {}, from the next sample set", kSoftwareFaultMark, done)};
}

namespace {
const SoftwareFaults& faults_given(const std::shared_ptr<const SoftwareFaults>& faults) {
  if (faults == nullptr) throw std::invalid_argument("FaultedSampleSource: no software faults given");
  return *faults;
}
}  // namespace

FaultedSampleSource::FaultedSampleSource(std::unique_ptr<SampleSource> board,
                                         std::shared_ptr<const SoftwareFaults> faults, double nominal_period_s)
    : board_(std::move(board)),
      faults_(std::move(faults)),
      transforms_(faults_given(faults_).channels(), faults_->seed(), nominal_period_s) {
  if (board_ == nullptr) throw std::invalid_argument("FaultedSampleSource: no board source given");
}

SourceStatus FaultedSampleSource::read(std::chrono::milliseconds timeout, daq::SampleSink sink,
                                       std::size_t* delivered) noexcept {
  const std::uint64_t v = faults_->version();
  if (v != seen_version_) {
    seen_version_ = v;
    if (faults_->latest(incoming_)) transforms_.follow(incoming_);
  }
  auto faulted = [this, &sink](const daq::RawSample& s) {
    daq::RawSample copy = s;
    transforms_.apply(copy);
    sink(copy);
  };
  return board_->read(timeout, daq::SampleSink(faulted), delivered);
}

}  // namespace redlab::rig
