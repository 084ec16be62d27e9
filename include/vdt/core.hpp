// vdt/core.hpp - the core module: Status/Expected and the shared argument checks, the Philox
// stream and its samplers.
#pragma once

#include "vdt/config.hpp"
#include "vdt/core/checks.hpp"
#include "vdt/core/expected.hpp"
#include "vdt/core/philox.hpp"
#include "vdt/core/random.hpp"
#include "vdt/core/running_moments.hpp"
#include "vdt/core/span.hpp"
#include "vdt/core/status.hpp"
#include "vdt/core/workspace.hpp"
