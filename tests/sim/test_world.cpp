// Tests of the synthetic world (vdt/sim/road.hpp, world.hpp, mix.hpp): docs/sim_world.md.
#include <cstring>

#include <doctest/doctest.h>
#include "vdt/sim/scene.hpp"

TEST_CASE("sim scene: one name per scenario") {
  for (std::size_t i = 0; i < vdt::sim::kNumScenarios; ++i) CHECK(std::strlen(vdt::sim::scenario_names[i]) > 0);
}
