#!/usr/bin/python3
"""Checks examples/lift_splat (vdt_lift_splat) against the LSS reference cases and on its scene.

usage: lift_splat_check.py case PROGRAM CASE.safetensors OUT_DIR
       lift_splat_check.py synthetic PROGRAM OUT_DIR

case: runs PROGRAM on a case written by gen_bev_reference.py with the grid of the case's
__metadata__ and --voxel trunc, and compares its BEV .npy with the case's `bev` (LSS's
voxel_pooling, the QuickCumsum trick, torch 1.13 float32) within the parity suite's tolerance:
|ours - bev| <= 1e-5 * the mass of the cell's (z, c) plane, the sum of |depth * feature_c| over the
points kept in z slice z (a lower bound of the prefix sums whose difference is a cumsum cell; the
cell's own value can cancel to 0, and torch's own bev misses 1e-5 relative to the cell in 31 % of
lss_default's non-zero cells, docs/bev.md). The SVG must parse as XML.

synthetic: runs PROGRAM without a file (the round-trip scene) and checks the .npy's shape
(9 classes, 200, 200), that every box class (1..8) has mass and that the SVG parses.
Exits 1 with the reason on any failure.
"""
import os
import subprocess
import sys
import xml.etree.ElementTree as ET

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import vdt_io  # noqa: E402

TOLERANCE = 1e-5


def run(cmd):
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    sys.stdout.write(r.stdout)
    if r.returncode != 0:
        raise SystemExit(f"FAIL: {' '.join(cmd)} exited {r.returncode}: {r.stderr.strip()}")


def check_svg(path):
    root = ET.parse(path).getroot()
    rects = sum(1 for e in root.iter() if e.tag.endswith("rect"))
    if rects < 2:
        raise SystemExit(f"FAIL: {path} has {rects} rects")


def case(program, path, out_dir):
    t, meta = vdt_io.load_file(path)
    name = os.path.splitext(os.path.basename(path))[0]
    npy, svg = os.path.join(out_dir, name + ".npy"), os.path.join(out_dir, name + ".svg")
    cmd = [program, path, "--voxel", "trunc", "--out", npy, "--image", svg, "--repeat", "3"]
    for key in ["xbound", "ybound", "zbound", "dbound"]:
        cmd += ["--" + key, meta[key]]
    cmd += ["--final-dim"] + meta["final_dim"].split(",") + ["--downsample", meta["downsample"]]
    run(cmd)
    ours = np.load(npy).astype(np.float64)
    bev = t["bev"].astype(np.float64)
    if ours.shape != bev.shape:
        raise SystemExit(f"FAIL: {name}: grid {ours.shape}, LSS's bev {bev.shape}")
    # The mass per (z, c) plane: sum over the points kept in slice z of |depth * feature_c|.
    depth, features, cells = t["depth"].astype(np.float64), t["features"].astype(np.float64), t["cells"]
    N, D, fH, fW = depth.shape
    C = features.shape[1]
    nz = bev.shape[0] // C
    kept = cells >= 0
    z = np.where(kept, cells % nz, 0)
    mass = np.zeros((nz, C))
    for zi in range(nz):
        w = np.abs(depth) * (kept & (z == zi))             # (N, D, fH, fW)
        mass[zi] = np.einsum("ndhw,nchw->c", w, np.abs(features))
    mass = mass.reshape(nz * C)[:, None, None]
    diff = np.abs(ours - bev)
    worst = float((diff / mass).max())
    over = int((diff > TOLERANCE * mass).sum())
    print(f"{name}: max |ours - LSS| / (z, c) plane mass = {worst:.3g} (tolerance {TOLERANCE:g}); "
          f"cells over it: {over} of {diff.size}; non-zero cells: LSS {int((bev != 0).sum())}, ours {int((ours != 0).sum())}")
    if over:
        raise SystemExit(f"FAIL: {name}: {over} cells differ from LSS's bev by more than {TOLERANCE:g} of the mass")
    check_svg(svg)


def synthetic(program, out_dir):
    npy, svg = os.path.join(out_dir, "scene.npy"), os.path.join(out_dir, "scene.svg")
    run([program, "--out", npy, "--image", svg, "--repeat", "3"])
    grid = np.load(npy)
    if grid.shape != (9, 200, 200):
        raise SystemExit(f"FAIL: the scene's grid is {grid.shape}, expected (9, 200, 200)")
    mass = grid.reshape(9, -1).sum(1)
    if not (mass[1:] > 0).all():
        raise SystemExit(f"FAIL: a box class has no mass: {mass.tolist()}")
    check_svg(svg)
    print(f"scene: class masses {mass.tolist()}")


def main(argv):
    if len(argv) == 4 and argv[0] == "case":
        os.makedirs(argv[3], exist_ok=True)
        case(argv[1], argv[2], argv[3])
    elif len(argv) == 3 and argv[0] == "synthetic":
        os.makedirs(argv[2], exist_ok=True)
        synthetic(argv[1], argv[2])
    else:
        print(__doc__, file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
