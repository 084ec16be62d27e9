// vdt/bev.hpp - the bev module: the LSS camera model and grid, the frustum and its ego geometry,
// the depth-weighted lift, the splat (direct loop and the BEVPoolv2-style SplatPlan), BEV feature
// compression, the depth head and the synthetic ray-cast scene. See docs/bev.md.
#pragma once

#include "vdt/bev/camera.hpp"
#include "vdt/bev/compress.hpp"
#include "vdt/bev/depth_net.hpp"
#include "vdt/bev/geometry.hpp"
#include "vdt/bev/grid.hpp"
#include "vdt/bev/lift.hpp"
#include "vdt/bev/raycast.hpp"
#include "vdt/bev/splat.hpp"
#include "vdt/bev/splat_plan.hpp"
