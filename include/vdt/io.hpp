// vdt/io.hpp - the io module: tensors, safetensors, .npy and .npz, weight binding, file helpers.
#pragma once

#include "vdt/io/bind.hpp"
#include "vdt/io/file.hpp"
#include "vdt/io/npy.hpp"
#include "vdt/io/npz.hpp"
#include "vdt/io/safetensors.hpp"
#include "vdt/io/tensor.hpp"
