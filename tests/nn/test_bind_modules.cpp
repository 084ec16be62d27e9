// test_bind.cpp, test_bind_dit_model.cpp and test_bind_sizes.cpp as one translation unit of the
// nn_bind suite: the blocks and DiT models they all bind (Owned and Borrowed, float and double)
// then compile once instead of three times (clang -O0 with ASan: 26.0 CPU-s for this file against
// 19.2 + 15.5 + 3.6 for the three). Each file keeps its helpers in a namespace of its own and still
// compiles alone (nn_bind.native builds test_bind.cpp by itself).
#include "test_bind.cpp"
#include "test_bind_dit_model.cpp"
#include "test_bind_sizes.cpp"
