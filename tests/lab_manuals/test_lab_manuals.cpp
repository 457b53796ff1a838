// Executes the runnable blocks of every lab manual, in order, in one scratch directory per manual.
//
// Convention (documented for authors in lab_manuals/README.md):
//   ```sh lab        a block of shell commands, run with bash -euo pipefail, build/bin first on PATH
//   ```text expect   directly after a `sh lab` block: every non-empty line must be a whole line of
//                    that block's standard output (trailing blanks aside); `[...]` in it stands
//                    for any text, so a line can leave out a figure that varies from run to run
// A manual with no runnable block fails too: every lab must be exercised.
#include <gtest/gtest.h>

#include <unistd.h>

#include <algorithm>
#include <cctype>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <string>
#include <vector>

namespace fs = std::filesystem;

namespace {

struct Block {
  int line{0};  // line of the opening fence
  std::string commands;
  std::vector<std::string> expected;
};

std::vector<Block> runnable_blocks(const fs::path& manual) {
  std::ifstream in(manual);
  std::vector<Block> blocks;
  std::string line;
  int number = 0;
  enum class In { kText, kLab, kExpect, kOther } state = In::kText;
  bool expect_allowed = false;  // an expect block must follow a lab block directly
  while (std::getline(in, line)) {
    ++number;
    const bool fence = line.rfind("```", 0) == 0;
    if (state == In::kText) {
      if (!fence) {
        if (!line.empty()) {
          expect_allowed = false;
        }
        continue;
      }
      const std::string info = line.substr(3);
      if (info == "sh lab") {
        blocks.push_back({number, {}, {}});
        state = In::kLab;
      } else if (info == "text expect") {
        if (!expect_allowed) {
          ADD_FAILURE() << manual << ":" << number << ": a `text expect` block must follow a `sh lab` block";
        }
        state = In::kExpect;
      } else {
        state = In::kOther;
      }
      continue;
    }
    if (fence) {
      expect_allowed = state == In::kLab;
      state = In::kText;
      continue;
    }
    if (state == In::kLab) {
      blocks.back().commands += line + "\n";
    } else if (state == In::kExpect && !line.empty() && !blocks.empty()) {
      blocks.back().expected.push_back(line);
    }
  }
  return blocks;
}

std::string trimmed_right(std::string s) {
  while (!s.empty() && std::isspace(static_cast<unsigned char>(s.back()))) s.pop_back();
  return s;
}

/// Whether `line` is `want`, where each "[...]" of `want` stands for any text (possibly none).
bool line_matches(const std::string& line, const std::string& want) {
  static const std::string kAny = "[...]";
  std::vector<std::string> parts;
  std::size_t from = 0;
  for (std::size_t at = want.find(kAny); at != std::string::npos; at = want.find(kAny, from)) {
    parts.push_back(want.substr(from, at - from));
    from = at + kAny.size();
  }
  parts.push_back(want.substr(from));
  if (parts.size() == 1) return line == want;
  if (line.compare(0, parts.front().size(), parts.front()) != 0) return false;
  std::size_t pos = parts.front().size();
  for (std::size_t i = 1; i + 1 < parts.size(); ++i) {
    pos = line.find(parts[i], pos);
    if (pos == std::string::npos) return false;
    pos += parts[i].size();
  }
  const std::string& last = parts.back();
  return line.size() >= pos + last.size() && line.compare(line.size() - last.size(), last.size(), last) == 0;
}

/// Whether some line of `out` matches `want` (line_matches, trailing blanks aside on both).
bool printed_line(const std::string& out, const std::string& want) {
  std::istringstream in(out);
  const std::string w = trimmed_right(want);
  std::string line;
  while (std::getline(in, line)) {
    if (line_matches(trimmed_right(line), w)) return true;
  }
  return false;
}

std::string slurp(const fs::path& p) {
  std::ifstream in(p);
  std::ostringstream s;
  s << in.rdbuf();
  return s.str();
}

std::vector<fs::path> manuals() {
  std::vector<fs::path> out;
  for (const auto& entry : fs::directory_iterator(REDLAB_MANUALS_DIR)) {
    // Labs are numbered files; README.md and the instructor's guide are about the labs.
    const std::string name = entry.path().filename().string();
    if (entry.path().extension() == ".md" && !name.empty() && std::isdigit(static_cast<unsigned char>(name[0]))) {
      out.push_back(entry.path());
    }
  }
  std::sort(out.begin(), out.end());
  return out;
}

TEST(ManualExpectations, AnExpectedLineMatchesAWholeLineAndItsGapsOnlyWhereItSaysSo) {
  EXPECT_TRUE(printed_line("a\nisolated: S2\nb\n", "isolated: S2"));
  EXPECT_FALSE(printed_line("isolated: S2 S4\n", "isolated: S2")) << "a substring is not a line";
  EXPECT_FALSE(printed_line("not isolated: S2\n", "isolated: S2"));
  EXPECT_TRUE(printed_line("isolated: S2   \n", "isolated: S2 ")) << "trailing blanks aside";
  EXPECT_TRUE(printed_line("t = 3.030 s  isolated S2 after 2 sets\n", "t = [...] s  isolated S2 after [...] sets"));
  EXPECT_FALSE(printed_line("t = 3.030 s  isolated S3 after 2 sets\n", "t = [...] s  isolated S2 after [...] sets"));
  EXPECT_TRUE(printed_line("wrote x.toml\n", "wrote [...]"));
  EXPECT_FALSE(printed_line("we wrote x.toml\n", "wrote [...]")) << "the text before the first gap starts the line";
  EXPECT_FALSE(printed_line("ab\n", "a[...]b[...]b")) << "the parts may not overlap";
}

class LabManual : public testing::TestWithParam<fs::path> {};

TEST_P(LabManual, EveryRunnableCommandSucceedsAndPrintsWhatTheManualSays) {
  const fs::path manual = GetParam();
  const std::vector<Block> blocks = runnable_blocks(manual);
  ASSERT_FALSE(blocks.empty()) << manual << " has no `sh lab` block";
  const fs::path work = fs::temp_directory_path() / ("redlab-lab-" + manual.stem().string() + "-" +
                                                     std::to_string(::getpid()));
  fs::remove_all(work);
  fs::create_directories(work);
  for (std::size_t i = 0; i < blocks.size(); ++i) {
    const Block& b = blocks[i];
    const fs::path script = work / ("block" + std::to_string(i) + ".sh");
    std::ofstream(script) << b.commands;
    const std::string cmd = "cd '" + work.string() + "' && PATH='" + std::string(REDLAB_BIN_DIR) +
                            "':\"$PATH\" timeout 900 bash -euo pipefail '" + script.string() + "' > out.txt 2> err.txt";
    const int status = std::system(cmd.c_str());
    const std::string out = slurp(work / "out.txt");
    ASSERT_EQ(status, 0) << manual.filename().string() << ":" << b.line << ": command block failed:\n"
                         << b.commands << "--- stdout ---\n" << out << "--- stderr ---\n" << slurp(work / "err.txt");
    for (const std::string& want : b.expected) {
      EXPECT_TRUE(printed_line(out, want))
          << manual.filename().string() << ":" << b.line << ": no output line is this expected line:\n  " << want
          << "\n--- stdout ---\n" << out;
    }
  }
  fs::remove_all(work);
}

INSTANTIATE_TEST_SUITE_P(Manuals, LabManual, testing::ValuesIn(manuals()),
                         [](const testing::TestParamInfo<fs::path>& param_info) {
                           std::string name = param_info.param.stem().string();
                           for (char& c : name) {
                             if (!std::isalnum(static_cast<unsigned char>(c))) {
                               c = '_';
                             }
                           }
                           return name;
                         });

}  // namespace
