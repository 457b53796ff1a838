#include "window/chart_decimator.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <stdexcept>
#include <string>

#include <fmt/format.h>

namespace redlab::gui {

ChartDecimator::ChartDecimator(int series, int columns, double window_s)
    : newest_t_(-std::numeric_limits<double>::infinity()) {
  if (series < 1) throw std::invalid_argument(fmt::format("chart decimator: series {} must be at least 1", series));
  series_ = series;
  set_layout(columns, window_s);
}

void ChartDecimator::set_layout(int columns, double window_s) {
  if (columns < 1) throw std::invalid_argument(fmt::format("chart decimator: columns {} must be at least 1", columns));
  if (!(window_s > 0.0) || !std::isfinite(window_s)) {
    throw std::invalid_argument(fmt::format("chart decimator: window {} s must be finite and positive", window_s));
  }
  columns_ = columns;
  window_s_ = window_s;
  width_s_ = window_s / static_cast<double>(columns);
  buckets_.assign(static_cast<std::size_t>(series_) * static_cast<std::size_t>(columns_), Bucket{});
  clear();
}

void ChartDecimator::clear() noexcept {
  for (Bucket& b : buckets_) b.index = INT64_MIN;
  head_ = INT64_MIN;
  newest_t_ = -std::numeric_limits<double>::infinity();
}

std::size_t ChartDecimator::at(int series, std::int64_t bucket) const noexcept {
  const std::int64_t c = columns_;
  const std::int64_t slot = ((bucket % c) + c) % c;
  return static_cast<std::size_t>(series) * static_cast<std::size_t>(columns_) + static_cast<std::size_t>(slot);
}

double ChartDecimator::window_end() const noexcept {
  return head_ == INT64_MIN ? 0.0 : static_cast<double>(head_ + 1) * width_s_;
}

void ChartDecimator::add(int series, double t_s, double v) noexcept {
  if (series < 0 || series >= series_ || !std::isfinite(t_s) || !std::isfinite(v)) {
    ++skipped_;
    return;
  }
  const double k_real = std::floor(t_s / width_s_);
  // Far beyond any session's length (2⁶² buckets): such a time is a bad stamp, not a sample.
  if (!(std::abs(k_real) < 4.6e18)) {
    ++skipped_;
    return;
  }
  const auto k = static_cast<std::int64_t>(k_real);
  if (head_ != INT64_MIN && k <= head_ - columns_) {
    ++skipped_;  // older than the window's oldest bucket
    return;
  }
  if (head_ == INT64_MIN || k > head_) head_ = k;
  if (t_s > newest_t_) newest_t_ = t_s;
  ++added_;
  Bucket& b = buckets_[at(series, k)];
  if (b.index != k) {
    // The slot held an older bucket (now out of the window) or nothing: start it afresh.
    b = Bucket{k, t_s, v, t_s, v};
    return;
  }
  if (v < b.v_min) {
    b.v_min = v;
    b.t_min = t_s;
  }
  if (v > b.v_max) {
    b.v_max = v;
    b.t_max = t_s;
  }
}

std::size_t ChartDecimator::write(int series, std::span<double> t_s, std::span<double> v) const noexcept {
  if (series < 0 || series >= series_ || head_ == INT64_MIN) return 0;
  const std::size_t room = std::min(t_s.size(), v.size());
  std::size_t n = 0;
  const auto put = [&](double t, double value) {
    if (n < room) {
      t_s[n] = t;
      v[n] = value;
      ++n;
    }
  };
  for (std::int64_t k = head_ - columns_ + 1; k <= head_; ++k) {
    const Bucket& b = buckets_[at(series, k)];
    if (b.index != k) continue;  // nothing in this bucket (a gap), or a stale one
    if (b.t_min == b.t_max && b.v_min == b.v_max) {
      put(b.t_min, b.v_min);
    } else if (b.t_min <= b.t_max) {
      put(b.t_min, b.v_min);
      put(b.t_max, b.v_max);
    } else {
      put(b.t_max, b.v_max);
      put(b.t_min, b.v_min);
    }
  }
  return n;
}

}  // namespace redlab::gui
