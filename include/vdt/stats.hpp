// vdt/stats.hpp - the stats module: the normal distribution, the Kolmogorov-Smirnov
// distributions and tests.
#pragma once

#include "vdt/stats/kolmogorov.hpp"
#include "vdt/stats/ks.hpp"
#include "vdt/stats/ks_2samp.hpp"
#include "vdt/stats/lilliefors.hpp"
#include "vdt/stats/normal.hpp"
#include "vdt/stats/report.hpp"
