#pragma once
/// "Did you mean …?" for the command line: the nearest known subcommand or option to a word the
/// parser did not recognise.

#include <cstddef>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

namespace redlab::app {

/// Damerau–Levenshtein distance in its optimal-string-alignment form: the fewest insertions,
/// deletions, substitutions and swaps of two adjacent characters that turn `a` into `b` (no
/// substring is edited twice). Counts bytes, and is case-sensitive.
std::size_t edit_distance(std::string_view a, std::string_view b);

/// Largest edit distance at which `word` is taken for a misspelling: one edit per three
/// characters, at least one, with leading dashes not counted ("analyse" → 2, "--max-failure" → 3).
std::size_t suggestion_threshold(std::string_view word);

/// The candidate nearest to `word` within suggestion_threshold(word), the first one on a tie. A
/// distance as large as the word without its dashes is never a match: "-x" is not a misspelling
/// of "-h". When no candidate is that close, the one candidate that `word` abbreviates, if
/// exactly one starts with it and the word has two characters or more besides its dashes ("stat"
/// for "status", "--max" for "--max-failures"); otherwise nothing.
std::optional<std::string> closest_match(std::string_view word, const std::vector<std::string>& candidates);

}  // namespace redlab::app
