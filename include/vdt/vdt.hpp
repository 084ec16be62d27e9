// vdt/vdt.hpp - everything in vdt. Each module also has its own umbrella (vdt/core.hpp, ...).
#pragma once

#include "vdt/bev.hpp"
#include "vdt/config.hpp"
#include "vdt/core.hpp"
#include "vdt/diffusion.hpp"
#include "vdt/eval.hpp"
#include "vdt/io.hpp"
#include "vdt/nn.hpp"
#include "vdt/planner.hpp"
#include "vdt/sim.hpp"
#include "vdt/stats.hpp"
#include "vdt/vlm.hpp"
