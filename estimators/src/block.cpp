#include "redlab/estimators/block.hpp"

#include <algorithm>
#include <cmath>
#include <sstream>

#include <Eigen/SVD>

namespace redlab::estimators {
namespace {

std::string fmt_vec(const Vec3& v) {
  std::ostringstream os;
  os.precision(6);
  os << "(" << v.x() << ", " << v.y() << ", " << v.z() << ")";
  return os.str();
}

}  // namespace

std::vector<BlockProblem> Block::validate(const std::vector<Vec3>& axes_inB,
                                          const std::vector<Sensor>& sensors,
                                          const BlockTolerances& tol) {
  std::vector<BlockProblem> problems;
  const int n = static_cast<int>(axes_inB.size());
  if (n > kMaxChannels) {
    problems.push_back({-1, -1, "channels",
                        "the block has " + std::to_string(n) + " channels; at most " +
                            std::to_string(kMaxChannels) + " are supported"});
    return problems;
  }

  // Every channel belongs to exactly one sensor; sensors own 1 (single) or 2 (dual) channels.
  std::vector<int> owner(static_cast<std::size_t>(n), -1);
  for (std::size_t s = 0; s < sensors.size(); ++s) {
    const Sensor& sensor = sensors[s];
    const std::size_t want = sensor.kind == SensorKind::kDualAxis ? 2U : 1U;
    if (sensor.channels.size() != want) {
      problems.push_back({-1, -1, "channels",
                          "sensor " + sensor.name + " is " +
                              (want == 2 ? "dual-axis and needs 2 channels" : "single-axis and needs 1 channel") +
                              ", it has " + std::to_string(sensor.channels.size())});
    }
    for (int c : sensor.channels) {
      if (c < 0 || c >= n) {
        problems.push_back({c, -1, "channels",
                            "sensor " + sensor.name + " refers to channel " + std::to_string(c + 1) +
                                ", which does not exist"});
        continue;
      }
      if (owner[static_cast<std::size_t>(c)] >= 0) {
        problems.push_back({c, -1, "channels",
                            "channel " + std::to_string(c + 1) + " belongs to two sensors"});
      }
      owner[static_cast<std::size_t>(c)] = static_cast<int>(s);
    }
  }
  for (int c = 0; c < n; ++c) {
    if (owner[static_cast<std::size_t>(c)] < 0) {
      problems.push_back({c, -1, "channels", "channel " + std::to_string(c + 1) + " belongs to no sensor"});
    }
  }

  for (int c = 0; c < n; ++c) {
    const Vec3& a = axes_inB[static_cast<std::size_t>(c)];
    if (!a.allFinite()) {
      problems.push_back({c, -1, "axis", "axis " + fmt_vec(a) + " is not a finite vector"});
      continue;
    }
    const double norm = a.norm();
    if (std::abs(norm - 1.0) > tol.unit_norm) {
      std::ostringstream os;
      os.precision(6);
      os << "axis " << fmt_vec(a) << " has length " << norm << "; a sensing axis must be a unit vector (within "
         << tol.unit_norm << ")";
      problems.push_back({c, -1, "axis", os.str()});
    }
  }
  if (!problems.empty()) {
    return problems;
  }

  for (const Sensor& sensor : sensors) {
    if (sensor.kind != SensorKind::kDualAxis || sensor.channels.size() != 2) {
      continue;
    }
    const int c1 = sensor.channels[0];
    const int c2 = sensor.channels[1];
    const double cosine = axes_inB[static_cast<std::size_t>(c1)].normalized().dot(
        axes_inB[static_cast<std::size_t>(c2)].normalized());
    if (std::abs(cosine) > tol.pair_cosine) {
      std::ostringstream os;
      os.precision(6);
      os << "the two axes of dual-axis sensor " << sensor.name << " are not orthogonal: they are "
         << std::acos(std::clamp(cosine, -1.0, 1.0)) * kRadToDeg << " deg apart (cosine " << cosine << ")";
      problems.push_back({c1, c2, "pair", os.str()});
    }
  }

  for (int i = 0; i < n; ++i) {
    for (int j = i + 1; j < n; ++j) {
      const double cosine = axes_inB[static_cast<std::size_t>(i)].normalized().dot(
          axes_inB[static_cast<std::size_t>(j)].normalized());
      // The same axis twice is almost always a copy-paste slip in a file. An axis mounted
      // reversed (cosine −1) is a deliberate, measurable arrangement and is allowed.
      if (1.0 - cosine < tol.duplicate_cosine) {
        problems.push_back({j, i, "axis",
                            "channel " + std::to_string(j + 1) + " duplicates the axis of channel " +
                                std::to_string(i + 1) + "; each channel needs its own direction"});
      }
    }
  }

  if (n < 3) {
    problems.push_back({-1, -1, "rank", "the block has " + std::to_string(n) + " channels; at least 3 independent axes are needed"});
  } else {
    Eigen::MatrixXd N(n, 3);
    for (int c = 0; c < n; ++c) {
      N.row(c) = axes_inB[static_cast<std::size_t>(c)].normalized().transpose();
    }
    const Eigen::JacobiSVD<Eigen::MatrixXd> svd(N);
    const auto& sv = svd.singularValues();
    const int rank = static_cast<int>((sv.array() > tol.rank * std::max(1.0, sv(0))).count());
    if (rank < 3) {
      problems.push_back({-1, -1, "rank",
                          "the axes span only " + std::to_string(rank) +
                              " dimension(s); at least 3 independent axes are needed"});
    }
  }
  return problems;
}

Block::Block(std::string name, std::vector<Vec3> axes_inB, std::vector<Sensor> sensors, const BlockTolerances& tol)
    : name_(std::move(name)), axes_(std::move(axes_inB)), sensors_(std::move(sensors)) {
  auto problems = validate(axes_, sensors_, tol);
  if (!problems.empty()) {
    std::string what = "block '" + name_ + "' is not valid:";
    for (const BlockProblem& p : problems) {
      what += "\n  - " + p.message;
    }
    throw BlockError(what, std::move(problems));
  }
  for (Vec3& a : axes_) {
    a.normalize();
  }
  channel_sensor_.assign(axes_.size(), -1);
  for (std::size_t s = 0; s < sensors_.size(); ++s) {
    for (int c : sensors_[s].channels) {
      channel_sensor_[static_cast<std::size_t>(c)] = static_cast<int>(s);
    }
  }
}

std::string Block::channel_label(int channel) const {
  const Sensor& s = sensor(sensor_of(channel));
  if (s.kind == SensorKind::kDualAxis) {
    return s.name + (s.channels[0] == channel ? ".a" : ".b");
  }
  return s.name;
}

MatN3 Block::N() const {
  MatN3 n(channel_count(), 3);
  for (int c = 0; c < channel_count(); ++c) {
    n.row(c) = axes_[static_cast<std::size_t>(c)].transpose();
  }
  return n;
}

ChannelMask Block::channels_of(int s) const {
  ChannelMask m;
  for (int c : sensor(s).channels) {
    m.set(c);
  }
  return m;
}

ChannelMask Block::without_sensors(std::span<const int> failed_sensors) const {
  ChannelMask m = all_channels();
  for (int s : failed_sensors) {
    m = m.minus(channels_of(s));
  }
  return m;
}

Block Block::rotated_about_z(double angle_rad, std::string new_name) const {
  const Mat3 R_z = Eigen::AngleAxisd(angle_rad, Vec3::UnitZ()).toRotationMatrix();
  std::vector<Vec3> axes;
  axes.reserve(axes_.size());
  for (const Vec3& a : axes_) {
    axes.push_back(R_z * a);
  }
  return Block(new_name.empty() ? name_ : std::move(new_name), std::move(axes), sensors_);
}

}  // namespace redlab::estimators
