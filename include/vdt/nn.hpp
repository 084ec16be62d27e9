// vdt/nn.hpp - the nn module: Linear, norms, activations, MLP, multi-head attention with a KV cache,
// timestep and position embeddings, DiT blocks and the DiT<Config> composite, batched (nn/batch.hpp),
// on an allocation-free GEMM.
#pragma once

#include "vdt/nn/attention.hpp"
#include "vdt/nn/batch.hpp"
#include "vdt/nn/conv.hpp"
#include "vdt/nn/dit.hpp"
#include "vdt/nn/dit_model.hpp"
#include "vdt/nn/embedding.hpp"
#include "vdt/nn/gemm.hpp"
#include "vdt/nn/layers.hpp"
#include "vdt/nn/weights.hpp"
#include "vdt/nn/workspace.hpp"
