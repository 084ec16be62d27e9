#!/usr/bin/python3
"""Python peers of bench/io_load.cpp: torch.load and np.load of the same planner state_dict.

usage: bench_io_peer.py CHECKPOINT_BASE OUT.json   (reads BASE.pt, BASE.npz, BASE.safetensors)

Each peer is timed with timeit (one thread, warm page cache), and the median of 15 repeats is
written as {name: seconds}. np.load of an .npz is lazy, so every array is materialised.
"""
import json
import os
import statistics
import sys
import timeit

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import vdt_io  # noqa: E402


def median_seconds(fn, repeat=15):
    fn()  # warm
    return statistics.median(timeit.repeat(fn, number=1, repeat=repeat))


def main(base, out):
    torch.set_num_threads(1)

    def np_load():
        with np.load(base + ".npz") as z:
            return [z[k] for k in z.files]

    def py_safetensors():
        tensors, _ = vdt_io.load_safetensors(open(base + ".safetensors", "rb").read())
        return [vdt_io.as_array(t) for t in tensors.values()]

    results = {
        "torch.load (.pt)": median_seconds(lambda: torch.load(base + ".pt")),
        "np.load (.npz)": median_seconds(np_load),
        "numpy safetensors reader (tools/vdt_io.py)": median_seconds(py_safetensors),
    }
    json.dump(results, open(out, "w"), indent=1)
    for k, v in results.items():
        print(f"{k}: {v * 1e3:.3f} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:]))
