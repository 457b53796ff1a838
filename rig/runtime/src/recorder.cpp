#include "redlab/rig/recorder.hpp"

#include <signal.h>

#include <algorithm>
#include <fstream>
#include <sstream>
#include <stdexcept>

#include <fmt/format.h>

#include "redlab/rig/calibration_file.hpp"

namespace redlab::rig {

namespace fs = std::filesystem;

namespace {

constexpr std::chrono::milliseconds kMaxCommitPeriod{200};

/// The whole text of a file the recording embeds; SessionFileError kNotFound naming `what`.
std::string file_text(const std::string& path, const char* what) {
  std::ifstream in(path, std::ios::binary);
  if (!in) {
    throw SessionFileError(SessionFileError::Problem::kNotFound,
                           fmt::format("cannot read the {} {} to embed it in the recording; check the path", what,
                                       path));
  }
  std::ostringstream s;
  s << in.rdbuf();
  return s.str();
}

/// A file-size limit must fail the write (EFBIG), not end the process: SIGXFSZ's default action.
void ignore_sigxfsz() noexcept {
  struct sigaction old {};
  if (::sigaction(SIGXFSZ, nullptr, &old) == 0 && (old.sa_flags & SA_SIGINFO) == 0 && old.sa_handler == SIG_DFL) {
    struct sigaction ignore {};
    ignore.sa_handler = SIG_IGN;
    sigemptyset(&ignore.sa_mask);
    (void)::sigaction(SIGXFSZ, &ignore, nullptr);
  }
}

std::string sets_text(std::uint64_t n) { return fmt::format("{} set{}", n, n == 1 ? "" : "s"); }

}  // namespace

const char* to_string(RecorderState state) noexcept {
  switch (state) {
    case RecorderState::kReady: return "ready";
    case RecorderState::kRecording: return "recording";
    case RecorderState::kStopped: return "stopped";
    case RecorderState::kFailed: return "failed";
  }
  return "unknown";
}

Recorder::Recorder(Session& session, const fs::path& path, RecordingInfo info, RecorderOptions options)
    : session_(session), path_(path), options_(std::move(options)) {
  if (options_.commit_period < std::chrono::milliseconds{1} || options_.commit_period > kMaxCommitPeriod) {
    throw std::invalid_argument(fmt::format("recorder: commit_period {} ms must be 1 … {} ms (a kill loses at most "
                                            "one batch)",
                                            options_.commit_period.count(), kMaxCommitPeriod.count()));
  }
  if (options_.poll_period < std::chrono::milliseconds{1} || options_.poll_period > options_.commit_period) {
    throw std::invalid_argument(fmt::format("recorder: poll_period {} ms must be 1 ms … the commit period {} ms",
                                            options_.poll_period.count(), options_.commit_period.count()));
  }
  if (options_.link_stats_period < options_.poll_period) {
    throw std::invalid_argument(fmt::format("recorder: link_stats_period {} ms must be at least the poll period {} ms",
                                            options_.link_stats_period.count(), options_.poll_period.count()));
  }
  if (options_.busy_timeout_ms < 0) {
    throw std::invalid_argument(fmt::format("recorder: busy_timeout_ms {} must be ≥ 0", options_.busy_timeout_ms));
  }
  ignore_sigxfsz();
  const SessionConfig& config = session.config();
  SessionMetadata m;
  m.lab = std::move(info.lab);
  m.group = std::move(info.group);
  m.operator_name = std::move(info.operator_name);
  m.rig = config.table.rig_name;
  m.rig_file = info.rig_file;
  if (!info.rig_file.empty()) m.rig_file_text = file_text(info.rig_file, "rig file");
  m.block = config.pipeline.block.name();
  m.channels = config.pipeline.block.channel_count();
  m.software = software_version();
  m.seed = info.seed;
  m.rate_Hz = config.rate_Hz;
  m.source = config.source_text;
  m.command_line = std::move(info.command_line);
  m.estimation = session_estimation(config);  // what a replay rebuilds the pipeline from
  from_start_ = session.sensors() == nullptr;  // not started yet: the tap sees the first set
  m.recorded_from_start = from_start_;
  SessionCalibration cal;
  if (!info.calibration_file.empty()) {
    cal.source = SessionCalibration::Source::kFile;
    cal.path = info.calibration_file;
    cal.file_text = file_text(info.calibration_file, "calibration file");
    cal.description = config.calibration_text;
  } else {
    cal.source = SessionCalibration::Source::kNominal;
    cal.description = "nominal datasheet conversion (no calibration file): " + config.calibration_text;
  }
  tap_ = session.open_tap();
  if (!tap_) {
    throw std::runtime_error(fmt::format("cannot record to {}: every one of the session's {} sample taps is open; "
                                         "close another consumer (wizard, capture) first",
                                         path.string(), SampleTaps::kSlots));
  }
  try {
    SessionFileWriter::Options wo;
    wo.overwrite = options_.overwrite;
    wo.busy_timeout_ms = options_.busy_timeout_ms;
    writer_ = std::make_unique<SessionFileWriter>(path, m, cal, session_channels(config), wo);
  } catch (...) {
    session.close_tap(tap_);
    tap_.reset();
    throw;
  }
  sets_.reserve(SampleTap::kCapacity);
  polls_.reserve(TableTrack::kCapacity);
  publish();
}

Recorder::~Recorder() { stop(); }

void Recorder::start() {
  if (started_) throw std::logic_error("recorder: start() was called before");
  if (session_.sensors() == nullptr) {
    throw std::logic_error("recorder: the session is not started; call Session::start() first");
  }
  if (state_.load(std::memory_order_acquire) != RecorderState::kReady) {
    throw std::logic_error("recorder: it was stopped; make a new one");
  }
  started_ = true;
  state_.store(RecorderState::kRecording, std::memory_order_release);
  thread_ = std::thread([this] { run(); });
}

void Recorder::stop() noexcept {
  stop_requested_.store(true, std::memory_order_release);
  if (thread_.joinable()) {
    thread_.join();
    return;
  }
  if (started_ || !writer_) return;
  // Never started: the file keeps its metadata and says why it holds nothing.
  try {
    writer_->set_metadata("end_utc", utc_timestamp(std::chrono::system_clock::now()));
    writer_->set_metadata("end_reason", "stopped before it started");
    writer_->finish();
  } catch (const std::exception&) {
    // The file as created stays: a session without sets.
  }
  writer_->close();
  session_.close_tap(tap_);
  tap_.reset();
  started_ = true;
  finish(RecorderState::kStopped, {});
}

void Recorder::note(std::string text) {
  RecordedEvent e;
  e.t_s = session_.now_s();
  e.kind = RecordedEventKind::kNote;
  e.source = "operator";
  e.text = std::move(text);
  const std::lock_guard<std::mutex> lock(notes_mutex_);
  notes_.push_back(std::move(e));
}

void Recorder::log(RecordedEventKind kind, std::string source, std::string text) {
  RecordedEvent e;
  e.t_s = session_.now_s();
  e.kind = kind;
  e.source = std::move(source);
  e.text = std::move(text);
  const std::lock_guard<std::mutex> lock(notes_mutex_);
  notes_.push_back(std::move(e));
}

RecorderStatus Recorder::status() const {
  RecorderStatus s;
  s.state = state_.load(std::memory_order_acquire);
  (void)published_.latest(s.counts);
  if (s.state == RecorderState::kFailed) s.message = message_;
  return s;
}

void Recorder::publish() {
  counts_.tap_delivered = tap_ ? tap_->delivered() : counts_.tap_delivered;
  counts_.tap_dropped = tap_ ? tap_->dropped() : counts_.tap_dropped;
  (void)published_.publish(counts_);
}

void Recorder::finish(RecorderState state, std::string message) noexcept {
  message_ = std::move(message);
  state_.store(state, std::memory_order_release);
}

void Recorder::turn(bool final) {
  // The tap first: every set the pipeline handed over so far.
  daq::RawSample x;
  std::uint64_t depth = 0;
  while (tap_->pop(x)) {
    sets_.push_back(x);
    ++depth;
  }
  counts_.max_queue_depth = std::max(counts_.max_queue_depth, depth);
  if (!sets_.empty()) {
    writer_->add_sets(sets_);
    sets_added_ += sets_.size();
    counts_.have_sets = true;
    counts_.last_seq = sets_.back().seq;
    counts_.last_host_ns = sets_.back().host_time_ns;
    sets_.clear();
  }
  const std::uint64_t dropped = tap_->dropped();
  if (dropped > dropped_reported_) {
    RecordedEvent e;
    e.t_s = session_.now_s();
    e.kind = RecordedEventKind::kRecorder;
    e.source = "recorder";
    e.text = fmt::format("{} dropped by the recorder's tap (the recorder fell behind by more than {} sets): the "
                         "recording has a hole before seq {}",
                         sets_text(dropped - dropped_reported_), SampleTap::kCapacity,
                         counts_.have_sets ? counts_.last_seq + 1U : 0U);
    writer_->add_event(e);
    dropped_reported_ = dropped;
  }
  events_seen_ = session_.events_since(events_seen_, session_events_);
  for (const SessionEvent& e : session_events_) writer_->add_event(recorded_event(e));
  session_events_.clear();
  {
    const std::lock_guard<std::mutex> lock(notes_mutex_);
    notes_taken_.swap(notes_);
  }
  for (const RecordedEvent& e : notes_taken_) writer_->add_event(e);
  notes_taken_.clear();

  // Every poll of the table with its stamp, as the truth used it (replay feeds them back).
  if (const TableLink* table = session_.table()) {
    const TableTrack& track = table->track();
    const std::uint64_t n = track.count();
    std::uint64_t lost = 0;
    TablePoll p;
    while (next_poll_ < n) {
      if (track.poll(next_poll_, p)) {
        polls_.push_back(p);
      } else if (track.lapped(next_poll_)) {
        ++lost;  // more than the track holds (6.3 s of polls) came since the last turn
      } else {
        break;  // being written right now: the next turn takes it
      }
      ++next_poll_;
    }
    writer_->add_table_polls(polls_);
    polls_.clear();
    if (lost > 0) {
      RecordedEvent e;
      e.t_s = session_.now_s();
      e.kind = RecordedEventKind::kRecorder;
      e.source = "recorder";
      e.text = fmt::format("{} table poll{} lost (the recorder fell behind by more than {} polls): a replay "
                           "interpolates the truth across them",
                           lost, lost == 1 ? "" : "s", TableTrack::kCapacity - 1);
      writer_->add_event(e);
    }
  }

  session_.snapshot(snap_);
  const TableView& t = snap_.table;
  if (!have_table_ || t.polls != last_polls_ || t.connected != last_connected_) {
    RecordedTableState s;
    s.t_s = snap_.t_s;
    s.polls = t.polls;
    s.connected = t.connected;
    s.have_status = t.have_status;
    s.status = t.status;
    writer_->add_table_state(s);
    have_table_ = true;
    last_polls_ = t.polls;
    last_connected_ = t.connected;
  }
  const auto now = std::chrono::steady_clock::now();
  if (final || now >= next_link_) {
    RecordedLinkStats l;
    l.t_s = snap_.t_s;
    l.link = snap_.link;
    l.tap_dropped = dropped;
    l.max_queue_depth = counts_.max_queue_depth;
    writer_->add_link_stats(l);
    next_link_ = now + options_.link_stats_period;
  }
}

void Recorder::commit_batch() {
  writer_->commit();
  const SessionCounts& c = writer_->committed();
  counts_.sets = c.sets;
  counts_.events = c.events;
  counts_.table_states = c.table_states;
  counts_.link_stats = c.link_stats;
  counts_.batches = writer_->batches();
  counts_.last_commit_s = session_.now_s();
  publish();
  if (options_.on_commit) options_.on_commit(counts_);
}

void Recorder::run() noexcept {
  const auto wall = std::chrono::system_clock::now();
  try {
    // The session clock's origin: host_time_ns − zero = session time (ns). The session computes
    // (t − t0)·1e-9 in double, so t − round(that·1e9) is t0 to within a nanosecond.
    const std::int64_t mono = monotonic_now_ns();
    const double session_s = session_.to_session_s(mono);
    writer_->set_metadata("start_utc", utc_timestamp(wall));
    writer_->set_metadata("session_clock_zero_ns", mono - static_cast<std::int64_t>(std::llround(session_s * 1e9)));
    RecordedEvent started;
    started.t_s = session_.now_s();  // the session's own clock: a replay's is the recording's, not the host's
    started.kind = RecordedEventKind::kRecorder;
    started.source = "recorder";
    started.text = fmt::format("recording to {}{}", path_.string(),
                               from_start_ ? " from the session's first sample set" : "");
    writer_->add_event(started);
    auto next_commit = std::chrono::steady_clock::now() + options_.commit_period;
    next_link_ = std::chrono::steady_clock::now();
    while (!stop_requested_.load(std::memory_order_acquire)) {
      turn(false);
      publish();
      if (std::chrono::steady_clock::now() >= next_commit) {
        commit_batch();
        next_commit += options_.commit_period;
        // A commit that overran (a stalled disk) does not leave a train of empty batches behind.
        next_commit = std::max(next_commit, std::chrono::steady_clock::now());
      }
      const auto wake = std::min(std::chrono::steady_clock::now() + options_.poll_period, next_commit);
      std::this_thread::sleep_until(wake);
    }
    turn(true);
    RecordedEvent closed;
    closed.t_s = session_.now_s();
    closed.kind = RecordedEventKind::kRecorder;
    closed.source = "recorder";
    closed.text = fmt::format("recording closed: {} written, {} dropped by the tap, at most {} waiting in it",
                              sets_text(sets_added_), tap_->dropped(), counts_.max_queue_depth);
    writer_->add_event(closed);
    writer_->set_metadata("end_utc", utc_timestamp(std::chrono::system_clock::now()));
    writer_->set_metadata("end_reason", "stopped");
    commit_batch();
    writer_->finish();
    session_.close_tap(tap_);
    finish(RecorderState::kStopped, {});
  } catch (const std::exception& e) {
    writer_->close();
    session_.close_tap(tap_);
    const SessionFileError* f = dynamic_cast<const SessionFileError*>(&e);
    const std::string intact =
        counts_.have_sets
            ? fmt::format("what was written is intact ({}, the last seq {}, {} events)", sets_text(counts_.sets),
                          counts_.last_seq, counts_.events)
            : fmt::format("what was written is intact ({} events, no sample set)", counts_.events);
    std::string message;
    if (f != nullptr && f->problem() == SessionFileError::Problem::kDiskFull) {
      message = fmt::format("recording stopped: disk full writing {} after {} ({}); {}; the session goes on without "
                            "recording: free some space or record to another disk",
                            path_.string(), sets_text(counts_.sets), f->detail(), intact);
    } else {
      message = fmt::format("recording stopped after {}: {}; {}; the session goes on without recording",
                            sets_text(counts_.sets), e.what(), intact);
    }
    publish();
    finish(RecorderState::kFailed, std::move(message));
  }
}

}  // namespace redlab::rig
