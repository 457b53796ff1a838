#include "window/command_port.hpp"

#include "redlab/rig/session_command.hpp"

namespace redlab::gui {

SentCommand SessionCommandPort::send(const std::string& text) {
  try {
    return {session_.submit(rig::session_command(session_, text)), {}};
  } catch (const rig::SessionCommandError& e) {
    return {0, e.what()};
  }
}

std::optional<rig::CommandOutcome> SessionCommandPort::outcome(std::uint64_t id) const {
  return session_.outcome(id);
}

}  // namespace redlab::gui
