// Text form of FeedForwardNet: see FeedForwardNet::to_text() for the format.
#include <charconv>
#include <cmath>
#include <optional>
#include <string>
#include <string_view>
#include <system_error>
#include <vector>

#include "redlab/estimators/neural_net.hpp"

namespace redlab::estimators {
namespace {

constexpr std::string_view kMagic = "redlab-neural-net";
constexpr int kFormatVersion = 1;
/// Bounds on sizes read from text, so a corrupt count cannot ask for a huge allocation.
constexpr int kMaxTextLayers = 64;
constexpr int kMaxTextLayerSize = 4096;
/// Longest output of std::to_chars for a double in shortest form ("-2.2250738585072014e-308").
constexpr std::size_t kDoubleChars = 32;

void append_number(std::string& out, double v) {
  char buf[kDoubleChars];
  const auto result = std::to_chars(buf, buf + kDoubleChars, v);
  out.append(buf, result.ptr);
}

void append_numbers(std::string& out, const Eigen::VectorXd& v) {
  for (Eigen::Index i = 0; i < v.size(); ++i) {
    out += ' ';
    append_number(out, v(i));
  }
}

/// Yields the non-comment lines of a text, split into space- or tab-separated tokens.
class LineReader {
 public:
  explicit LineReader(std::string_view text) : text_(text) {}

  /// False at end of text; line() is then one past the last line.
  bool next(std::vector<std::string_view>& tokens) {
    while (pos_ < text_.size()) {
      const std::size_t end = std::min(text_.find('\n', pos_), text_.size());
      std::string_view line = text_.substr(pos_, end - pos_);
      pos_ = end + 1;
      ++line_;
      if (!line.empty() && line.back() == '\r') {
        line.remove_suffix(1);
      }
      tokens.clear();
      std::size_t i = 0;
      while (i < line.size()) {
        while (i < line.size() && (line[i] == ' ' || line[i] == '\t')) {
          ++i;
        }
        const std::size_t start = i;
        while (i < line.size() && line[i] != ' ' && line[i] != '\t') {
          ++i;
        }
        if (i > start) {
          tokens.push_back(line.substr(start, i - start));
        }
      }
      if (!tokens.empty() && tokens.front().front() != '#') {
        return true;
      }
    }
    line_ = line_count() + 1;
    return false;
  }

  int line() const { return line_; }

 private:
  int line_count() const {
    int count = 0;
    std::size_t p = 0;
    while (p < text_.size()) {
      ++count;
      const std::size_t nl = text_.find('\n', p);
      if (nl == std::string_view::npos) {
        break;
      }
      p = nl + 1;
    }
    return count;
  }

  std::string_view text_;
  std::size_t pos_{0};
  int line_{0};
};

class Parser {
 public:
  explicit Parser(std::string_view text) : reader_(text) {}

  /// Reads the next line, which must start with `keyword`; errors name `field`.
  void expect(const std::string& field, std::string_view keyword) {
    field_ = field;
    if (!reader_.next(tokens_)) {
      fail("missing: the text ended before it");
    }
    if (tokens_.front() != keyword) {
      fail("expected a line starting with '" + std::string(keyword) + "', found '" +
           std::string(tokens_.front()) + "'");
    }
  }
  void expect(const std::string& field) { expect(field, field); }

  /// Requires exactly `count` tokens after the keyword.
  void expect_values(std::size_t count) const {
    if (tokens_.size() - 1 != count) {
      fail("expected " + std::to_string(count) + " value(s), found " +
           std::to_string(tokens_.size() - 1));
    }
  }

  int integer(std::size_t token, int lo, int hi, const char* what) const {
    const std::string_view t = tokens_.at(token);
    int v = 0;
    const auto [ptr, ec] = std::from_chars(t.data(), t.data() + t.size(), v);
    if (ec != std::errc() || ptr != t.data() + t.size()) {
      fail(std::string(what) + " '" + std::string(t) + "' is not an integer");
    }
    if (v < lo || v > hi) {
      fail(std::string(what) + " " + std::to_string(v) + " is outside " + std::to_string(lo) +
           ".." + std::to_string(hi));
    }
    return v;
  }

  /// Reads `count` numbers starting at token `first` into v.
  void numbers(std::size_t first, Eigen::Index count, Eigen::Ref<Eigen::VectorXd> v) const {
    const std::size_t found = tokens_.size() - first;
    if (found != static_cast<std::size_t>(count)) {
      fail("expected " + std::to_string(count) + " numbers, found " + std::to_string(found));
    }
    for (Eigen::Index k = 0; k < count; ++k) {
      const std::string_view t = tokens_[first + static_cast<std::size_t>(k)];
      double x = 0.0;
      const auto [ptr, ec] = std::from_chars(t.data(), t.data() + t.size(), x);
      if (ec != std::errc() || ptr != t.data() + t.size()) {
        fail("value " + std::to_string(k + 1) + " '" + std::string(t) + "' is not a number");
      }
      if (!std::isfinite(x)) {
        fail("value " + std::to_string(k + 1) + " '" + std::string(t) + "' is not finite");
      }
      v(k) = x;
    }
  }

  const std::vector<std::string_view>& tokens() const { return tokens_; }
  bool at_end() { return !reader_.next(tokens_); }
  int line() const { return reader_.line(); }

  [[noreturn]] void fail(const std::string& message) const {
    throw NetFormatError(reader_.line(), field_, message);
  }

 private:
  LineReader reader_;
  std::vector<std::string_view> tokens_;
  std::string field_;
};

AffineScaling read_scaling(Parser& p, const std::string& name, int size) {
  AffineScaling s{Eigen::VectorXd(size), Eigen::VectorXd(size)};
  p.expect(name + "_center");
  p.numbers(1, size, s.center);
  p.expect(name + "_gain");
  p.numbers(1, size, s.gain);
  for (int i = 0; i < size; ++i) {
    if (s.gain(i) == 0.0) {
      p.fail("gain " + std::to_string(i + 1) + " is zero");
    }
  }
  return s;
}

}  // namespace

std::string FeedForwardNet::to_text() const {
  std::string out;
  out += std::string(kMagic) + ' ' + std::to_string(kFormatVersion) + '\n';
  out += "# feed-forward net, readings (m/s²) -> f_inB (m/s²); z = gain*(x - center)\n";
  out += "inputs " + std::to_string(input_count()) + '\n';
  out += "layers " + std::to_string(layer_count()) + '\n';
  for (std::size_t l = 0; l < layers_.size(); ++l) {
    out += "layer " + std::to_string(l + 1) + ' ' + std::to_string(layers_[l].b.size()) + ' ' +
           std::string(to_string(layers_[l].activation)) + '\n';
  }
  const auto scaling = [&out](const char* name, const AffineScaling& s) {
    out += std::string(name) + "_center";
    append_numbers(out, s.center);
    out += '\n';
    out += std::string(name) + "_gain";
    append_numbers(out, s.gain);
    out += '\n';
  };
  scaling("input", input_scaling_);
  scaling("output", output_scaling_);
  for (std::size_t l = 0; l < layers_.size(); ++l) {
    const Layer& layer = layers_[l];
    for (Eigen::Index i = 0; i < layer.W.rows(); ++i) {
      out += "w " + std::to_string(l + 1) + ' ' + std::to_string(i + 1);
      append_numbers(out, layer.W.row(i).transpose());
      out += '\n';
    }
    out += "b " + std::to_string(l + 1);
    append_numbers(out, layer.b);
    out += '\n';
  }
  out += "end\n";
  return out;
}

FeedForwardNet FeedForwardNet::from_text(std::string_view text) {
  Parser p(text);
  p.expect("header", kMagic);
  p.expect_values(1);
  // The header line's second token is the version: report it under its own field name.
  {
    const std::string_view v = p.tokens()[1];
    int version = 0;
    const auto [ptr, ec] = std::from_chars(v.data(), v.data() + v.size(), version);
    if (ec != std::errc() || ptr != v.data() + v.size() || version != kFormatVersion) {
      throw NetFormatError(p.line(), "version",
                           "unsupported version '" + std::string(v) + "'; this build reads " +
                               std::to_string(kFormatVersion));
    }
  }

  NetTopology topology;
  p.expect("inputs");
  p.expect_values(1);
  topology.input_count = p.integer(1, 1, kMaxTextLayerSize, "input count");
  p.expect("layers");
  p.expect_values(1);
  const int layer_count = p.integer(1, 1, kMaxTextLayers, "layer count");
  for (int l = 1; l <= layer_count; ++l) {
    p.expect("layer");
    p.expect_values(3);
    p.integer(1, l, l, "layer number");
    const int size = p.integer(2, 1, kMaxTextLayerSize, "layer size");
    const std::optional<Activation> act = activation_from_string(p.tokens()[3]);
    if (!act) {
      p.fail("unknown activation '" + std::string(p.tokens()[3]) +
             "'; expected purelin, tansig or logsig");
    }
    topology.layers.push_back(LayerSpec{size, *act});
  }

  FeedForwardNet net(topology);
  AffineScaling input = read_scaling(p, "input", net.input_count());
  AffineScaling output = read_scaling(p, "output", net.output_count());
  net.input_scaling_ = std::move(input);
  net.output_scaling_ = std::move(output);

  for (int l = 1; l <= layer_count; ++l) {
    Layer& layer = net.layers_[static_cast<std::size_t>(l - 1)];
    const auto cols = layer.W.cols();
    Eigen::VectorXd row(cols);
    for (Eigen::Index i = 1; i <= layer.W.rows(); ++i) {
      p.expect("w");
      if (p.tokens().size() < 3) {
        p.fail("expected 'w <layer> <row>' followed by " + std::to_string(cols) + " numbers");
      }
      p.integer(1, l, l, "layer number");
      p.integer(2, static_cast<int>(i), static_cast<int>(i), "row number");
      p.numbers(3, cols, row);
      layer.W.row(i - 1) = row.transpose();
    }
    p.expect("b");
    if (p.tokens().size() < 2) {
      p.fail("expected 'b <layer>' followed by " + std::to_string(layer.b.size()) + " numbers");
    }
    p.integer(1, l, l, "layer number");
    p.numbers(2, layer.b.size(), layer.b);
  }
  p.expect("end");
  p.expect_values(0);
  if (!p.at_end()) {
    throw NetFormatError(p.line(), "end", "unexpected text after 'end'");
  }
  return net;
}

}  // namespace redlab::estimators
