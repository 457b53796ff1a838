#include "redlab/rig/study_file.hpp"

#include "redlab/estimators/number_text.hpp"

#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <initializer_list>
#include <sstream>
#include <thread>
#include <vector>

#include <toml++/toml.h>

#include "redlab/estimators/shaping_filter.hpp"
#include "redlab/estimators/study_claims.hpp"
#include "redlab/rig/block_file.hpp"
#include "redlab/rig/table_kinematics.hpp"

namespace redlab::rig {

// Defined in the generated builtin_studies.cpp (rig/CMakeLists.txt embeds rig/studies/*.toml).
std::span<const std::pair<std::string_view, std::string_view>> builtin_study_texts();

namespace {

/// Reads one study document; every error names "source:line: field: what to do".
class Reader {
 public:
  Reader(std::string source, std::filesystem::path base_dir)
      : source_(std::move(source)), base_dir_(std::move(base_dir)) {}

  [[noreturn]] void fail(const toml::node* node, const std::string& field,
                         const std::string& what) const {
    const int line = node != nullptr ? static_cast<int>(node->source().begin.line) : 1;
    throw StudyFileError(source_ + ":" + std::to_string(std::max(line, 1)) + ": " + field + ": " +
                         what);
  }

  void only_keys(const toml::table& t, std::initializer_list<std::string_view> allowed,
                 const std::string& prefix) const {
    for (const auto& [key, value] : t) {
      if (std::find(allowed.begin(), allowed.end(), key.str()) == allowed.end()) {
        std::string list;
        for (const std::string_view a : allowed) list += (list.empty() ? "" : ", ") + std::string(a);
        fail(&value, prefix + std::string(key.str()), "unknown key; this table takes " + list);
      }
    }
  }

  double number(const toml::node& node, const std::string& field) const {
    if (const auto v = node.value<double>()) {
      if (!std::isfinite(*v)) fail(&node, field, "must be a finite number");
      return *v;
    }
    fail(&node, field, "expected a number");
  }
  double number(const toml::table& t, std::string_view key, const std::string& prefix,
                double fallback) const {
    const toml::node* n = t.get(key);
    return n != nullptr ? number(*n, prefix + std::string(key)) : fallback;
  }
  double positive(const toml::table& t, std::string_view key, const std::string& prefix,
                  double fallback) const {
    const double v = number(t, key, prefix, fallback);
    if (!(v > 0.0)) fail(t.get(key), prefix + std::string(key), shortest(v) + " must be > 0");
    return v;
  }
  double required(const toml::table& t, std::string_view key, const std::string& prefix) const {
    const toml::node* n = t.get(key);
    if (n == nullptr) fail(&t, prefix + std::string(key), "missing");
    return number(*n, prefix + std::string(key));
  }
  std::int64_t integer(const toml::table& t, std::string_view key, const std::string& prefix,
                       std::int64_t fallback, std::int64_t lo, std::int64_t hi) const {
    const toml::node* n = t.get(key);
    if (n == nullptr) return fallback;
    const auto v = n->value_exact<std::int64_t>();
    if (!v) fail(n, prefix + std::string(key), "expected an integer");
    if (*v < lo || *v > hi) {
      fail(n, prefix + std::string(key),
           std::to_string(*v) + " is out of range; give " + std::to_string(lo) + " … " +
               std::to_string(hi));
    }
    return *v;
  }
  std::string text(const toml::node& node, const std::string& field) const {
    const auto v = node.value_exact<std::string>();
    if (!v) fail(&node, field, "expected a string");
    return *v;
  }
  std::string text(const toml::table& t, std::string_view key, const std::string& prefix,
                   const std::string& fallback) const {
    const toml::node* n = t.get(key);
    return n != nullptr ? text(*n, prefix + std::string(key)) : fallback;
  }
  bool boolean(const toml::table& t, std::string_view key, const std::string& prefix,
               bool fallback) const {
    const toml::node* n = t.get(key);
    if (n == nullptr) return fallback;
    if (const auto v = n->value_exact<bool>()) return *v;
    fail(n, prefix + std::string(key), "expected true or false");
  }
  const toml::table* table(const toml::table& t, std::string_view key,
                           const std::string& prefix) const {
    const toml::node* n = t.get(key);
    if (n == nullptr) return nullptr;
    if (const toml::table* sub = n->as_table()) return sub;
    fail(n, prefix + std::string(key), "expected a table [" + prefix + std::string(key) + "]");
  }
  const toml::array* array(const toml::table& t, std::string_view key,
                           const std::string& prefix) const {
    const toml::node* n = t.get(key);
    if (n == nullptr) return nullptr;
    if (const toml::array* a = n->as_array()) return a;
    fail(n, prefix + std::string(key), "expected an array [...]");
  }
  std::vector<double> numbers(const toml::array& a, const std::string& field) const {
    std::vector<double> out;
    for (std::size_t i = 0; i < a.size(); ++i) {
      out.push_back(number(a[i], field + "[" + std::to_string(i) + "]"));
    }
    return out;
  }
  Vec3 vec3(const toml::node& node, const std::string& field) const {
    const toml::array* a = node.as_array();
    if (a == nullptr || a->size() != 3) fail(&node, field, "expected [x, y, z]");
    const std::vector<double> v = numbers(*a, field);
    return {v[0], v[1], v[2]};
  }
  int axis(const toml::table& t, const std::string& prefix) const {
    const toml::node* n = t.get("axis");
    if (n == nullptr) fail(&t, prefix + "axis", "missing; give \"x\", \"y\" or \"z\"");
    const std::string a = text(*n, prefix + "axis");
    if (a == "x") return 0;
    if (a == "y") return 1;
    if (a == "z") return 2;
    fail(n, prefix + "axis", "'" + a + "' is not a block axis; give \"x\", \"y\" or \"z\"");
  }

  estimators::Block block(const toml::node& node, const std::string& field) const {
    const std::string spec = text(node, field);
    try {
      return resolve_block_relative(spec, base_dir_);
    } catch (const std::exception& e) {
      fail(&node, field,
           "cannot use '" + spec + "' (a preset such as n4-octa or n6-cone, or a block file path "
           "relative to the study file):\n  " + e.what());
    }
  }

  /// Sensors by name ("S2") or 1-based number.
  std::vector<int> sensors(const toml::array& a, const estimators::Block& b, const std::string& field) const {
    std::vector<int> out;
    for (std::size_t i = 0; i < a.size(); ++i) {
      const std::string f = field + "[" + std::to_string(i) + "]";
      out.push_back(sensor(a[i], b, f));
    }
    return out;
  }
  int sensor(const toml::node& node, const estimators::Block& b, const std::string& field) const {
    if (const auto k = node.value_exact<std::int64_t>()) {
      if (*k >= 1 && *k <= b.sensor_count()) return static_cast<int>(*k - 1);
      fail(&node, field, "sensor " + std::to_string(*k) + " is not in block " + b.name() +
                             " (sensors 1 … " + std::to_string(b.sensor_count()) + ")");
    }
    const std::string name = text(node, field);
    for (int s = 0; s < b.sensor_count(); ++s) {
      if (b.sensor(s).name == name) return s;
    }
    fail(&node, field, "'" + name + "' is not a sensor of block " + b.name() + " (S1 … S" +
                           std::to_string(b.sensor_count()) + ")");
  }

  static std::string shortest(double x) { return estimators::number_text(x); }

  const std::string& source() const { return source_; }

 private:
  std::string source_;
  std::filesystem::path base_dir_;
};

estimators::RationalPsd read_psd(const Reader& r, const toml::table& t, const std::string& p) {
  const toml::node* kind_node = t.get("psd");
  if (kind_node == nullptr) {
    r.fail(&t, p + "psd", "missing; give \"markov\", \"oscillator\", \"band-limited\" or \"rational\"");
  }
  const std::string kind = r.text(*kind_node, p + "psd");
  try {
    if (kind == "markov") {
      r.only_keys(t, {"axis", "psd", "sigma", "tau_s"}, p);
      return estimators::MarkovPsd(r.required(t, "sigma", p), r.required(t, "tau_s", p)).rational();
    }
    if (kind == "oscillator") {
      r.only_keys(t, {"axis", "psd", "sigma", "frequency_hz", "damping"}, p);
      return estimators::OscillatorPsd(r.required(t, "sigma", p), r.required(t, "frequency_hz", p),
                           r.required(t, "damping", p))
          .rational();
    }
    if (kind == "band-limited") {
      r.only_keys(t, {"axis", "psd", "sigma", "f_low_hz", "f_high_hz", "order"}, p);
      return estimators::BandLimitedPsd(r.required(t, "sigma", p), r.number(t, "f_low_hz", p, 0.0),
                            r.required(t, "f_high_hz", p),
                            static_cast<int>(r.integer(t, "order", p, 2, 1, 4)))
          .rational();
    }
    if (kind == "rational") {
      r.only_keys(t, {"axis", "psd", "numerator", "denominator"}, p);
      const toml::array* num = r.array(t, "numerator", p);
      const toml::array* den = r.array(t, "denominator", p);
      if (num == nullptr || den == nullptr) {
        r.fail(&t, p + (num == nullptr ? "numerator" : "denominator"),
               "missing; S(f) = Σ numerator[k]·ω^(2k) / Σ denominator[k]·ω^(2k), ω = 2πf");
      }
      estimators::RationalPsd psd{r.numbers(*num, p + "numerator"), r.numbers(*den, p + "denominator")};
      return estimators::RationalTargetPsd(psd).rational();
    }
  } catch (const std::invalid_argument& e) {
    r.fail(&t, p + "psd", e.what());
  }
  r.fail(kind_node, p + "psd",
         "'" + kind + "' is not a spectrum; give \"markov\", \"oscillator\", \"band-limited\" or "
         "\"rational\"");
}

/// Tilt-table waypoints [t_s, roll_deg, pitch_deg] → the specific force the block feels, as a
/// piecewise-linear input sampled finely enough (every 10 ms of each move) that the
/// interpolation between samples is far below any sensor's noise.
estimators::PiecewiseInput table_profile(const Reader& r, const toml::table& t, const std::string& p) {
  r.only_keys(t, {"points"}, p);
  const toml::array* pts = r.array(t, "points", p);
  if (pts == nullptr || pts->size() < 1) {
    r.fail(&t, p + "points", "missing; give [[t_s, roll_deg, pitch_deg], ...]");
  }
  std::vector<std::array<double, 3>> way;
  for (std::size_t i = 0; i < pts->size(); ++i) {
    const std::string f = p + "points[" + std::to_string(i) + "]";
    const toml::array* row = (*pts)[i].as_array();
    if (row == nullptr || row->size() != 3) r.fail(&(*pts)[i], f, "expected [t_s, roll_deg, pitch_deg]");
    const std::vector<double> v = r.numbers(*row, f);
    if (!way.empty() && !(v[0] > way.back()[0])) r.fail(&(*pts)[i], f, "times must increase");
    way.push_back({v[0], v[1], v[2]});
  }
  estimators::PiecewiseInput out;
  out.linear = true;
  const Mat3 R_BtoT = Mat3::Identity();
  auto push = [&](double time, double roll_deg, double pitch_deg) {
    out.t_s.push_back(time);
    out.f_inB.push_back(static_specific_force_inB(
        TableAngles{roll_deg * kDegToRad, pitch_deg * kDegToRad}, R_BtoT));
  };
  push(way[0][0], way[0][1], way[0][2]);
  for (std::size_t i = 1; i < way.size(); ++i) {
    const double span = way[i][0] - way[i - 1][0];
    const int steps = std::max(1, static_cast<int>(std::ceil(span / 0.01)));
    for (int k = 1; k <= steps; ++k) {
      const double a = static_cast<double>(k) / steps;
      push(way[i - 1][0] + a * span, way[i - 1][1] + a * (way[i][1] - way[i - 1][1]),
           way[i - 1][2] + a * (way[i][2] - way[i - 1][2]));
    }
  }
  return out;
}

void read_input(const Reader& r, const toml::table& doc, estimators::StudyCase& c) {
  const toml::table* in = r.table(doc, "input", "");
  if (in == nullptr) return;
  const std::string p = "input.";
  r.only_keys(*in, {"constant", "harmonic", "random", "piecewise", "table"}, p);
  const bool has_table = in->get("table") != nullptr;
  if (has_table && in->get("piecewise") != nullptr) {
    r.fail(in->get("table"), p + "table", "give either [input.table] or [input.piecewise], not both");
  }
  // A table profile carries all of gravity; the constant part is then zero unless given.
  if (const toml::node* k = in->get("constant")) {
    c.input.constant_inB = r.vec3(*k, p + "constant");
  } else if (has_table) {
    c.input.constant_inB = Vec3::Zero();
  }
  if (const toml::array* hs = r.array(*in, "harmonic", p)) {
    for (std::size_t i = 0; i < hs->size(); ++i) {
      const std::string hp = p + "harmonic[" + std::to_string(i) + "].";
      const toml::table* h = (*hs)[i].as_table();
      if (h == nullptr) r.fail(&(*hs)[i], hp, "expected a table [[input.harmonic]]");
      r.only_keys(*h, {"axis", "amplitude", "frequency_hz", "phase_deg"}, hp);
      estimators::HarmonicInput hi;
      hi.axis = r.axis(*h, hp);
      hi.amplitude_mps2 = r.required(*h, "amplitude", hp);
      hi.frequency_hz = r.positive(*h, "frequency_hz", hp, 1.0);
      hi.phase_rad = r.number(*h, "phase_deg", hp, 0.0) * kDegToRad;
      c.input.harmonics.push_back(hi);
    }
  }
  if (const toml::array* rs = r.array(*in, "random", p)) {
    for (std::size_t i = 0; i < rs->size(); ++i) {
      const std::string rp = p + "random[" + std::to_string(i) + "].";
      const toml::table* t = (*rs)[i].as_table();
      if (t == nullptr) r.fail(&(*rs)[i], rp, "expected a table [[input.random]]");
      estimators::RandomInput ri;
      ri.axis = r.axis(*t, rp);
      ri.psd = read_psd(r, *t, rp);
      c.input.random.push_back(std::move(ri));
    }
  }
  if (const toml::table* pw = r.table(*in, "piecewise", p)) {
    const std::string pp = p + "piecewise.";
    r.only_keys(*pw, {"interpolation", "points"}, pp);
    estimators::PiecewiseInput pi;
    const std::string interp = r.text(*pw, "interpolation", pp, "hold");
    if (interp != "hold" && interp != "linear") {
      r.fail(pw->get("interpolation"), pp + "interpolation", "give \"hold\" (steps) or \"linear\" (ramps)");
    }
    pi.linear = interp == "linear";
    const toml::array* pts = r.array(*pw, "points", pp);
    if (pts == nullptr || pts->empty()) r.fail(pw, pp + "points", "missing; give [[t_s, fx, fy, fz], ...] (s, m/s²)");
    for (std::size_t i = 0; i < pts->size(); ++i) {
      const std::string f = pp + "points[" + std::to_string(i) + "]";
      const toml::array* row = (*pts)[i].as_array();
      if (row == nullptr || row->size() != 4) r.fail(&(*pts)[i], f, "expected [t_s, fx, fy, fz]");
      const std::vector<double> v = r.numbers(*row, f);
      if (!pi.t_s.empty() && !(v[0] > pi.t_s.back())) r.fail(&(*pts)[i], f, "times must increase");
      pi.t_s.push_back(v[0]);
      pi.f_inB.emplace_back(v[1], v[2], v[3]);
    }
    c.input.piecewise = std::move(pi);
  }
  if (const toml::table* tb = r.table(*in, "table", p)) {
    c.input.piecewise = table_profile(r, *tb, p + "table.");
  }
}

void read_noise(const Reader& r, const toml::table& doc, estimators::StudyCase& c) {
  if (const toml::table* t = r.table(doc, "noise", "")) {
    const std::string p = "noise.";
    r.only_keys(*t, {"sigma", "diag_spread", "correlation", "r_norm", "R", "distribution"}, p);
    estimators::ChannelNoiseSpec& n = c.noise_spec;
    n.sigma_mps2 = r.positive(*t, "sigma", p, n.sigma_mps2);
    n.diag_spread = r.number(*t, "diag_spread", p, n.diag_spread);
    n.correlation = r.number(*t, "correlation", p, n.correlation);
    if (t->get("r_norm") != nullptr) n.r_norm_m2ps4 = r.positive(*t, "r_norm", p, 1.0);
    if (const toml::array* rows = r.array(*t, "R", p)) {
      const auto m = static_cast<Eigen::Index>(rows->size());
      if (m < 1 || m > kMaxChannels) r.fail(t->get("R"), p + "R", "expected 1 … 16 rows");
      MatNN R(m, m);
      for (Eigen::Index i = 0; i < m; ++i) {
        const std::string f = p + "R[" + std::to_string(i) + "]";
        const toml::array* row = (*rows)[static_cast<std::size_t>(i)].as_array();
        if (row == nullptr || static_cast<Eigen::Index>(row->size()) != m) {
          r.fail(&(*rows)[static_cast<std::size_t>(i)], f, "expected a row of " + std::to_string(m) + " numbers");
        }
        const std::vector<double> v = r.numbers(*row, f);
        for (Eigen::Index j = 0; j < m; ++j) R(i, j) = v[static_cast<std::size_t>(j)];
      }
      n.R_m2ps4 = R;
    }
    const std::string dist = r.text(*t, "distribution", p, "normal");
    if (dist == "normal") {
      c.noise = estimators::NoiseDistribution::kNormal;
    } else if (dist == "uniform") {
      c.noise = estimators::NoiseDistribution::kUniform;
    } else {
      r.fail(t->get("distribution"), p + "distribution", "'" + dist + "': give \"normal\" or \"uniform\"");
    }
  }
  if (const toml::table* t = r.table(doc, "process_noise", "")) {
    r.only_keys(*t, {"d"}, "process_noise.");
    const double d = r.number(*t, "d", "process_noise.", 0.0);
    if (d < 0.0) r.fail(t->get("d"), "process_noise.d", "must be ≥ 0 ((m/s²)² per step)");
    c.D = d * Mat3::Identity();
  }
  if (const toml::table* t = r.table(doc, "kalman", "")) {
    const std::string p = "kalman.";
    r.only_keys(*t, {"d", "closure"}, p);
    if (const toml::node* d = t->get("d")) {
      if (d->value_exact<std::string>()) {
        if (r.text(*d, p + "d") != "truth") r.fail(d, p + "d", "give a number or \"truth\"");
      } else {
        const double v = r.number(*d, p + "d");
        if (!(v > 0.0)) r.fail(d, p + "d", "must be > 0 ((m/s²)² per step)");
        c.kalman_D = v * Mat3::Identity();
      }
    }
    c.kalman_closure = r.boolean(*t, "closure", p, false);
  }
}

void read_rest(const Reader& r, const toml::table& doc, estimators::StudyCase& c) {
  if (const toml::table* t = r.table(doc, "simulation", "")) {
    const std::string p = "simulation.";
    r.only_keys(*t, {"rate_hz", "samples_per_run", "warmup_samples"}, p);
    c.rate_hz = r.positive(*t, "rate_hz", p, c.rate_hz);
    c.samples_per_run = static_cast<int>(r.integer(*t, "samples_per_run", p, c.samples_per_run, 2, 10'000'000));
    c.warmup_samples = static_cast<int>(r.integer(*t, "warmup_samples", p, c.warmup_samples, 0, 10'000'000));
  }
  if (const toml::table* t = r.table(doc, "sensor_errors", "")) {
    const std::string p = "sensor_errors.";
    r.only_keys(*t, {"scale_rms", "misalignment_rms_deg", "bias_rms"}, p);
    c.sensor_errors.scale_rms = r.number(*t, "scale_rms", p, 0.0);
    c.sensor_errors.misalignment_rms_rad = r.number(*t, "misalignment_rms_deg", p, 0.0) * kDegToRad;
    c.sensor_errors.bias_rms_mps2 = r.number(*t, "bias_rms", p, 0.0);
  }
  if (const toml::table* t = r.table(doc, "fault", "")) {
    const std::string p = "fault.";
    r.only_keys(*t, {"sensor", "step_sigma", "onset_s"}, p);
    const toml::node* s = t->get("sensor");
    if (s == nullptr) r.fail(t, p + "sensor", "missing; name the sensor (\"S2\" or 2)");
    estimators::StudyFault f;
    f.sensor = r.sensor(*s, c.block, p + "sensor");
    f.step_sigma = r.number(*t, "step_sigma", p, f.step_sigma);
    f.onset_s = r.number(*t, "onset_s", p, f.onset_s);
    c.fault = f;
  }
  if (const toml::table* t = r.table(doc, "fdi", "")) {
    const std::string p = "fdi.";
    r.only_keys(*t, {"p_fa", "p_isolate", "window", "noise_correlation", "exclude"}, p);
    c.fdi_excludes = r.boolean(*t, "exclude", p, true);
    c.fdi.p_fa = r.positive(*t, "p_fa", p, c.fdi.p_fa);
    c.fdi.p_isolate = r.positive(*t, "p_isolate", p, c.fdi.p_isolate);
    c.fdi.window = static_cast<int>(r.integer(*t, "window", p, c.fdi.window, 2, estimators::kMaxFdiWindow));
    c.fdi.noise_correlation = r.number(*t, "noise_correlation", p, c.fdi.noise_correlation);
  }
  if (const toml::table* t = r.table(doc, "neural_net", "")) {
    const std::string p = "neural_net.";
    r.only_keys(*t, {"layers", "samples", "epochs"}, p);
    if (const toml::array* layers = r.array(*t, "layers", p)) {
      c.net_training.layer_sizes.clear();
      for (std::size_t i = 0; i < layers->size(); ++i) {
        const auto v = (*layers)[i].value_exact<std::int64_t>();
        if (!v || *v < 1 || *v > 64) {
          r.fail(&(*layers)[i], p + "layers[" + std::to_string(i) + "]", "expected a layer size 1 … 64");
        }
        c.net_training.layer_sizes.push_back(static_cast<int>(*v));
      }
    }
    c.net_training.sample_count = static_cast<int>(r.integer(*t, "samples", p, c.net_training.sample_count, 10, 1'000'000));
    c.net_training.max_epochs = static_cast<int>(r.integer(*t, "epochs", p, c.net_training.max_epochs, 1, 10'000));
  }
}

/// [[variant]] tables: estimators run beside the bank.
void read_variants(const Reader& r, const toml::table& doc, estimators::StudyCase& c) {
  const toml::array* vs = r.array(doc, "variant", "");
  if (vs == nullptr) return;
  for (std::size_t i = 0; i < vs->size(); ++i) {
    const std::string p = "variant[" + std::to_string(i) + "].";
    const toml::table* t = (*vs)[i].as_table();
    if (t == nullptr) r.fail(&(*vs)[i], p, "expected a table [[variant]]");
    const toml::node* kind = t->get("estimator");
    if (kind == nullptr) r.fail(t, p + "estimator", "missing; give \"kalman\" or \"max-likelihood\"");
    const std::string name = r.text(*kind, p + "estimator");
    estimators::EstimatorVariant v;
    if (name == "kalman") {
      r.only_keys(*t, {"estimator", "name", "d", "closure"}, p);
      const toml::node* d = t->get("d");
      if (d == nullptr) r.fail(t, p + "d", "missing; give the filter's D = d·I ((m/s²)² per step)");
      const double value = r.number(*d, p + "d");
      if (!(value > 0.0)) r.fail(d, p + "d", Reader::shortest(value) + " must be > 0 ((m/s²)² per step)");
      v.kind = estimators::VariantKind::kKalman;
      v.kalman_D = value * Mat3::Identity();
      v.kalman_closure = r.boolean(*t, "closure", p, false);
    } else if (name == "max-likelihood") {
      r.only_keys(*t, {"estimator", "name", "r"}, p);
      const toml::node* rn = t->get("r");
      if (rn == nullptr || r.text(*rn, p + "r") != "diagonal") {
        r.fail(rn != nullptr ? rn : t, p + "r",
               "give r = \"diagonal\": the variant weights by R's diagonal only (the bank's "
               "max-likelihood already uses the full R)");
      }
      v.kind = estimators::VariantKind::kDiagonalMl;
    } else {
      r.fail(kind, p + "estimator", "'" + name + "' has no variant; give \"kalman\" or \"max-likelihood\"");
    }
    v.name = r.text(*t, "name", p, estimators::default_variant_name(v));
    c.variants.push_back(std::move(v));
  }
}

estimators::Sweep read_sweep(const Reader& r, const toml::table& doc, const estimators::Block& base_block) {
  estimators::Sweep sw;
  const toml::table* t = r.table(doc, "sweep", "");
  if (t == nullptr) return sw;
  const std::string p = "sweep.";
  r.only_keys(*t, {"parameter", "values", "from", "to", "points", "scale", "blocks", "failed"}, p);
  const toml::node* param = t->get("parameter");
  if (param == nullptr) r.fail(t, p + "parameter", "missing");
  const std::string name = r.text(*param, p + "parameter");
  const auto parameter = estimators::sweep_parameter_from_string(name);
  if (!parameter) {
    r.fail(param, p + "parameter",
           "'" + name + "' is not a sweep parameter; give r-diag-spread, r-norm, correlation, "
           "d-norm, input-frequency, block or failed-sensors");
  }
  sw.parameter = *parameter;
  if (sw.parameter == estimators::SweepParameter::kBlock) {
    const toml::array* bs = r.array(*t, "blocks", p);
    if (bs == nullptr || bs->empty()) r.fail(t, p + "blocks", "missing; give [\"n4-octa\", \"n6-cone\", ...]");
    for (std::size_t i = 0; i < bs->size(); ++i) {
      sw.blocks.push_back(r.block((*bs)[i], p + "blocks[" + std::to_string(i) + "]"));
    }
    return sw;
  }
  if (sw.parameter == estimators::SweepParameter::kFailedSensors) {
    const toml::array* fs = r.array(*t, "failed", p);
    if (fs == nullptr || fs->empty()) r.fail(t, p + "failed", "missing; give [[], [\"S1\"], [\"S1\", \"S3\"], ...]");
    for (std::size_t i = 0; i < fs->size(); ++i) {
      const std::string f = p + "failed[" + std::to_string(i) + "]";
      const toml::array* set = (*fs)[i].as_array();
      if (set == nullptr) r.fail(&(*fs)[i], f, "expected a list of sensors, e.g. [\"S1\", \"S3\"]");
      sw.failed_sets.push_back(r.sensors(*set, base_block, f));
    }
    return sw;
  }
  if (sw.parameter == estimators::SweepParameter::kNone) return sw;
  if (const toml::array* vs = r.array(*t, "values", p)) {
    sw.values = r.numbers(*vs, p + "values");
    if (sw.values.empty()) r.fail(t->get("values"), p + "values", "is empty");
    return sw;
  }
  if (t->get("from") == nullptr || t->get("to") == nullptr) {
    r.fail(t, p + "values", "missing; give values = [...] or from, to, points (and scale = \"log\")");
  }
  const double from = r.number(*t, "from", p, 0.0);
  const double to = r.number(*t, "to", p, 0.0);
  const auto points = static_cast<int>(r.integer(*t, "points", p, 5, 2, 1000));
  const std::string scale = r.text(*t, "scale", p, "linear");
  if (scale != "linear" && scale != "log") r.fail(t->get("scale"), p + "scale", "give \"linear\" or \"log\"");
  if (scale == "log" && !(from > 0.0 && to > 0.0)) r.fail(t->get("from"), p + "from", "a log sweep needs from and to > 0");
  for (int k = 0; k < points; ++k) {
    const double a = static_cast<double>(k) / (points - 1);
    const double v = scale == "log" ? from * std::pow(to / from, a) : from + a * (to - from);
    // Twelve significant digits: 1e-7, not 9.999999999999998e-08, in labels and tables.
    char text[32];
    std::snprintf(text, sizeof text, "%.12g", v);
    sw.values.push_back(std::strtod(text, nullptr));
  }
  return sw;
}

}  // namespace

estimators::StudyDefinition parse_study_toml(std::string_view text, const std::string& source_name,
                                 const std::filesystem::path& base_dir, const std::string& default_name) {
  toml::table doc;
  try {
    doc = toml::parse(text, source_name);
  } catch (const toml::parse_error& e) {
    throw StudyFileError(source_name + ":" + std::to_string(e.source().begin.line) + ": " +
                         std::string(e.description()) + " (the file is not valid TOML)");
  }
  const Reader r(source_name, base_dir);
  r.only_keys(doc, {"name", "title", "description", "runs", "seed", "claims", "block", "failed",
                    "simulation", "noise", "process_noise", "kalman", "input", "sensor_errors",
                    "fault", "fdi", "neural_net", "sweep", "variant"},
              "");
  const toml::node* block_node = doc.get("block");
  if (block_node == nullptr) r.fail(nullptr, "block", "missing; give block = \"n4-octa\" (a preset or a block file)");
  estimators::StudyDefinition s{.name = r.text(doc, "name", "", default_name),
                    .title = r.text(doc, "title", "", ""),
                    .description = r.text(doc, "description", "", ""),
                    .base = estimators::StudyCase(r.block(*block_node, "block")),
                    .sweep = {},
                    .runs = 20,
                    .seed = 1,
                    .claims = {}};
  if (s.name.empty()) r.fail(doc.get("name"), "name", "empty; give the study a short id, or leave it out to name the study after its file");
  s.runs = static_cast<int>(r.integer(doc, "runs", "", s.runs, 1, 1'000'000));
  s.seed = static_cast<std::uint64_t>(r.integer(doc, "seed", "", 1, 0, INT64_MAX));
  if (const toml::array* cl = r.array(doc, "claims", "")) {
    for (std::size_t i = 0; i < cl->size(); ++i) {
      const std::string field = "claims[" + std::to_string(i) + "]";
      std::string id = r.text((*cl)[i], field);
      const std::vector<estimators::ClaimInfo> known = estimators::known_claims();
      if (std::none_of(known.begin(), known.end(), [&](const estimators::ClaimInfo& c) { return c.id == id; })) {
        std::string list;
        for (const estimators::ClaimInfo& c : known) list += "\n  " + std::string(c.id);
        r.fail(&(*cl)[i], field, "'" + id + "' is not a claim the report knows; give one of:" + list);
      }
      s.claims.push_back(std::move(id));
    }
  }
  if (const toml::array* f = r.array(doc, "failed", "")) {
    s.base.failed_sensors = r.sensors(*f, s.base.block, "failed");
  }
  read_noise(r, doc, s.base);
  read_input(r, doc, s.base);
  read_rest(r, doc, s.base);
  read_variants(r, doc, s.base);
  s.sweep = read_sweep(r, doc, s.base.block);
  try {
    validate(s);
  } catch (const std::invalid_argument& e) {
    throw StudyFileError(source_name + ": " + e.what());
  }
  return s;
}

estimators::StudyDefinition load_study_file(const std::filesystem::path& path) {
  return parse_study_toml(
      read_config_file<StudyFileError>(path, "study",
                                       "give a built-in study name (redlab study --list) or a TOML file"),
      path.string(), path.parent_path(), path.stem().string());
}

std::span<const BuiltinStudy> builtin_studies() {
  static const std::vector<BuiltinStudy> studies = [] {
    std::vector<BuiltinStudy> out;
    for (const auto& [name, text] : builtin_study_texts()) {
      const toml::table doc = toml::parse(text, std::string(name));
      out.push_back({name, doc["title"].value<std::string>().value_or(""), text});
    }
    return out;
  }();
  return studies;
}

estimators::StudyDefinition resolve_study(std::string_view name_or_path) {
  for (const BuiltinStudy& b : builtin_studies()) {
    if (b.name == name_or_path) {
      return parse_study_toml(b.toml, "built-in study " + std::string(b.name), ".", std::string(b.name));
    }
  }
  const std::filesystem::path path{std::string(name_or_path)};
  if (path.extension() == ".toml" || std::filesystem::exists(path)) return load_study_file(path);
  std::string message = "'" + std::string(name_or_path) +
                        "' is neither a built-in study nor a study file; the built-in studies are:";
  for (const BuiltinStudy& b : builtin_studies()) message += "\n  " + std::string(b.name);
  message += "\nor give the path of a TOML study file (see rig/docs/study-file.md)";
  throw StudyFileError(message);
}

estimators::ParallelFor thread_parallel_for(int threads) {
  if (threads < 1) {
    throw std::invalid_argument("threads = " + std::to_string(threads) + "; needs ≥ 1");
  }
  return [threads](int count, const std::function<void(int)>& task) {
    if (threads == 1 || count <= 1) {
      estimators::serial_for(count, task);
      return;
    }
    std::atomic<int> next{0};
    auto work = [&] {
      for (int i = next.fetch_add(1); i < count; i = next.fetch_add(1)) task(i);
    };
    std::vector<std::thread> pool;
    const int extra = std::min(threads, count) - 1;
    pool.reserve(static_cast<std::size_t>(extra));
    for (int k = 0; k < extra; ++k) pool.emplace_back(work);
    work();
    for (std::thread& t : pool) t.join();
  };
}

}  // namespace redlab::rig
