#include "redlab/rig/component.hpp"

#include <exception>

namespace redlab::rig {

const char* to_string(ComponentState state) noexcept {
  switch (state) {
    case ComponentState::kUnconfigured: return "unconfigured";
    case ComponentState::kInactive: return "inactive";
    case ComponentState::kActive: return "active";
    case ComponentState::kError: return "error";
  }
  return "unknown";
}

const char* to_string(TransitionResult result) noexcept {
  switch (result) {
    case TransitionResult::kOk: return "ok";
    case TransitionResult::kWrongState: return "wrong-state";
    case TransitionResult::kFailed: return "failed";
  }
  return "unknown";
}

std::string Component::error() const {
  const std::lock_guard<std::mutex> lock(error_mutex_);
  return error_;
}

Transition Component::wrong_state(const char* transition, const char* needs) const {
  return {TransitionResult::kWrongState, name_ + ": cannot " + transition + " while " + to_string(state()) +
                                             "; " + needs};
}

void Component::enter_error(const std::string& message) {
  {
    const std::lock_guard<std::mutex> lock(error_mutex_);
    error_ = message;
  }
  state_.store(ComponentState::kError, std::memory_order_release);
}

namespace {

/// Runs a hook that may throw (set-up code allocates and validates) and turns an exception into a
/// failed transition naming the component.
template <class Hook>
Transition guarded(const std::string& name, Hook&& hook) {
  try {
    return hook();
  } catch (const std::exception& e) {
    return Transition::failure(name + ": " + e.what());
  } catch (...) {
    return Transition::failure(name + ": an unknown exception; this is a bug, please report it");
  }
}

}  // namespace

Transition Component::configure() {
  const ComponentState s = state();
  if (s == ComponentState::kInactive) return Transition::success();
  if (s != ComponentState::kUnconfigured) {
    return wrong_state("configure", s == ComponentState::kError ? "recover it first" : "deactivate it first");
  }
  Transition t = guarded(name_, [this] { return on_configure(); });
  if (!t.ok()) {
    on_cleanup();
    enter_error(t.message);
    t.result = TransitionResult::kFailed;
    return t;
  }
  state_.store(ComponentState::kInactive, std::memory_order_release);
  return t;
}

Transition Component::activate() {
  const ComponentState s = state();
  if (s == ComponentState::kActive) return Transition::success();
  if (s != ComponentState::kInactive) {
    return wrong_state("activate", s == ComponentState::kError ? "recover it first" : "configure it first");
  }
  Transition t = guarded(name_, [this] { return on_activate(); });
  if (!t.ok()) {
    on_deactivate();
    enter_error(t.message);
    t.result = TransitionResult::kFailed;
    return t;
  }
  state_.store(ComponentState::kActive, std::memory_order_release);
  return t;
}

Transition Component::deactivate() {
  const ComponentState s = state();
  if (s == ComponentState::kInactive || s == ComponentState::kUnconfigured) return Transition::success();
  if (s != ComponentState::kActive) return wrong_state("deactivate", "recover it instead");
  on_deactivate();
  state_.store(ComponentState::kInactive, std::memory_order_release);
  return Transition::success();
}

Transition Component::cleanup() {
  const ComponentState s = state();
  if (s == ComponentState::kUnconfigured) return Transition::success();
  if (s != ComponentState::kInactive) {
    return wrong_state("clean up", s == ComponentState::kActive ? "deactivate it first" : "recover it instead");
  }
  on_cleanup();
  state_.store(ComponentState::kUnconfigured, std::memory_order_release);
  return Transition::success();
}

Transition Component::recover() {
  const ComponentState s = state();
  if (s == ComponentState::kUnconfigured) return Transition::success();
  if (s != ComponentState::kError) return wrong_state("recover", "only a component in error needs recovering");
  on_deactivate();
  on_cleanup();
  state_.store(ComponentState::kUnconfigured, std::memory_order_release);
  return Transition::success();
}

bool Component::check_health() {
  if (state() != ComponentState::kActive) return false;
  std::optional<std::string> fault;
  try {
    fault = on_check_health();
  } catch (const std::exception& e) {
    fault = name_ + ": " + e.what();
  }
  if (!fault) return false;
  on_deactivate();
  enter_error(*fault);
  return true;
}

}  // namespace redlab::rig
