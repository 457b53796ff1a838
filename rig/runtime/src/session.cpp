#include "redlab/rig/session.hpp"

#include <algorithm>
#include <utility>

#include <fmt/format.h>

#include "redlab/estimators/number_text.hpp"
#include "redlab/estimators/stats.hpp"
#include "redlab/rig/replay_source.hpp"

namespace redlab::rig {

namespace {
/// Control thread period: commands wake it at once; this bounds the latency of everything else.
constexpr std::chrono::milliseconds kControlPeriod{10};

CommandStatus from_table(TableOutcomeKind k) noexcept {
  switch (k) {
    case TableOutcomeKind::kOk: return CommandStatus::kOk;
    case TableOutcomeKind::kRefused: return CommandStatus::kRefused;
    case TableOutcomeKind::kFailed: return CommandStatus::kFailed;
  }
  return CommandStatus::kFailed;
}

std::string strip_brackets(std::string host) {
  if (host.size() > 2 && host.front() == '[' && host.back() == ']') return host.substr(1, host.size() - 2);
  return host;
}
}  // namespace

const char* to_string(CommandStatus status) noexcept {
  switch (status) {
    case CommandStatus::kPending: return "pending";
    case CommandStatus::kOk: return "ok";
    case CommandStatus::kRefused: return "refused";
    case CommandStatus::kFailed: return "failed";
  }
  return "unknown";
}

SessionCommand session_command(const Session& session, std::string_view text) {
  return parse_session_command(text, session.block().sensor_count());
}

Session::Session(SessionConfig config) : config_(std::move(config)) {
  if (config_.replay) {
    config_.sim = std::monostate{};  // a replay runs no rig: the recording is the board and the table
  } else if (std::holds_alternative<SimProcessSpec>(config_.sim)) {
    const SimProcessSpec& p = std::get<SimProcessSpec>(config_.sim);
    sim_ = std::make_unique<SimRigProcess>(p.exe, p.args);
  } else if (std::holds_alternative<SimRigConfig>(config_.sim)) {
    sim_ = std::make_unique<SimRigInProcess>(std::get<SimRigConfig>(config_.sim));
  }
  if (!config_.replay && !sim_) {
    // A real board: fault, clear and noise act on its readings in software (faulted_source.hpp).
    // A configuration the transforms cannot take (a conversion or noise that does not fit the
    // block) is the pipeline's to report at start(); the session then has no software faults.
    try {
      std::vector<ReadingChannel> channels =
          config_.reading_channels.empty()
              ? reading_channels(config_.pipeline.conversion, config_.pipeline.noise)
              : config_.reading_channels;
      (void)ReadingFaults(channels, config_.software_fault_seed, config_.pipeline.nominal_sample_period_s);
      software_faults_ =
          std::make_shared<SoftwareFaults>(config_.pipeline.block, std::move(channels), config_.software_fault_seed);
    } catch (const std::invalid_argument&) {
      software_faults_.reset();
    }
  }
}

Session::~Session() { stop(); }

double Session::to_session_s(std::int64_t monotonic_ns) const noexcept {
  return t0_ns_ == 0 ? 0.0 : static_cast<double>(monotonic_ns - t0_ns_) * 1e-9;
}

double Session::now_s() const noexcept { return to_session_s(clock_ns()); }

std::int64_t Session::clock_ns() const noexcept {
  return config_.replay ? config_.replay->now_ns() : monotonic_now_ns();
}

void Session::bring_up(Component& c, std::vector<std::string>& failures) {
  Transition t = c.configure();
  if (t.ok()) t = c.activate();
  if (!t.ok()) failures.push_back(t.message);
  if (c.state() == ComponentState::kActive) {
    stage(clock_ns(), SessionEvent{0, 0.0, SessionEvent::Kind::kComponent, c.name(), "active", 0,
                                           CommandStatus::kOk, std::nullopt});
  }
  if (c.state() == ComponentState::kError) {
    error_since_ns_[c.name()] = clock_ns();
    stage(clock_ns(), SessionEvent{0, 0.0, SessionEvent::Kind::kComponent, c.name(),
                                           "failed: " + c.error(), 0, CommandStatus::kFailed, std::nullopt});
  }
}

Transition Session::start() {
  if (running_) return Transition::success();
  // The clock starts with the bring-up; it is restarted below once the simulated rig runs, so
  // that session time 0 is when the sensor board link comes up.
  t0_ns_ = config_.replay ? config_.replay->session_clock_zero_ns() : monotonic_now_ns();
  std::vector<std::string> failures;

  // 1. The simulated rig: the others need its endpoints.
  SimEndpoints endpoints;
  if (sim_) {
    bring_up(*sim_, failures);
    if (sim_->state() != ComponentState::kActive) {
      release_events(INT64_MAX);
      return Transition::failure(failures.empty() ? "the simulated rig did not start" : failures.front());
    }
    endpoints = sim_->endpoints();
    config_.source_text = sim_->description();
    t0_ns_ = monotonic_now_ns();
  }

  // 2. The sensor board. The table link is made (not yet brought up) first: the statistics the
  // board's processing thread feeds read the table's polls.
  LivePipeline::Config pc = config_.pipeline;
  TableLinkConfig tc = config_.table;
  if (sim_) {
    tc.controller.link.endpoint = daq::ModbusTcpEndpoint{strip_brackets(endpoints.modbus_host), endpoints.modbus_port};
  }
  tc.on_outcome = [this](TableOutcome o) {
    const std::lock_guard<std::mutex> lock(table_mutex_);
    table_outcomes_.push_back(std::move(o));
  };
  tc.replay = config_.replay;
  table_ = std::make_unique<TableLink>(std::move(tc));
  stats_ = std::make_unique<RunStats>(&table_->track());
  RunStats* stats = stats_.get();
  SampleTaps* taps = taps_.get();
  ReplayFeed* replay = config_.replay.get();
  TraceTaps* traces = traces_.get();
  const TableTrack* track = &table_->track();
  // Sets processed so far, for the trace points' numbers: shared by the hook's copies (a
  // restarted pipeline keeps counting), written by the processing thread only.
  auto processed = std::make_shared<std::uint64_t>(0);
  pc.on_snapshot = [this, stats, taps, traces, track, processed, replay,
                    observer = config_.on_processed](const PipelineSnapshot& s) {
    // A replay first feeds the recorded polls up to this set: the truth the live statistics found.
    if (replay != nullptr) replay->processed(s.raw.host_time_ns);
    stats->record(s);
    taps->publish(s.raw);
    ++*processed;
    if (traces->any_open()) {
      const std::int64_t t_ns = s.raw.host_time_ns;
      traces->publish(make_trace_point(s, *processed, to_session_s(t_ns), track->truth_at(t_ns)));
    }
    if (observer) observer(s);
  };
  std::function<std::unique_ptr<SampleSource>()> make_source;
  if (config_.replay) {
    make_source = [feed = config_.replay]() -> std::unique_ptr<SampleSource> {
      return std::make_unique<ReplaySampleSource>(feed);
    };
  } else if (sim_) {
    make_source = [device = endpoints.serial_device]() -> std::unique_ptr<SampleSource> {
      daq::SerialConfig serial;
      serial.path = device;
      return std::make_unique<SerialSampleSource>(serial);
    };
  } else if (std::holds_alternative<daq::SerialConfig>(config_.board)) {
    make_source = [serial = std::get<daq::SerialConfig>(config_.board)]() -> std::unique_ptr<SampleSource> {
      return std::make_unique<SerialSampleSource>(serial);
    };
  } else {
    make_source = [can = std::get<CanSourceConfig>(config_.board)]() -> std::unique_ptr<SampleSource> {
      return std::make_unique<CanSampleSource>(can);
    };
  }
  if (software_faults_) {
    // The board's sets pass through the software faults before the pipeline sees them; the
    // recording keeps them as seen (faulted_source.hpp).
    make_source = [board = std::move(make_source), faults = software_faults_,
                   period_s = pc.nominal_sample_period_s]() -> std::unique_ptr<SampleSource> {
      return std::make_unique<FaultedSampleSource>(board(), faults, period_s);
    };
  }
  sensors_ = std::make_unique<SensorLink>(std::move(pc), std::move(make_source));
  bring_up(*sensors_, failures);

  // 3. The tilt table: its failure leaves the sensors streaming.
  bring_up(*table_, failures);

  {
    // running_ changes only under the command mutex: submit() reads it there from any thread.
    const std::lock_guard<std::mutex> lock(command_mutex_);
    stop_requested_ = false;
    running_ = true;
  }
  control_ = std::thread([this] { control_loop(); });
  if (failures.empty()) return Transition::success();
  std::string all;
  for (const std::string& f : failures) all += (all.empty() ? "" : "\n") + f;  // one line each
  return Transition::failure(all);
}

void Session::stop() noexcept {
  if (!running_) return;
  {
    const std::lock_guard<std::mutex> lock(command_mutex_);
    stop_requested_ = true;
  }
  wake_.notify_all();
  if (control_.joinable()) control_.join();
  // Down in reverse order of dependency: table, board, rig.
  (void)table_->deactivate();
  (void)sensors_->deactivate();
  // Processing has stopped: the replay's polls after its last set, as the live track had them.
  if (config_.replay) config_.replay->feed_rest();
  stats_->finish();
  if (sim_) (void)sim_->deactivate();
  collect();
  // Commands that never ran are refused, so every command has its outcome.
  std::deque<std::pair<std::uint64_t, SessionCommand>> left;
  {
    const std::lock_guard<std::mutex> lock(command_mutex_);
    left.swap(commands_);
  }
  for (auto& [id, c] : left) finish(id, CommandStatus::kRefused, "the session stopped first", clock_ns());
  release_events(INT64_MAX);
  const std::lock_guard<std::mutex> lock(command_mutex_);
  running_ = false;
}

std::uint64_t Session::submit(SessionCommand command) {
  std::uint64_t id = 0;
  {
    const std::lock_guard<std::mutex> lock(command_mutex_);
    id = next_id_++;
    CommandOutcome o;
    o.id = id;
    o.command = command.text;
    o.submitted_s = now_s();
    outcomes_[id] = o;
    if (!running_ || stop_requested_) {
      outcomes_[id].status = CommandStatus::kRefused;
      outcomes_[id].text = "the session is not running";
      outcomes_[id].done_s = o.submitted_s;
      command_done_.notify_all();
      return id;
    }
    commands_.emplace_back(id, std::move(command));
  }
  wake_.notify_all();
  return id;
}

std::optional<CommandOutcome> Session::outcome(std::uint64_t id) const {
  const std::lock_guard<std::mutex> lock(command_mutex_);
  const auto it = outcomes_.find(id);
  if (it == outcomes_.end()) return std::nullopt;
  return it->second;
}

CommandOutcome Session::wait(std::uint64_t id, std::chrono::milliseconds timeout) const {
  std::unique_lock<std::mutex> lock(command_mutex_);
  const auto done = [&] {
    const auto it = outcomes_.find(id);
    return it == outcomes_.end() || it->second.status != CommandStatus::kPending;
  };
  command_done_.wait_for(lock, timeout, done);
  const auto it = outcomes_.find(id);
  return it == outcomes_.end() ? CommandOutcome{} : it->second;
}

void Session::finish(std::uint64_t id, CommandStatus status, std::string text, std::int64_t time_ns,
                     const char* source) {
  std::string command;
  {
    const std::lock_guard<std::mutex> lock(command_mutex_);
    CommandOutcome& o = outcomes_[id];
    if (o.status != CommandStatus::kPending) return;  // one outcome per command
    o.status = status;
    o.text = text;
    o.done_s = to_session_s(time_ns);
    command = o.command;
  }
  command_done_.notify_all();
  stage(time_ns, SessionEvent{0, 0.0, SessionEvent::Kind::kCommand, source, std::move(text), id, status,
                              std::nullopt});
}

void Session::stage(std::int64_t time_ns, SessionEvent e) {
  staged_.push_back({time_ns, std::move(e)});
}

void Session::release_events(std::int64_t up_to_ns) {
  std::stable_sort(staged_.begin(), staged_.end(),
                   [](const Staged& a, const Staged& b) { return a.time_ns < b.time_ns; });
  std::size_t n = 0;
  while (n < staged_.size() && staged_[n].time_ns <= up_to_ns) ++n;
  if (n == 0) return;
  {
    const std::lock_guard<std::mutex> lock(log_mutex_);
    for (std::size_t i = 0; i < n; ++i) {
      SessionEvent& e = staged_[i].event;
      e.seq = log_.size() + 1;
      e.t_s = to_session_s(staged_[i].time_ns);
      log_.push_back(std::move(e));
    }
  }
  staged_.erase(staged_.begin(), staged_.begin() + static_cast<std::ptrdiff_t>(n));
}

std::uint64_t Session::events_since(std::uint64_t after, std::vector<SessionEvent>& out) const {
  const std::lock_guard<std::mutex> lock(log_mutex_);
  for (std::size_t i = after; i < log_.size(); ++i) out.push_back(log_[i]);
  return log_.size();
}

Component* Session::component_named(const std::string& which) {
  if (which == "sensors") return sensors_.get();
  if (which == "table") return table_.get();
  return nullptr;
}

void Session::execute(std::uint64_t id, SessionCommand& c) {
  const std::int64_t now = clock_ns();
  switch (c.kind) {
    case SessionCommand::Kind::kTable:
      c.table.command_id = id;
      if (c.table.label.empty()) c.table.label = c.text;
      table_->request(c.table);  // its outcome comes back from the table thread
      return;
    case SessionCommand::Kind::kSim: {
      if (!sim_ && software_faults_) {
        // A real board: the fault acts on its readings, in software, marked as such.
        const SimOutcome o = software_faults_->apply(c.sim);
        finish(id, o.ok ? CommandStatus::kOk : o.refused ? CommandStatus::kRefused : CommandStatus::kFailed, o.text,
               clock_ns(), kSoftwareFaultSource);
        return;
      }
      if (!sim_) {
        finish(id, CommandStatus::kRefused,
               c.text + (config_.replay ? ": a replay plays the recorded sets (their faults are in them)"
                                        : ": needs the simulated rig (faults act on the simulator)"),
               now);
        return;
      }
      if (sim_->state() != ComponentState::kActive) {
        finish(id, CommandStatus::kRefused, c.text + ": the simulated rig is " + to_string(sim_->state()), now);
        return;
      }
      const SimOutcome o = sim_->apply(c.sim);
      finish(id, o.ok ? CommandStatus::kOk : o.refused ? CommandStatus::kRefused : CommandStatus::kFailed, o.text,
             clock_ns(), "simulated rig");
      return;
    }
    case SessionCommand::Kind::kReadmit: {
      if (c.sensor >= block().sensor_count()) {
        finish(id, CommandStatus::kRefused,
               fmt::format("sensor index {} is not a sensor of this block (0 … {})", c.sensor,
                           block().sensor_count() - 1),
               now);
        return;
      }
      LivePipeline* p = sensors_->pipeline();
      if (p == nullptr || sensors_->state() != ComponentState::kActive) {
        finish(id, CommandStatus::kRefused, c.text + ": the sensor board link is not running", now);
        return;
      }
      const estimators::Block& b = block();
      PipelineSnapshot s;
      const estimators::ChannelMask current = p->latest(s) ? s.mask : b.all_channels();
      estimators::ChannelMask wanted = current;
      if (c.sensor < 0) {
        wanted = b.all_channels();
      } else {
        for (const int ch : b.sensor(c.sensor).channels) wanted.set(ch);
      }
      if (wanted == current) {
        finish(id, CommandStatus::kRefused,
               (c.sensor < 0 ? std::string("no sensor is excluded")
                                             : b.sensor(c.sensor).name + " is not excluded"),
               now);
        return;
      }
      p->request_mask(wanted);
      finish(id, CommandStatus::kOk,
             (c.sensor < 0 ? std::string("every sensor") : b.sensor(c.sensor).name) +
                 " back in the estimates from the next sample set; the detector re-arms",
             now);
      return;
    }
    case SessionCommand::Kind::kFalseAlarm: {
      // Outcome texts without the command (every view puts it in front); with p_fa, so that the
      // event log, and a recording of it, says what was set.
      if (!(c.p_fa > 0.0 && c.p_fa < 0.5)) {  // parse_session_command's rule, for a value built directly
        finish(id, CommandStatus::kRefused, "P = " + estimators::number_text(c.p_fa) + " is outside 0 < P < 0.5",
               now);
        return;
      }
      LivePipeline* p = sensors_->pipeline();
      if (p == nullptr || sensors_->state() != ComponentState::kActive) {
        finish(id, CommandStatus::kRefused, "the sensor board link is not running", now);
        return;
      }
      // The threshold for the parity dimension now in force: d = working channels − 3, none when
      // the detector is blind (the processing thread applies the change before the next set).
      PipelineSnapshot s;
      const bool have = p->latest(s);
      const estimators::ChannelMask working = have ? s.mask : block().all_channels();
      const int d = have && s.bank.fdi.state == estimators::FdiState::kBlind ? 0 : working.count() - 3;
      p->request_false_alarm_probability(c.p_fa);
      const std::string p_fa = estimators::number_text(c.p_fa);
      finish(id, CommandStatus::kOk,
             d > 0 ? fmt::format("threshold χ²_{} = {:.2f} for p_fa {} on {} working channels, in force from the "
                                 "next sample set; detection restarts",
                                 d, estimators::stats::chi2_threshold(c.p_fa, static_cast<double>(d)), p_fa,
                                 working.count())
                   : "p_fa " + p_fa + " in force from the next sample set; the working channels leave no parity "
                                      "space, so nothing is tested until a sensor is re-admitted",
             now);
      return;
    }
    case SessionCommand::Kind::kSetCalibration:
    case SessionCommand::Kind::kClearCalibration: {
      LivePipeline* p = sensors_->pipeline();
      if (p == nullptr) {
        finish(id, CommandStatus::kRefused, c.text + ": the sensor board link is not configured", now);
        return;
      }
      try {
        if (c.kind == SessionCommand::Kind::kSetCalibration) {
          p->set_calibration(c.calibration);
        } else {
          p->set_calibration(sensors_->config().conversion);
        }
      } catch (const std::invalid_argument& e) {
        finish(id, CommandStatus::kRefused, e.what(), now);
        return;
      }
      finish(id, CommandStatus::kOk, c.text + ": in force from the next sample set", now);
      return;
    }
    case SessionCommand::Kind::kRecover: {
      Component* comp = component_named(c.component);
      if (comp == nullptr) {
        finish(id, CommandStatus::kRefused, c.text + ": no component '" + c.component + "'", now);
        return;
      }
      if (comp->state() != ComponentState::kError) {
        finish(id, CommandStatus::kRefused, comp->name() + " is " + to_string(comp->state()) +
                                                ", not in error", now);
        return;
      }
      Transition t = comp->recover();
      if (t.ok()) t = comp->configure();
      if (t.ok()) t = comp->activate();
      finish(id, t.ok() ? CommandStatus::kOk : CommandStatus::kFailed,
             (t.ok() ? comp->name() + " is active again" : t.message), clock_ns());
      return;
    }
  }
}

void Session::collect() {
  // Table outcomes and events, stamped on the table thread.
  std::vector<TableOutcome> outs;
  {
    const std::lock_guard<std::mutex> lock(table_mutex_);
    outs.swap(table_outcomes_);
  }
  for (TableOutcome& o : outs) {
    if (o.command_id != 0) {
      finish(o.command_id, from_table(o.kind), std::move(o.text), o.time_ns, "table");
    } else {
      stage(o.time_ns, SessionEvent{0, 0.0, SessionEvent::Kind::kTable, "table", o.label + ": " + o.text, 0,
                                    from_table(o.kind), std::nullopt});
    }
  }
  // Fault detector events, stamped with their sample sets' host times.
  FdiEvent f;
  while (stats_ && stats_->next_event(f)) {
    const std::string who = f.sensor >= 0 ? block().sensor(f.sensor).name : "-";
    std::string text = f.kind == FdiEvent::Kind::kIsolated
                           ? fmt::format("isolated {} after {} samples in alarm", who, f.samples_in_alarm)
                           : fmt::format("{} (candidate {}, {} samples in alarm)", to_string(f.kind), who,
                                         f.samples_in_alarm);
    stage(f.time_ns, SessionEvent{0, 0.0, SessionEvent::Kind::kFdi, "fdi", std::move(text), 0, CommandStatus::kOk, f});
  }
  // What the simulated rig said by itself.
  if (sim_) {
    std::vector<std::string> lines;
    sim_->take_diagnostics(lines);
    for (std::string& l : lines) {
      stage(clock_ns(), SessionEvent{0, 0.0, SessionEvent::Kind::kSim, "simulated rig", std::move(l), 0,
                                             CommandStatus::kOk, std::nullopt});
    }
  }
}

void Session::check_components() {
  const std::int64_t now = clock_ns();
  Component* all[] = {sim_.get(), sensors_.get(), table_.get()};
  for (Component* c : all) {
    if (c == nullptr) continue;
    if (c->check_health()) {
      error_since_ns_[c->name()] = now;
      stage(now, SessionEvent{0, 0.0, SessionEvent::Kind::kComponent, c->name(), "failed: " + c->error(), 0,
                              CommandStatus::kFailed, std::nullopt});
    }
    const RecoveryPolicy policy = c->recovery();
    if (c->state() == ComponentState::kError && policy.automatic_retry &&
        now - error_since_ns_[c->name()] >= std::chrono::nanoseconds(*policy.automatic_retry).count()) {
      error_since_ns_[c->name()] = now;
      Transition t = c->recover();
      if (t.ok()) t = c->configure();
      if (t.ok()) t = c->activate();
      if (t.ok()) {
        stage(clock_ns(), SessionEvent{0, 0.0, SessionEvent::Kind::kComponent, c->name(), "recovered", 0,
                                               CommandStatus::kOk, std::nullopt});
      }
    }
  }
}

void Session::control_loop() {
  std::unique_lock<std::mutex> lock(command_mutex_);
  while (!stop_requested_) {
    std::deque<std::pair<std::uint64_t, SessionCommand>> batch;
    batch.swap(commands_);
    lock.unlock();
    for (auto& [id, c] : batch) execute(id, c);
    collect();
    check_components();
    release_events(clock_ns() - std::chrono::nanoseconds(kEventHold).count());
    lock.lock();
    wake_.wait_for(lock, kControlPeriod, [this] { return stop_requested_ || !commands_.empty(); });
  }
}

void Session::snapshot(SessionSnapshot& out) const {
  out.t_s = now_s();
  const LivePipeline* p = sensors_ ? sensors_->pipeline() : nullptr;
  out.have_sample = p != nullptr && p->latest(out.sample);
  out.link = p != nullptr ? p->link_stats() : LinkStats{};
  out.have_stats = stats_ && stats_->latest(out.stats);
  if (table_) {
    out.table = table_->view();
    out.truth = table_->track().newest();
  }
  out.components.clear();
  const Component* all[] = {sim_.get(), sensors_.get(), table_.get()};
  for (const Component* c : all) {
    if (c != nullptr) out.components.push_back({c->name(), c->state(), c->error()});
  }
  const std::lock_guard<std::mutex> lock(log_mutex_);
  out.events = log_.size();
}

TableTruth Session::truth_at(std::int64_t host_time_ns) const noexcept {
  if (!table_) return TableTruth{};
  return table_->track().truth_at(host_time_ns);
}

RunStatsView Session::final_stats() const {
  RunStatsView v;
  if (stats_) (void)stats_->latest(v);
  return v;
}

}  // namespace redlab::rig
