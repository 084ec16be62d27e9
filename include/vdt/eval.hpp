// vdt/eval.hpp - the eval module: nuScenes open-loop planning metrics (L2 and collision rates)
// under the UniAD, ST-P3, VAD and BEV-Planner conventions. The ego frame and the LiDAR converters,
// the canonical occupancy grid, MetricConvention and its presets, the raster collision checks as
// each reference indexes them, oriented boxes with the exact (SAT) check, the occupancy builder,
// the per-sample evaluation and dataset accumulator, and the markdown/JSON/SVG report.
#pragma once

#include "vdt/eval/box.hpp"
#include "vdt/eval/collision_exact.hpp"
#include "vdt/eval/collision_raster.hpp"
#include "vdt/eval/convention.hpp"
#include "vdt/eval/frames.hpp"
#include "vdt/eval/grid.hpp"
#include "vdt/eval/metrics.hpp"
#include "vdt/eval/occupancy.hpp"
#include "vdt/eval/polygon.hpp"
#include "vdt/eval/report.hpp"
