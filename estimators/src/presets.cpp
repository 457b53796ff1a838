// The named block presets of the method. Every preset is built from its construction (angles),
// except n4-thesis and n6-cone, which are the matrices printed in the original, as printed.
#include <array>
#include <charconv>
#include <cmath>
#include <string>
#include <vector>

#include "redlab/estimators/block.hpp"
#include "redlab/estimators/number_text.hpp"

namespace redlab::estimators {
namespace {

/// Unit vector from polar angle θ from +z and azimuth φ from +x, counter-clockwise about +z (rad).
Vec3 from_polar(double theta_rad, double phi_rad) {
  return {std::sin(theta_rad) * std::cos(phi_rad), std::sin(theta_rad) * std::sin(phi_rad), std::cos(theta_rad)};
}

std::vector<Sensor> single_axis_sensors(int n) {
  std::vector<Sensor> sensors;
  for (int k = 0; k < n; ++k) {
    sensors.push_back({"S" + std::to_string(k + 1), SensorKind::kSingleAxis, {k}});
  }
  return sensors;
}

std::vector<Sensor> dual_axis_sensors(int n_sensors) {
  std::vector<Sensor> sensors;
  for (int k = 0; k < n_sensors; ++k) {
    sensors.push_back({"S" + std::to_string(k + 1), SensorKind::kDualAxis, {2 * k, 2 * k + 1}});
  }
  return sensors;
}

std::string usage() {
  std::string text = "known presets:";
  for (const std::string& form : preset_forms()) {
    text += "\n  " + form;
  }
  return text;
}

[[noreturn]] void bad_spec(std::string_view spec, const std::string& why) {
  throw BlockError("block preset '" + std::string(spec) + "': " + why + "\n" + usage());
}

std::vector<std::string_view> split(std::string_view spec) {
  std::vector<std::string_view> parts;
  std::size_t start = 0;
  while (true) {
    const std::size_t colon = spec.find(':', start);
    parts.push_back(spec.substr(start, colon == std::string_view::npos ? std::string_view::npos : colon - start));
    if (colon == std::string_view::npos) {
      return parts;
    }
    start = colon + 1;
  }
}

double parse_number(std::string_view spec, std::string_view text, const char* what) {
  double value = 0.0;
  const auto [ptr, ec] = std::from_chars(text.data(), text.data() + text.size(), value);
  if (ec != std::errc() || ptr != text.data() + text.size() || !std::isfinite(value)) {
    bad_spec(spec, std::string(what) + " '" + std::string(text) + "' is not a number");
  }
  return value;
}

int parse_count(std::string_view spec, std::string_view text, int lo, int hi) {
  int value = 0;
  const auto [ptr, ec] = std::from_chars(text.data(), text.data() + text.size(), value);
  if (ec != std::errc() || ptr != text.data() + text.size()) {
    bad_spec(spec, "sensor count '" + std::string(text) + "' is not a whole number");
  }
  if (value < lo || value > hi) {
    bad_spec(spec, "sensor count " + std::to_string(value) + " is out of range " + std::to_string(lo) + ".." +
                       std::to_string(hi));
  }
  return value;
}

/// Half-octahedron construction for dual-axis sensors. Sensor k sits on the face whose outward
/// normal points at azimuth 45° + 90°(k−1) and 54.74° from +z. Its first axis is that normal; its
/// second axis lies in the face, turned by α from the face's horizontal base edge towards the apex.
Block octa(double alpha_deg) {
  const double alpha = alpha_deg * kDegToRad;
  std::vector<Vec3> axes;
  for (int k = 0; k < 4; ++k) {
    const double phi = (45.0 + 90.0 * k) * kDegToRad;
    const double theta = kMagicConeHalfAngle_rad;
    const Vec3 normal = from_polar(theta, phi);
    const Vec3 along_edge{-std::sin(phi), std::cos(phi), 0.0};
    const Vec3 up_slope{-std::cos(theta) * std::cos(phi), -std::cos(theta) * std::sin(phi), std::sin(theta)};
    axes.push_back(normal);
    axes.push_back(std::cos(alpha) * along_edge + std::sin(alpha) * up_slope);
  }
  return Block("n4-octa:" + number_text(alpha_deg), std::move(axes), dual_axis_sensors(4));
}

Block cone(int n, double rot_deg) {
  std::vector<Vec3> axes;
  for (int k = 0; k < n; ++k) {
    axes.push_back(from_polar(kMagicConeHalfAngle_rad, (rot_deg + 360.0 * k / n) * kDegToRad));
  }
  std::string name = "cone:" + std::to_string(n);
  if (rot_deg != 0.0) {
    name += ":" + number_text(rot_deg);
  }
  return Block(name, std::move(axes), single_axis_sensors(n));
}

/// Class 2: sensor 1 along +z, sensors 2..N on a cone whose half-angle makes NᵀN isotropic with
/// all sensors working: cos²θ = (N−3) / (3(N−1)).
Block central(int n, double rot_deg) {
  const double cos2 = static_cast<double>(n - 3) / (3.0 * (n - 1));
  const double theta = std::acos(std::sqrt(cos2));
  std::vector<Vec3> axes{Vec3::UnitZ()};
  for (int k = 0; k < n - 1; ++k) {
    axes.push_back(from_polar(theta, (rot_deg + 360.0 * k / (n - 1)) * kDegToRad));
  }
  std::string name = "central:" + std::to_string(n);
  if (rot_deg != 0.0) {
    name += ":" + number_text(rot_deg);
  }
  return Block(name, std::move(axes), single_axis_sensors(n));
}

/// Class 3: the normals of six faces of a regular dodecahedron, one from each pair of parallel
/// faces, in the standard orientation (icosahedron vertices (0, ±1, φ), (±1, φ, 0), (φ, 0, ±1)).
Block dodeca6() {
  const double phi = (1.0 + std::sqrt(5.0)) / 2.0;
  std::vector<Vec3> axes{{0, 1, phi}, {0, -1, phi}, {1, phi, 0}, {-1, phi, 0}, {phi, 0, 1}, {phi, 0, -1}};
  for (Vec3& a : axes) {
    a.normalize();
  }
  return Block("dodeca6", std::move(axes), single_axis_sensors(6));
}

Block printed(std::string name, const double (*rows)[3], int n, bool dual) {
  std::vector<Vec3> axes;
  for (int i = 0; i < n; ++i) {
    axes.emplace_back(rows[i][0], rows[i][1], rows[i][2]);
  }
  return Block(std::move(name), std::move(axes), dual ? dual_axis_sensors(n / 2) : single_axis_sensors(n));
}

// The original's matrix N4 (rows in pairs: sensor k owns rows 2k−1, 2k), as printed.
constexpr double kN4Thesis[8][3] = {
    {-0.415627, 0.415627, 0.809017}, {0.572061, -0.572061, 0.587785}, {-0.415627, -0.415627, 0.809017},
    {0.572061, 0.572061, 0.587785},  {0.415627, -0.415627, 0.809017}, {-0.572061, 0.572061, 0.587785},
    {0.415627, 0.415627, 0.809017},  {-0.572061, -0.572061, 0.587785}};
// The original's matrix N6, as printed.
constexpr double kN6Cone[6][3] = {{0.816496, 0, 0.577350},          {0.408248, 0.707106, 0.577350},
                                  {-0.408248, 0.707106, 0.577350},  {-0.816496, 0, 0.577350},
                                  {-0.408248, -0.707106, 0.577350}, {0.408248, -0.707106, 0.577350}};

}  // namespace

std::vector<std::string> preset_forms() {
  return {"n4-octa[:ALPHA]   4 dual-axis sensors on the half-octahedron, turned by ALPHA deg (default 45)",
          "n4-thesis         the original's printed 8x3 matrix N4 (4 dual-axis sensors)",
          "n6-cone           the original's printed 6x3 matrix N6 (6 single-axis sensors)",
          "cone:N[:ROT]      N single-axis sensors on the 54.74 deg cone, sensor k at ROT + 360(k-1)/N deg",
          "central:N[:ROT]   sensor 1 along z, N-1 on the cone that equalises the components",
          "dodeca6           6 axes normal to the faces of half a regular dodecahedron",
          "triad             x, y, z: no redundancy"};
}

bool looks_like_preset(std::string_view spec) {
  const std::string_view head = split(spec).front();
  return head == "n4-octa" || head == "n4-thesis" || head == "n6-cone" || head == "cone" || head == "central" ||
         head == "dodeca6" || head == "triad";
}

Block make_preset(std::string_view spec) {
  const std::vector<std::string_view> parts = split(spec);
  const std::string_view head = parts.front();
  const auto expect_args = [&](std::size_t lo, std::size_t hi) {
    const std::size_t args = parts.size() - 1;
    if (args < lo || args > hi) {
      bad_spec(spec, "wrong number of ':' arguments");
    }
  };
  if (head == "n4-octa") {
    expect_args(0, 1);
    return octa(parts.size() > 1 ? parse_number(spec, parts[1], "angle ALPHA") : 45.0);
  }
  if (head == "n4-thesis") {
    expect_args(0, 0);
    return printed("n4-thesis", kN4Thesis, 8, true);
  }
  if (head == "n6-cone") {
    expect_args(0, 0);
    return printed("n6-cone", kN6Cone, 6, false);
  }
  if (head == "cone") {
    expect_args(1, 2);
    return cone(parse_count(spec, parts[1], 3, kMaxChannels),
                parts.size() > 2 ? parse_number(spec, parts[2], "rotation ROT") : 0.0);
  }
  if (head == "central") {
    expect_args(1, 2);
    return central(parse_count(spec, parts[1], 4, kMaxChannels),
                   parts.size() > 2 ? parse_number(spec, parts[2], "rotation ROT") : 0.0);
  }
  if (head == "dodeca6") {
    expect_args(0, 0);
    return dodeca6();
  }
  if (head == "triad") {
    expect_args(0, 0);
    return Block("triad", {Vec3::UnitX(), Vec3::UnitY(), Vec3::UnitZ()}, single_axis_sensors(3));
  }
  bad_spec(spec, "unknown preset");
}

}  // namespace redlab::estimators
