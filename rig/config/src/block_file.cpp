#include "redlab/rig/block_file.hpp"

#include <cmath>
#include <fstream>
#include <set>
#include <sstream>

#include <toml++/toml.h>

namespace redlab::rig {
namespace {

/// Where a value came from, for messages: "file:line".
std::string at(const std::string& source, const toml::source_region& region) {
  return source + ":" + std::to_string(region.begin.line);
}

[[noreturn]] void fail(const std::string& where, const std::string& field, const std::string& what) {
  throw BlockFileError(where + ": " + field + ": " + what);
}

double number(const toml::node& node, const std::string& source, const std::string& field) {
  if (const auto v = node.value<double>()) {
    return *v;
  }
  fail(at(source, node.source()), field, "expected a number");
}

/// An axis is either [x, y, z] or { azimuth_deg = .., elevation_deg = .. } (elevation above the
/// block's xy plane; from_z_deg may be given instead of elevation_deg).
Vec3 read_axis(const toml::node& node, const std::string& source, const std::string& field) {
  const std::string where = at(source, node.source());
  if (const toml::array* arr = node.as_array()) {
    if (arr->size() != 3) {
      fail(where, field, "expected 3 components [x, y, z], got " + std::to_string(arr->size()));
    }
    Vec3 v;
    for (int i = 0; i < 3; ++i) {
      v(i) = number((*arr)[static_cast<std::size_t>(i)], source, field + "[" + std::to_string(i) + "]");
    }
    return v;
  }
  if (const toml::table* t = node.as_table()) {
    for (const auto& [key, value] : *t) {
      if (key != "azimuth_deg" && key != "elevation_deg" && key != "from_z_deg") {
        fail(at(source, value.source()), field + "." + std::string(key.str()),
             "unknown key; an angle axis takes azimuth_deg and elevation_deg (or from_z_deg)");
      }
    }
    const toml::node* az = t->get("azimuth_deg");
    const toml::node* el = t->get("elevation_deg");
    const toml::node* fz = t->get("from_z_deg");
    if (az == nullptr) {
      fail(where, field + ".azimuth_deg", "missing");
    }
    if ((el == nullptr) == (fz == nullptr)) {
      fail(where, field, "give exactly one of elevation_deg (above the xy plane) or from_z_deg (from +z)");
    }
    const double azimuth = number(*az, source, field + ".azimuth_deg") * kDegToRad;
    const double elevation = el != nullptr ? number(*el, source, field + ".elevation_deg") * kDegToRad
                                           : (90.0 - number(*fz, source, field + ".from_z_deg")) * kDegToRad;
    return {std::cos(elevation) * std::cos(azimuth), std::cos(elevation) * std::sin(azimuth), std::sin(elevation)};
  }
  fail(where, field, "expected [x, y, z] or { azimuth_deg = ..., elevation_deg = ... }");
}

}  // namespace

estimators::Block parse_block_toml(std::string_view text, const std::string& source_name) {
  toml::table doc;
  try {
    doc = toml::parse(text, source_name);
  } catch (const toml::parse_error& e) {
    throw BlockFileError(source_name + ":" + std::to_string(e.source().begin.line) + ":" +
                         std::to_string(e.source().begin.column) + ": not valid TOML: " + std::string(e.description()));
  }

  for (const auto& [key, value] : doc) {
    if (key != "name" && key != "sensor" && key != "description") {
      fail(at(source_name, value.source()), std::string(key.str()),
           "unknown key; a block file has name, description and [[sensor]] tables");
    }
  }
  std::string name = doc["name"].value_or(std::string{});
  if (name.empty()) {
    name = source_name;
  }

  const toml::array* sensor_tables = doc["sensor"].as_array();
  if (sensor_tables == nullptr || sensor_tables->empty()) {
    fail(source_name + ":1", "sensor", "no [[sensor]] tables; add one per physical sensor");
  }

  std::vector<Vec3> axes;
  std::vector<estimators::Sensor> sensors;
  std::vector<std::string> channel_where;  // file:line of each channel's axis, for validation messages
  std::vector<std::string> channel_field;
  std::set<std::string> names;
  for (std::size_t s = 0; s < sensor_tables->size(); ++s) {
    const toml::table* t = (*sensor_tables)[s].as_table();
    const std::string prefix = "sensor[" + std::to_string(s + 1) + "]";
    if (t == nullptr) {
      fail(at(source_name, (*sensor_tables)[s].source()), prefix, "expected a [[sensor]] table");
    }
    const std::string where = at(source_name, t->source());
    for (const auto& [key, value] : *t) {
      if (key != "name" && key != "kind" && key != "axis" && key != "axis_a" && key != "axis_b") {
        fail(at(source_name, value.source()), prefix + "." + std::string(key.str()),
             "unknown key; a sensor takes name, kind, and axis (single) or axis_a/axis_b (dual)");
      }
    }
    estimators::Sensor sensor;
    sensor.name = (*t)["name"].value_or("S" + std::to_string(s + 1));
    if (!names.insert(sensor.name).second) {
      fail(where, prefix + ".name", "'" + sensor.name + "' is used by two sensors");
    }
    const std::string kind = (*t)["kind"].value_or(std::string{"single"});
    const auto add_channel = [&](const char* key) {
      const toml::node* node = t->get(key);
      if (node == nullptr) {
        fail(where, prefix + "." + key, "missing");
      }
      sensor.channels.push_back(static_cast<int>(axes.size()));
      axes.push_back(read_axis(*node, source_name, prefix + "." + key));
      channel_where.push_back(at(source_name, node->source()));
      channel_field.push_back(prefix + "." + key);
    };
    if (kind == "single") {
      sensor.kind = estimators::SensorKind::kSingleAxis;
      if (t->contains("axis_a") || t->contains("axis_b")) {
        fail(where, prefix, "a single-axis sensor has one 'axis'; axis_a/axis_b are for kind = \"dual\"");
      }
      add_channel("axis");
    } else if (kind == "dual") {
      sensor.kind = estimators::SensorKind::kDualAxis;
      if (t->contains("axis")) {
        fail(where, prefix, "a dual-axis sensor has axis_a and axis_b, not 'axis'");
      }
      add_channel("axis_a");
      add_channel("axis_b");
    } else {
      fail(where, prefix + ".kind", "'" + kind + "' is not a sensor kind; use \"single\" or \"dual\"");
    }
    if (axes.size() > static_cast<std::size_t>(kMaxChannels)) {
      fail(where, prefix, "more than " + std::to_string(kMaxChannels) + " channels in the block");
    }
    sensors.push_back(std::move(sensor));
  }

  const std::vector<estimators::BlockProblem> problems = estimators::Block::validate(axes, sensors);
  if (!problems.empty()) {
    std::string what = source_name + ": the block is not valid:";
    for (const estimators::BlockProblem& p : problems) {
      what += "\n  ";
      if (p.channel >= 0 && static_cast<std::size_t>(p.channel) < channel_where.size()) {
        what += channel_where[static_cast<std::size_t>(p.channel)] + ": " +
                channel_field[static_cast<std::size_t>(p.channel)] + ": ";
      } else {
        what += source_name + ": ";
      }
      std::string message = p.message;
      // Channel numbers mean little in a file; name the fields instead.
      if (p.other_channel >= 0 && static_cast<std::size_t>(p.other_channel) < channel_field.size()) {
        message += " (other: " + channel_field[static_cast<std::size_t>(p.other_channel)] + " at " +
                   channel_where[static_cast<std::size_t>(p.other_channel)] + ")";
      }
      what += message;
    }
    throw BlockFileError(what);
  }
  return estimators::Block(name, std::move(axes), std::move(sensors));
}

estimators::Block load_block_file(const std::filesystem::path& path) {
  return parse_block_toml(
      read_config_file<BlockFileError>(path, "block", "give a preset name or the path of a TOML block file"),
      path.string());
}

estimators::Block resolve_block_relative(std::string_view spec, const std::filesystem::path& base_dir) {
  if (estimators::looks_like_preset(spec)) {
    return estimators::make_preset(spec);
  }
  std::filesystem::path p{std::string(spec)};
  if (p.is_relative()) {
    p = base_dir / p;
  }
  return load_block_file(p);
}

estimators::Block resolve_block(std::string_view spec_or_path) {
  if (estimators::looks_like_preset(spec_or_path)) {
    return estimators::make_preset(spec_or_path);
  }
  const std::filesystem::path path{std::string(spec_or_path)};
  if (path.extension() == ".toml" || std::filesystem::exists(path)) {
    return load_block_file(path);
  }
  std::string message = "'" + std::string(spec_or_path) + "' is neither a preset nor a block file; known presets:";
  for (const std::string& form : estimators::preset_forms()) {
    message += "\n  " + form;
  }
  message += "\nor give the path of a TOML block file (see rig/docs/block-file.md)";
  throw estimators::BlockError(message);
}

}  // namespace redlab::rig
