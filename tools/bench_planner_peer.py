#!/usr/bin/python3
"""Python torch peers of bench/planner.cpp: one plan of the same policy in eager PyTorch and as the
frozen TorchScript module, in float32 on one thread.

usage: bench_planner_peer.py WEIGHTS.safetensors FROZEN.pt OUT.json [--repeats N]

WEIGHTS is the policy `tools/export_weights.py random-policy` wrote (the weights bench/planner.cpp
binds), FROZEN the module `tools/export_weights.py torchscript --weights WEIGHTS` exported from it.
"eager" is vdt_torch.planner.PlanModule run eagerly (the schedule built once, as the C++ prepare()
does: the loop a PyTorch user writes); "frozen" is torch.jit.load(FROZEN). Both take the same
(bev_tokens, ctx_tokens, proposal) and are checked against each other first. The median time per
plan over N repeats is written as {name: seconds}.
"""
import argparse
import json
import os
import sys

import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from vdt_torch import export, planner  # noqa: E402


def main(argv):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("weights")
    ap.add_argument("frozen")
    ap.add_argument("out")
    ap.add_argument("--repeats", type=int, default=50)
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    policy = export.load_policy(a.weights)
    frozen = torch.jit.load(a.frozen).eval()
    inputs = planner.example_inputs(policy, 1)
    with torch.inference_mode():
        err = float((frozen(*inputs) - planner.eager_plan(policy, *inputs)).abs().max())
    if not err <= 1e-5:  # the export checked 1e-6 on its own inputs; these are the same kind
        print(f"bench_planner_peer.py: frozen and eager plans differ by {err}", file=sys.stderr)
        return 1
    eager_ms, frozen_ms = planner.time_plans(policy, frozen, inputs, repeats=a.repeats)
    result = {"python eager plan": eager_ms * 1e-3, "python torchscript frozen plan": frozen_ms * 1e-3}
    with open(a.out, "w") as f:
        json.dump(result, f, indent=1)
    print(f"one thread, median of {a.repeats}: eager {eager_ms:.2f} ms, frozen TorchScript {frozen_ms:.2f} ms "
          f"per plan (max |frozen - eager| {err:.2g})", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
