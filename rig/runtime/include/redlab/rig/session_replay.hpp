#pragma once
/// A session file made ready to replay through a Session (replay_source.hpp): as recorded, or as
/// a what-if with another calibration file, another false-alarm probability of the fault
/// detector, or another block; and the comparison of two replays of it (the pipeline as recorded
/// against the what-if), which is what `redlab replay` shows (app/docs/replay.md).
///
/// The pipeline as recorded is rebuilt from the file alone, with no rig, block or calibration
/// file needed: the block's name, sensors and axes from the `channels` table (to the last bit,
/// see exact_block()), each channel's conversion from the same table, and the channel noise R,
/// the nominal sample period, the detector's options and the truth's mounting and table offsets
/// from the recorded SessionEstimation (session_file.hpp). The truth comes from the recorded
/// table polls (`table_polls`). A replay as recorded therefore reproduces the live session's
/// estimates, FDI results and events and run statistics bit for bit; caveats() lists what in a
/// particular file prevents that (a file written before those settings or polls were kept, holes
/// the recorder's queue made, commands that changed the pipeline during the session, a
/// recording that began after the session's first set).
///
/// A what-if changes only what it names: --cal replaces the block's axes, the conversion, R, the
/// detector's noise correlation (when the calibration was measured at the recording's rate) and
/// the truth's table offsets with the calibration file's; --block replaces the axes (the
/// recorded conversion and R stay; the channel count must be the recording's); --p-fa replaces
/// the detector's per-sample false-alarm probability.
///
/// Set-up code: allocates and throws; SessionFileError for a file that is not a readable session,
/// ReplayError for a what-if that cannot be made.

#include <array>
#include <cstdint>
#include <filesystem>
#include <functional>
#include <optional>
#include <stdexcept>
#include <string>
#include <string_view>
#include <vector>

#include "redlab/estimators/block.hpp"
#include "redlab/estimators/estimator_bank.hpp"
#include "redlab/rig/replay_source.hpp"
#include "redlab/rig/run_stats.hpp"
#include "redlab/rig/session.hpp"
#include "redlab/rig/session_file.hpp"

namespace redlab::rig {

/// A what-if that cannot be replayed. what() names the option (--cal, --block, --p-fa) and says
/// what to give.
class ReplayError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

struct ReplayOptions {
  ReplayPacing pacing{};
  /// Convert with this calibration file (rig/docs/calibration-file.md) instead of the recorded
  /// conversion; it must be made for the recording's block (or for `block`). Empty: as recorded.
  std::string calibration;
  /// The detector's per-sample false-alarm probability (FdiOptions::p_fa), 0 < p < 1. None: as recorded.
  std::optional<double> fdi_p_fa;
  /// A block preset or block file whose axes replace the recorded ones; it must have the
  /// recording's channel count. Empty: as recorded.
  std::string block;
};

/// A Block named `name` with `sensors` whose axes are exactly `axes_inB`, bit for bit. Block
/// normalises the axes it is given, and normalising a unit vector again moves the last bit of a
/// third of them, so each axis is handed over as a vector that normalises to exactly it: the
/// axis scaled by 1 + k/4096 (k = 0, 1, …, 4095), then the same with each component a unit in
/// the last place up or down. Returns nullopt when some axis has no such vector among those (about
/// one axis in 50 000 of random directions; every preset's axes have one). `tolerances` are the
/// block's checks: a recording made with a calibration holds the fitted axes, which the replay
/// checks as `redlab run --cal` does (a dual sensor's axes within kCalibratedPairCosine).
std::optional<estimators::Block> exact_block(const std::string& name, const std::vector<Vec3>& axes_inB,
                                             const std::vector<estimators::Sensor>& sensors,
                                             const estimators::BlockTolerances& tolerances = {});

/// What one replay of a session produced: its final run statistics and its FDI events, in order.
struct ReplayRun {
  RunStatsView stats{};
  std::vector<FdiEvent> fdi_events;
  LinkStats link{};
  double wall_s{0.0};       ///< how long it took (s)
  bool finished{false};     ///< every set was replayed (not stopped early)
  std::string failure;      ///< why it ended early: the source failed (damaged file); "" otherwise
};

/// Every field of two FDI events is the same, bit for bit (doubles compared as bit patterns).
bool identical(const FdiEvent& a, const FdiEvent& b) noexcept;

/// One estimator's errors against the truth in two runs.
struct EstimatorChange {
  std::string_view name;  ///< "no-redundancy", …, "neural-net"
  ErrorStats before{};
  ErrorStats after{};
};

/// An FDI event that only one of two runs has.
struct FdiChange {
  enum class Side : std::uint8_t { kBefore, kAfter };
  Side side{Side::kBefore};
  FdiEvent event{};
};

/// Two runs of one recording compared: `before` (the recording, replayed as recorded) and `after`
/// (the what-if).
struct ReplayComparison {
  std::array<EstimatorChange, estimators::kBankEstimatorCount> estimators{};
  RunStatsView before{};
  RunStatsView after{};
  /// Events of one run with no event of the same kind, sensor and sample set in the other, in
  /// time order.
  std::vector<FdiChange> fdi_only;
  std::size_t fdi_same{0};       ///< events in both (same kind, sensor and sample set)
  std::size_t fdi_identical{0};  ///< of those, identical in every field
};

/// Compares two runs (before: the recording; after: the what-if).
ReplayComparison compare_runs(const ReplayRun& before, const ReplayRun& after);

/// The estimators' names in bank order (BankEstimator).
extern const std::array<std::string_view, estimators::kBankEstimatorCount> kBankEstimatorNames;

class SessionReplay {
 public:
  /// Opens `file` (SessionFileReader: throws SessionFileError for a file that is not a readable
  /// session), reads what the replay needs and prepares the what-if of `options` (throws
  /// ReplayError naming the option: a calibration file missing, malformed or made for another
  /// block, a block of another channel count, a false-alarm probability out of (0, 1), a speed
  /// not finite and > 0).
  SessionReplay(const std::filesystem::path& file, ReplayOptions options);

  /// A configuration that replays the file with the options' pipeline and pacing: give it to a
  /// Session. Each call makes a new replay (its own feed, from the first set).
  [[nodiscard]] SessionConfig session_config() const;
  /// The same recording with the pipeline as recorded (what-if options dropped) at `pacing`: the
  /// baseline a what-if is compared with.
  [[nodiscard]] SessionConfig recorded_config(ReplayPacing pacing) const;

  [[nodiscard]] bool what_if() const noexcept { return !changes_.empty(); }
  /// One line per what-if change, e.g. "FDI false-alarm probability 0.001 → 0.01 per sample".
  [[nodiscard]] const std::vector<std::string>& changes() const noexcept { return changes_; }
  /// Why a replay as recorded may not reproduce the live session exactly; empty when it does.
  [[nodiscard]] const std::vector<std::string>& caveats() const noexcept { return caveats_; }
  /// Facts worth saying that do not affect exactness ("not closed: replays the 4 000 sets committed").
  [[nodiscard]] const std::vector<std::string>& notes() const noexcept { return notes_; }

  [[nodiscard]] const std::filesystem::path& path() const noexcept { return path_; }
  [[nodiscard]] const SessionMetadata& metadata() const noexcept { return metadata_; }
  [[nodiscard]] const SessionCounts& counts() const noexcept { return counts_; }
  [[nodiscard]] const SetSpan& span() const noexcept { return span_; }
  [[nodiscard]] bool closed() const noexcept { return closed_; }
  /// Recorded seconds of sets (first to last host time).
  [[nodiscard]] double duration_s() const noexcept;
  /// The FDI events the live session logged, in log order.
  [[nodiscard]] const std::vector<FdiEvent>& recorded_fdi_events() const noexcept { return recorded_fdi_; }
  [[nodiscard]] const ReplayOptions& options() const noexcept { return options_; }
  /// The table polls the replay's truth is fed with, in time order: the file's `table_polls`, or
  /// for a file written before they were kept, its table states at the moments they were read.
  [[nodiscard]] const std::vector<TablePoll>& truth_polls() const noexcept { return polls_; }
  /// The recorded table states (`table_states`), in time order.
  [[nodiscard]] const std::vector<RecordedTableState>& table_states() const noexcept { return table_states_; }

 private:
  /// What a pipeline needs, as recorded or as the what-if.
  struct Pipeline {
    std::optional<estimators::Block> block;
    std::vector<NominalConversion> conversion;
    MatNN noise_R;
    SessionEstimation estimation;
    std::string calibration_text;
  };
  [[nodiscard]] SessionConfig make_config(const Pipeline& p, ReplayPacing pacing) const;
  void prepare_what_if();

  std::filesystem::path path_;
  ReplayOptions options_;
  SessionMetadata metadata_;
  SessionCounts counts_{};
  SetSpan span_{};
  bool closed_{false};
  std::vector<SessionChannel> channels_;
  std::vector<SessionCalibration> calibrations_;
  std::vector<TablePoll> polls_;
  std::vector<RecordedTableState> table_states_;
  std::vector<FdiEvent> recorded_fdi_;
  Pipeline recorded_;
  Pipeline what_if_;
  std::vector<std::string> changes_;
  std::vector<std::string> caveats_;
  std::vector<std::string> notes_;
};

/// Runs `session` (made from a SessionReplay's configuration) until its replay has finished, or
/// until `keep_going` (called about every 20 ms on this thread, e.g. to print progress or look for
/// a signal) returns false, or the source fails; then stops it and returns what the run produced.
/// Starts the session if it was not; throws std::runtime_error naming the component when it
/// cannot start.
ReplayRun run_replay(Session& session, const std::function<bool()>& keep_going = {});

}  // namespace redlab::rig
