// vdt/sim.hpp - the sim module: the seeded synthetic driving world that stands in for nuScenes
// (docs/sim.md): road layouts, an expert ego driver and other agents at 2 Hz keyframes with their
// ground truth, steppable for closed-loop driving (scene, road, world, mix); the cameras ray-cast
// and lifted into the BEV grid by the library's lift-splat (sensors); simulated VLM answers
// rendered to text (vlm_answer); and the dataset shards (shards).
#pragma once

#include "vdt/sim/closed_loop.hpp"
#include "vdt/sim/mix.hpp"
#include "vdt/sim/road.hpp"
#include "vdt/sim/scene.hpp"
#include "vdt/sim/sensors.hpp"
#include "vdt/sim/shards.hpp"
#include "vdt/sim/vlm_answer.hpp"
#include "vdt/sim/world.hpp"
