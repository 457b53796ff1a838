#pragma once
/// One lifecycle for every part of the bench that the Session brings up and down: the simulated
/// rig, the sensor-board link and the tilt-table link. Modelled on ros2_control's
/// hardware_interface lifecycle (lifecycle_msgs/State):
///
///     kUnconfigured --configure()--> kInactive --activate()--> kActive
///          ^                           |   ^                     |
///          +--------cleanup()----------+   +----deactivate()-----+
///
///     any state --(a transition fails, or the running component faults)--> kError
///     kError --recover()--> kUnconfigured      (everything the component held is released)
///
/// What each state allows:
///   kUnconfigured  nothing is held; only configure() (and recover(), a no-op) makes sense.
///   kInactive      the configuration is validated and the resources that need no device are
///                  built (a pipeline with its trained net, a controller configuration); no
///                  thread runs, no device is open.
///   kActive        the component runs: its threads are started and its device is open.
///   kError         the component failed; error() says what failed and what to do. Its threads
///                  are stopped. recover() returns it to kUnconfigured.
///
/// The one convention for every transition (Transition::result):
///   kOk          the component is now in the target state. Asking for the state it is already
///                in is kOk too, and does nothing ("already started" is not an error).
///   kWrongState  the transition is not allowed from the current state; nothing changed; the
///                message names the component, its state and what to call first.
///   kFailed      the transition was tried and failed; the component is now kError, and the
///                message (also error()) says what failed and what to do.
/// Transitions never throw.
///
/// Recovery policy: each component says (recovery()) whether the Session recovers it by itself,
/// and how often, or whether it needs the user. The per-component policies are listed in
/// rig/runtime/README.md.
///
/// Threading: transitions and check_health() belong to one controlling thread (the Session's
/// control thread). state() and error() may be read from any thread.

#include <atomic>
#include <chrono>
#include <cstdint>
#include <mutex>
#include <optional>
#include <string>

namespace redlab::rig {

enum class ComponentState : std::uint8_t { kUnconfigured, kInactive, kActive, kError };
/// "unconfigured", "inactive", "active", "error".
const char* to_string(ComponentState state) noexcept;

enum class TransitionResult : std::uint8_t { kOk, kWrongState, kFailed };
/// "ok", "wrong-state", "failed".
const char* to_string(TransitionResult result) noexcept;

/// The outcome of one transition.
struct Transition {
  TransitionResult result{TransitionResult::kOk};
  std::string message;  ///< empty with kOk
  [[nodiscard]] bool ok() const noexcept { return result == TransitionResult::kOk; }
  static Transition success() { return {}; }
  static Transition failure(std::string message) { return {TransitionResult::kFailed, std::move(message)}; }
};

/// How a component in kError comes back.
struct RecoveryPolicy {
  /// Set: the Session calls recover(), configure() and activate() again this long after the
  /// component entered kError, and keeps trying at this period. Unset: only the user recovers it
  /// (the `recover` command).
  std::optional<std::chrono::milliseconds> automatic_retry;
  /// One line for the user: what reconnects by itself and what needs them.
  const char* text{""};
};

class Component {
 public:
  explicit Component(std::string name) : name_(std::move(name)) {}
  virtual ~Component() = default;
  Component(const Component&) = delete;
  Component& operator=(const Component&) = delete;

  /// The component's name in messages: "simulated rig", "sensor board", "tilt table".
  [[nodiscard]] const std::string& name() const noexcept { return name_; }
  [[nodiscard]] ComponentState state() const noexcept { return state_.load(std::memory_order_acquire); }
  /// Why the component is in kError (the latest failure otherwise); empty if it never failed.
  [[nodiscard]] std::string error() const;
  [[nodiscard]] virtual RecoveryPolicy recovery() const noexcept = 0;

  Transition configure();
  Transition activate();
  Transition deactivate();
  Transition cleanup();
  Transition recover();
  /// While kActive: asks the component whether it is still healthy (a child process that exited,
  /// a pipeline whose source failed). A fault moves it to kError; returns true when it did so now.
  bool check_health();

 protected:
  virtual Transition on_configure() = 0;
  virtual Transition on_activate() = 0;
  /// Stops threads and closes devices; must not fail.
  virtual void on_deactivate() noexcept = 0;
  /// Releases what on_configure() built; must not fail.
  virtual void on_cleanup() noexcept = 0;
  /// While kActive: the fault that makes the component unusable, or nullopt when healthy.
  virtual std::optional<std::string> on_check_health() { return std::nullopt; }

 private:
  Transition wrong_state(const char* transition, const char* needs) const;
  void enter_error(const std::string& message);

  std::string name_;
  std::atomic<ComponentState> state_{ComponentState::kUnconfigured};
  mutable std::mutex error_mutex_;
  std::string error_;
};

}  // namespace redlab::rig
