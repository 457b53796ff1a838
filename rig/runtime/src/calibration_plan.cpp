#include "redlab/rig/calibration_plan.hpp"

#include <algorithm>
#include <array>
#include <charconv>
#include <cmath>
#include <filesystem>
#include <utility>

#include <fmt/format.h>

#include "redlab/estimators/number_text.hpp"
#include "redlab/rig/table_kinematics.hpp"

namespace redlab::rig {

namespace {

/// Two candidate specific forces closer than this are one attitude (m/s²): the grid's roll ±90°
/// rows give the same force at every pitch.
constexpr double kSameForce_mps2 = 1e-6;

/// Wraps an angle into (−π, π].
double wrap(double a) {
  a = std::remainder(a, 2.0 * kPi);
  return a <= -kPi ? a + 2.0 * kPi : a;
}

bool within(const TableAngles& a, const TableLimits& l) { return l.roll.contains(a.roll_rad) && l.pitch.contains(a.pitch_rad); }

/// Nearest attitude next, starting from level: a short tour for plans whose order is free.
std::vector<std::size_t> short_tour(const std::vector<PlanPosition>& p) {
  std::vector<std::size_t> order;
  std::vector<bool> used(p.size(), false);
  TableAngles at{};
  for (std::size_t k = 0; k < p.size(); ++k) {
    std::size_t best = p.size();
    for (std::size_t i = 0; i < p.size(); ++i) {
      if (!used[i] && (best == p.size() || travel_rad(at, p[i].angles) < travel_rad(at, p[best].angles) - 1e-12)) best = i;
    }
    used[best] = true;
    order.push_back(best);
    at = p[best].angles;
  }
  return order;
}

CalibrationPlan in_order(CalibrationPlan plan, const std::vector<std::size_t>& order) {
  CalibrationPlan out;
  out.spec = std::move(plan.spec);
  out.name = std::move(plan.name);
  for (const std::size_t i : order) {
    out.positions.push_back(std::move(plan.positions[i]));
    out.f_inB.push_back(plan.f_inB[i]);
  }
  return out;
}

std::string plan_degrees_text(double rad) { return estimators::number_text(std::round(rad * kRadToDeg * 1e3) / 1e3); }

CalibrationPlan tumble(int n, std::string_view spec, const PlanRig& rig) {
  CalibrationPlan plan;
  plan.spec = std::string(spec);
  plan.name = std::string(spec);
  for (const Vec3& f : estimators::tumble_plan_f_inB(n)) {
    PlanPosition p;
    p.name = up_label(f);
    p.angles = table_angles_for_up_inB(f, rig.R_BtoT, rig.limits);
    p.dwell_s = rig.seconds;
    plan.positions.push_back(std::move(p));
    // The force the table will actually give at the attitude (equal to f up to rounding).
    plan.f_inB.push_back(static_specific_force_inB(plan.positions.back().angles, rig.R_BtoT));
  }
  const std::vector<std::size_t> order = short_tour(plan.positions);
  return in_order(std::move(plan), order);
}

CalibrationPlan optimal(int n, std::string_view spec, const PlanRig& rig) {
  std::vector<PlanPosition> candidates;
  std::vector<Vec3> forces;
  const int steps_roll = static_cast<int>(std::lround(kPi / 2.0 / kOptimalGridStep_rad));
  const int steps_pitch = static_cast<int>(std::lround(kPi / kOptimalGridStep_rad));
  for (int r = -steps_roll; r <= steps_roll; ++r) {
    for (int q = -steps_pitch + 1; q <= steps_pitch; ++q) {
      const TableAngles a{r * kOptimalGridStep_rad, q * kOptimalGridStep_rad};
      if (!within(a, rig.limits)) continue;
      const Vec3 f = static_specific_force_inB(a, rig.R_BtoT);
      const bool seen = std::any_of(forces.begin(), forces.end(),
                                    [&](const Vec3& g) { return (g - f).norm() < kSameForce_mps2; });
      if (seen) continue;
      PlanPosition p;
      p.angles = a;
      p.dwell_s = rig.seconds;
      candidates.push_back(std::move(p));
      forces.push_back(f);
    }
  }
  if (static_cast<int>(candidates.size()) < n) {
    throw PlanSpecError(fmt::format("--plan {}: the table's limits leave {} distinct attitudes on the {}° grid; ask "
                                    "for at most {} positions",
                                    spec, candidates.size(), plan_degrees_text(kOptimalGridStep_rad), candidates.size()));
  }
  const estimators::OptimalPlan best = estimators::optimal_plan(rig.block, forces, n, rig.seconds, rig.noise,
                                                                rig.scale_counts_per_mps2, rig.quadratic);
  CalibrationPlan plan;
  plan.spec = std::string(spec);
  plan.name = std::string(spec);
  for (const int i : best.chosen) {
    PlanPosition p = candidates[static_cast<std::size_t>(i)];
    // Named by the block axes it turns up, like the tumble plans; a repeated name gets a number.
    const std::string label = up_label(forces[static_cast<std::size_t>(i)]);
    int same = 0;
    for (const PlanPosition& q : plan.positions) same += q.name.rfind(label, 0) == 0 ? 1 : 0;
    p.name = same == 0 ? label : fmt::format("{} ({})", label, same + 1);
    plan.positions.push_back(std::move(p));
    plan.f_inB.push_back(forces[static_cast<std::size_t>(i)]);
  }
  const std::vector<std::size_t> order = short_tour(plan.positions);
  return in_order(std::move(plan), order);
}

}  // namespace

double travel_rad(const TableAngles& a, const TableAngles& b) noexcept {
  return std::max(std::abs(a.roll_rad - b.roll_rad), std::abs(a.pitch_rad - b.pitch_rad));
}

TableLimits intersect(const TableLimits& a, const TableLimits& b) noexcept {
  TableLimits l;
  l.roll = {std::max(a.roll.min_rad, b.roll.min_rad), std::min(a.roll.max_rad, b.roll.max_rad)};
  l.pitch = {std::max(a.pitch.min_rad, b.pitch.min_rad), std::min(a.pitch.max_rad, b.pitch.max_rad)};
  l.max_speed_rad_s = std::min(a.max_speed_rad_s, b.max_speed_rad_s);
  return l;
}

TableAngles table_angles_for_up_inB(const Vec3& up_inB, const Mat3& R_BtoT, const TableLimits& limits) {
  TableAngles first = table_angles_for_up_inT(R_BtoT * up_inB);
  first.roll_rad += 0.0;  // −0 reads as 0 in commands and tables
  first.pitch_rad += 0.0;
  if (within(first, limits)) return first;
  const TableAngles other{wrap(kPi - first.roll_rad) + 0.0, wrap(first.pitch_rad + kPi) + 0.0};
  return within(other, limits) ? other : first;
}

std::string up_label(const Vec3& up_inB) {
  const Vec3 a = up_inB.cwiseAbs();
  const double largest = a.maxCoeff();
  std::array<int, 3> order{0, 1, 2};
  std::stable_sort(order.begin(), order.end(), [&](int i, int j) { return a(i) > a(j); });
  std::string label;
  for (const int i : order) {
    if (a(i) < 0.25 * largest) continue;
    label += up_inB(i) > 0.0 ? '+' : '-';
    label += "xyz"[i];
  }
  return label + " up";
}

Mat3 base_to_block(const TableAngles& angles, const Mat3& R_BtoT) {
  return R_BtoT.transpose() * R_TtoW(angles).transpose();
}

namespace {

CalibrationPlan resolve_plan(std::string_view spec, const PlanRig& rig) {
  if (!(rig.seconds > 0.0) || !std::isfinite(rig.seconds)) {
    throw PlanSpecError(fmt::format("--seconds {} must be a positive number of seconds",
                                    estimators::number_text(rig.seconds)));
  }
  if (spec == "6" || spec == "12" || spec == "24") return tumble(spec == "6" ? 6 : spec == "12" ? 12 : 24, spec, rig);
  constexpr std::string_view kOptimal = "optimal:";
  if (spec.substr(0, kOptimal.size()) == kOptimal) {
    const std::string_view digits = spec.substr(kOptimal.size());
    int n = 0;
    const auto [end, ec] = std::from_chars(digits.data(), digits.data() + digits.size(), n);
    const int least = rig.quadratic ? 5 : 4;
    if (ec != std::errc{} || end != digits.data() + digits.size() || n < least || n > 100) {
      throw PlanSpecError(fmt::format("--plan {}: give optimal:N with N a whole number of positions, {} … 100 (the "
                                      "model has {} parameters per channel)",
                                      spec, least, least));
    }
    return optimal(n, spec, rig);
  }
  if (spec == "optimal") throw PlanSpecError("--plan optimal: give the number of positions, e.g. optimal:12");
  const std::filesystem::path path{std::string(spec)};
  if (path.extension() != ".toml" && !std::filesystem::exists(path)) {
    throw PlanSpecError(fmt::format("--plan {}: not a plan; give 6, 12 or 24 (tumble plans), optimal:N, or the path "
                                    "of a plan file (rig/docs/plan-file.md)",
                                    spec));
  }
  PlanFile file = load_plan_file(path);
  CalibrationPlan plan;
  plan.spec = std::string(spec);
  plan.name = file.name;
  for (PlanPosition& p : file.positions) {
    if (rig.seconds_given) p.dwell_s = rig.seconds;
    plan.f_inB.push_back(static_specific_force_inB(p.angles, rig.R_BtoT));
    plan.positions.push_back(std::move(p));
  }
  return plan;
}

}  // namespace

CalibrationPlan make_calibration_plan(std::string_view spec, const PlanRig& rig) {
  CalibrationPlan plan = resolve_plan(spec, rig);
  plan.R_WtoB.clear();
  for (const PlanPosition& p : plan.positions) plan.R_WtoB.push_back(base_to_block(p.angles, rig.R_BtoT));
  return plan;
}

}  // namespace redlab::rig
