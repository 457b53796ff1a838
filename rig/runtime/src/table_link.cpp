#include "redlab/rig/table_link.hpp"

#include <cmath>
#include <future>
#include <utility>

#include "redlab/rig/replay_source.hpp"
#include "redlab/rig/sample_source.hpp"
#include "redlab/rig/table_kinematics.hpp"
#include "redlab/rig/table_registers.hpp"
#include "redlab/rig/table_text.hpp"

namespace redlab::rig {

namespace {
constexpr std::uint8_t kAtRest = 1U;
constexpr std::uint8_t kGap = 2U;
/// Two polls name the same attitude when their angles differ by at most two counts of the angle
/// registers (0.002°): an encoder that toggles one count at rest still counts as at rest, and the
/// specific force that 0.002° moves (g·sin 0.002° ≈ 3.4e-4 m/s²) is 4 % of one channel's noise.
/// Any move another master makes between two polls moves far more than that.
constexpr double kSameAngle_rad = (2.0 * table_map::kAngleLsb_deg + 1e-6) * kDegToRad;
/// Reconnection period of a lost link.
constexpr std::chrono::seconds kReconnectPeriod{1};
/// How often the Session retries a table whose activation failed.
constexpr std::chrono::milliseconds kActivationRetry{2'000};

bool resting(const TableStatus& s) noexcept {
  return s.homed && s.in_position && !s.moving && !s.homing && !s.estop && s.fault == TableFault::kNone;
}
}  // namespace

TableOutcomeKind outcome_kind(TableError error) noexcept {
  switch (error) {
    case TableError::kNone: return TableOutcomeKind::kOk;
    case TableError::kOutOfLimits:
    case TableError::kBadSpeed:
    case TableError::kRefused:
    case TableError::kEStop:
    case TableError::kFault: return TableOutcomeKind::kRefused;
    case TableError::kLink:
    case TableError::kTimeout:
    case TableError::kInterrupted:
    case TableError::kProtocol: return TableOutcomeKind::kFailed;
  }
  return TableOutcomeKind::kFailed;
}

// ---------------------------------------------------------------------------------------------
// TableTrack

void TableTrack::write(std::int64_t time_ns, double roll, double pitch, std::uint8_t flags) noexcept {
  const std::uint64_t n = count_.load(std::memory_order_relaxed);
  Entry& e = entries_[static_cast<std::size_t>(n % kCapacity)];
  const std::uint32_t s = e.seq.load(std::memory_order_relaxed);
  e.seq.store(s + 1, std::memory_order_relaxed);  // odd: being written
  std::atomic_thread_fence(std::memory_order_release);
  e.time_ns.store(time_ns, std::memory_order_relaxed);
  e.roll_rad.store(roll, std::memory_order_relaxed);
  e.pitch_rad.store(pitch, std::memory_order_relaxed);
  const Vec3 f = (flags & kGap) != 0U ? Vec3::Zero() : static_specific_force_inB(TableAngles{roll, pitch}, R_BtoT_, offsets_);
  e.f_x.store(f.x(), std::memory_order_relaxed);
  e.f_y.store(f.y(), std::memory_order_relaxed);
  e.f_z.store(f.z(), std::memory_order_relaxed);
  e.flags.store(flags, std::memory_order_relaxed);
  e.seq.store(s + 2, std::memory_order_release);
  count_.store(n + 1, std::memory_order_release);
  newest_ns_.store(time_ns, std::memory_order_release);
}

void TableTrack::push(std::int64_t time_ns, const TableStatus& status) noexcept {
  write(time_ns, status.actual.roll_rad, status.actual.pitch_rad, resting(status) ? kAtRest : 0U);
}

void TableTrack::push_gap(std::int64_t time_ns) noexcept { write(time_ns, 0.0, 0.0, kGap); }

void TableTrack::push(const TablePoll& poll) noexcept {
  if (poll.gap) {
    push_gap(poll.time_ns);
  } else {
    write(poll.time_ns, poll.roll_rad, poll.pitch_rad, poll.at_rest ? kAtRest : 0U);
  }
}

bool TableTrack::poll(std::uint64_t index, TablePoll& out) const noexcept {
  Poll p{};
  if (index >= count() || !read(index, p)) return false;
  out.time_ns = p.time_ns;
  out.gap = (p.flags & kGap) != 0U;
  out.at_rest = (p.flags & kAtRest) != 0U;
  out.roll_rad = p.roll_rad;
  out.pitch_rad = p.pitch_rad;
  return true;
}

bool TableTrack::read(std::uint64_t index, Poll& out) const noexcept {
  const Entry& e = entries_[static_cast<std::size_t>(index % kCapacity)];
  for (int attempt = 0; attempt < 4; ++attempt) {
    const std::uint32_t before = e.seq.load(std::memory_order_acquire);
    if ((before & 1U) != 0U) continue;
    out.time_ns = e.time_ns.load(std::memory_order_relaxed);
    out.roll_rad = e.roll_rad.load(std::memory_order_relaxed);
    out.pitch_rad = e.pitch_rad.load(std::memory_order_relaxed);
    out.f_inB = Vec3(e.f_x.load(std::memory_order_relaxed), e.f_y.load(std::memory_order_relaxed),
                     e.f_z.load(std::memory_order_relaxed));
    out.flags = e.flags.load(std::memory_order_relaxed);
    std::atomic_thread_fence(std::memory_order_acquire);
    if (e.seq.load(std::memory_order_relaxed) == before) {
      // The entry still holds poll `index` only if the writer has not lapped it since.
      return count_.load(std::memory_order_acquire) - index <= kCapacity - 1;
    }
  }
  return false;
}

TableTruth TableTrack::truth_at(std::int64_t time_ns) const noexcept {
  const std::uint64_t n = count_.load(std::memory_order_acquire);
  if (n < 2) return {};
  // Walk back from the newest poll to the first one at or before time_ns.
  Poll later{};
  if (!read(n - 1, later) || later.time_ns < time_ns) return {};
  const std::uint64_t oldest = n > static_cast<std::uint64_t>(kCapacity - 1) ? n - (kCapacity - 1) : 0;
  for (std::uint64_t i = n - 1; i-- > oldest;) {
    Poll earlier{};
    if (!read(i, earlier)) return {};
    if (earlier.time_ns <= time_ns) {
      if (((earlier.flags | later.flags) & kGap) != 0U) return {};
      const double span = static_cast<double>(later.time_ns - earlier.time_ns);
      const double w = span > 0.0 ? static_cast<double>(time_ns - earlier.time_ns) / span : 0.0;
      const auto same = [](const Poll& a, const Poll& b) {
        return std::abs(a.roll_rad - b.roll_rad) <= kSameAngle_rad &&
               std::abs(a.pitch_rad - b.pitch_rad) <= kSameAngle_rad;
      };
      // The poll before the bracket must be at rest too: the table (and the sensors' output
      // filters, τ ≈ 3 ms on an ADXL-203) have then been still for at least one poll period.
      Poll before{};
      const bool settled = i > oldest && read(i - 1, before) && (before.flags & kAtRest) != 0U &&
                           same(before, earlier);
      const bool at_rest = settled && same(earlier, later) && (earlier.flags & kAtRest) != 0U &&
                           (later.flags & kAtRest) != 0U;
      TableTruth t;
      t.known = true;
      t.at_rest = at_rest;
      t.angles = {earlier.roll_rad + w * (later.roll_rad - earlier.roll_rad),
                  earlier.pitch_rad + w * (later.pitch_rad - earlier.pitch_rad)};
      t.f_inB = earlier.f_inB + w * (later.f_inB - earlier.f_inB);
      return t;
    }
    later = earlier;
  }
  return {};
}

TableTruth TableTrack::newest() const noexcept {
  const std::uint64_t n = count_.load(std::memory_order_acquire);
  Poll p{};
  if (n == 0 || !read(n - 1, p) || (p.flags & kGap) != 0U) return {};
  TableTruth t;
  t.known = true;
  t.at_rest = (p.flags & kAtRest) != 0U;
  t.angles = {p.roll_rad, p.pitch_rad};
  t.f_inB = p.f_inB;
  return t;
}

// ---------------------------------------------------------------------------------------------
// TableLink

TableLink::TableLink(TableLinkConfig config)
    : Component("tilt table"), config_(std::move(config)), track_(config_.R_BtoT, config_.offsets) {
  view_.endpoint = describe(config_.controller.link);
  if (config_.replay) config_.replay->attach(track_);
}

std::int64_t TableLink::now_ns() const noexcept {
  return config_.replay ? config_.replay->now_ns() : monotonic_now_ns();
}

TableLink::~TableLink() { on_deactivate(); }

RecoveryPolicy TableLink::recovery() const noexcept {
  return {kActivationRetry,
          "a lost connection is retried once a second; a table that could not be reached at start is retried "
          "every 2 s"};
}

Transition TableLink::on_configure() {
  if (config_.poll_period < std::chrono::milliseconds{5} || config_.poll_period > std::chrono::seconds{5}) {
    return Transition::failure("tilt table: poll period " + std::to_string(config_.poll_period.count()) +
                               " ms is out of range; use 5 ms … 5 s");
  }
  if (!(config_.controller.default_speed_rad_s > 0.0)) {
    return Transition::failure("tilt table: the default speed must be positive");
  }
  return Transition::success();
}

Transition TableLink::on_activate() {
  if (config_.replay) return Transition::success();  // nothing to connect to: the recording feeds the track
  controller_ = std::make_unique<TableController>(config_.controller);
  {
    std::lock_guard<std::mutex> lock(mutex_);
    stop_requested_ = false;
  }
  connected_ = false;
  homed_once_ = false;
  was_moving_ = false;
  // The controller belongs to the thread that connects it, so the first connection is made there;
  // activation waits for its result (bounded by the link's connect timeout).
  std::promise<TableResult> first;
  std::future<TableResult> first_result = first.get_future();
  thread_ = std::thread([this, p = std::move(first)]() mutable {
    const TableResult r = controller_->connect();
    connected_ = r.ok();
    p.set_value(r);
    if (!r.ok()) return;
    loop();
  });
  const TableResult r = first_result.get();
  if (!r.ok()) {
    thread_.join();
    controller_.reset();
    // The controller's message names the endpoint and says what to check.
    return Transition::failure(r.message.rfind("tilt table", 0) == 0 ? r.message : "tilt table: " + r.message);
  }
  return Transition::success();
}

void TableLink::on_deactivate() noexcept {
  {
    std::lock_guard<std::mutex> lock(mutex_);
    stop_requested_ = true;
  }
  wake_.notify_all();
  if (thread_.joinable()) thread_.join();
  controller_.reset();
  std::lock_guard<std::mutex> lock(mutex_);
  view_.connected = false;
  // Requests that never ran are refused, so every command still gets its outcome.
  while (!requests_.empty()) {
    const TableRequest r = std::move(requests_.front());
    requests_.pop_front();
    if (config_.on_outcome) {
      config_.on_outcome(
          {r.command_id, TableOutcomeKind::kRefused, r.label, "the table link stopped first", monotonic_now_ns()});
    }
  }
}

void TableLink::on_cleanup() noexcept {}

void TableLink::request(TableRequest r) {
  if (config_.replay) {
    report(r.command_id, TableOutcomeKind::kRefused, r.label,
           "the table is played back from " + config_.replay->path().string() +
               ": a recording cannot be moved (replay takes no table commands)",
           now_ns());
    return;
  }
  if (state() != ComponentState::kActive) {
    const std::string why = error();
    report(r.command_id, TableOutcomeKind::kRefused, r.label,
           std::string("the tilt table is not connected (link ") + to_string(state()) +
               (why.empty() ? std::string(")") : ": " + why + ")"),
           now_ns());
    return;
  }
  {
    std::lock_guard<std::mutex> lock(mutex_);
    requests_.push_back(std::move(r));
  }
  wake_.notify_all();
}

TableView TableLink::view() const {
  if (config_.replay) return config_.replay->table_view();
  std::lock_guard<std::mutex> lock(mutex_);
  return view_;
}

void TableLink::report(std::uint64_t id, TableOutcomeKind kind, const std::string& label, std::string text,
                       std::int64_t time_ns) {
  {
    std::lock_guard<std::mutex> lock(mutex_);
    view_.last_message = label + ": " + text;
    view_.last_failed = kind != TableOutcomeKind::kOk;
    if (id != 0) {
      if (kind == TableOutcomeKind::kOk) {
        ++view_.requests_done;
      } else {
        ++view_.requests_failed;
      }
    }
  }
  if (config_.on_outcome) config_.on_outcome({id, kind, label, std::move(text), time_ns});
}

void TableLink::execute(const TableRequest& r) {
  TableController& controller = *controller_;
  TableResult result;
  std::string done;
  switch (r.kind) {
    case TableRequest::Kind::kMove:
    case TableRequest::Kind::kMoveBy: {
      TableAngles target = r.angles;
      if (r.kind == TableRequest::Kind::kMoveBy) {
        TableStatus now;
        if (TableResult p = controller.poll_status(now); !p.ok()) {
          result = p;
          break;
        }
        target.roll_rad = now.target.roll_rad + r.angles.roll_rad;
        target.pitch_rad = now.target.pitch_rad + r.angles.pitch_rad;
      }
      const double speed = r.speed_rad_s.value_or(config_.controller.default_speed_rad_s);
      if (config_.rig_table) {
        result = check_rig_limits(*config_.rig_table, config_.rig_name, target, speed);
        if (!result.ok()) break;
      }
      result = controller.move_to(target, speed);
      done = "moving to " + angles_text(target);
      break;
    }
    case TableRequest::Kind::kHome:
      result = controller.home();
      done = "homing";
      break;
    case TableRequest::Kind::kStop:
      result = controller.stop();
      done = "stopped";
      break;
    case TableRequest::Kind::kEStop:
      result = controller.emergency_stop();
      done = "emergency stop latched";
      break;
    case TableRequest::Kind::kReset:
      result = controller.reset_faults();
      done = "faults reset";
      break;
  }
  const std::int64_t t = monotonic_now_ns();
  if (result.ok()) {
    if (r.kind == TableRequest::Kind::kMove || r.kind == TableRequest::Kind::kMoveBy ||
        r.kind == TableRequest::Kind::kHome) {
      was_moving_ = true;  // its end is reported by the first poll in position
    }
    report(r.command_id, TableOutcomeKind::kOk, r.label, done, t);
  } else {
    report(r.command_id, outcome_kind(result.error), r.label, result.message, t);
  }
}

void TableLink::poll_once() {
  TableStatus status;
  const std::int64_t sent = monotonic_now_ns();
  const TableResult polled = controller_->poll_status(status);
  const std::int64_t received = monotonic_now_ns();
  const std::int64_t stamp = sent + (received - sent) / 2;
  if (polled.ok()) {
    track_.push(stamp, status);
    if (was_moving_ && !status.moving && !status.homing) {
      was_moving_ = false;
      if (status.in_position && status.homed) {
        report(0, TableOutcomeKind::kOk, "table", "in position at " + angles_text(status.actual), stamp);
      } else if (status.estop || status.fault != TableFault::kNone) {
        report(0, TableOutcomeKind::kFailed, "table",
               std::string("stopped before the target: ") + (status.estop ? "e-stop" : "fault"), stamp);
      }
    } else if (status.moving || status.homing) {
      was_moving_ = true;  // also a move started by another master
    }
    if (config_.home_on_start && !homed_once_ && !status.homed && !status.homing) {
      homed_once_ = true;
      execute(TableRequest{TableRequest::Kind::kHome, {}, std::nullopt, "start-up", 0});
    }
    homed_once_ = homed_once_ || status.homed;
  } else {
    track_.push_gap(stamp);
  }
  std::lock_guard<std::mutex> lock(mutex_);
  ++view_.polls;
  if (polled.ok()) {
    view_.status = status;
    view_.have_status = true;
  } else {
    ++view_.poll_failures;
    view_.last_message = polled.message;
    view_.last_failed = true;
  }
  if (!polled.ok() && polled.error == TableError::kLink) connected_ = false;
  view_.connected = connected_;
}

void TableLink::loop() {
  {
    std::lock_guard<std::mutex> lock(mutex_);
    view_.limits = controller_->limits();
  }
  std::unique_lock<std::mutex> lock(mutex_);
  while (!stop_requested_) {
    lock.unlock();
    if (!connected_) {
      const TableResult r = controller_->connect();
      const std::int64_t t = monotonic_now_ns();
      if (!r.ok()) {
        track_.push_gap(t);
        lock.lock();
        view_.connected = false;
        view_.last_message = r.message;
        view_.last_failed = true;
        wake_.wait_for(lock, kReconnectPeriod, [this] { return stop_requested_; });
        continue;
      }
      connected_ = true;
      report(0, TableOutcomeKind::kOk, "link", "restored: " + describe(config_.controller.link), t);
      std::lock_guard<std::mutex> guard(mutex_);
      view_.limits = controller_->limits();
    }

    std::deque<TableRequest> pending;
    {
      std::lock_guard<std::mutex> guard(mutex_);
      pending.swap(requests_);
    }
    for (const TableRequest& r : pending) execute(r);

    const bool was_connected = connected_;
    poll_once();
    if (was_connected && !connected_) {
      report(0, TableOutcomeKind::kFailed, "link", "lost: " + view().last_message + "; reconnecting once a second",
             monotonic_now_ns());
    }

    lock.lock();
    wake_.wait_for(lock, config_.poll_period, [this] { return stop_requested_ || !requests_.empty(); });
  }
  lock.unlock();
  controller_->disconnect();
}

}  // namespace redlab::rig
