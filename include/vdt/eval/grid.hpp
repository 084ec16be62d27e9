// vdt/eval/grid.hpp - the square BEV grid of the planning metrics and the canonical occupancy
// layout every eval function reads.
//
// A GridSpec is the references' (X_BOUND, Y_BOUND) pair for a square grid: cells of `resolution`
// metres from `min` to min + size * resolution along both ego axes (ST-P3/UniAD/VAD: -50 m, 0.5 m,
// 200 cells; BEV-Planner: -50 m, 0.1 m, 1000 cells).
//
// Occupancy is canonical: data[(t * size + i) * size + j], uint8, nonzero = occupied, with i along
// ego x (forward) and j along ego y (left) - ST-P3's raster layout. The other references' rasters
// are permutations of it (collision_raster.hpp's reference_to_canonical()).
#pragma once

#include <cmath>
#include <cstddef>
#include <cstdint>

#include "vdt/core/status.hpp"

namespace vdt::eval {

struct GridSpec {
  double min = -50.0;        // metres, the outer edge of cell 0 on both axes
  double resolution = 0.5;   // metres per cell
  std::int32_t size = 200;   // cells per side

  static constexpr std::int32_t max_size = 4096;

  // Cells of one step's square raster.
  constexpr std::size_t cells() const noexcept {
    return size > 0 ? static_cast<std::size_t>(size) * static_cast<std::size_t>(size) : 0;
  }
};

// invalid_argument / not_finite naming the bad field: min and resolution finite, resolution > 0,
// 1 <= size <= 4096, and the far edge min + size * resolution finite.
inline Status check(const GridSpec& grid) noexcept {
  if (!std::isfinite(grid.min)) return Status(Errc::not_finite, "grid.min is ", grid.min, ", expected a finite value");
  if (!std::isfinite(grid.resolution)) {
    return Status(Errc::not_finite, "grid.resolution is ", grid.resolution, ", expected a finite value");
  }
  if (!(grid.resolution > 0)) {
    return Status(Errc::invalid_argument, "grid.resolution is ", grid.resolution, " m, expected > 0");
  }
  if (grid.size < 1 || grid.size > GridSpec::max_size) {
    return Status(Errc::invalid_argument, "grid.size is ", grid.size, " cells, expected 1 .. ", GridSpec::max_size);
  }
  if (!std::isfinite(grid.min + grid.resolution * grid.size)) {
    return Status(Errc::not_finite, "grid.min + grid.size * grid.resolution overflows (min ", grid.min,
                  ", resolution ", grid.resolution, ")");
  }
  return {};
}

// A read-only occupancy sequence in the canonical layout, in the caller's storage.
struct OccupancyView {
  const std::uint8_t* data = nullptr;
  std::int32_t steps = 0, size = 0;  // data[(t * size + i) * size + j]

  // Elements the view spans: steps * size * size.
  constexpr std::size_t elements() const noexcept {
    return steps > 0 && size > 0 ? static_cast<std::size_t>(steps) * static_cast<std::size_t>(size) *
                                       static_cast<std::size_t>(size)
                                 : 0;
  }
  // The cell; callers keep 0 <= t < steps and 0 <= i, j < size.
  std::uint8_t at(int t, int i, int j) const noexcept {
    return data[(static_cast<std::size_t>(t) * static_cast<std::size_t>(size) + static_cast<std::size_t>(i)) *
                    static_cast<std::size_t>(size) +
                static_cast<std::size_t>(j)];
  }
};

// The writable form of the same layout (occupancy.hpp's rasterize() fills one).
struct OccupancyMap {
  std::uint8_t* data = nullptr;
  std::int32_t steps = 0, size = 0;

  constexpr std::size_t elements() const noexcept { return OccupancyView{data, steps, size}.elements(); }
  std::uint8_t& at(int t, int i, int j) const noexcept {
    return data[(static_cast<std::size_t>(t) * static_cast<std::size_t>(size) + static_cast<std::size_t>(i)) *
                    static_cast<std::size_t>(size) +
                static_cast<std::size_t>(j)];
  }
  constexpr OccupancyView view() const noexcept { return OccupancyView{data, steps, size}; }
  constexpr operator OccupancyView() const noexcept { return view(); }  // NOLINT: a map is a view
};

}  // namespace vdt::eval
