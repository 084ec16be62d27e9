// The Catch2 runner shared by the benchmark executables (benchmarking enabled in every TU).
#define CATCH_CONFIG_RUNNER
#include <catch2/catch.hpp>

int main(int argc, char** argv) { return Catch::Session().run(argc, argv); }
