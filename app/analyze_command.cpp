// `redlab analyze`: argument handling and printing for the configuration analysis. The analysis
// itself is redlab::estimators::analysis (estimators/); the output formats are specified in app/docs/analyze.md.
#include <cmath>
#include <cstdio>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include <fmt/format.h>
#include <nlohmann/json.hpp>

#include "command_errors.hpp"
#include "commands.hpp"
#include "redlab/estimators/analysis.hpp"
#include "redlab/estimators/block.hpp"
#include "redlab/estimators/number_text.hpp"
#include "redlab/rig/block_file.hpp"

namespace redlab::app {
namespace {

namespace an = redlab::estimators::analysis;
// Keys keep the order in which they are written, which is the order of app/docs/analyze.md.
using json = nlohmann::ordered_json;

struct AnalyzeArgs {
  std::string block;
  int max_failures{2};
  bool json{false};
  bool matrix{false};
  std::string sweep;
  int failed{0};
  double step_deg{1.0};
  bool reliability{false};
  double lambda_per_h{0.0};
  double hours{0.0};
  double p_fa{1e-3};
  double p_md{1e-2};
  int grid_points{an::kDefaultReliabilityGridPoints};
};

/// The options as registered, to ask which ones were given.
struct AnalyzeOptions {
  CLI::Option* max_failures{nullptr};
  CLI::Option* sweep{nullptr};
  CLI::Option* failed{nullptr};
  CLI::Option* step{nullptr};
  CLI::Option* lambda{nullptr};
  CLI::Option* hours{nullptr};
  CLI::Option* grid{nullptr};
  CLI::Option* pfa{nullptr};
  CLI::Option* pmd{nullptr};
};

bool given(const CLI::Option* o) { return o->count() > 0; }

using estimators::number_text;

// ---------------------------------------------------------------- argument checks

void require_only_with(const CLI::Option* o, bool allowed, const char* mode) {
  if (given(o) && !allowed) {
    throw UsageError(fmt::format("{} is only used with {}", o->get_name(), mode));
  }
}

void check_probability(const char* option, double p) {
  if (!(p > 0.0 && p < 1.0)) {
    throw UsageError(fmt::format("{} {} is out of range: a probability strictly between 0 and 1 is needed",
                                 option, number_text(p)));
  }
}

void check_step(double step_deg) {
  if (!(step_deg >= an::kMinSweepStep_deg && step_deg <= an::kMaxSweepStep_deg)) {
    throw UsageError(fmt::format("--step {} is out of range {}..{} (deg)", number_text(step_deg),
                                 number_text(an::kMinSweepStep_deg), number_text(an::kMaxSweepStep_deg)));
  }
}

std::string block_head(const std::string& spec) { return spec.substr(0, spec.find(':')); }

// ---------------------------------------------------------------- JSON

json optional_number(const std::optional<double>& v) { return v ? json(*v) : json(nullptr); }

json vec_json(const Vec3& v) { return json::array({v.x(), v.y(), v.z()}); }

json range_json(const std::optional<an::Range>& r) {
  return r ? json{{"min", r->min}, {"max", r->max}} : json(nullptr);
}

json block_json(const estimators::Block& block, const char* mode) {
  json sensors = json::array();
  for (int s = 0; s < block.sensor_count(); ++s) {
    const estimators::Sensor& sensor = block.sensor(s);
    json channels = json::array();
    json axes = json::array();
    for (int c : sensor.channels) {
      channels.push_back(c + 1);
      axes.push_back(vec_json(block.axis_inB(c)));
    }
    sensors.push_back({{"sensor", s + 1},
                       {"name", sensor.name},
                       {"kind", sensor.kind == estimators::SensorKind::kDualAxis ? "dual-axis" : "single-axis"},
                       {"channels", channels},
                       {"axes", axes}});
  }
  return {{"mode", mode},
          {"block", block.name()},
          {"channels", block.channel_count()},
          {"sensors", sensors},
          {"unit", "D"}};
}

json failed_json(const std::vector<int>& failed) {
  json a = json::array();
  for (int s : failed) {
    a.push_back(s + 1);
  }
  return a;
}

json failures_json(const estimators::Block& block, const an::FailureAnalysis& fa) {
  json out = block_json(block, "failures");
  out["max_failures"] = fa.options.max_failures;
  out["p_fa"] = fa.options.p_fa;
  out["p_md"] = fa.options.p_md;
  json cases = json::array();
  for (const an::FailureCase& fc : fa.cases) {
    const auto& cov = fc.accuracy.covariance;
    cases.push_back({{"failed", failed_json(fc.failed_sensors)},
                     {"working_channels", fc.accuracy.working_channels},
                     {"rank", fc.accuracy.rank},
                     {"observable", fc.accuracy.observable},
                     {"variance", cov ? vec_json(cov->variance_D) : json(nullptr)},
                     {"trace", cov ? json(cov->trace_D) : json(nullptr)},
                     {"max_eigenvalue", cov ? json(cov->max_eigenvalue_D) : json(nullptr)},
                     {"parity_dim", fc.accuracy.observable ? json(fc.parity_dim) : json(nullptr)},
                     {"detectable", fc.detectable},
                     {"isolable", fc.isolable},
                     {"mdb_sigma", optional_number(fc.worst_mdb_inSigma)}});
  }
  out["cases"] = cases;
  json summary = json::array();
  for (const an::FailureSummary& s : fa.summary) {
    summary.push_back({{"failures", s.failures},
                       {"cases", s.cases},
                       {"observable_cases", s.observable_cases},
                       {"detectable_cases", s.detectable_cases},
                       {"isolable_cases", s.isolable_cases},
                       {"component_variance", range_json(s.component_variance_D)},
                       {"x_variance", range_json(s.x_variance_D)},
                       {"y_variance", range_json(s.y_variance_D)},
                       {"z_variance", range_json(s.z_variance_D)},
                       {"trace", range_json(s.trace_D)},
                       {"max_eigenvalue", range_json(s.max_eigenvalue_D)}});
  }
  out["summary"] = summary;
  return out;
}

json rotation_json(const estimators::Block& block, const an::RotationSweep& sw) {
  json out = block_json(block, "rotation");
  out["failed"] = sw.failed_sensor + 1;
  out["step_deg"] = sw.step_deg;
  json points = json::array();
  for (const an::RotationPoint& p : sw.points) {
    points.push_back({{"angle_deg", p.angle_deg},
                      {"variance", p.variance_D ? vec_json(*p.variance_D) : json(nullptr)},
                      {"I", optional_number(p.I_D2)},
                      {"sum_I", optional_number(p.sum_I_D2)}});
  }
  out["points"] = points;
  out["optimum_deg"] = optional_number(sw.optimum_deg);
  out["minimum_I"] = optional_number(sw.minimum_I_D2);
  out["sum_I"] = range_json(sw.sum_I_D2);
  return out;
}

json alpha_json(const estimators::Block& block, const an::AlphaSweep& sw) {
  json out = block_json(block, "alpha");
  out["step_deg"] = sw.step_deg;
  json points = json::array();
  for (const an::AlphaPoint& p : sw.points) {
    points.push_back({{"angle_deg", p.alpha_deg},
                      {"trace", optional_number(p.trace_D)},
                      {"worst_single_failure_trace", optional_number(p.worst_single_failure_trace_D)}});
  }
  out["points"] = points;
  out["optimum_deg"] = optional_number(sw.optimum_deg);
  out["minimum_trace"] = optional_number(sw.minimum_trace_D);
  return out;
}

json reliability_point_json(const an::ReliabilityPoint& p) {
  return {{"t_hours", p.t_h}, {"p_works", p.p_works}, {"p_detect", p.p_detect}, {"p_isolate", p.p_isolate}};
}

json reliability_json(const estimators::Block& block, const an::Reliability& r) {
  json out = block_json(block, "reliability");
  out["lambda_per_hour"] = r.lambda_per_h;
  out["hours"] = r.hours;
  json counts = json::array();
  for (const an::FailureCounts& c : r.counts) {
    counts.push_back({{"failures", c.failures},
                      {"subsets", c.subsets},
                      {"working", c.working},
                      {"detectable", c.detectable},
                      {"isolable", c.isolable}});
  }
  out["counts"] = counts;
  json grid = json::array();
  for (const an::ReliabilityPoint& p : r.grid) {
    grid.push_back(reliability_point_json(p));
  }
  out["grid"] = grid;
  out["at_end"] = reliability_point_json(r.at_end);
  return out;
}

void print_json(const json& j) { fmt::print("{}\n", j.dump(2)); }

// ---------------------------------------------------------------- human-readable tables

std::string failed_text(const std::vector<int>& failed) {
  if (failed.empty()) {
    return "none";
  }
  std::string s;
  for (int f : failed) {
    s += (s.empty() ? "" : ",") + std::to_string(f + 1);
  }
  return s;
}

std::string fixed4(double v) { return fmt::format("{:.4f}", v); }

std::string range_text(const std::optional<an::Range>& r) {
  if (!r) {
    return "-";
  }
  return fmt::format("{:.4f}..{:.4f}", r->min, r->max);
}

void print_header(const estimators::Block& block) {
  int dual = 0;
  for (const estimators::Sensor& s : block.sensors()) {
    dual += s.kind == estimators::SensorKind::kDualAxis ? 1 : 0;
  }
  const std::string kinds = dual == 0                        ? "single-axis"
                            : dual == block.sensor_count() ? "dual-axis"
                                                           : "mixed";
  fmt::print("Block {}: {} channels, {} {} sensors\n", block.name(), block.channel_count(), block.sensor_count(),
             kinds);
  fmt::print("Unit D: noise variance of one channel; LS error covariance (N^T N)^-1 D\n");
}

void print_failures(const estimators::Block& block, const an::FailureAnalysis& fa) {
  print_header(block);
  fmt::print("Parity test: p_fa = {}, p_md = {}; MDB = largest minimum detectable bias over the working "
             "channels, in channel sigma\n\n",
             number_text(fa.options.p_fa), number_text(fa.options.p_md));
  std::size_t failed_width = 6;
  for (const an::FailureCase& fc : fa.cases) {
    failed_width = std::max(failed_width, failed_text(fc.failed_sensors).size());
  }
  const std::string head = fmt::format("{:<{}}  {:>4}  {:>7}  {:>7}  {:>7}  {:>7}  {:>7}  {:>6}  {:>7}  {:>7}",
                                       "failed", failed_width, "rank", "var_x", "var_y", "var_z", "trace",
                                       "max_eig", "detect", "isolate", "MDB");
  fmt::print("{}\n{}\n", head, std::string(head.size(), '-'));
  for (const an::FailureCase& fc : fa.cases) {
    const std::string failed = failed_text(fc.failed_sensors);
    if (!fc.accuracy.covariance) {
      fmt::print("{:<{}}  {:>4}  not observable\n", failed, failed_width, fc.accuracy.rank);
      continue;
    }
    const an::Covariance& c = *fc.accuracy.covariance;
    fmt::print("{:<{}}  {:>4}  {:>7}  {:>7}  {:>7}  {:>7}  {:>7}  {:>6}  {:>7}  {:>7}\n", failed, failed_width,
               fc.accuracy.rank, fixed4(c.variance_D.x()), fixed4(c.variance_D.y()),
               fixed4(c.variance_D.z()), fixed4(c.trace_D), fixed4(c.max_eigenvalue_D),
               fc.detectable ? "yes" : "no", fc.isolable ? "yes" : "no",
               fc.worst_mdb_inSigma ? fmt::format("{:.2f}", *fc.worst_mdb_inSigma) : std::string("-"));
  }
  fmt::print("\nSummary by number of failed sensors (ranges over the observable cases, units of D)\n");
  const std::string shead =
      fmt::format("{:>6}  {:>5}  {:>10}  {:>14}  {:>14}  {:>14}  {:>14}  {:>14}  {:>6}  {:>7}", "failed", "cases",
                  "observable", "component", "var_x", "var_y", "var_z", "trace", "detect", "isolate");
  fmt::print("{}\n{}\n", shead, std::string(shead.size(), '-'));
  for (const an::FailureSummary& s : fa.summary) {
    fmt::print("{:>6}  {:>5}  {:>10}  {:>14}  {:>14}  {:>14}  {:>14}  {:>14}  {:>6}  {:>7}\n", s.failures, s.cases,
               s.observable_cases, range_text(s.component_variance_D), range_text(s.x_variance_D),
               range_text(s.y_variance_D), range_text(s.z_variance_D), range_text(s.trace_D),
               s.detectable_cases, s.isolable_cases);
  }
}

void print_rotation(const estimators::Block& block, const an::RotationSweep& sw) {
  print_header(block);
  fmt::print("Rotation about z with sensor {} failed, step {} deg\n", sw.failed_sensor + 1, number_text(sw.step_deg));
  fmt::print("I = sum over x,y,z of (mean variance - component variance)^2, in D^2; "
             "sum_I = I summed over every single failed sensor\n\n");
  const std::string head = fmt::format("{:>9}  {:>7}  {:>7}  {:>7}  {:>10}  {:>10}", "angle_deg", "var_x", "var_y",
                                       "var_z", "I", "sum_I");
  fmt::print("{}\n{}\n", head, std::string(head.size(), '-'));
  for (const an::RotationPoint& p : sw.points) {
    if (!p.variance_D) {
      fmt::print("{:>9}  not observable\n", number_text(p.angle_deg));
      continue;
    }
    fmt::print("{:>9}  {:>7}  {:>7}  {:>7}  {:>10.6f}  {:>10}\n", number_text(p.angle_deg), fixed4(p.variance_D->x()),
               fixed4(p.variance_D->y()), fixed4(p.variance_D->z()), *p.I_D2,
               p.sum_I_D2 ? fmt::format("{:.6f}", *p.sum_I_D2) : std::string("-"));
  }
  fmt::print("\n");
  if (sw.optimum_deg) {
    fmt::print("optimum: {} deg (first minimum of I, I = {:.6f} D^2)\n", number_text(*sw.optimum_deg), *sw.minimum_I_D2);
  } else {
    fmt::print("optimum: none (sensor {} failed leaves the block not observable)\n", sw.failed_sensor + 1);
  }
  if (sw.sum_I_D2) {
    fmt::print("sum_I over the sweep: min {:.6f}, max {:.6f} D^2 (spread {:.3g} D^2)\n", sw.sum_I_D2->min,
               sw.sum_I_D2->max, sw.sum_I_D2->max - sw.sum_I_D2->min);
  } else {
    fmt::print("sum_I: undefined (some single failure leaves the block not observable)\n");
  }
}

void print_alpha(const estimators::Block& block, const an::AlphaSweep& sw) {
  print_header(block);
  fmt::print("Sweep of the turn angle alpha of every sensor about its face normal, 0..{} deg, step {} deg\n",
             number_text(an::kAlphaSweepEnd_deg), number_text(sw.step_deg));
  fmt::print("trace = vector variance with all sensors working; worst_1 = largest trace over single failures (D)"
             "\n\n");
  const std::string head = fmt::format("{:>9}  {:>8}  {:>8}", "alpha_deg", "trace", "worst_1");
  fmt::print("{}\n{}\n", head, std::string(head.size(), '-'));
  for (const an::AlphaPoint& p : sw.points) {
    fmt::print("{:>9}  {:>8}  {:>8}\n", number_text(p.alpha_deg), p.trace_D ? fixed4(*p.trace_D) : "-",
               p.worst_single_failure_trace_D ? fixed4(*p.worst_single_failure_trace_D) : "-");
  }
  fmt::print("\n");
  if (sw.optimum_deg) {
    fmt::print("optimum: alpha = {} deg (trace = {:.4f} D)\n", number_text(*sw.optimum_deg), *sw.minimum_trace_D);
  } else {
    fmt::print("optimum: none (no alpha is observable)\n");
  }
}

void print_reliability(const estimators::Block& block, const an::Reliability& r) {
  print_header(block);
  fmt::print("Every sensor fails independently at {} per hour; works = remaining channels have rank 3\n\n",
             number_text(r.lambda_per_h));
  const std::string chead = fmt::format("{:>6}  {:>8}  {:>8}  {:>10}  {:>8}", "failed", "subsets", "working",
                                        "detectable", "isolable");
  fmt::print("{}\n{}\n", chead, std::string(chead.size(), '-'));
  for (const an::FailureCounts& c : r.counts) {
    fmt::print("{:>6}  {:>8}  {:>8}  {:>10}  {:>8}\n", c.failures, c.subsets, c.working, c.detectable, c.isolable);
  }
  fmt::print("\n");
  const std::string head = fmt::format("{:>10}  {:>10}  {:>10}  {:>10}", "t_hours", "P_works", "P_detect",
                                       "P_isolate");
  fmt::print("{}\n{}\n", head, std::string(head.size(), '-'));
  for (const an::ReliabilityPoint& p : r.grid) {
    fmt::print("{:>10}  {:>10.6f}  {:>10.6f}  {:>10.6f}\n", number_text(p.t_h), p.p_works, p.p_detect, p.p_isolate);
  }
  fmt::print("\nat T = {} h: P_works = {:.6f}, P_detect = {:.6f}, P_isolate = {:.6f}\n", number_text(r.at_end.t_h),
             r.at_end.p_works, r.at_end.p_detect, r.at_end.p_isolate);
}

// ---------------------------------------------------------------- modes

/// N, one row per channel (its axis in block axes), then NᵀN: what the lab's questions ask about.
void print_matrix(const estimators::Block& block) {
  std::printf("block %s: %d channels on %d sensors\n", block.name().c_str(), block.channel_count(),
              block.sensor_count());
  std::printf("N (row i: the axis n_i of channel i in block axes)\n");
  std::printf("  %-3s %-7s %10s %10s %10s\n", "i", "channel", "x", "y", "z");
  // Rounding noise below the printed digits shows as 0, not as -0.000000.
  const auto shown = [](double x) { return std::abs(x) < 5e-7 ? 0.0 : x; };
  Mat3 NtN = Mat3::Zero();
  for (int c = 0; c < block.channel_count(); ++c) {
    const Vec3& n = block.axis_inB(c);
    NtN += n * n.transpose();
    std::printf("  %-3d %-7s %+10.6f %+10.6f %+10.6f\n", c + 1, block.channel_label(c).c_str(), shown(n.x()), shown(n.y()),
                shown(n.z()));
  }
  std::printf("NᵀN (trace %.6f = the channel count)\n", NtN.trace());
  for (int r = 0; r < 3; ++r) {
    std::printf("  %+10.6f %+10.6f %+10.6f\n", shown(NtN(r, 0)), shown(NtN(r, 1)), shown(NtN(r, 2)));
  }
  std::fflush(stdout);
}

void run(const AnalyzeArgs& a, const AnalyzeOptions& o) {
  const bool rotation = a.sweep == "rotation";
  const bool alpha = a.sweep == "alpha";
  if (given(o.sweep) && !rotation && !alpha) {
    throw UsageError(fmt::format("--sweep {} is not known: use --sweep rotation or --sweep alpha", a.sweep));
  }
  if (given(o.sweep) && a.reliability) {
    throw UsageError("--sweep and --reliability are separate analyses: give one of them");
  }
  const bool table = !given(o.sweep) && !a.reliability;
  require_only_with(o.failed, rotation, "--sweep rotation");
  require_only_with(o.step, rotation || alpha, "--sweep rotation or --sweep alpha");
  require_only_with(o.max_failures, table, "the failure table (no --sweep, no --reliability)");
  require_only_with(o.lambda, a.reliability, "--reliability");
  require_only_with(o.hours, a.reliability, "--reliability");
  require_only_with(o.grid, a.reliability, "--reliability");
  require_only_with(o.pfa, table || a.reliability, "the failure table or --reliability");
  require_only_with(o.pmd, table || a.reliability, "the failure table or --reliability");
  check_probability("--pfa", a.p_fa);
  check_probability("--pmd", a.p_md);
  if (given(o.step)) {
    check_step(a.step_deg);
  }
  if (alpha && block_head(a.block) != "n4-octa") {
    throw UsageError(fmt::format("--sweep alpha turns the sensors of the half-octahedron preset; it needs BLOCK "
                                 "n4-octa, not '{}'",
                                 a.block));
  }

  const estimators::Block block = rig::resolve_block(a.block);  // a bad spec or file: usage (2)
  if (a.matrix) {
    if (a.json || given(o.sweep) || a.reliability) {
      throw UsageError("--matrix prints the block's matrices alone; give it without --json, --sweep or --reliability");
    }
    print_matrix(block);
    return;
  }
  an::AnalysisOptions options;
  options.p_fa = a.p_fa;
  options.p_md = a.p_md;

  if (rotation) {
    if (!given(o.failed)) {
      throw UsageError("--sweep rotation needs --failed J, the sensor (1-based) that has failed");
    }
    if (a.failed < 1 || a.failed > block.sensor_count()) {
      throw UsageError(fmt::format("--failed {} is out of range: block '{}' has sensors 1..{}", a.failed,
                                   block.name(), block.sensor_count()));
    }
    const an::RotationSweep sw = an::sweep_rotation(block, a.failed - 1, a.step_deg);
    a.json ? print_json(rotation_json(block, sw)) : print_rotation(block, sw);
    return;
  }
  if (alpha) {
    const an::AlphaSweep sw = an::sweep_octa_alpha(a.step_deg);
    a.json ? print_json(alpha_json(block, sw)) : print_alpha(block, sw);
    return;
  }
  if (a.reliability) {
    if (!given(o.lambda) || !given(o.hours)) {
      throw UsageError("--reliability needs --lambda PER_HOUR and --hours T");
    }
    if (!(std::isfinite(a.lambda_per_h) && a.lambda_per_h >= 0.0)) {
      throw UsageError(fmt::format("--lambda {} is out of range: a failure rate per hour >= 0 is needed",
                                   number_text(a.lambda_per_h)));
    }
    if (!(std::isfinite(a.hours) && a.hours > 0.0)) {
      throw UsageError(fmt::format("--hours {} is out of range: a duration > 0 is needed", number_text(a.hours)));
    }
    if (a.grid_points < 2) {
      throw UsageError(fmt::format("--grid {} is out of range: at least 2 points are needed", a.grid_points));
    }
    const an::Reliability r = an::reliability(block, a.lambda_per_h, a.hours, a.grid_points, options);
    a.json ? print_json(reliability_json(block, r)) : print_reliability(block, r);
    return;
  }
  if (a.max_failures < 0 || a.max_failures > block.sensor_count()) {
    throw UsageError(fmt::format("--max-failures {} is out of range: block '{}' has {} sensors, so 0..{}",
                                 a.max_failures, block.name(), block.sensor_count(), block.sensor_count()));
  }
  options.max_failures = a.max_failures;
  const an::FailureAnalysis fa = an::analyze_failures(block, options);
  a.json ? print_json(failures_json(block, fa)) : print_failures(block, fa);
}

}  // namespace

void add_analyze_command(CLI::App& app) {
  auto args = std::make_shared<AnalyzeArgs>();
  auto opts = std::make_shared<AnalyzeOptions>();
  CLI::App* sub = app.add_subcommand(
      "analyze", "Configuration analysis of a block: failure sets, rotation and alpha sweeps, reliability");
  {
    std::string presets = "Block presets (BLOCK may also be a block TOML file, rig/docs/block-file.md):\n";
    for (const std::string& form : estimators::preset_forms()) presets += "  " + form + "\n";
    sub->footer(presets);
  }
  sub->add_option("BLOCK", args->block, "preset spec (e.g. n6-cone, cone:5, n4-octa:30) or block TOML file")
      ->required();
  opts->max_failures =
      sub->add_option("--max-failures", args->max_failures, "analyse every set of 0..K failed sensors (default 2)");
  sub->add_flag("--json", args->json, "print JSON (schema in app/docs/analyze.md) instead of tables");
  sub->add_flag("--matrix", args->matrix, "print the block's N (one row per channel axis) and NᵀN, and exit");
  opts->sweep = sub->add_option("--sweep", args->sweep, "rotation (turn the block about z) or alpha (n4-octa only)");
  opts->failed = sub->add_option("--failed", args->failed, "sensor J (1-based) failed during --sweep rotation");
  opts->step = sub->add_option("--step", args->step_deg, "sweep step in degrees (default 1)");
  sub->add_flag("--reliability", args->reliability, "probability that the block still works after --hours");
  opts->lambda = sub->add_option("--lambda", args->lambda_per_h, "failure rate of every sensor (per hour)");
  opts->hours = sub->add_option("--hours", args->hours, "mission time T (h)");
  opts->grid = sub->add_option("--grid", args->grid_points, "number of time points 0..T (default 11)");
  opts->pfa = sub->add_option("--pfa", args->p_fa, "false-alarm probability of the parity test (default 1e-3)");
  opts->pmd = sub->add_option("--pmd", args->p_md, "missed-detection probability for the MDB (default 1e-2)");
  sub->callback([args, opts] {
    run_subcommand("analyze", [&] {
      run(*args, *opts);
      return kExitOk;
    });
  });
}

}  // namespace redlab::app
