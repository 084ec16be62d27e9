#!/usr/bin/python3
"""Parity data for vdt/eval's boxes (box.hpp, collision_exact.hpp, occupancy.hpp) from
independent oracles: shapely (Polygon.intersects) for box overlap and the exact collision check,
skimage.draw.polygon for RasterRule::cell_centre, and for RasterRule::stp3 / uniad / vad /
bev_planner each reference's own occupancy builder run in its own raster layout, dtypes and
rounding (ST-P3 NuscenesData.get_birds_eye_view_label, UniAD occflow_label.py
GenerateOccFlowLabels, VAD metric_stp3.py _get_poly_region_in_image, BEV-Planner loading.py
LoadFutBoxInfo.world2bev_vis) with cv2.fillPoly, then permuted to the canonical layout with numpy.
The boxes are in our ego frame; each builder gets them in its frame (LiDAR: x_right = -y,
y_forward = x), its float32 box tensors modelled as the float32 rounding of the exact corners.

usage: gen_eval_boxes_reference.py OUT.txt

Every float is written with float.hex (exact). Every input value is float32-representable, so the
C++ test runs the same cases as float and as double. Line formats (one case per line):
  overlap  AX AY AYAW AL AW  BX BY BYAW BL BW  EXPECT NEAR
      EXPECT: shapely intersects (touching counts). NEAR: 1 when the pair is within 1e-9 m of
      touching (disjoint with distance < 1e-9, or intersecting but no longer once both polygons
      are shrunk by 1e-9), where double rounding of the corners decides; 2 when the pair touches
      exactly in exact arithmetic (axis-aligned boxes on representable coordinates: must agree).
  raster RULE MIN RES N  X Y YAW L W  COUNT (START LENGTH)*COUNT
      one box alone; the occupied canonical cells (i along ego x, j along ego y) as COUNT runs of
      consecutive flat indices i * N + j, each START LENGTH.
  scene RULE CLASSES MIN RES N STEPS NBOX (STEP CLS X Y YAW L W)*NBOX  then per step: COUNT (START LENGTH)*COUNT
      CLS 0 vehicle, 1 pedestrian, 2 other; CLASSES 0 vehicles, 1 vehicles_and_pedestrians.
  exact HEADING L W OFFSET MINSTEP CLASSES STEPS (X Y)*STEPS NBOX (STEP CLS X Y YAW L W)*NBOX
        EXPECT*STEPS NEAR*STEPS
      HEADING 0 axis_aligned, 1 waypoint_heading (atan2 of the step displacement from the previous
      waypoint, the origin for step 0; yaw 0 when the displacement is shorter than MINSTEP); the
      ego box L x W centred OFFSET ahead of the waypoint along that yaw; EXPECT[t] = shapely
      intersects with any selected box of step t; NEAR[t] as above for any selected pair.
"""
import math
import os
import sys

import cv2
import numpy as np
import torch
from shapely.geometry import Polygon
from skimage.draw import polygon as sk_polygon

NEAR = 1e-9


def h(v):
    """float.hex without the mantissa's trailing zeros (float32 values need 6 hex digits)."""
    text = float(v).hex()
    if "." not in text:
        return text
    mantissa, exponent = text.split("p")
    return mantissa.rstrip("0").rstrip(".") + "p" + exponent


def f32(v):
    return float(np.float32(v))


def corners(x, y, yaw, length, width):
    """Front-left, rear-left, rear-right, front-right, in the same operation order as box.hpp."""
    hl, hw = 0.5 * length, 0.5 * width
    c, s = math.cos(yaw), math.sin(yaw)
    ux, uy = c * hl, s * hl
    nx, ny = -s * hw, c * hw
    return [(x + ux + nx, y + uy + ny), (x - ux + nx, y - uy + ny),
            (x - ux - nx, y - uy - ny), (x + ux - nx, y + uy - ny)]


def near_flag(pa, pb):
    if pa.intersects(pb):
        shrunk_a, shrunk_b = pa.buffer(-NEAR, join_style=2), pb.buffer(-NEAR, join_style=2)
        return 0 if (not shrunk_a.is_empty and not shrunk_b.is_empty and shrunk_a.intersects(shrunk_b)) else 1
    return 1 if pa.distance(pb) < NEAR else 0


def random_box(rng, centre=6.0, tiny=False):
    size = rng.uniform(0.01, 0.3, 2) if tiny else rng.uniform([0.3, 0.3], [12.0, 4.0])
    return [f32(rng.uniform(-centre, centre)), f32(rng.uniform(-centre, centre)), f32(rng.uniform(-math.pi, math.pi)),
            f32(size[0]), f32(size[1])]


def overlap_cases(rng, lines, stats):
    def add(a, b, near=None):
        pa, pb = Polygon(corners(*a)), Polygon(corners(*b))
        expect = 1 if pa.intersects(pb) else 0
        flag = near_flag(pa, pb) if near is None else near
        stats[flag] += 1
        lines.append("overlap " + " ".join(h(v) for v in a + b) + f" {expect} {flag}")

    for _ in range(2000):  # random pairs, about half overlapping
        add(random_box(rng), random_box(rng))
    for _ in range(500):  # small and thin boxes
        add(random_box(rng, 0.5, tiny=True), random_box(rng, 0.5, tiny=rng.random() < 0.5))
    # Near-touching: b placed along a random direction at gap g beyond the touching distance of a
    # support-function search (found by bisection on shapely's answer), for g of both signs.
    for _ in range(600):
        a, b = random_box(rng, 0.0), random_box(rng, 0.0)
        d = rng.uniform(-math.pi, math.pi)
        ux, uy = math.cos(d), math.sin(d)
        pa = Polygon(corners(*a))
        lo, hi = 0.0, 30.0
        for _ in range(60):  # 30 m / 2^60: below a double's resolution at these distances
            mid = 0.5 * (lo + hi)
            bm = [b[0] + mid * ux, b[1] + mid * uy] + b[2:]
            if pa.intersects(Polygon(corners(*bm))):
                lo = mid
            else:
                hi = mid
        for gap in (-1e-3, -1e-6, -1e-8, -1e-12, 1e-12, 1e-8, 1e-6, 1e-3):
            t = lo + gap
            add(a, [b[0] + t * ux, b[1] + t * uy] + b[2:])
    # Exactly touching axis-aligned boxes (every corner exact in double): shared edges and corners.
    for _ in range(200):
        ax, ay = float(rng.integers(-8, 8)) / 4, float(rng.integers(-8, 8)) / 4
        al, aw = float(rng.integers(1, 16)) / 4, float(rng.integers(1, 16)) / 4
        bl, bw = float(rng.integers(1, 16)) / 4, float(rng.integers(1, 16)) / 4
        sx, sy = int(rng.integers(-1, 2)), int(rng.integers(-1, 2))
        if sx == 0 and sy == 0:
            sx = 1
        bx = ax + sx * (al + bl) / 2 if sx else ax + float(rng.integers(-4, 5)) / 4
        by = ay + sy * (aw + bw) / 2 if sy else ay + float(rng.integers(-4, 5)) / 4
        add([ax, ay, 0.0, al, aw], [bx, by, 0.0, bl, bw], near=2)


def cells_cell_centre(box, gmin, res, n):
    pts = corners(*box)
    rows = np.array([(p[0] - gmin) / res - 0.5 for p in pts])
    cols = np.array([(p[1] - gmin) / res - 0.5 for p in pts])
    rr, cc = sk_polygon(rows, cols, shape=(n, n))
    img = np.zeros((n, n), np.uint8)
    img[rr, cc] = 1
    return img


def builder_constants(gmin, res):
    """The builders' torch.tensor constants: float32 bev_start_position (= bx) and resolution (= dx)."""
    bsp = np.array([gmin + res / 2.0] * 2, dtype=np.float32)
    bres = np.array([res] * 2, dtype=np.float32)
    return bsp, bres


def cells_stp3(box, gmin, res, n):
    """ST-P3 get_birds_eye_view_label: float64 ego-frame corners, np.round, swap to (col, row)."""
    bsp, bres = builder_constants(gmin, res)
    pts = np.array(corners(*box))
    pts = np.round((pts - bsp[:2] + bres[:2] / 2.0) / bres[:2]).astype(np.int32)
    pts[:, [1, 0]] = pts[:, [0, 1]]
    img = np.zeros((n, n))
    cv2.fillPoly(img, [pts], 1.0)
    return img.astype(np.uint8)  # stp3 layout is the canonical one


def lidar_corners_f32(box):
    """The box's corners in the LiDAR frame (x_right = -y, y_forward = x), as a float32 tensor holds them."""
    return np.array([(-y, x) for x, y in corners(*box)], dtype=np.float32)


def cells_uniad(box, gmin, res, n):
    """UniAD GenerateOccFlowLabels: float32 LiDAR corners, float32 arithmetic, np.round, (col, row) = (x_r, y_f)."""
    bsp, bres = builder_constants(gmin, res)
    bbox_corners = lidar_corners_f32(box)
    bbox_corners = np.round((bbox_corners - bsp[:2] + bres[:2] / 2.0) / bres[:2]).astype(np.int32)
    img = np.zeros((n, n))
    cv2.fillPoly(img, [bbox_corners], 1.0)
    return img[:, ::-1].astype(np.uint8)  # uniad raster[r][c] = canonical[r][N-1-c]


def cells_vad(box, gmin, res, n):
    """VAD _get_poly_region_in_image: float32 LiDAR corners, lidar2cv_rot diag(1, -1) (float64 from here)."""
    bsp, bres = builder_constants(gmin, res)
    agent_corner_lidar = lidar_corners_f32(box).T  # (2, 4)
    lidar2cv_rot = np.array([[1, 0], [0, -1]])
    agent_corner_cv2 = (np.matmul(lidar2cv_rot, agent_corner_lidar) - bsp[:2, None]
                        + bres[:2, None] / 2.0).T / bres[:2]
    agent_corner_cv2 = np.round(agent_corner_cv2).astype(np.int32)
    img = np.zeros((n, n))
    cv2.fillPoly(img, [agent_corner_cv2], 1.0)
    return img[::-1, ::-1].astype(np.uint8)  # vad raster[r][c] = canonical[N-1-r][N-1-c]


def cells_bev_planner(box, gmin, res, n):
    """BEV-Planner LoadFutBoxInfo: float32 ego corners (torch), int((x - bx) / dx) on 0-d float32 tensors."""
    dx = torch.Tensor([res, res, 20.0])
    bx = torch.Tensor([gmin + res / 2.0, gmin + res / 2.0, 0.0])
    box_corners = torch.tensor(np.array(corners(*box)), dtype=torch.float32)

    def world2bev_vis(x, y):
        return int((x - bx[0].item()) / dx[0].item()), int((y - bx[1].item()) / dx[1].item())

    pts = np.array([world2bev_vis(*c) for c in box_corners], dtype=np.int32)
    img = np.zeros((n, n))
    cv2.fillPoly(img, [pts], 1.0)
    return img.T.astype(np.uint8)  # bev_planner raster[r][c] = canonical[c][r]


RULES = {"cell_centre": cells_cell_centre, "stp3": cells_stp3, "uniad": cells_uniad, "vad": cells_vad,
         "bev_planner": cells_bev_planner}


def cell_list(img):
    """The occupied cells as runs of consecutive flat indices i * N + j: COUNT (START LENGTH)*COUNT."""
    flat = np.flatnonzero(img.reshape(-1))
    if len(flat) == 0:
        return "0"
    breaks = np.flatnonzero(np.diff(flat) != 1) + 1
    starts = np.concatenate([[0], breaks])
    ends = np.concatenate([breaks, [len(flat)]])
    return f"{len(starts)} " + " ".join(f"{int(flat[a])} {int(b - a)}" for a, b in zip(starts, ends))


def raster_cases(rng, lines):
    grids = [(-50.0, 0.5, 200, 2000), (-50.0, 0.1, 1000, 200), (f32(-7.3), f32(0.37), 41, 700)]
    for gmin, res, n, count in grids:
        extent = -gmin * 1.1

        def emit(box):
            raster_lines(lines, gmin, res, n, box)

        for k in range(count):
            kind = k % 10
            if kind < 7:  # random, some across the grid's edges
                box = random_box(rng, extent)
            elif kind == 7:  # tiny or flat: rounding collapses them to lines, points or crossed quadrilaterals
                box = random_box(rng, extent, tiny=k % 20 == 7)
                if k % 40 == 17:
                    box[4] = 0.0  # a segment
                elif k % 40 == 37:
                    box[3] = box[4] = 0.0  # a point
            elif kind == 8:  # near the grid's edges and corners
                box = random_box(rng, 0.0)
                box[0] = f32(gmin + rng.uniform(-3, 3) if rng.random() < 0.5 else gmin + n * res + rng.uniform(-3, 3))
                box[1] = f32(rng.uniform(gmin - 3, gmin + n * res + 3))
            else:  # axis-aligned with corners on cell edges and centres (ties of round and of skimage)
                q = rng.integers(-5, 2 * n + 5, 2) / 2.0
                le, wi = rng.integers(1, 20, 2) / 2.0
                box = [f32(gmin + q[0] * res), f32(gmin + q[1] * res), 0.0, f32(le * res), f32(wi * res)]
            emit(box)
        # Long boxes from far outside across the grid: cv2's line clipping and the fill's
        # fixed-point edges at coordinates of thousands of cells.
        for _ in range(count // 20):
            box = [f32(rng.uniform(-4, 4) * extent), f32(rng.uniform(-4, 4) * extent), f32(rng.uniform(-math.pi, math.pi)),
                   f32(rng.uniform(2, 12) * extent), f32(rng.uniform(0.01, 0.5) * extent)]
            emit(box)


def raster_lines(lines, gmin, res, n, box):
    names = list(RULES)
    if n >= 1000:  # keep the test light on the big grid: cell_centre, bev_planner and one other builder
        names = ["cell_centre", "bev_planner", names[1 + (len(lines) // 3) % 3]]
    for rule in names:
        fill = RULES[rule]
        lines.append(f"raster {rule} {h(gmin)} {h(res)} {n} " + " ".join(h(v) for v in box) + " "
                     + cell_list(fill(box, gmin, res, n)))


def scene_cases(rng, lines):
    gmin, res, n, steps = -50.0, 0.5, 200, 6
    for k in range(40):
        rule = list(RULES)[k % 5]
        classes = (k // 5) % 2
        boxes = []
        for _ in range(int(rng.integers(5, 30))):
            cls = int(rng.choice([0, 0, 1, 1, 2]))
            box = random_box(rng, 55.0) if cls != 1 else random_box(rng, 55.0, tiny=True)
            boxes.append([int(rng.integers(0, steps)), cls] + box)
        out = [f"scene {rule} {classes} {h(gmin)} {h(res)} {n} {steps} {len(boxes)}"]
        out += [f"{b[0]} {b[1]} " + " ".join(h(v) for v in b[2:]) for b in boxes]
        for t in range(steps):
            img = np.zeros((n, n), np.uint8)
            for b in boxes:
                if b[0] == t and (b[1] == 0 or (b[1] == 1 and classes == 1)):
                    img |= RULES[rule](b[2:], gmin, res, n)
            out.append(cell_list(img))
        lines.append(" ".join(out))


def exact_cases(rng, lines, stats):
    steps = 6
    for k in range(400):
        heading = k % 2
        classes = (k // 2) % 2
        length, width = f32(rng.uniform(3.5, 5.0)), f32(rng.uniform(1.5, 2.2))
        offset = f32(rng.choice([0.5, 0.5 + 0.985793, 0.0, rng.uniform(-1, 2)]))
        min_step = 1.0
        # A path: speed 0..15 m/s, a turn rate, 0.5 s steps; some paths creep (steps < 1 m).
        speed, turn = rng.uniform(0, 15) if k % 5 else rng.uniform(0, 1.8), rng.uniform(-0.4, 0.4)
        x = y = th = 0.0
        path = []
        for _ in range(steps):
            th += turn * 0.5
            x, y = x + speed * 0.5 * math.cos(th), y + speed * 0.5 * math.sin(th)
            path += [f32(x), f32(y)]
        # Agents around the path: some placed on it (collisions), some near, of every class.
        boxes = []
        for _ in range(int(rng.integers(3, 12))):
            t = int(rng.integers(0, steps))
            cls = int(rng.choice([0, 0, 1, 2]))
            b = random_box(rng, 4.0, tiny=False) if cls != 1 else [0, 0, f32(rng.uniform(-3, 3)), f32(0.7), f32(0.7)]
            b[0], b[1] = f32(path[2 * t] + rng.uniform(-5, 5)), f32(path[2 * t + 1] + rng.uniform(-4, 4))
            boxes.append([t, cls] + b)
        expect, near = [], []
        px = py = 0.0
        for t in range(steps):
            wx, wy = path[2 * t], path[2 * t + 1]
            dx, dy = wx - px, wy - py
            yaw = math.atan2(dy, dx) if heading == 1 and not math.sqrt(dx * dx + dy * dy) < min_step else 0.0
            px, py = wx, wy
            ego = Polygon(corners(wx + offset * math.cos(yaw), wy + offset * math.sin(yaw), yaw, length, width))
            hit = nr = 0
            for b in boxes:
                if b[0] != t or not (b[1] == 0 or (b[1] == 1 and classes == 1)):
                    continue
                pb = Polygon(corners(*b[2:]))
                hit |= 1 if ego.intersects(pb) else 0
                nr |= near_flag(ego, pb)
            expect.append(hit)
            near.append(nr)
            stats["steps"] += 1
            stats["hits"] += hit
            stats["near"] += nr
        out = [f"exact {heading} {h(length)} {h(width)} {h(offset)} {h(min_step)} {classes} {steps}",
               " ".join(h(v) for v in path), str(len(boxes))]
        out += [f"{b[0]} {b[1]} " + " ".join(h(v) for v in b[2:]) for b in boxes]
        out += [" ".join(str(v) for v in expect), " ".join(str(v) for v in near)]
        lines.append(" ".join(out))


def main(out_path):
    rng = np.random.default_rng(20261216)
    lines = []
    overlap_stats = {0: 0, 1: 0, 2: 0}
    exact_stats = {"steps": 0, "hits": 0, "near": 0}
    overlap_cases(rng, lines, overlap_stats)
    raster_cases(rng, lines)
    scene_cases(rng, lines)
    exact_cases(rng, lines, exact_stats)
    os.makedirs(os.path.dirname(os.path.abspath(out_path)), exist_ok=True)
    with open(out_path, "w") as f:
        f.write("\n".join(lines) + "\n")
    print(f"{out_path}: {len(lines)} cases; overlap pairs: {overlap_stats[0]} clear, {overlap_stats[1]} within "
          f"{NEAR} m of touching, {overlap_stats[2]} exactly touching; exact steps: {exact_stats['steps']} "
          f"({exact_stats['hits']} collisions, {exact_stats['near']} near-touching)")


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit(__doc__)
    main(sys.argv[1])
