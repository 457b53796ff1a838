#pragma once
// What the live charts draw: per series, the smallest and the largest value of each time bucket
// of the visible window (e.g. the last 10 s split into one bucket per pixel column), so that a
// 2 kHz series becomes at most 2 points per column and a one-sample spike is never lost. Buckets
// follow the time (bucket k holds k·width ≤ t < (k + 1)·width), not sample counts, so an uneven
// rate or a gap draws where it happened.
//
// Memory: a fixed ring of `columns` buckets per series, allocated by the constructor and
// set_layout(); add() never allocates, and write() writes into the caller's arrays. Pure: no
// Qt, no VTK. One thread at a time (the GUI thread).

#include <cstddef>
#include <cstdint>
#include <span>
#include <vector>

namespace redlab::gui {

class ChartDecimator {
 public:
  /// `series` series (≥ 1), the window [newest − window_s, newest] (s, > 0) in `columns`
  /// buckets (≥ 1). Throws std::invalid_argument naming the bad value.
  ChartDecimator(int series, int columns, double window_s);

  /// Changes the bucket layout (e.g. the chart was resized); forgets every value.
  void set_layout(int columns, double window_s);
  /// Forgets every value; keeps the layout.
  void clear() noexcept;

  /// Adds value `v` of series `series` at time `t_s` (s). A non-finite value or time is skipped
  /// (a gap in the line), as is a value older than the window's oldest bucket. Times may come in
  /// any order within the window; a time past the newest bucket moves the window on.
  void add(int series, double t_s, double v) noexcept;

  /// Writes series `series`'s points in time order into t_s and v (each ≥ max_points() long):
  /// per bucket, its minimum and maximum in the order they occurred (one point when they are the
  /// same sample). Returns the number written, ≤ 2 × columns().
  std::size_t write(int series, std::span<double> t_s, std::span<double> v) const noexcept;

  /// The latest time added to any series (s); −inf before the first.
  [[nodiscard]] double newest_t() const noexcept { return newest_t_; }
  /// The visible window: [window_end() − window_s(), window_end()], window_end() the end of the
  /// newest bucket (0 before the first value).
  [[nodiscard]] double window_end() const noexcept;
  [[nodiscard]] double window_s() const noexcept { return window_s_; }
  [[nodiscard]] int columns() const noexcept { return columns_; }
  [[nodiscard]] int series() const noexcept { return series_; }
  [[nodiscard]] std::size_t max_points() const noexcept { return 2U * static_cast<std::size_t>(columns_); }
  /// Values taken by add() so far (all series), and those skipped (non-finite or too old).
  [[nodiscard]] std::uint64_t added() const noexcept { return added_; }
  [[nodiscard]] std::uint64_t skipped() const noexcept { return skipped_; }

 private:
  struct Bucket {
    std::int64_t index{INT64_MIN};  ///< the time bucket it holds (INT64_MIN: empty)
    double t_min{0.0};
    double v_min{0.0};
    double t_max{0.0};
    double v_max{0.0};
  };
  [[nodiscard]] std::size_t at(int series, std::int64_t bucket) const noexcept;

  int series_{1};
  int columns_{1};
  double window_s_{1.0};
  double width_s_{1.0};                ///< a bucket's time span: window_s / columns
  std::int64_t head_{INT64_MIN};       ///< the newest bucket index so far
  double newest_t_;
  std::vector<Bucket> buckets_;        ///< series_ × columns_, series-major; ring by bucket index
  std::uint64_t added_{0};
  std::uint64_t skipped_{0};
};

}  // namespace redlab::gui
