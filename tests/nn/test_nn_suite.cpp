// The nn suite as one translation unit: test_nn_kernels.cpp (test_nn.cpp and test_batch.cpp, which
// the plain-kernel and -march=native variants build alone) with test_modulated.cpp,
// test_nn_bad_input.cpp and test_pool_chunks.cpp, which instantiate the same blocks again (clang -O0
// with ASan: 56.5 CPU-s for this file against 50.4 + 15.0 + 10.4 + 3 for the four). Each file keeps
// its helpers in a namespace of its own and still compiles alone.
#include "test_nn_kernels.cpp"
#include "test_modulated.cpp"
#include "test_nn_bad_input.cpp"
#include "test_pool_chunks.cpp"
