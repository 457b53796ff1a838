#pragma once
// How the window's controls reach the Session: a command's text (the same text form as
// `redlab run --at` and the dashboard's keys, rig/session_command.hpp) goes in, and the control
// gets either a refusal at once (the text does not make a command for this block) or an id
// whose outcome (ok, refused with the reason, failed) the Session gives later. The panels hold a
// CommandPort, not the Session, so their tests can see exactly which commands a control sends.

#include <cstdint>
#include <optional>
#include <string>

#include "redlab/rig/session.hpp"

namespace redlab::gui {

/// What sending a command gave.
struct SentCommand {
  std::uint64_t id{0};   ///< > 0: queued; its outcome comes from CommandPort::outcome()
  std::string refusal;   ///< id == 0: why the command was not queued
};

class CommandPort {
 public:
  virtual ~CommandPort() = default;
  /// Sends one command in its text form. Never blocks on a device.
  virtual SentCommand send(const std::string& text) = 0;
  /// The outcome of a sent command so far (kPending until done); nullopt for an unknown id.
  [[nodiscard]] virtual std::optional<rig::CommandOutcome> outcome(std::uint64_t id) const = 0;
};

/// The port of a running Session (which must outlive it).
class SessionCommandPort final : public CommandPort {
 public:
  explicit SessionCommandPort(rig::Session& session) : session_(session) {}
  SentCommand send(const std::string& text) override;
  [[nodiscard]] std::optional<rig::CommandOutcome> outcome(std::uint64_t id) const override;

 private:
  rig::Session& session_;
};

}  // namespace redlab::gui
