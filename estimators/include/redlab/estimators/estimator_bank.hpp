#pragma once
/// The bank of the method's six estimators and the parity-space fault detector, run together on
/// one block: what the live pipeline (and anything else that wants "all estimates of a sample")
/// calls once per sample.
///
/// Per sample, update():
///   1. narrows the working mask to the channels the measurement says are present (m.mask);
///   2. runs the FaultDetector on the readings;
///   3. when the detector isolated and excluded a sensor (or step 1 narrowed the mask), hands the
///      new working mask to every estimator (Estimator::set_mask) before any of them runs;
///   4. runs the six estimators, in the fixed order of BankEstimator, on the working mask.
/// The mask only ever shrinks inside update(); channels come back only through set_mask()
/// (an operator re-enabling a sensor), which also re-arms the detector.
///
/// The neural net: the bank either takes a trained net (BankOptions::net) or trains one at
/// construction, on readings simulated from the block's geometry and the channel noise
/// (make_training_data) with Levenberg–Marquardt (train_neural_net). The default is a linear net
/// (one purelin layer of 3 neurons: f = W·y + b, 3(n + 1) parameters) on 400 seeded samples,
/// which LM solves in a few epochs; bench_pipeline_latency measures it (milliseconds,
/// BM_EstimatorBankConstructionWithNetTraining in tests/bench/bench_pipeline_latency.cpp).
///
/// Real-time rules: update() never allocates except on a sample whose mask differs from the
/// previous one (the estimators' set_mask() refactorises), and never throws. The constructor,
/// set_mask() and reset() may allocate and throw. One thread at a time.
/// Units: readings in m/s², dt in s, estimates in m/s² in block axes, covariances in (m/s²)².

#include <array>
#include <cstdint>
#include <optional>
#include <string_view>
#include <vector>

#include "redlab/estimators/bayesian.hpp"
#include "redlab/estimators/block.hpp"
#include "redlab/estimators/estimator.hpp"
#include "redlab/estimators/fdi.hpp"
#include "redlab/estimators/kalman.hpp"
#include "redlab/estimators/least_squares.hpp"
#include "redlab/estimators/levenberg_marquardt.hpp"
#include "redlab/estimators/linear_estimation.hpp"
#include "redlab/estimators/neural_net.hpp"
#include "redlab/estimators/no_redundancy.hpp"
#include "redlab/estimators/nn_training_data.hpp"

namespace redlab::estimators {

/// Number of estimators in a bank.
inline constexpr int kBankEstimatorCount = 6;

/// Slot of each estimator in BankResult::estimators (the method's numbering order).
enum class BankEstimator : int {
  kNoRedundancy = 0,   ///< (4)
  kLeastSquares = 1,   ///< (5)
  kMaxLikelihood = 2,  ///< (6)
  kBayesian = 3,       ///< (7)
  kKalman = 4,         ///< (8)–(9)
  kNeuralNet = 5,      ///< the neural-net estimator
};

/// Index of an estimator slot, for BankResult::estimators[...].
constexpr std::size_t slot(BankEstimator e) { return static_cast<std::size_t>(e); }

/// One estimator's output for one sample.
struct BankEstimate {
  /// Estimator::name(): "no-redundancy", "least-squares", "max-likelihood", "bayesian",
  /// "kalman", "neural-net". Points at a string literal; valid for the program's lifetime.
  std::string_view name;
  /// What update() returned (kNotObservable when the mask leaves fewer than 3 spanning axes).
  Status status{Status::kNotReady};
  /// The estimate. When status is not kOk, valid is false and f_inB/P_inB keep what the
  /// estimator left there (the last good values for the linear estimators).
  Estimate estimate;
};

/// Everything one update() produced. Fixed size, copyable without allocation.
struct BankResult {
  std::array<BankEstimate, kBankEstimatorCount> estimators{};
  /// The detector's result for this sample (its mask is the mask after this sample).
  FdiResult fdi{};
  /// Working channels the estimators used for this sample.
  ChannelMask mask{};
  /// True when this sample changed the mask (FDI isolation or a narrower m.mask).
  bool mask_changed{false};

  const BankEstimate& operator[](BankEstimator e) const { return estimators[slot(e)]; }
};

/// How the bank trains its neural net when none is given.
struct BankNetTraining {
  /// Neurons of each layer, purelin throughout; the last must be 3. Default: one layer of 3,
  /// the smallest linear net (f = W·y + b).
  std::vector<int> layer_sizes{3};
  /// Simulated training samples (≥ 10·parameters keeps the fitted map's extra variance small).
  int sample_count{400};
  /// Levenberg–Marquardt epochs at most; a linear net converges in a handful.
  int max_epochs{20};
  /// Seeds of the simulated data and of the initial weights.
  std::uint64_t data_seed{20240601};
  std::uint64_t init_seed{20240602};
};

struct BankOptions {
  FdiOptions fdi{};
  /// True (the default): an isolated sensor is excluded from the estimators, as on the bench.
  /// False: monitor only. The detector still reports its alarms and isolations, then re-arms on
  /// the unchanged mask, and the estimators keep every channel (a study comparing estimators on
  /// an uncalibrated unit, whose model errors the detector would otherwise act on).
  bool fdi_excludes{true};
  NoRedundancyOptions no_redundancy{};
  BayesianOptions bayesian{};
  KalmanOptions kalman{};
  /// A trained net for the neural-net estimator (n inputs, 3 outputs). Absent: train one.
  std::optional<FeedForwardNet> net{};
  BankNetTraining net_training{};
};

class EstimatorBank {
 public:
  /// Builds the six estimators and the detector for `block` with channel noise `noise`, all on
  /// every channel. Throws std::invalid_argument naming the estimator or option at fault (noise
  /// not matching the block, a bad triad, prior, Kalman model, FDI option, a net of the wrong
  /// shape, or bad training settings).
  EstimatorBank(const Block& block, const ChannelNoise& noise, const BankOptions& options = {});

  EstimatorBank(const EstimatorBank&) = delete;
  EstimatorBank& operator=(const EstimatorBank&) = delete;
  EstimatorBank(EstimatorBank&&) = delete;
  EstimatorBank& operator=(EstimatorBank&&) = delete;

  /// Runs detection and all six estimators on one sample taken dt_s seconds after the previous
  /// one. m.y has one reading per block channel (m/s²); m.mask says which channels are present
  /// (channels outside it are treated as failed from this sample on). Writes every field of
  /// `out`. Never throws; allocates only when the mask changes.
  void update(const Measurement& m, double dt_s, BankResult& out) noexcept;

  /// Replaces the working mask (e.g. an operator re-enables a sensor): detector and every
  /// estimator are reconfigured, the detector re-arms. Throws std::invalid_argument if the mask
  /// names channels the block does not have. Returns the least-squares estimator's status for
  /// the mask (kNotObservable if the channels do not span 3D).
  Status set_mask(ChannelMask mask);
  /// Restarts the filters (Kalman) and the detector's alarm state; keeps the mask.
  void reset();
  /// The detector's per-sample false-alarm probability from now on
  /// (FaultDetector::set_false_alarm_probability: thresholds recomputed, detection restarts; the
  /// estimators and the mask are untouched). Throws std::invalid_argument naming the value if it
  /// is outside (0, 1); allocates only then.
  void set_false_alarm_probability(double p_fa) { fdi_.set_false_alarm_probability(p_fa); }

  const Block& block() const { return block_; }
  int channel_count() const { return block_.channel_count(); }
  /// Working channels now.
  ChannelMask mask() const { return mask_; }
  const FaultDetector& detector() const { return fdi_; }
  /// The estimator in a slot (for inspection: gains, triads, the Kalman state).
  const Estimator& estimator(BankEstimator e) const;
  const Kalman& kalman() const { return kalman_; }
  const NeuralNetEstimator& neural_net() const { return neural_net_; }
  /// How the bank's own training went; nullopt when the net was given.
  const std::optional<TrainingReport>& net_training_report() const { return training_report_; }

 private:
  void apply_mask(ChannelMask mask);
  Estimator& at(int index);

  Block block_;
  /// Declared before the estimators: the neural-net member's initialiser fills it.
  std::optional<TrainingReport> training_report_;
  NoRedundancy no_redundancy_;
  LeastSquares least_squares_;
  MaxLikelihood max_likelihood_;
  Bayesian bayesian_;
  Kalman kalman_;
  NeuralNetEstimator neural_net_;
  FaultDetector fdi_;
  std::array<Status, kBankEstimatorCount> mask_status_{};
  ChannelMask mask_{};
  bool fdi_excludes_{true};
};

/// Trains the net the bank would train for `block` and `noise` with `training` (linear,
/// purelin layers). Throws std::invalid_argument on bad settings (no layer, last layer not 3,
/// a size < 1, sample_count < 1, max_epochs < 1).
TrainedNet train_bank_net(const Block& block, const ChannelNoise& noise,
                          const BankNetTraining& training = {});
/// The same net trained on given readings (rows of data.Y: `channel_count` channels) at known
/// inputs (data.X) rather than on readings simulated from the nominal geometry: a net trained on
/// a unit's calibration data. data.sample_count() replaces training.sample_count. Throws
/// std::invalid_argument on bad settings or data (TrainingData::validate).
TrainedNet train_bank_net(const TrainingData& data, int channel_count,
                          const BankNetTraining& training = {});

}  // namespace redlab::estimators
