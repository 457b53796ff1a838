#include "redlab/rig/replay_source.hpp"

#include <algorithm>
#include <cmath>
#include <thread>
#include <utility>

#include "redlab/rig/session_file.hpp"

namespace redlab::rig {

namespace {
/// The recording's path as a device name: "replay:group3.sqlite".
std::string device_of(const std::filesystem::path& path) { return "replay:" + path.string(); }
}  // namespace

// ---------------------------------------------------------------------------------------------
// ReplayFeed

ReplayFeed::ReplayFeed(std::filesystem::path path, ReplayPacing pacing, std::int64_t zero_ns,
                       std::uint64_t total_sets, std::vector<TablePoll> polls,
                       std::vector<RecordedTableState> table_states)
    : path_(std::move(path)),
      zero_ns_(zero_ns),
      total_sets_(total_sets),
      polls_(std::move(polls)),
      table_states_(std::move(table_states)),
      now_ns_(zero_ns),
      speed_(pacing.speed),
      fast_(pacing.fast) {}

ReplayFeed::~ReplayFeed() = default;

ReplayPacing ReplayFeed::pacing() const noexcept {
  ReplayPacing p;
  p.speed = speed_.load(std::memory_order_acquire);
  p.fast = fast_.load(std::memory_order_acquire);
  return p;
}

void ReplayFeed::pause() noexcept {
  paused_.store(true, std::memory_order_release);
  epoch_.fetch_add(1, std::memory_order_acq_rel);
}

void ReplayFeed::resume() noexcept {
  pause_before_ns_.store(INT64_MAX, std::memory_order_release);
  paused_.store(false, std::memory_order_release);
  epoch_.fetch_add(1, std::memory_order_acq_rel);
}

bool ReplayFeed::set_speed(double speed) noexcept {
  if (!(speed > 0.0) || !std::isfinite(speed)) return false;
  speed_.store(speed, std::memory_order_release);
  epoch_.fetch_add(1, std::memory_order_acq_rel);
  return true;
}

void ReplayFeed::set_fast(bool fast) noexcept {
  fast_.store(fast, std::memory_order_release);
  epoch_.fetch_add(1, std::memory_order_acq_rel);
}

void ReplayFeed::pause_before(double t_s) noexcept {
  // Session seconds to the recording's CLOCK_MONOTONIC, saturated (a time past the end pauses at the end).
  const double ns = std::clamp(t_s * 1e9, -9.0e18, 9.0e18);
  const std::int64_t target = zero_ns_ + static_cast<std::int64_t>(std::llround(ns));
  pause_before_ns_.store(target, std::memory_order_release);
  paused_.store(false, std::memory_order_release);
  epoch_.fetch_add(1, std::memory_order_acq_rel);
}

void ReplayFeed::reached_pause_time(std::int64_t target_ns) noexcept {
  std::int64_t expected = target_ns;
  if (pause_before_ns_.compare_exchange_strong(expected, INT64_MAX, std::memory_order_acq_rel)) {
    paused_.store(true, std::memory_order_release);
    epoch_.fetch_add(1, std::memory_order_acq_rel);
  }
}

ReplayProgress ReplayFeed::progress() const noexcept {
  ReplayProgress p;
  p.total = total_sets_;
  p.at_end = at_end_.load(std::memory_order_acquire);
  p.processed = processed_.load(std::memory_order_acquire);
  // The processing thread may count a set before the reader's read() that handed it out returns.
  p.delivered = std::max(delivered_.load(std::memory_order_acquire), p.processed);
  return p;
}

bool ReplayFeed::finished() const noexcept {
  const ReplayProgress p = progress();
  return p.at_end && p.processed == p.delivered;
}

void ReplayFeed::delivered(std::uint64_t sets) noexcept {
  next_row_.fetch_add(sets, std::memory_order_acq_rel);
  delivered_.fetch_add(sets, std::memory_order_acq_rel);
}

void ReplayFeed::feed_until(std::int64_t time_ns, bool one_more) noexcept {
  if (track_ == nullptr) return;
  while (next_poll_ < polls_.size() && polls_[next_poll_].time_ns <= time_ns) track_->push(polls_[next_poll_++]);
  if (one_more && next_poll_ < polls_.size()) track_->push(polls_[next_poll_++]);
}

void ReplayFeed::processed(std::int64_t host_time_ns) noexcept {
  feed_until(host_time_ns, false);
  now_ns_.store(host_time_ns, std::memory_order_release);
  processed_.fetch_add(1, std::memory_order_acq_rel);
}

void ReplayFeed::feed_rest() noexcept {
  if (at_end_.load(std::memory_order_acquire) &&
      processed_.load(std::memory_order_acquire) == delivered_.load(std::memory_order_acquire)) {
    feed_until(INT64_MAX, false);
  } else {
    feed_until(now_ns(), true);
  }
}

TableView ReplayFeed::table_view() const {
  TableView v;
  v.endpoint = "played back from " + path_.string();
  const double t_s = static_cast<double>(now_ns() - zero_ns_) * 1e-9;
  // The newest recorded state at or before the clock (the recorder read it up to 50 ms after its poll).
  const auto after = std::upper_bound(table_states_.begin(), table_states_.end(), t_s,
                                      [](double t, const RecordedTableState& s) { return t < s.t_s; });
  if (after == table_states_.begin()) {
    v.last_message = "replay: no table state recorded yet";
    return v;
  }
  const RecordedTableState& s = *(after - 1);
  v.connected = s.connected;
  v.have_status = s.have_status;
  v.status = s.status;
  v.polls = s.polls;
  v.last_message = "replay: the table as recorded";
  return v;
}

// ---------------------------------------------------------------------------------------------
// ReplaySampleSource

ReplaySampleSource::ReplaySampleSource(std::shared_ptr<ReplayFeed> feed)
    : feed_(std::move(feed)), device_(device_of(feed_ ? feed_->path() : std::filesystem::path())) {
  buffer_.reserve(kReplayChunk);
}

ReplaySampleSource::~ReplaySampleSource() { close(); }

daq::Error ReplaySampleSource::open() {
  if (state_ != daq::TransportState::kClosed) {
    return daq::make_error(daq::TransportError::kWrongState, 0, device_, "open() while open", "close() it first");
  }
  if (!feed_) {
    return daq::make_error(daq::TransportError::kInvalidArgument, 0, device_, "no recording to replay",
                           "give the replay a session file");
  }
  try {
    reader_ = std::make_unique<SessionFileReader>(feed_->path());
  } catch (const std::exception& e) {
    error_ = daq::make_error(daq::TransportError::kNoSuchDevice, 0, device_, e.what(), "");
    return error_;
  }
  buffer_.clear();
  next_ = 0;
  state_ = daq::TransportState::kOpen;
  return {};
}

daq::Error ReplaySampleSource::start() {
  if (state_ != daq::TransportState::kOpen) {
    return daq::make_error(daq::TransportError::kWrongState, 0, device_, "start() while not open", "open() it first");
  }
  have_origin_ = false;  // pacing starts again from the next set
  state_ = daq::TransportState::kRunning;
  return {};
}

void ReplaySampleSource::stop() noexcept {
  if (state_ == daq::TransportState::kRunning) state_ = daq::TransportState::kOpen;
}

void ReplaySampleSource::close() noexcept {
  reader_.reset();
  // Sets read from the file but not handed out are read again by the next source (next_row()).
  buffer_.clear();
  next_ = 0;
  state_ = daq::TransportState::kClosed;
}

bool ReplaySampleSource::refill() noexcept {
  buffer_.clear();
  next_ = 0;
  try {
    (void)reader_->read_sets(feed_->next_row(), kReplayChunk, buffer_);
  } catch (const std::exception& e) {
    buffer_.clear();
    try {
      error_ = daq::make_error(daq::TransportError::kIoFailed, 0, device_, e.what(),
                               "the replay stops here; every set before was replayed");
    } catch (...) {
      error_.code = daq::TransportError::kIoFailed;
    }
    return false;
  }
  return true;
}

std::chrono::steady_clock::time_point ReplaySampleSource::due(const daq::RawSample& x) const noexcept {
  const double since_s = static_cast<double>(x.host_time_ns - origin_host_ns_) * 1e-9 / speed_;
  return origin_wall_ + std::chrono::duration_cast<std::chrono::steady_clock::duration>(
                            std::chrono::duration<double>(std::max(since_s, 0.0)));
}

SourceStatus ReplaySampleSource::read(std::chrono::milliseconds timeout, daq::SampleSink sink,
                                      std::size_t* delivered) noexcept {
  if (delivered != nullptr) *delivered = 0;
  if (state_ != daq::TransportState::kRunning) {
    error_.code = daq::TransportError::kWrongState;
    return SourceStatus::kError;
  }
  timeout = std::clamp(timeout, std::chrono::milliseconds{0}, daq::kMaxTimeout);
  // Paused: nothing is handed out; the wait ends early on resume() (checked every kPausePoll).
  if (feed_->paused()) {
    constexpr std::chrono::milliseconds kPausePoll{5};
    const auto end = std::chrono::steady_clock::now() + timeout;
    while (feed_->paused() && std::chrono::steady_clock::now() < end) {
      std::this_thread::sleep_for(std::min<std::chrono::steady_clock::duration>(kPausePoll, end - std::chrono::steady_clock::now()));
    }
    if (feed_->paused()) return SourceStatus::kTimeout;
  }
  // A control changed the pacing: it restarts from the next set, at the speed now.
  const std::uint64_t epoch = feed_->control_epoch();
  if (epoch != epoch_seen_) {
    epoch_seen_ = epoch;
    have_origin_ = false;
  }
  const std::int64_t pause_ns = feed_->pause_before_ns();
  if (next_ == buffer_.size()) {
    if (!refill()) return SourceStatus::kError;
    if (buffer_.empty()) {
      feed_->reached_end();
      std::this_thread::sleep_for(timeout);
      return SourceStatus::kTimeout;
    }
  }
  // Seeking (a pause_before() pending) goes as fast as the pipeline takes the sets.
  const ReplayPacing pacing = feed_->pacing();
  const bool fast = pacing.fast || pause_ns != INT64_MAX;
  if (buffer_[next_].host_time_ns >= pause_ns) {
    feed_->reached_pause_time(pause_ns);
    return SourceStatus::kTimeout;
  }
  if (!fast) {
    if (!have_origin_) {
      have_origin_ = true;
      speed_ = pacing.speed;
      origin_wall_ = std::chrono::steady_clock::now();
      origin_host_ns_ = buffer_[next_].host_time_ns;
    }
    const auto first_due = due(buffer_[next_]);
    if (first_due > std::chrono::steady_clock::now()) {
      std::this_thread::sleep_until(std::min(first_due, std::chrono::steady_clock::now() + timeout));
      if (first_due > std::chrono::steady_clock::now()) return SourceStatus::kTimeout;
    }
  }
  const auto now = std::chrono::steady_clock::now();
  std::size_t n = 0;
  while (next_ < buffer_.size()) {
    const daq::RawSample& x = buffer_[next_];
    if (!fast && due(x) > now) break;
    if (x.host_time_ns >= pause_ns) break;  // the next read() pauses before it
    if (feed_->paused()) break;  // pause() stops a chunk midway
    sink(x);  // with back-pressure: returns once the pipeline's ring took it
    bridge_.bridging = true;  // count every break of the recorded sequence, as the live codec did
    bridge_.delivered(x.seq);
    ++next_;
    ++n;
  }
  counters_.frames += n;
  counters_.sequence_gaps = bridge_.gaps;
  counters_.sets_missed = bridge_.missed;
  counters_.sequence_restarts = bridge_.restarts;
  feed_->delivered(n);
  if (delivered != nullptr) *delivered = n;
  return SourceStatus::kOk;
}

}  // namespace redlab::rig
