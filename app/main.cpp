// redlab: the bench's single command-line entry point. Exit statuses: app/docs/exit-codes.md.
#include <algorithm>
#include <cstddef>
#include <cstdio>
#include <exception>
#include <functional>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include <CLI/CLI.hpp>

#include "command_errors.hpp"
#include "commands.hpp"
#include "redlab/rig/calibration_file.hpp"
#include "suggest.hpp"

namespace {

using redlab::app::kExitFailure;
using redlab::app::kExitUsage;

/// The app and the subcommands the parser selected, outermost first.
std::vector<const CLI::App*> selected_chain(const CLI::App& app) {
  std::vector<const CLI::App*> chain{&app};
  for (;;) {
    const std::vector<CLI::App*> subs = chain.back()->get_subcommands();
    if (subs.empty()) return chain;
    chain.push_back(subs.front());
  }
}

/// "redlab", "redlab analyze", "redlab table move": how the user names the command.
std::string command_path(const std::vector<const CLI::App*>& chain) {
  std::string path;
  for (const CLI::App* a : chain) path += (path.empty() ? "" : " ") + a->get_name();
  return path;
}

bool is_option_word(const std::string& w) { return w.size() > 1 && w[0] == '-'; }

/// The words the parser could not place, in command-line order (CLI11 lists them per command).
std::vector<std::string> unplaced_words(const CLI::App& app, const std::vector<std::string>& args) {
  std::vector<std::pair<std::size_t, std::string>> found;
  for (const std::string& w : app.remaining(true)) {
    if (w == "--" || w.empty()) continue;
    std::size_t at = args.size();
    for (std::size_t i = 0; i < args.size(); ++i) {
      // An option given as --name=value may reach the list split or whole.
      if (args[i] == w || args[i].rfind(w + "=", 0) == 0) {
        at = i;
        break;
      }
    }
    found.emplace_back(at, w);
  }
  std::stable_sort(found.begin(), found.end(), [](const auto& a, const auto& b) { return a.first < b.first; });
  std::vector<std::string> words;
  for (auto& f : found) words.push_back(std::move(f.second));
  return words;
}

/// Every spelling of every option of the selected commands, innermost first (their own options
/// win a tie against the ones inherited through fallthrough).
std::vector<std::string> option_names(const std::vector<const CLI::App*>& chain) {
  std::vector<std::string> names;
  for (auto a = chain.rbegin(); a != chain.rend(); ++a) {
    for (const CLI::Option* o : (*a)->get_options()) {
      for (const std::string& l : o->get_lnames()) names.push_back("--" + l);
      for (const std::string& s : o->get_snames()) names.push_back("-" + s);
    }
  }
  return names;
}

std::vector<std::string> subcommand_names(const CLI::App& app) {
  std::vector<std::string> names;
  for (const CLI::App* s : app.get_subcommands([](const CLI::App* s) { return !s->get_name().empty() && !s->get_disabled(); })) {
    names.push_back(s->get_name());
  }
  return names;
}

/// Says what the parser could not place, with the nearest known name, when the parse error comes
/// from an unknown option or subcommand. Returns false when it is another kind of error.
bool explain_unknown_word(const CLI::App& app, const std::vector<std::string>& args) {
  const std::vector<std::string> words = unplaced_words(app, args);
  if (words.empty()) return false;
  const std::vector<const CLI::App*> chain = selected_chain(app);
  const std::string path = command_path(chain);
  std::vector<std::string> names = subcommand_names(*chain.back());
  std::string w;
  const char* kind = nullptr;
  if (!names.empty() && !is_option_word(words.front())) {
    // The innermost command selected still needs a subcommand, and this word is not one.
    w = words.front();
    kind = "subcommand";
  } else {
    const auto option = std::find_if(words.begin(), words.end(), is_option_word);
    if (option == words.end()) return false;  // extra positional arguments: CLI11's message says so
    w = option->substr(0, option->find('='));
    names = option_names(chain);
    kind = "option";
  }
  if (const std::optional<std::string> match = redlab::app::closest_match(w, names)) {
    std::fprintf(stderr, "%s: unknown %s '%s'; did you mean '%s'?\n", path.c_str(), kind, w.c_str(), match->c_str());
  } else {
    std::fprintf(stderr, "%s: unknown %s '%s'; no %s of %s is close to it (see %s --help)\n", path.c_str(), kind,
                 w.c_str(), kind, path.c_str(), path.c_str());
  }
  return true;
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"RedLab - lab bench for redundant blocks of inertial sensors", "redlab"};
  app.set_version_flag("--version", redlab::rig::software_version());  // the project version (CMake)
  redlab::app::add_all_commands(app);
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    // --help, --version and the exit statuses of subcommands (CLI::RuntimeError) pass through.
    if (e.get_exit_code() == static_cast<int>(CLI::ExitCodes::Success) || e.get_name() == "RuntimeError") {
      return app.exit(e);
    }
    // Every other parse error is a usage error (exit 2), whatever CLI11's own code.
    if (!explain_unknown_word(app, std::vector<std::string>(argv + 1, argv + argc))) {
      app.exit(e);
    }
    return kExitUsage;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "redlab: %s\n", e.what());
    return kExitFailure;
  }
  return 0;
}
