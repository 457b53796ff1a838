#include "redlab/estimators/neural_net.hpp"

#include <algorithm>
#include <cmath>
#include <random>
#include <string>
#include <utility>

#include "redlab/estimators/number_text.hpp"

namespace redlab::estimators {
namespace {

/// Half-width of the input region where each activation is far from saturation, the region
/// Nguyen–Widrow spreads the neurons over (MATLAB's "active input range").
constexpr double kTansigActiveHalfWidth = 2.0;
constexpr double kLogsigActiveHalfWidth = 4.0;
/// Nguyen–Widrow magnitude factor 0.7·s^(1/r).
constexpr double kNguyenWidrowFactor = 0.7;
/// Relative range below which a data row is treated as constant by fit_scaling.
constexpr double kConstantRowTolerance = 1e-12;

void apply_activation(Activation a, Eigen::VectorXd& v) {
  switch (a) {
    case Activation::kPurelin:
      return;
    case Activation::kTansig:
      v.array() = v.array().tanh();
      return;
    case Activation::kLogsig:
      v.array() = (1.0 + (-v.array()).exp()).inverse();
      return;
  }
}

/// da/dv written in terms of the activation's output a.
void activation_slope(Activation act, const Eigen::VectorXd& a, Eigen::VectorXd& slope) {
  switch (act) {
    case Activation::kPurelin:
      slope.setOnes();
      return;
    case Activation::kTansig:
      slope.array() = 1.0 - a.array().square();
      return;
    case Activation::kLogsig:
      slope.array() = a.array() * (1.0 - a.array());
      return;
  }
}

/// Range of a layer's outputs, as seen by the next layer when spreading its neurons.
std::pair<double, double> output_range(Activation a) {
  if (a == Activation::kLogsig) {
    return {0.0, 1.0};
  }
  // tansig is (−1, 1); purelin layers see scaled data of order ±1.
  return {-1.0, 1.0};
}

void check_scaling(const AffineScaling& s, int expected, const char* which) {
  if (s.center.size() != expected || s.gain.size() != expected) {
    throw std::invalid_argument(std::string(which) + " scaling has " +
                                std::to_string(s.center.size()) + " centers and " +
                                std::to_string(s.gain.size()) + " gains, expected " +
                                std::to_string(expected));
  }
  for (Eigen::Index i = 0; i < s.gain.size(); ++i) {
    if (!std::isfinite(s.center(i)) || !std::isfinite(s.gain(i)) || s.gain(i) == 0.0) {
      throw std::invalid_argument(std::string(which) + " scaling entry " + std::to_string(i) +
                                  ": center " + number_text(s.center(i)) + ", gain " +
                                  number_text(s.gain(i)) +
                                  " (gains must be finite and non-zero)");
    }
  }
}

AffineScaling identity_scaling(int n) {
  return AffineScaling{Eigen::VectorXd::Zero(n), Eigen::VectorXd::Ones(n)};
}

AffineScaling min_max_scaling(const Eigen::MatrixXd& data) {
  AffineScaling s{Eigen::VectorXd(data.rows()), Eigen::VectorXd(data.rows())};
  for (Eigen::Index i = 0; i < data.rows(); ++i) {
    const double lo = data.row(i).minCoeff();
    const double hi = data.row(i).maxCoeff();
    const double scale = 1.0 + std::max(std::abs(lo), std::abs(hi));
    s.center(i) = 0.5 * (lo + hi);
    s.gain(i) = (hi - lo) > kConstantRowTolerance * scale ? 2.0 / (hi - lo) : 1.0;
  }
  return s;
}

}  // namespace

std::string_view to_string(Activation a) {
  switch (a) {
    case Activation::kPurelin:
      return "purelin";
    case Activation::kTansig:
      return "tansig";
    case Activation::kLogsig:
      return "logsig";
  }
  return "unknown";
}

std::optional<Activation> activation_from_string(std::string_view text) {
  for (Activation a : {Activation::kPurelin, Activation::kTansig, Activation::kLogsig}) {
    if (text == to_string(a)) {
      return a;
    }
  }
  return std::nullopt;
}

NetFormatError::NetFormatError(int line, std::string field, const std::string& message)
    : std::runtime_error("neural-net text, line " + std::to_string(line) + ", field '" + field +
                         "': " + message),
      line_(line),
      field_(std::move(field)) {}

NetWorkspace::NetWorkspace(const FeedForwardNet& net) {
  const int m = net.output_count();
  sizes_.push_back(net.input_count());
  input_.resize(net.input_count());
  for (const LayerSpec& spec : net.topology().layers) {
    sizes_.push_back(spec.size);
    outputs_.emplace_back(spec.size);
    slopes_.emplace_back(spec.size);
    sensitivity_.emplace_back(spec.size, m);
  }
}

bool NetWorkspace::fits(const FeedForwardNet& net) const {
  if (sizes_.empty() || sizes_.size() != net.topology().layers.size() + 1 ||
      sizes_.front() != net.input_count()) {
    return false;
  }
  for (std::size_t l = 0; l < net.topology().layers.size(); ++l) {
    if (sizes_[l + 1] != net.topology().layers[l].size) {
      return false;
    }
  }
  return true;
}

FeedForwardNet::FeedForwardNet(NetTopology topology) : topology_(std::move(topology)) {
  if (topology_.input_count < 1 || topology_.layers.empty()) {
    throw std::invalid_argument("a net needs at least one input and one layer, got " +
                                std::to_string(topology_.input_count) + " inputs and " +
                                std::to_string(topology_.layers.size()) + " layers");
  }
  int previous = topology_.input_count;
  for (std::size_t l = 0; l < topology_.layers.size(); ++l) {
    const LayerSpec& spec = topology_.layers[l];
    if (spec.size < 1) {
      throw std::invalid_argument("layer " + std::to_string(l + 1) + " has size " +
                                  std::to_string(spec.size) + "; sizes must be ≥ 1");
    }
    layers_.push_back(
        Layer{Eigen::MatrixXd::Zero(spec.size, previous), Eigen::VectorXd::Zero(spec.size),
              spec.activation});
    previous = spec.size;
  }
  input_scaling_ = identity_scaling(topology_.input_count);
  output_scaling_ = identity_scaling(previous);
}

int FeedForwardNet::output_count() const {
  return layers_.empty() ? 0 : static_cast<int>(layers_.back().b.size());
}

int FeedForwardNet::parameter_count() const {
  Eigen::Index count = 0;
  for (const Layer& layer : layers_) {
    count += layer.W.size() + layer.b.size();
  }
  return static_cast<int>(count);
}

const Eigen::MatrixXd& FeedForwardNet::weights(int layer) const {
  return layers_.at(static_cast<std::size_t>(layer)).W;
}

const Eigen::VectorXd& FeedForwardNet::bias(int layer) const {
  return layers_.at(static_cast<std::size_t>(layer)).b;
}

Eigen::VectorXd FeedForwardNet::parameters() const {
  Eigen::VectorXd p(parameter_count());
  Eigen::Index k = 0;
  for (const Layer& layer : layers_) {
    p.segment(k, layer.W.size()) = layer.W.reshaped();
    k += layer.W.size();
    p.segment(k, layer.b.size()) = layer.b;
    k += layer.b.size();
  }
  return p;
}

void FeedForwardNet::set_parameters(const Eigen::VectorXd& p) {
  if (p.size() != parameter_count()) {
    throw std::invalid_argument("parameter vector has " + std::to_string(p.size()) +
                                " entries, the net has " + std::to_string(parameter_count()));
  }
  if (!p.allFinite()) {
    throw std::invalid_argument("parameter vector has a non-finite entry");
  }
  Eigen::Index k = 0;
  for (Layer& layer : layers_) {
    layer.W.reshaped() = p.segment(k, layer.W.size());
    k += layer.W.size();
    layer.b = p.segment(k, layer.b.size());
    k += layer.b.size();
  }
}

void FeedForwardNet::set_scaling(AffineScaling input, AffineScaling output) {
  check_scaling(input, input_count(), "input");
  check_scaling(output, output_count(), "output");
  input_scaling_ = std::move(input);
  output_scaling_ = std::move(output);
}

void FeedForwardNet::fit_scaling(const Eigen::MatrixXd& Y, const Eigen::MatrixXd& X) {
  if (Y.rows() != input_count() || X.rows() != output_count() || Y.cols() != X.cols() ||
      Y.cols() < 1) {
    throw std::invalid_argument("fit_scaling: Y is " + std::to_string(Y.rows()) + "×" +
                                std::to_string(Y.cols()) + ", X is " + std::to_string(X.rows()) +
                                "×" + std::to_string(X.cols()) + "; the net wants " +
                                std::to_string(input_count()) + " inputs and " +
                                std::to_string(output_count()) + " outputs per sample");
  }
  set_scaling(min_max_scaling(Y), min_max_scaling(X));
}

void FeedForwardNet::initialize_weights(std::uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::normal_distribution<double> normal(0.0, 1.0);
  std::uniform_real_distribution<double> uniform(-1.0, 1.0);
  std::pair<double, double> in_range{-1.0, 1.0};
  for (Layer& layer : layers_) {
    const auto s = layer.W.rows();
    const auto r = layer.W.cols();
    if (layer.activation == Activation::kPurelin) {
      const double bound = 1.0 / std::sqrt(static_cast<double>(r));
      for (Eigen::Index k = 0; k < layer.W.size(); ++k) {
        layer.W.data()[k] = bound * uniform(rng);
      }
      for (Eigen::Index i = 0; i < s; ++i) {
        layer.b(i) = uniform(rng);
      }
    } else {
      const double magnitude =
          kNguyenWidrowFactor *
          std::pow(static_cast<double>(s), 1.0 / static_cast<double>(r));
      for (Eigen::Index i = 0; i < s; ++i) {
        for (Eigen::Index j = 0; j < r; ++j) {
          layer.W(i, j) = normal(rng);
        }
        layer.W.row(i) *= magnitude / layer.W.row(i).norm();
        // Biases spread evenly over ±magnitude so the neurons' centres tile the input range.
        const double spread =
            s == 1 ? 0.0
                   : -1.0 + 2.0 * static_cast<double>(i) / static_cast<double>(s - 1);
        layer.b(i) = magnitude * spread * (layer.W(i, 0) < 0.0 ? -1.0 : 1.0);
      }
      const double active = layer.activation == Activation::kTansig ? kTansigActiveHalfWidth
                                                                    : kLogsigActiveHalfWidth;
      layer.W *= active;
      layer.b *= active;
      // Map the layer's actual input range [lo, hi] onto the ±1 assumed above: z = g·u + c.
      const double g = 2.0 / (in_range.second - in_range.first);
      const double c = 1.0 - in_range.second * g;
      layer.b += layer.W.rowwise().sum() * c;
      layer.W *= g;
    }
    in_range = output_range(layer.activation);
  }
}

void FeedForwardNet::check_ready(const NetWorkspace& ws, Eigen::Index x_size) const {
  if (empty()) {
    throw std::logic_error("neural net has no layers");
  }
  if (!ws.fits(*this)) {
    throw std::invalid_argument("workspace was made for a different net topology");
  }
  if (x_size != input_count()) {
    throw std::invalid_argument("net input has " + std::to_string(x_size) + " entries, expected " +
                                std::to_string(input_count()));
  }
}

const Eigen::VectorXd& FeedForwardNet::forward_scaled(const Eigen::Ref<const Eigen::VectorXd>& x,
                                                      NetWorkspace& ws, bool with_slopes) const {
  ws.input_.array() = input_scaling_.gain.array() * (x.array() - input_scaling_.center.array());
  const Eigen::VectorXd* previous = &ws.input_;
  for (std::size_t l = 0; l < layers_.size(); ++l) {
    const Layer& layer = layers_[l];
    Eigen::VectorXd& a = ws.outputs_[l];
    a.noalias() = layer.W * *previous;
    a += layer.b;
    apply_activation(layer.activation, a);
    if (with_slopes) {
      activation_slope(layer.activation, a, ws.slopes_[l]);
    }
    previous = &a;
  }
  return *previous;
}

void FeedForwardNet::forward(const Eigen::Ref<const Eigen::VectorXd>& x, NetWorkspace& ws,
                             Eigen::Ref<Eigen::VectorXd> y) const {
  const Eigen::VectorXd& a = forward_scaled(x, ws, false);
  y.array() = a.array() / output_scaling_.gain.array() + output_scaling_.center.array();
}

Eigen::VectorXd FeedForwardNet::evaluate(const Eigen::VectorXd& x) const {
  NetWorkspace ws(*this);
  check_ready(ws, x.size());
  Eigen::VectorXd y(output_count());
  forward(x, ws, y);
  return y;
}

Eigen::MatrixXd FeedForwardNet::evaluate_all(const Eigen::MatrixXd& Y) const {
  NetWorkspace ws(*this);
  check_ready(ws, Y.rows());
  Eigen::MatrixXd out(output_count(), Y.cols());
  for (Eigen::Index k = 0; k < Y.cols(); ++k) {
    forward(Y.col(k), ws, out.col(k));
  }
  return out;
}

void FeedForwardNet::jacobian(const Eigen::Ref<const Eigen::VectorXd>& x, NetWorkspace& ws,
                              Eigen::Ref<Eigen::VectorXd> y, Eigen::Ref<Eigen::MatrixXd> J) const {
  const Eigen::VectorXd& a_last = forward_scaled(x, ws, true);
  y.array() = a_last.array() / output_scaling_.gain.array() + output_scaling_.center.array();

  // sensitivity_[l](i, k) = ∂y_k/∂v_l(i), v_l the net input of layer l. Output layer first:
  // y_k = a_L(k)/gain_k + center_k, so only the diagonal is non-zero.
  const std::size_t last = layers_.size() - 1;
  Eigen::MatrixXd& S_last = ws.sensitivity_[last];
  S_last.setZero();
  S_last.diagonal().array() = ws.slopes_[last].array() / output_scaling_.gain.array();

  Eigen::Index offset = parameter_count();
  for (std::size_t l = layers_.size(); l-- > 0;) {
    const Layer& layer = layers_[l];
    Eigen::MatrixXd& S = ws.sensitivity_[l];
    if (l != last) {
      S.noalias() = layers_[l + 1].W.transpose() * ws.sensitivity_[l + 1];
      S.array().colwise() *= ws.slopes_[l].array();
    }
    const Eigen::VectorXd& a_prev = l == 0 ? ws.input_ : ws.outputs_[l - 1];
    const Eigen::Index s = layer.W.rows();
    const Eigen::Index r = layer.W.cols();
    offset -= s * r + s;
    // ∂y_k/∂W_l(i, j) = S(i, k)·a_prev(j); W_l is stored column-major in parameters().
    for (Eigen::Index j = 0; j < r; ++j) {
      J.middleCols(offset + j * s, s) = a_prev(j) * S.transpose();
    }
    J.middleCols(offset + s * r, s) = S.transpose();
  }
}

Eigen::MatrixXd FeedForwardNet::jacobian(const Eigen::VectorXd& x) const {
  NetWorkspace ws(*this);
  check_ready(ws, x.size());
  Eigen::VectorXd y(output_count());
  Eigen::MatrixXd J(output_count(), parameter_count());
  jacobian(x, ws, y, J);
  return J;
}

}  // namespace redlab::estimators
