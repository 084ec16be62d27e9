#!/usr/bin/python3
"""Raster-collision oracle for vdt/eval/collision_raster.hpp (tests/eval/test_raster.cpp).

usage: check_footprint.py OUT.txt

Re-implements, from the published code's arithmetic (numpy 1.24, torch 1.13, skimage 0.19), the
index math of the nuScenes planning metrics' raster collision checks:
  ST-P3   stp3/metrics.py PlanningMetric.evaluate_single_coll / evaluate_coll
  UniAD   planning_head_plugin/planning_metrics.py PlanningMetric (update's flip, evaluate_coll's flip)
  VAD     VAD/planner/metric_stp3.py PlanningMetric (no flip, rows N - r, the -bx/2 point check)
  BEV-Planner fbbev/planner_head/metric_stp3.py (0.1 m grid, 0.5 + 0.985793 m offset, the footprint
          turned with each step's heading and rounded, raster[lateral][forward])
and writes, as text (one record per line, whitespace separated):
  footprint <preset> <count>            then <count> lines "rr cc" (skimage.draw.polygon's order)
  path <case> <steps> x0 y0 ...         an ego-frame path (x forward, y left), %.17g doubles
  box <preset> <case> <t> <count>       then <count> lines "a b": the raster[a][b] the reference's
                                        box check reads for each footprint cell at step t (clipped)
  point <preset> <case> <t> <a> <b> <m> the raster[a][b] of the point check, m = 1 if inside the
                                        reference's mask (m = 0: a, b are the raw .long() values)
The float32 inputs are torch.tensor(path, dtype=float32) of the doubles, as a float32 pipeline
would see them; the C++ test feeds both the doubles and their float rounding.
"""
import math
import sys
import warnings

import numpy as np
import torch
from skimage.draw import polygon

EGO_L, EGO_W = 4.084, 1.85

# preset -> (resolution, the upstream expression of the box's lower and upper longitudinal ends)
PRESETS = {
    "uniad": (0.5, lambda h: (-h / 2. + 0.5, h / 2. + 0.5)),
    "stp3": (0.5, lambda h: (-h / 2. + 0.5, h / 2. + 0.5)),
    "vad": (0.5, lambda h: (-h / 2. + 0.5, h / 2. + 0.5)),
    # BEV-Planner adds the LiDAR-to-IMU distance after the 0.5: (-H/2 + 0.5) + 0.985793
    "bev_planner": (0.1, lambda h: (-h / 2. + 0.5 + 0.985793, h / 2. + 0.5 + 0.985793)),
}


def grid(res):
    # gen_dx_bx: float32 tensors of the Python doubles; the size from (50 - -50) / res as a long
    dx = torch.tensor([res, res], dtype=torch.float32)
    bx = torch.tensor([-50.0 + res / 2.0, -50.0 + res / 2.0], dtype=torch.float32)
    n = int(torch.tensor((50.0 - -50.0) / res, dtype=torch.long))
    return dx, bx, n


def footprint(preset):
    res, ends = PRESETS[preset]
    dx, bx, _ = grid(res)
    lo, hi = ends(EGO_L)
    pts = np.array([[lo, EGO_W / 2.], [hi, EGO_W / 2.], [hi, -EGO_W / 2.], [lo, -EGO_W / 2.]])
    pts = (pts - bx.numpy()) / dx.numpy()  # float64 (float64 op float32)
    rr, cc = polygon(pts[:, 0], pts[:, 1])  # rows longitudinal, columns lateral
    return rr, cc


def lidar(path):
    """ego (x, y) -> LiDAR (x_right, y_forward) = (-y, x), float32."""
    p = torch.tensor(path, dtype=torch.float32)
    return torch.stack([-p[:, 1], p[:, 0]], dim=1)


def box_refs(preset, path):
    """Per step, the (a, b) of raster[a][b] the reference's box check reads, one per footprint cell."""
    res, _ = PRESETS[preset]
    dx, bx, n = grid(res)
    rr, cc = footprint(preset)
    rc = np.stack([rr, cc], axis=-1)  # int64
    steps = len(path)
    if preset in ("stp3", "uniad", "vad"):
        t = lidar(path)
        if preset == "stp3":
            t = t * torch.tensor([-1, 1])  # evaluate_coll's flip: (-x_right, y_forward)
        # uniad: update() negates column 0 and evaluate_coll multiplies by [-1, 1]: net unchanged
        t = t.view(steps, 1, 2)[:, :, [1, 0]]  # evaluate_single_coll's swap
        q = (t / dx).numpy() + rc  # float32 + int64 -> float64
        if preset == "vad":
            r = (n - q[:, :, 0]).astype(np.int32)
        else:
            r = q[:, :, 0].astype(np.int32)
        c = q[:, :, 1].astype(np.int32)
        r = np.clip(r, 0, n - 1)
        c = np.clip(c, 0, n - 1)
        return [np.stack([r[s], c[s]], axis=-1) for s in range(steps)]
    # bev_planner: ego frame, the footprint turned per step, then raster[c][r]
    traj = torch.tensor(path, dtype=torch.float32)
    ratio = bx.numpy() / dx.numpy()  # float32
    base = rc + ratio  # float64
    with_ego = torch.cat([traj.new_zeros(1, 2), traj], 0)
    turned = []
    for s in range(steps):
        d = with_ego[s + 1] - with_ego[s]
        ang = torch.atan2(d[1], d[0])
        if d.norm() < 1:
            ang = 0
        ang = -(ang.clone().detach() if torch.is_tensor(ang) else torch.tensor(ang))  # -torch.tensor(ang)
        sn, cs = torch.sin(ang), torch.cos(ang)
        rot = torch.Tensor([[cs, -sn], [sn, cs]]).numpy()
        turned.append((base @ rot - ratio).round().astype(np.int64))
    q = (traj.view(steps, 1, 2) / dx).numpy() + np.stack(turned)
    r = np.clip(q[:, :, 0].astype(np.int32), 0, n - 1)
    c = np.clip(q[:, :, 1].astype(np.int32), 0, n - 1)
    return [np.stack([c[s], r[s]], axis=-1) for s in range(steps)]


def point_refs(preset, path):
    """Per step (a, b, inside) of the point check's raster[a][b]."""
    res, _ = PRESETS[preset]
    dx, bx, n = grid(res)
    if preset in ("stp3", "uniad"):
        t = lidar(path)
        if preset == "stp3":
            t = t * torch.tensor([-1, 1])
        xx, yy = t[:, 0], t[:, 1]
        a = ((yy - bx[0]) / dx[0]).long()
        b = ((xx - bx[1]) / dx[1]).long()
    elif preset == "vad":
        t = lidar(path)
        xx, yy = t[:, 0], t[:, 1]
        a = ((-bx[0] / 2 - yy) / dx[0]).long()
        b = ((-bx[1] / 2 + xx) / dx[1]).long()
    else:
        t = torch.tensor(path, dtype=torch.float32)
        xx, yy = t[:, 0], t[:, 1]
        xi = ((-bx[0] + xx) / dx[0]).long()
        yi = ((-bx[1] + yy) / dx[1]).long()
        a, b = yi, xi
    m = (a >= 0) & (a < n) & (b >= 0) & (b < n)
    return [(int(a[s]), int(b[s]), int(m[s])) for s in range(len(path))]


# Ego-frame paths (x forward, y left): ordinary driving, a 90-degree left turn, slow steps (< 1 m:
# BEV-Planner keeps heading 0), reversing and turning right, the grid's edges and far outside.
PATHS = {
    "straight": [(0.5, 0.0), (1.3, 0.02), (2.6, 0.1), (4.0, 0.3), (5.5, 0.6), (7.2, 1.0)],
    "left_turn": [(2.0, 0.0), (4.0, 0.0), (5.0, 1.5), (5.2, 3.5), (5.2, 5.5), (5.2, 7.5)],
    "slow": [(0.3, 0.2), (0.6, 0.5), (0.9, 0.9), (1.2, 1.4), (1.3, 2.1), (1.25, 2.8)],
    "reverse_right": [(-1.0, -2.0), (-3.0, -1.0), (-2.0, -4.0), (1.0, -4.5), (3.0, -2.0), (0.2, 0.1)],
    "diagonal": [(1.0, 1.0), (2.5, 2.5), (4.0, 4.0), (3.0, 6.0), (0.0, 7.0), (-3.0, 5.5)],
    "edge": [(49.9, 0.0), (50.3, -0.2), (-50.2, 49.8), (-49.99, -50.4), (100.0, 3.0), (-1.0e4, 1.0e4)],
    "far": [(1.0e9, 0.0), (1.0e10, 0.0), (-1.0e10, 5.0), (3.0e38, -3.0e38), (0.0, 1.0e10), (2.0e9, -2.0e9)],
    "boundary": [(0.25, -0.25), (-0.25, 0.25), (0.2500001, 0.7499999), (-0.3, -0.2), (49.75, -49.75),
                 (-49.75, 49.7)],
}


def unit_steps(seed):
    """Waypoints alternating with the origin, so each step displacement is a float32 vector within
    3 ulp of length 1 (BEV-Planner's `delta.norm() < 1` decides on those ulps): (0.28, 0.96),
    (0.6, 0.8) and rotations of them, nudged by -3..3 ulp per component."""
    rng = np.random.default_rng(seed)
    out = []
    base = [(0.28, 0.96), (0.6, 0.8)]
    for s in range(6):
        if s % 2:
            out.append((0.0, 0.0))
            continue
        x, y = base[s // 2 % 2]
        th = 0.0 if s < 2 else rng.uniform(-math.pi, math.pi)
        v = np.array([x * math.cos(th) - y * math.sin(th), x * math.sin(th) + y * math.cos(th)], np.float32)
        if s >= 2:
            for k in range(2):
                for _ in range(int(rng.integers(-3, 4)) % 7):
                    v[k] = np.nextafter(v[k], np.float32(2.0 if rng.random() < 0.5 else -2.0))
        out.append((float(v[0]), float(v[1])))
    return out


for _seed in range(6):
    PATHS[f"unit_steps{_seed}"] = unit_steps(_seed)
PATHS["unit_exact"] = [(0.28, 0.96), (0.0, 0.0), (0.6, 0.8), (0.0, 0.0), (-0.96, 0.28), (0.0, 0.0)]


def sincos_footprint_differences(count=4000, seed=7):
    """How often torch 1.13's float32 sin/cos (the oracle, BEV-Planner's own) and glibc's sinf/cosf
    (what collision_raster.hpp calls) turn BEV-Planner's 738-cell footprint differently, over `count`
    random headings: both through the same numpy product, so only the 1-ulp sin/cos differences
    count. Returns (headings where sin or cos differ, headings with a different footprint, cells)."""
    import ctypes
    libm = ctypes.CDLL("libm.so.6")
    for name in ("sinf", "cosf"):
        getattr(libm, name).restype = ctypes.c_float
        getattr(libm, name).argtypes = [ctypes.c_float]
    dx, bx, _ = grid(0.1)
    rr, cc = footprint("bev_planner")
    ratio = bx.numpy() / dx.numpy()
    base = np.stack([rr, cc], axis=-1) + ratio
    rng = np.random.default_rng(seed)
    ang = torch.tensor(rng.uniform(-math.pi, math.pi, count), dtype=torch.float32)
    ts, tc = torch.sin(ang).numpy(), torch.cos(ang).numpy()
    ulp = fp = cells = 0
    for k in range(count):
        a = float(ang[k])
        gs, gc = np.float32(libm.sinf(a)), np.float32(libm.cosf(a))
        if gs == ts[k] and gc == tc[k]:
            continue
        ulp += 1
        turned = []
        for sn, cs in ((ts[k], tc[k]), (gs, gc)):
            rot = np.array([[cs, -sn], [sn, cs]], dtype=np.float32)
            turned.append((base @ rot - ratio).round().astype(np.int64))
        differ = int(np.any(turned[0] != turned[1], axis=1).sum())
        fp += 1 if differ else 0
        cells += differ
    return ulp, fp, cells


def main():
    # astype(np.int32) of a value beyond int32 (the "far" path) is the quirk reproduced, not a bug here
    warnings.filterwarnings("ignore", "invalid value encountered in cast", RuntimeWarning)
    if len(sys.argv) != 2:
        sys.exit(__doc__)
    lines = []
    for preset in PRESETS:
        rr, cc = footprint(preset)
        lines.append(f"footprint {preset} {len(rr)}")
        lines += [f"{r} {c}" for r, c in zip(rr, cc)]
    expected_counts = {"uniad": 32, "stp3": 32, "vad": 32}
    for preset, count in expected_counts.items():
        got = len(footprint(preset)[0])
        if got != count:
            sys.exit(f"check_footprint.py: the {preset} footprint has {got} cells, the references' 32")
    for name, path in PATHS.items():
        flat = " ".join(f"{v:.17g}" for xy in path for v in xy)
        lines.append(f"path {name} {len(path)} {flat}")
        for preset in PRESETS:
            for s, ab in enumerate(box_refs(preset, path)):
                lines.append(f"box {preset} {name} {s} {len(ab)}")
                lines += [f"{a} {b}" for a, b in ab]
            for s, (a, b, m) in enumerate(point_refs(preset, path)):
                lines.append(f"point {preset} {name} {s} {a} {b} {m}")
    with open(sys.argv[1], "w") as f:
        f.write("\n".join(lines) + "\n")
    count = 4000
    ulp, fp, cells = sincos_footprint_differences(count)
    print(f"check_footprint.py: torch vs glibc float32 sin/cos differ on {ulp} of {count} random headings; "
          f"BEV-Planner's turned footprint differs on {fp} of {count} headings ({cells} cells of {738 * count})")


if __name__ == "__main__":
    main()
