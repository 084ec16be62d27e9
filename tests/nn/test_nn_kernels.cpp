// test_nn.cpp and test_batch.cpp as one translation unit, in each build of the nn suite (the
// default kernels, VDT_NN_PLAIN_KERNELS=1 and -march=native): both instantiate the same blocks
// (Linear, MultiheadAttention, DiTBlock, CrossDiTBlock, FinalLayer, TimestepEmbedder at d = 128, in
// float and double), which then compile once per build instead of twice (g++ -O2, plain kernels:
// 115.5 CPU-s for this file against 55.6 + 87.9 for the two). Each file keeps its helpers in a
// namespace of its own and still compiles alone.
#include "test_nn.cpp"
#include "test_batch.cpp"
