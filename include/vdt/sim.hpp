// vdt/sim.hpp - the sim module: the seeded synthetic driving world that stands in for nuScenes
// (scenes, 2 Hz keyframes, ground truth), steppable for closed-loop driving. See docs/sim.md.
#pragma once

#include "vdt/sim/scene.hpp"
