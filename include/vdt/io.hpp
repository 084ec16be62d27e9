// vdt/io.hpp - the io module: tensors, safetensors, .npy and .npz, weight binding, file helpers
// (not in a VDT_FREESTANDING build).
#pragma once

#include "vdt/config.hpp"
#include "vdt/io/bind.hpp"
#if !VDT_FREESTANDING  // the file loader uses fopen and malloc (VDT_FREESTANDING, config.hpp)
#include "vdt/io/file.hpp"
#endif
#include "vdt/io/npy.hpp"
#include "vdt/io/npz.hpp"
#include "vdt/io/safetensors.hpp"
#include "vdt/io/tensor.hpp"
