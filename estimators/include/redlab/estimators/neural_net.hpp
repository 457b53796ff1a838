#pragma once
/// A feed-forward neural network mapping the n channel readings (m/s²) to the specific force in
/// block axes f_inB (m/s²), and the estimator that runs it.
///
/// The network (FeedForwardNet) is a chain of fully connected layers, each with its own
/// activation (purelin, tansig, logsig, named as in MATLAB's toolbox). Input and output scaling
/// belong to the model: readings are mapped to about [-1, 1] per channel before the first layer
/// and the last layer's outputs are mapped back to m/s², so a saved net is complete on its own.
/// Training lives in levenberg_marquardt.hpp, training data in nn_training_data.hpp.
///
/// Saving and loading: to_text()/from_text() are a versioned, line-oriented text form that
/// round-trips every double exactly (shortest round-trip decimal). This library does no I/O;
/// writing the text to a file is the caller's business. The format is specified at to_text().
///
/// Real-time rules: FeedForwardNet::forward() with a NetWorkspace made for that net does not
/// allocate. Everything else (construction, scaling fits, Jacobians returned by value, text)
/// may allocate and is meant for set-up and training.

#include <cstdint>
#include <optional>
#include <stdexcept>
#include <string>
#include <string_view>
#include <vector>

#include "redlab/estimators/block.hpp"
#include "redlab/estimators/estimator.hpp"
#include "redlab/estimators/types.hpp"

namespace redlab::estimators {

/// Activation of a layer, applied element-wise to its net input v.
enum class Activation {
  kPurelin,  ///< a = v
  kTansig,   ///< a = tanh(v), range (−1, 1)
  kLogsig,   ///< a = 1 / (1 + e^−v), range (0, 1)
};

/// "purelin", "tansig" or "logsig".
std::string_view to_string(Activation a);
/// Inverse of to_string; nullopt for any other text.
std::optional<Activation> activation_from_string(std::string_view text);

/// One fully connected layer: `size` neurons, each applying `activation`.
struct LayerSpec {
  int size{0};
  Activation activation{Activation::kPurelin};
  bool operator==(const LayerSpec&) const = default;
};

/// Shape of a net: the number of inputs and the layers from first hidden to output.
/// A "three-layer net" has three entries in `layers`.
struct NetTopology {
  int input_count{0};
  std::vector<LayerSpec> layers;
  bool operator==(const NetTopology&) const = default;
};

/// Per-element affine map z = gain ⊙ (x − center) from physical units to the net's units.
/// For inputs x is a reading (m/s²), for outputs a component of f_inB (m/s²); gain is in 1/(m/s²).
struct AffineScaling {
  Eigen::VectorXd center;  ///< (m/s²)
  Eigen::VectorXd gain;    ///< (1/(m/s²)), every entry finite and non-zero
  /// Exact (bitwise-value) equality of sizes and entries.
  bool operator==(const AffineScaling& o) const {
    return center.size() == o.center.size() && gain.size() == o.gain.size() &&
           center == o.center && gain == o.gain;
  }
};

/// Thrown by FeedForwardNet::from_text; what() names the line and the field.
class NetFormatError : public std::runtime_error {
 public:
  NetFormatError(int line, std::string field, const std::string& message);
  /// 1-based line number of the offending line (one past the last line if text ended early).
  int line() const { return line_; }
  /// Name of the field being read, e.g. "version", "input_gain", "w".
  const std::string& field() const { return field_; }

 private:
  int line_;
  std::string field_;
};

class FeedForwardNet;

/// Preallocated buffers for one net's forward pass and Jacobian, so that neither allocates.
/// Valid for nets of the topology it was made for.
class NetWorkspace {
 public:
  NetWorkspace() = default;
  explicit NetWorkspace(const FeedForwardNet& net);
  /// True if this workspace can serve `net` (same topology it was built for).
  bool fits(const FeedForwardNet& net) const;

 private:
  friend class FeedForwardNet;
  std::vector<int> sizes_;                  ///< input count, then each layer's size
  Eigen::VectorXd input_;                   ///< scaled input z0
  std::vector<Eigen::VectorXd> outputs_;    ///< a_l per layer
  std::vector<Eigen::VectorXd> slopes_;     ///< f_l'(v_l) per layer (Jacobian only)
  std::vector<Eigen::MatrixXd> sensitivity_;  ///< ∂y/∂v_l transposed: s_l × output_count
};

/// A feed-forward net with input/output scaling. Copyable value type.
class FeedForwardNet {
 public:
  /// An empty net (no layers); empty() is true and it cannot be evaluated.
  FeedForwardNet() = default;
  /// A net of the given shape with all weights and biases zero and identity scaling.
  /// Throws std::invalid_argument if a size is < 1 or there is no layer.
  explicit FeedForwardNet(NetTopology topology);

  bool empty() const { return layers_.empty(); }
  const NetTopology& topology() const { return topology_; }
  int input_count() const { return topology_.input_count; }
  /// Size of the last layer (3 for a net estimating f_inB).
  int output_count() const;
  int layer_count() const { return static_cast<int>(layers_.size()); }
  /// Number of trainable parameters: every layer's weights and biases.
  int parameter_count() const;

  /// Weight matrix W_l (size_l × size_{l−1}) and bias b_l of layer l (0-based), in net units.
  const Eigen::MatrixXd& weights(int layer) const;
  const Eigen::VectorXd& bias(int layer) const;

  /// All parameters in one vector: for each layer, W_l column-major, then b_l.
  Eigen::VectorXd parameters() const;
  /// Inverse of parameters(). Throws std::invalid_argument on a wrong size or a non-finite value.
  void set_parameters(const Eigen::VectorXd& p);

  const AffineScaling& input_scaling() const { return input_scaling_; }
  const AffineScaling& output_scaling() const { return output_scaling_; }
  /// Sets the scalings. Throws std::invalid_argument on a wrong size, zero or non-finite gain.
  void set_scaling(AffineScaling input, AffineScaling output);
  /// Min-max scaling as MATLAB's mapminmax: each input channel (row of Y, m/s²) and each output
  /// component (row of X, m/s²) is mapped from its range in the data to [−1, 1]. A row whose range
  /// is below 1e-12·(1 + max|value|) gets gain 1 so constant inputs are passed through.
  void fit_scaling(const Eigen::MatrixXd& Y, const Eigen::MatrixXd& X);

  /// Random initial weights from `seed` (std::mt19937_64):
  /// - tansig and logsig layers: Nguyen–Widrow, as MATLAB's initnw — weight rows of random
  ///   direction and norm 0.7·s^(1/r) (s neurons, r inputs), biases spread evenly over that
  ///   magnitude, then mapped so the layer's input range (±1 for the scaled readings and for
  ///   tansig/purelin outputs, [0, 1] for logsig outputs) covers the activation's active
  ///   region (±2 for tansig, ±4 for logsig);
  /// - purelin layers (no active region to spread over): uniform in ±1/√r for weights and ±1
  ///   for biases, which keeps signals of order 1 through a chain of linear layers.
  void initialize_weights(std::uint64_t seed);

  /// f_inB (m/s², output_count entries) for readings x (m/s², input_count entries). Allocates
  /// nothing and throws nothing. Preconditions, unchecked on this hot path: the net is not
  /// empty, ws fits it, x and y have the right sizes and do not overlap.
  void forward(const Eigen::Ref<const Eigen::VectorXd>& x, NetWorkspace& ws,
               Eigen::Ref<Eigen::VectorXd> y) const;
  /// Convenience for set-up and tests: allocates its own workspace.
  Eigen::VectorXd evaluate(const Eigen::VectorXd& x) const;
  /// Outputs for every column of Y (m/s²), one column per sample.
  Eigen::MatrixXd evaluate_all(const Eigen::MatrixXd& Y) const;

  /// Jacobian of the physical outputs y (m/s²) with respect to parameters(), at readings x,
  /// by backpropagation: J is output_count × parameter_count. Also writes the outputs to y.
  /// Allocates nothing; same unchecked preconditions as forward(), and J must be sized.
  void jacobian(const Eigen::Ref<const Eigen::VectorXd>& x, NetWorkspace& ws,
                Eigen::Ref<Eigen::VectorXd> y, Eigen::Ref<Eigen::MatrixXd> J) const;
  /// Convenience: allocates.
  Eigen::MatrixXd jacobian(const Eigen::VectorXd& x) const;

  /// The net as versioned text. Lines are separated by '\n'; fields by single spaces; numbers are
  /// shortest round-trip decimals (std::to_chars), so from_text(to_text()) is bit-identical.
  /// Lines starting with '#' and blank lines are comments. In order, with L layers, r = inputs:
  ///   redlab-neural-net 1
  ///   inputs <r>
  ///   layers <L>
  ///   layer <l> <size> <purelin|tansig|logsig>          (l = 1..L)
  ///   input_center <r numbers, m/s²>
  ///   input_gain <r numbers, 1/(m/s²)>
  ///   output_center <size_L numbers, m/s²>
  ///   output_gain <size_L numbers, 1/(m/s²)>
  ///   then for l = 1..L: for i = 1..size_l one line "w <l> <i> <size_{l−1} numbers>" (row i
  ///   of W_l, size_0 = r), then "b <l> <size_l numbers>"
  ///   end
  std::string to_text() const;
  /// Parses to_text()'s format. Throws NetFormatError naming the line and field on a wrong
  /// header or version, a wrong count, a non-number or non-finite number, a bad activation,
  /// a zero gain, out-of-order fields, missing lines or text after "end".
  static FeedForwardNet from_text(std::string_view text);

  /// Same topology, scaling, weights and biases, value for value.
  bool operator==(const FeedForwardNet&) const = default;

 private:
  struct Layer {
    Eigen::MatrixXd W;
    Eigen::VectorXd b;
    Activation activation{Activation::kPurelin};
    bool operator==(const Layer& o) const {
      return activation == o.activation && W.rows() == o.W.rows() && W.cols() == o.W.cols() &&
             W == o.W && b.size() == o.b.size() && b == o.b;
    }
  };
  /// Forward pass into ws; returns the last layer's outputs (net units).
  const Eigen::VectorXd& forward_scaled(const Eigen::Ref<const Eigen::VectorXd>& x,
                                        NetWorkspace& ws, bool with_slopes) const;
  void check_ready(const NetWorkspace& ws, Eigen::Index x_size) const;

  NetTopology topology_;
  std::vector<Layer> layers_;
  AffineScaling input_scaling_;
  AffineScaling output_scaling_;
};

/// The "neural-net" estimator: a trained FeedForwardNet applied to each sample.
///
/// Failed channels: a net trained on the full block needs every input. When set_mask() drops
/// channels, each failed channel's input is replaced by its least-squares reconstruction
/// n_iᵀ·x̂_LS, x̂_LS = (N_wᵀN_w)⁻¹N_wᵀy_w from the working channels w. The substitution is one
/// n×n matrix, precomputed at set_mask(), so update() stays a matrix-vector product plus the
/// forward pass. For a net that has learnt the LS map (NᵀN)⁻¹Nᵀ this gives exactly x̂_LS of the
/// working channels, since N_wᵀy_w = N_wᵀN_w x̂_LS; for other nets it keeps the inputs on the
/// measurement manifold the net was trained on.
///
/// Covariance: none (has_covariance = false). The net's error covariance depends on its training
/// and on the mask; no estimate of it is claimed here.
///
/// Status: kNotReady without a net, kNotObservable if the working channels have rank < 3,
/// kBadInput if the reading vector has the wrong size or a working channel is not finite.
/// Readings of failed channels are ignored (they may be NaN).
class NeuralNetEstimator final : public Estimator {
 public:
  /// An estimator with no net yet: update() returns kNotReady until set_net().
  explicit NeuralNetEstimator(const Block& block);
  /// Throws std::invalid_argument if the net's input count is not the block's channel count or
  /// its output count is not 3.
  NeuralNetEstimator(const Block& block, FeedForwardNet net);

  /// Installs a net (allocates its buffers). Same checks as the constructor. Keeps the mask.
  void set_net(FeedForwardNet net);
  bool has_net() const { return !net_.empty(); }
  const FeedForwardNet& net() const { return net_; }

  std::string_view name() const override { return "neural-net"; }
  Status set_mask(ChannelMask mask) override;
  void reset() override {}
  Status update(const Measurement& m, double dt_s, Estimate& out) override;

  /// The n×n matrix mapping the (failed-zeroed) readings to the net's inputs for the current
  /// mask: identity rows for working channels, LS-reconstruction rows for failed ones.
  const MatNN& substitution() const { return substitution_; }

 private:
  void check_net(const FeedForwardNet& net) const;

  MatN3 N_inB_;  ///< direction cosines of the block's channels (dimensionless)
  int n_{0};
  FeedForwardNet net_;
  NetWorkspace workspace_;
  ChannelMask mask_;
  bool observable_{false};
  MatNN substitution_;
  VecN masked_y_;  ///< readings with failed channels zeroed (m/s²)
  Eigen::VectorXd input_;   ///< net input after substitution (m/s²)
  Eigen::VectorXd output_;  ///< net output f_inB (m/s²)
};

}  // namespace redlab::estimators
