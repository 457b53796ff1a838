#include "redlab/rig/plan_file.hpp"

#include <algorithm>
#include <cmath>
#include <initializer_list>

#include <toml++/toml.h>

#include "redlab/estimators/number_text.hpp"
#include "redlab/rig/block_file.hpp"

namespace redlab::rig {
namespace {

using estimators::number_text;

/// Where a value came from, for messages: "file:line".
std::string at(const std::string& source, const toml::source_region& region) {
  return source + ":" + std::to_string(std::max<std::uint32_t>(region.begin.line, 1));
}

[[noreturn]] void fail(const std::string& where, const std::string& field, const std::string& what) {
  throw PlanFileError(where + ": " + field + ": " + what);
}

void only_keys(const toml::table& table, std::initializer_list<std::string_view> allowed, const std::string& source,
               const std::string& prefix, const std::string& hint) {
  for (const auto& [key, value] : table) {
    if (std::find(allowed.begin(), allowed.end(), key.str()) == allowed.end()) {
      fail(at(source, value.source()), prefix + std::string(key.str()), "unknown key; " + hint);
    }
  }
}

double number(const toml::node& node, const std::string& source, const std::string& field) {
  if (const auto v = node.value<double>()) {
    if (!std::isfinite(*v)) fail(at(source, node.source()), field, "must be a finite number");
    return *v;
  }
  fail(at(source, node.source()), field, "expected a number");
}

std::string text(const toml::node& node, const std::string& source, const std::string& field) {
  const auto v = node.value_exact<std::string>();
  if (!v) fail(at(source, node.source()), field, "expected a string");
  return *v;
}

/// A dwell (s): > 0 and at most kMaxPlanDwell_s.
double dwell(const toml::node& node, const std::string& source, const std::string& field) {
  const double v = number(node, source, field);
  if (!(v > 0.0) || v > kMaxPlanDwell_s) {
    fail(at(source, node.source()), field,
         number_text(v) + " s is not a dwell; give a time in seconds, above 0 and at most " +
             number_text(kMaxPlanDwell_s));
  }
  return v;
}

/// A speed (°/s in the file, rad/s returned): > 0.
double speed(const toml::node& node, const std::string& source, const std::string& field) {
  const double v = number(node, source, field);
  if (!(v > 0.0)) {
    fail(at(source, node.source()), field, number_text(v) + " °/s is not a speed; give a positive number of degrees per second");
  }
  return v * kDegToRad;
}

/// Degrees rounded to 1e-6° (the table's registers hold 0.001°), as text.
std::string degrees_text(double rad) { return number_text(std::round(rad * kRadToDeg * 1e6) / 1e6); }

/// A TOML basic string: quotes, backslashes and control characters escaped.
std::string quoted(const std::string& s) {
  std::string out = "\"";
  for (const char ch : s) {
    const auto u = static_cast<unsigned char>(ch);
    if (ch == '"' || ch == '\\') {
      out += '\\';
      out += ch;
    } else if (u < 0x20 || u == 0x7F) {
      static constexpr char kHex[] = "0123456789ABCDEF";
      out += "\\u00";
      out += kHex[u >> 4];
      out += kHex[u & 0xF];
    } else {
      out += ch;
    }
  }
  return out + "\"";
}

/// "plan.toml:12: position 3 'tilted'" (or without the place when the position has none).
std::string position_label(const PlanPosition& p, std::size_t index) {
  std::string s = p.where.empty() ? std::string() : p.where + ": ";
  s += "position " + std::to_string(index + 1);
  if (p.name != "position " + std::to_string(index + 1)) s += " '" + p.name + "'";
  return s;
}

}  // namespace

PlanFile parse_plan_toml(std::string_view text_in, const std::string& source_name) {
  toml::table doc;
  try {
    doc = toml::parse(text_in, source_name);
  } catch (const toml::parse_error& e) {
    throw PlanFileError(source_name + ":" + std::to_string(e.source().begin.line) + ":" +
                        std::to_string(e.source().begin.column) + ": not valid TOML: " + std::string(e.description()));
  }
  only_keys(doc, {"name", "description", "dwell_s", "speed_deg_s", "position"}, source_name, "",
            "a plan file has name, description, dwell_s, speed_deg_s and [[position]] tables "
            "(see rig/docs/plan-file.md)");

  PlanFile plan;
  plan.name = std::filesystem::path(source_name).stem().string();
  if (const toml::node* n = doc.get("name")) {
    plan.name = text(*n, source_name, "name");
    if (plan.name.empty()) fail(at(source_name, n->source()), "name", "must not be empty");
  }
  if (const toml::node* d = doc.get("description")) plan.description = text(*d, source_name, "description");
  std::optional<double> default_dwell;
  if (const toml::node* d = doc.get("dwell_s")) default_dwell = dwell(*d, source_name, "dwell_s");
  std::optional<double> default_speed;
  if (const toml::node* s = doc.get("speed_deg_s")) default_speed = speed(*s, source_name, "speed_deg_s");

  const toml::node* list = doc.get("position");
  if (list == nullptr) {
    fail(source_name + ":1", "position",
         "no [[position]] tables; add one per table attitude, with roll_deg, pitch_deg and dwell_s");
  }
  const toml::array* arr = list->as_array();
  if (arr == nullptr || arr->empty()) {
    fail(at(source_name, list->source()), "position",
         "expected [[position]] tables, each with roll_deg, pitch_deg and dwell_s");
  }
  for (std::size_t i = 0; i < arr->size(); ++i) {
    const std::string p = "position[" + std::to_string(i + 1) + "]";
    const toml::table* t = (*arr)[i].as_table();
    if (t == nullptr) fail(at(source_name, (*arr)[i].source()), p, "expected a [[position]] table");
    only_keys(*t, {"name", "roll_deg", "pitch_deg", "dwell_s", "speed_deg_s"}, source_name, p + ".",
              "a position takes name, roll_deg, pitch_deg, dwell_s and speed_deg_s");
    const std::string where = at(source_name, t->source());
    PlanPosition pos;
    pos.where = where;
    pos.name = "position " + std::to_string(i + 1);
    if (const toml::node* n = t->get("name")) {
      pos.name = text(*n, source_name, p + ".name");
      if (pos.name.empty()) fail(at(source_name, n->source()), p + ".name", "must not be empty; leave it out instead");
    }
    const toml::node* roll = t->get("roll_deg");
    const toml::node* pitch = t->get("pitch_deg");
    if (roll == nullptr) fail(where, p + ".roll_deg", "missing; give the roll (outer axis) angle in degrees");
    if (pitch == nullptr) fail(where, p + ".pitch_deg", "missing; give the pitch (inner axis) angle in degrees");
    pos.angles.roll_rad = number(*roll, source_name, p + ".roll_deg") * kDegToRad;
    pos.angles.pitch_rad = number(*pitch, source_name, p + ".pitch_deg") * kDegToRad;
    if (const toml::node* d = t->get("dwell_s")) {
      pos.dwell_s = dwell(*d, source_name, p + ".dwell_s");
    } else if (default_dwell) {
      pos.dwell_s = *default_dwell;
    } else {
      fail(where, p + ".dwell_s", "missing; give the seconds to stay at this position, or a top-level dwell_s for all");
    }
    if (const toml::node* s = t->get("speed_deg_s")) {
      pos.speed_rad_s = speed(*s, source_name, p + ".speed_deg_s");
    } else {
      pos.speed_rad_s = default_speed;
    }
    plan.positions.push_back(std::move(pos));
  }
  return plan;
}

PlanFile load_plan_file(const std::filesystem::path& path) {
  PlanFile plan = parse_plan_toml(
      read_config_file<PlanFileError>(path, "plan",
                                      "give the path of a TOML plan file (see rig/docs/plan-file.md), or a built-in "
                                      "plan: 6, 12, 24 or optimal:N"),
      path.string());
  plan.path = path;
  return plan;
}

std::string plan_toml(const PlanFile& plan) {
  std::string out = "# RedLab plan file (rig/docs/plan-file.md): table attitudes in degrees, dwells in seconds\n";
  out += "name = " + quoted(plan.name) + "\n";
  if (!plan.description.empty()) out += "description = " + quoted(plan.description) + "\n";
  for (const PlanPosition& p : plan.positions) {
    out += "\n[[position]]\nname = " + quoted(p.name) + "\n";
    out += "roll_deg = " + degrees_text(p.angles.roll_rad) + "\n";
    out += "pitch_deg = " + degrees_text(p.angles.pitch_rad) + "\n";
    out += "dwell_s = " + number_text(std::round(p.dwell_s * 1e6) / 1e6) + "\n";
    if (p.speed_rad_s) out += "speed_deg_s = " + degrees_text(*p.speed_rad_s) + "\n";
  }
  return out;
}

std::vector<std::string> plan_limit_problems(const std::vector<PlanPosition>& positions, const TableLimits& limits) {
  std::vector<std::string> problems;
  const auto range = [](const AxisLimits& a) {
    return degrees_text(a.min_rad) + "° … " + degrees_text(a.max_rad) + "°";
  };
  for (std::size_t i = 0; i < positions.size(); ++i) {
    const PlanPosition& p = positions[i];
    if (!limits.roll.contains(p.angles.roll_rad)) {
      problems.push_back(position_label(p, i) + ": roll " + degrees_text(p.angles.roll_rad) +
                         "° is outside the table's roll limits " + range(limits.roll));
    }
    if (!limits.pitch.contains(p.angles.pitch_rad)) {
      problems.push_back(position_label(p, i) + ": pitch " + degrees_text(p.angles.pitch_rad) +
                         "° is outside the table's pitch limits " + range(limits.pitch));
    }
    if (p.speed_rad_s && *p.speed_rad_s > limits.max_speed_rad_s + kLimitSlack_rad) {
      problems.push_back(position_label(p, i) + ": speed " + degrees_text(*p.speed_rad_s) +
                         " °/s is above the table's maximum " + degrees_text(limits.max_speed_rad_s) + " °/s");
    }
  }
  return problems;
}

}  // namespace redlab::rig
