// vdt/eval/polygon.hpp - the cells a polygon covers, with scikit-image's semantics
// (skimage.draw.polygon, skimage 0.19 `_draw.pyx::_polygon` and `_shared/geometry.pyx::
// point_in_polygon`), because every nuScenes planning metric rasterises the ego box with it.
//
// A cell (r, c) is the integer point (r, c). It is covered when O'Rourke's crossing test puts it
// inside the polygon, on an edge or within 1e-12 of a vertex (all three count). The rows scanned
// are int(max(0, min r)) .. ceil(max r), truncating as Python's int() does, and the same for the
// columns, so a polygon is clipped at 0 but not above unless `shape` limits are given. Cells are
// visited row by row, columns ascending: the order of skimage's output.
#pragma once

#include <cmath>
#include <cstddef>
#include <cstdint>

namespace vdt::eval {

namespace detail {
// skimage's point_in_polygon(xp = columns, yp = rows, x = column, y = row) != OUTSIDE.
inline bool skimage_point_in_polygon(const double* rows, const double* cols, std::size_t n, double r,
                                     double c) noexcept {
  constexpr double eps = 1e-12;
  double x1 = cols[n - 1] - c;
  double y1 = rows[n - 1] - r;
  unsigned r_cross = 0, l_cross = 0;
  for (std::size_t i = 0; i < n; ++i) {
    const double x0 = cols[i] - c;
    const double y0 = rows[i] - r;
    if (-eps < x0 && x0 < eps && -eps < y0 && y0 < eps) return true;  // a vertex
    if ((y0 > 0) != (y1 > 0) && (x0 * y1 - x1 * y0) / (y1 - y0) > 0) ++r_cross;
    if ((y0 < 0) != (y1 < 0) && (x0 * y1 - x1 * y0) / (y1 - y0) < 0) ++l_cross;
    x1 = x0;
    y1 = y0;
  }
  // Different parities: on an edge; an odd count: inside.
  return ((r_cross & 1u) != (l_cross & 1u)) || (r_cross & 1u) != 0;
}
}  // namespace detail

// Calls visit(row, col) for each covered cell, in skimage's order, and returns how many there
// were. max_row / max_col (inclusive, -1 for none) play skimage's `shape` argument. The vertex
// arrays hold n >= 3 finite values (callers check finiteness: NaN would make the scan empty).
template <class Visit>
std::size_t polygon_cells(const double* rows, const double* cols, std::size_t n, Visit&& visit,
                          std::int64_t max_row = -1, std::int64_t max_col = -1) noexcept {
  if (n < 3) return 0;
  double rmin = rows[0], rmax = rows[0], cmin = cols[0], cmax = cols[0];
  for (std::size_t i = 1; i < n; ++i) {
    rmin = rows[i] < rmin ? rows[i] : rmin;
    rmax = rows[i] > rmax ? rows[i] : rmax;
    cmin = cols[i] < cmin ? cols[i] : cmin;
    cmax = cols[i] > cmax ? cols[i] : cmax;
  }
  if (!(std::isfinite(rmin) && std::isfinite(rmax) && std::isfinite(cmin) && std::isfinite(cmax))) return 0;
  // Beyond +-2^52 a double has no fractional part, and far beyond any grid; refuse it rather than
  // loop for ever.
  constexpr double limit = 4503599627370496.0;
  if (rmax > limit || cmax > limit || rmin < -limit || cmin < -limit) return 0;
  const auto r0 = static_cast<std::int64_t>(rmin > 0 ? rmin : 0.0);  // int(max(0, r.min()))
  auto r1 = static_cast<std::int64_t>(std::ceil(rmax));
  const auto c0 = static_cast<std::int64_t>(cmin > 0 ? cmin : 0.0);
  auto c1 = static_cast<std::int64_t>(std::ceil(cmax));
  if (max_row >= 0 && r1 > max_row) r1 = max_row;
  if (max_col >= 0 && c1 > max_col) c1 = max_col;
  std::size_t count = 0;
  for (std::int64_t r = r0; r <= r1; ++r) {
    for (std::int64_t c = c0; c <= c1; ++c) {
      if (detail::skimage_point_in_polygon(rows, cols, n, static_cast<double>(r), static_cast<double>(c))) {
        visit(r, c);
        ++count;
      }
    }
  }
  return count;
}

}  // namespace vdt::eval
