#!/usr/bin/python3
"""Writes an input case file for examples/plan.cpp (vdt_plan): one scene of planner::DefaultConfig.

usage: make_plan_case.py OUT.safetensors [--grid] [--seed N] [--no-proposal]

The case is one safetensors file (docs/planner.md, "Example"):
  bev_tokens (100, 128) F32   the BEV tokens (DefaultConfig's 10 x 10 BFC tokens, d = 128), or with
  bev_grid (64, 200, 200) F32 --grid the BEV grid itself (C, X, Y), which the policy compresses;
  proposal (6, 2) F32         the VLM's path proposal in metres (x forward, y left);
  metadata vlm_answer         the VLM's answer text (docs/vlm_format.md), whose path is the proposal.
Without --no-proposal the proposal tensor is written too (it then takes precedence over the
answer's path). The values are seeded random numbers: a format example, not a real scene.
"""
import argparse
import json
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import vdt_io  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(prog="make_plan_case.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("out")
    ap.add_argument("--grid", action="store_true", help="write bev_grid (64, 200, 200) instead of bev_tokens")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-proposal", action="store_true", help="leave the proposal to the answer's path")
    a = ap.parse_args(argv)
    rng = np.random.default_rng(a.seed)
    # A gentle left curve at about 4.5 m/s, 0.5 s a waypoint, rounded to 3 decimals so that the
    # answer text and the tensor hold the same numbers.
    t = np.arange(1, 7) * 0.5
    path = np.round(np.stack([4.5 * t, 0.08 * t ** 2 + 0.1 * rng.standard_normal(6)], axis=1), 3)
    answer = {"detections": [{"class": "car", "x": 14.2, "y": -3.1, "distance": 14.5, "heading": 0.02},
                             {"class": "pedestrian", "x": 8.5, "y": 4.0}],
              "advice": {"speed": "keep", "direction": "straight", "reason": "the lane ahead is clear"},
              "path": path.tolist()}
    tensors = {}
    if a.grid:
        tensors["bev_grid"] = rng.standard_normal((64, 200, 200)).astype(np.float32)
    else:
        tensors["bev_tokens"] = (0.5 * rng.standard_normal((100, 128))).astype(np.float32)
    if not a.no_proposal:
        tensors["proposal"] = path.astype(np.float32)
    vdt_io.save_file(a.out, tensors, metadata={"vlm_answer": json.dumps(answer)})
    print(f"{a.out}: {'bev_grid' if a.grid else 'bev_tokens'}, {len(answer['detections'])} detections, "
          f"proposal {'from the answer' if a.no_proposal else 'tensor'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
