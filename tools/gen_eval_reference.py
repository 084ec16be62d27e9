#!/usr/bin/python3
"""Parity data for vdt/eval: the open-loop planning metrics of ST-P3, UniAD, VAD and BEV-Planner.

usage: gen_eval_reference.py --out DIR [--check]

Re-implements, in torch 1.13 float32 and numpy as the originals compute (skimage.draw.polygon for
the ego footprint), from the published code:
  stp3         OpenDriveLab/ST-P3 stp3/metrics.py PlanningMetric, driven as evaluate.py does: one
               PlanningMetric(cfg, 2*(i+1)) per horizon fed the first cur_time steps, batch 1, the
               reported number value.mean() of compute(). ST-P3 has no validity mask (its dataset
               yields only complete futures): the driver feeds the fully valid samples only.
  uniad        OpenDriveLab/UniAD .../planning_head_plugin/planning_metrics.py PlanningMetric:
               update()'s x negation (net: evaluate_coll sees the LiDAR path), L2 masked by
               gt_trajs_mask, every sample counted; reported per step. UniAD's occupancy GT is 255
               at the invalid future frames, so the GT "collides" there and both checks are masked:
               the driver fills invalid steps with 255 in the reference's raster (and only there).
  vad          hustvl/VAD .../VAD/planner/metric_stp3.py PlanningMetric and the per-sample driver
               compute_planner_metric_stp3 in VAD/VAD.py: per horizon compute_L2 and evaluate_coll
               on the first cur_time steps, obj_coll.mean() per sample, fut_valid samples only,
               averaged over them.
  bev_planner  NVlabs/BEV-Planner .../planner_head/metric_stp3.py (0.1 m grid, heading-rotated
               footprint, ego frame) and its driver in naive_planner.py get_bboxes: ignore_gt=False,
               collision = obj_box_coll.max() over the steps < cur_time per sample.
Each reference is fed its own frame and raster layout: the cases are made in the vdt ego frame
(x forward, y left, float32) with a canonical occupancy (i along x, j along y); LiDAR paths are
(x_right, y_forward) = (-y, x) (exact), and the rasters are the exact permutations of
the table in include/vdt/eval/collision_raster.hpp (uniad [:, :, ::-1], vad [:, ::-1, ::-1],
bev_planner transposed).

Cases (COUNTS, 370 per preset, seeded): random drives with blobs near the path (and where VAD's
point check looks, see ghost()); waypoints on the lattices where some reference's index math is
integral, exactly and 1-2 float32 ulps either side, with single cells just outside the footprint;
the grid edge (|x| or |y| 49.5..51, some to 60, border strips); masked steps (scene ends, holes;
garbage GT there); GT paths that collide; turning paths, backwards, steps < 1 m and about 1 m.

Writes DIR/<preset>.safetensors for preset in stp3, uniad, vad, bev_planner:
  inputs  pred, gt (S,6,2) float32 ego frame; valid (S,6) uint8; kind (S,) int32 (case family, see
          KINDS); rects (R,6) int32 rows (sample, t, i0, i1, j0, j1): the canonical occupancy of
          sample s at step t is 1 on [i0, i1) x [j0, j1) of each of its rects, 0 elsewhere.
  raw, per sample and step, as the reference's own functions compute them on every sample (also
  the ones its driver skips): raw_box, raw_point, raw_gt (S,6) uint8 (box check of pred, point
  check of pred before masking, box check of gt); for uniad these use the 255-filled raster, so
  only valid steps mean anything there.
  aggregates, from the reference drivers: box_sum, point_sum (6,) int64 per-step collision counts
  after GT masking (the horizon-3 s pass); l2_sum (6,) float64; any_box, any_point (3,) int64 per
  horizon the samples whose masked collision is set at some step < T (bev_planner's max); counts
  (2,) int64 = (samples seen, samples counted); gt_masked (1,) int64 the valid steps of counted
  samples whose GT path collides (what the masking removes; from raw_gt, upstream reports none);
  table_l2, table_box, table_point (3,) float64 the reported values at 1, 2, 3 s recomputed in
  double from the reference's counts and its L2 formula evaluated in double over the same
  float32 inputs; upstream_l2, upstream_box,
  upstream_point (3,) float64 the values as the reference itself reports them (float32 tensors).
and __metadata__: preset, grid "min,res,size", seed, kinds.

--check: self-consistency of the re-implementations, exits 1 on failure: UniAD on (x, y) and the
canonical raster gives the raw checks of ST-P3 on the mirrored world (x, -y) and raster[:, :, ::-1]
(every other sample). Note ST-P3 and UniAD do NOT agree on the same world: both truncate toward
zero, ST-P3 the lateral index of y, UniAD that of x_right = -y, so for a y off the 0.5 m lattice
their 4 footprint columns are shifted by one (ego at y = 0.3: ST-P3 covers j = 98..101, UniAD
j = 99..102; about a tenth of the box checks here differ). Also: VAD's and BEV-Planner's
evaluate_coll on the first 2 and 4 steps equal the first entries of the 6-step call (the drivers
below call it once and slice); the upstream (float32) tables agree with the double ones within
float32 rounding; every kind produces both outcomes of the box check; the footprint is 32 cells at
0.5 m.
"""
import argparse
import copy
import math
import os
import sys
import time
import warnings

import numpy as np
import torch
from skimage.draw import polygon

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import vdt_io  # noqa: E402

torch.set_num_threads(1)
warnings.filterwarnings("ignore", message="To copy construct from a tensor")

EGO_W, EGO_H = 1.85, 4.084   # ego width, length (m), all four references
LIDAR_TO_IMU = 0.985793      # BEV-Planner's extra footprint offset (its frame is the IMU's)
STEPS = 6
KINDS = ["random", "boundary", "edge", "masked", "gt_collide", "turning"]


# ---- shared pieces of the references ------------------------------------------------------------

def gen_dx_bx(res, lo=-50.0):
    """gen_dx_bx / calculate_birds_eye_view_parameters of the references (x, y, z bounds)."""
    bounds = [[lo, -lo, res], [lo, -lo, res], [-10.0, 10.0, 20.0]]
    dx = torch.Tensor([b[2] for b in bounds])
    bx = torch.Tensor([b[0] + b[2] / 2.0 for b in bounds])
    dim = torch.tensor([(b[1] - b[0]) / b[2] for b in bounds], dtype=torch.long)
    return dx[:2], bx[:2], dim.numpy()


_FOOTPRINTS = {}


def ego_footprint(H, W, offset, dx, bx):
    """The cells (rr lon, cc lat) of the ego box, as every evaluate_single_coll computes them (on
    every call there; a constant of the metric, so computed once per grid here)."""
    key = (H, W, offset, float(dx[0]), float(bx[0]))
    if key not in _FOOTPRINTS:
        _FOOTPRINTS[key] = _ego_footprint(H, W, offset, dx, bx)
    return _FOOTPRINTS[key]


def _ego_footprint(H, W, offset, dx, bx):
    # offset: one term (ST-P3/UniAD/VAD's `+ 0.5`) or the terms upstream adds left to right
    # (BEV-Planner's `-H/2 + 0.5 + 0.985793`, i.e. (-H/2 + 0.5) + 0.985793).
    terms = offset if isinstance(offset, tuple) else (offset,)

    def lon(end):
        for term in terms:
            end = end + term
        return end

    pts = np.array([[lon(-H / 2.), W / 2.], [lon(H / 2.), W / 2.],
                    [lon(H / 2.), -W / 2.], [lon(-H / 2.), -W / 2.]])
    pts = (pts - bx.cpu().numpy()) / dx.cpu().numpy()
    pts[:, [0, 1]] = pts[:, [1, 0]]
    rr, cc = polygon(pts[:, 1], pts[:, 0])
    return np.concatenate([rr[:, None], cc[:, None]], axis=-1)


def collisions(segmentation, rows, cols, n0, n1):
    """collision[t] = any(segmentation[t, rows[t][I], cols[t][I]]) with I the in-grid cells, the
    references' loop over t in one gather (rows, cols: (n_future, cells), already clipped)."""
    inside = np.logical_and(np.logical_and(rows >= 0, rows < n0), np.logical_and(cols >= 0, cols < n1))
    ts = np.broadcast_to(np.arange(rows.shape[0])[:, None], rows.shape)
    hit = np.zeros(rows.shape, dtype=bool)
    hit[inside] = segmentation[ts[inside], rows[inside], cols[inside]] != 0
    return torch.from_numpy(hit.any(axis=1))


class Stp3Metric:
    """ST-P3 PlanningMetric (UniAD's differs only in update(), see UniadMetric)."""

    def __init__(self, n_future, res=0.5):
        self.dx, self.bx, self.bev_dimension = gen_dx_bx(res)
        self.n_future = n_future
        self.obj_col = torch.zeros(n_future)
        self.obj_box_col = torch.zeros(n_future)
        self.L2 = torch.zeros(n_future)
        self.total = torch.tensor(0)

    def evaluate_single_coll(self, traj, segmentation):
        rc = ego_footprint(EGO_H, EGO_W, 0.5, self.dx, self.bx)
        n_future = traj.shape[0]
        trajs = traj.view(n_future, 1, 2)
        trajs[:, :, [0, 1]] = trajs[:, :, [1, 0]]  # in place, as upstream
        trajs = trajs / self.dx
        trajs = trajs.cpu().numpy() + rc
        r = np.clip(trajs[:, :, 0].astype(np.int32), 0, self.bev_dimension[0] - 1)
        c = np.clip(trajs[:, :, 1].astype(np.int32), 0, self.bev_dimension[1] - 1)
        return collisions(segmentation, r, c, *self.bev_dimension[:2])

    def evaluate_coll(self, trajs, gt_trajs, segmentation, raw=None):
        B, n_future, _ = trajs.shape
        trajs = trajs * torch.tensor([-1, 1])
        gt_trajs = gt_trajs * torch.tensor([-1, 1])
        obj_coll_sum = torch.zeros(n_future)
        obj_box_coll_sum = torch.zeros(n_future)
        for i in range(B):
            gt_box_coll = self.evaluate_single_coll(gt_trajs[i], segmentation[i])
            xx, yy = trajs[i, :, 0], trajs[i, :, 1]
            yi = ((yy - self.bx[0]) / self.dx[0]).long()
            xi = ((xx - self.bx[1]) / self.dx[1]).long()
            m1 = torch.logical_and(torch.logical_and(yi >= 0, yi < self.bev_dimension[0]),
                                   torch.logical_and(xi >= 0, xi < self.bev_dimension[1]))
            if raw is not None:
                raw["point"] = point_values(segmentation[i], m1, yi, xi)
            m1 = torch.logical_and(m1, torch.logical_not(gt_box_coll))
            ti = torch.arange(n_future)
            obj_coll_sum[ti[m1]] += torch.from_numpy(
                segmentation[i][ti[m1].numpy(), yi[m1].numpy(), xi[m1].numpy()].astype(np.int64))
            m2 = torch.logical_not(gt_box_coll)
            box_coll = self.evaluate_single_coll(trajs[i], segmentation[i])
            obj_box_coll_sum[ti[m2]] += box_coll[ti[m2]].long()
            if raw is not None:
                raw["box"], raw["gt"] = box_coll.numpy().copy(), gt_box_coll.numpy().copy()
        return obj_coll_sum, obj_box_coll_sum

    def compute_L2(self, trajs, gt_trajs):
        return torch.sqrt(((trajs[:, :, :2] - gt_trajs[:, :, :2]) ** 2).sum(dim=-1))

    def update(self, trajs, gt_trajs, segmentation, raw=None):
        L2 = self.compute_L2(trajs, gt_trajs)
        obj_coll_sum, obj_box_coll_sum = self.evaluate_coll(trajs[:, :, :2], gt_trajs[:, :, :2], segmentation, raw)
        self.obj_col += obj_coll_sum
        self.obj_box_col += obj_box_coll_sum
        self.L2 += L2.sum(dim=0)
        self.total += len(trajs)

    def compute(self):
        return {"obj_col": self.obj_col / self.total, "obj_box_col": self.obj_box_col / self.total,
                "L2": self.L2 / self.total}


def point_values(seg, m1, rows, cols):
    """The point check's raw value per step (0 where the point is off the grid)."""
    out = np.zeros(len(m1), dtype=np.uint8)
    for t in range(len(m1)):
        if bool(m1[t]):
            out[t] = 1 if seg[t, int(rows[t]), int(cols[t])] else 0
    return out


class UniadMetric(Stp3Metric):
    """UniAD PlanningMetric: ST-P3's checks; update() negates x first and masks L2."""

    def __init__(self, n_future=6):
        super().__init__(n_future, 0.5)

    def compute_L2(self, trajs, gt_trajs, gt_trajs_mask):
        return torch.sqrt((((trajs[:, :, :2] - gt_trajs[:, :, :2]) ** 2) * gt_trajs_mask).sum(dim=-1))

    def update(self, trajs, gt_trajs, gt_trajs_mask, segmentation, raw=None):
        trajs[..., 0] = -trajs[..., 0]
        gt_trajs[..., 0] = -gt_trajs[..., 0]
        L2 = self.compute_L2(trajs, gt_trajs, gt_trajs_mask)
        obj_coll_sum, obj_box_coll_sum = self.evaluate_coll(trajs[:, :, :2], gt_trajs[:, :, :2], segmentation, raw)
        self.obj_col += obj_coll_sum
        self.obj_box_col += obj_box_coll_sum
        self.L2 += L2.sum(dim=0)
        self.total += len(trajs)


class VadMetric:
    """VAD metric_stp3.py PlanningMetric (LiDAR frame, no flip, its rows run backwards)."""

    def __init__(self, res=0.5, offset=0.5):
        self.dx, self.bx, self.bev_dimension = gen_dx_bx(res)
        self.offset = offset

    def evaluate_single_coll(self, traj, segmentation):
        rc = ego_footprint(EGO_H, EGO_W, self.offset, self.dx, self.bx)
        n_future = traj.shape[0]
        trajs = traj.view(n_future, 1, 2)
        trajs_ = trajs.clone()   # upstream copy.deepcopy: the same copy
        trajs_[:, :, [0, 1]] = trajs_[:, :, [1, 0]]
        trajs_ = trajs_ / self.dx
        trajs_ = trajs_.cpu().numpy() + rc
        r = np.clip((self.bev_dimension[0] - trajs_[:, :, 0]).astype(np.int32), 0, self.bev_dimension[0] - 1)
        c = np.clip(trajs_[:, :, 1].astype(np.int32), 0, self.bev_dimension[1] - 1)
        return collisions(segmentation, r, c, *self.bev_dimension[:2])

    def evaluate_coll(self, trajs, gt_trajs, segmentation, raw=None):
        B, n_future, _ = trajs.shape
        obj_coll_sum = torch.zeros(n_future)
        obj_box_coll_sum = torch.zeros(n_future)
        for i in range(B):
            gt_box_coll = self.evaluate_single_coll(gt_trajs[i], segmentation[i])
            xx, yy = trajs[i, :, 0], trajs[i, :, 1]
            xi = ((-self.bx[0] / 2 - yy) / self.dx[0]).long()   # VAD's -bx/2 (sic)
            yi = ((-self.bx[1] / 2 + xx) / self.dx[1]).long()
            m1 = torch.logical_and(torch.logical_and(xi >= 0, xi < self.bev_dimension[0]),
                                   torch.logical_and(yi >= 0, yi < self.bev_dimension[1]))
            if raw is not None:
                raw["point"] = point_values(segmentation[i], m1, xi, yi)
            m1 = torch.logical_and(m1, torch.logical_not(gt_box_coll))
            ti = torch.arange(n_future)
            obj_coll_sum[ti[m1]] += torch.from_numpy(
                segmentation[i][ti[m1].numpy(), xi[m1].numpy(), yi[m1].numpy()].astype(np.int64))
            m2 = torch.logical_not(gt_box_coll)
            box_coll = self.evaluate_single_coll(trajs[i], segmentation[i])
            obj_box_coll_sum[ti[m2]] += box_coll[ti[m2]].long()
            if raw is not None:
                raw["box"], raw["gt"] = box_coll.numpy().copy(), gt_box_coll.numpy().copy()
        return obj_coll_sum, obj_box_coll_sum

    @staticmethod
    def compute_L2(trajs, gt_trajs):
        pred_len = trajs.shape[0]
        return float(sum(torch.sqrt((trajs[i, 0] - gt_trajs[i, 0]) ** 2 + (trajs[i, 1] - gt_trajs[i, 1]) ** 2)
                         for i in range(pred_len)) / pred_len)


class BevPlannerMetric(VadMetric):
    """BEV-Planner metric_stp3.py PlanningMetric: ego frame, 0.1 m, footprint rotated per step."""

    def __init__(self):
        super().__init__(0.1, (0.5, LIDAR_TO_IMU))  # upstream: -H/2 + 0.5 + 0.985793

    def evaluate_single_coll(self, traj, segmentation):
        rc = ego_footprint(EGO_H, EGO_W, self.offset, self.dx, self.bx)
        k = self.bx.cpu().numpy() / self.dx.cpu().numpy()   # float32
        rc_ori = rc + k
        traj_with_ego = torch.cat([traj.new_zeros(1, 2), traj], 0)
        rc_yaw = []
        for i in range(traj.size(0)):
            delta = traj_with_ego[i + 1] - traj_with_ego[i]
            cur = torch.atan2(*delta[[1, 0]])
            if delta.norm() < 1:
                cur = 0
            angle = -torch.tensor(cur)
            s, c = torch.sin(angle), torch.cos(angle)
            rot = torch.Tensor([[c, -s], [s, c]])
            rc_yaw.append((rc_ori @ rot.cpu().numpy() - k).round().astype(int))
        rc_yaw = np.stack(rc_yaw)
        n_future = traj.shape[0]
        trajs_ = traj.view(n_future, 1, 2).clone() / self.dx   # upstream copy.deepcopy
        trajs_ = trajs_.cpu().numpy() + rc_yaw
        r = np.clip(trajs_[:, :, 0].astype(np.int32), 0, self.bev_dimension[0] - 1)
        c = np.clip(trajs_[:, :, 1].astype(np.int32), 0, self.bev_dimension[1] - 1)
        # segmentation[t, cc, rr]: its rows are lateral
        return collisions(segmentation, c, r, *self.bev_dimension[:2])

    def evaluate_coll(self, trajs, gt_trajs, segmentation, raw=None, ignore_gt=False):
        B, n_future, _ = trajs.shape
        obj_coll_sum = torch.zeros(n_future)
        obj_box_coll_sum = torch.zeros(n_future)
        for i in range(B):
            gt_box_coll = self.evaluate_single_coll(gt_trajs[i], segmentation[i])
            xx, yy = trajs[i, :, 0], trajs[i, :, 1]
            xi = ((-self.bx[0] + xx) / self.dx[0]).long()
            yi = ((-self.bx[1] + yy) / self.dx[1]).long()
            m1 = torch.logical_and(torch.logical_and(xi >= 0, xi < self.bev_dimension[0]),
                                   torch.logical_and(yi >= 0, yi < self.bev_dimension[1]))
            if raw is not None:
                raw["point"] = point_values(segmentation[i], m1, yi, xi)
            m1 = torch.logical_and(m1, torch.logical_not(gt_box_coll))
            ti = torch.arange(n_future)
            obj_coll_sum[ti[m1]] += torch.from_numpy(
                segmentation[i][ti[m1].numpy(), yi[m1].numpy(), xi[m1].numpy()].astype(np.int64))
            m2 = torch.logical_not(gt_box_coll)
            box_coll = self.evaluate_single_coll(trajs[i], segmentation[i])
            if ignore_gt:
                obj_box_coll_sum += gt_box_coll.long()
            else:
                obj_box_coll_sum[ti[m2]] += box_coll[ti[m2]].long()
            if raw is not None:
                raw["box"], raw["gt"] = box_coll.numpy().copy(), gt_box_coll.numpy().copy()
        return obj_coll_sum, obj_box_coll_sum


# ---- frames and layouts ---------------------------------------------------------------------------

def to_lidar(p):
    """Ego (x forward, y left) -> nuScenes LiDAR (x right, y forward): (-y, x), exact."""
    return np.stack([-p[..., 1], p[..., 0]], axis=-1)


def to_reference_layout(preset, canon):
    """The reference's raster[r][c] from canonical[i][j] (collision_raster.hpp's permutation table)."""
    if preset == "stp3":
        return canon
    if preset == "uniad":
        return np.ascontiguousarray(canon[:, :, ::-1])
    if preset == "vad":
        return np.ascontiguousarray(canon[:, ::-1, ::-1])
    return canon.transpose(0, 2, 1)  # bev_planner: rows lateral, cols forward


# ---- the drivers: how each codebase feeds its metric and reports ----------------------------------

def l2_double(pred, gt, mask=None):
    """The references' L2 formula in double over the same float32 inputs."""
    d = pred.astype(np.float64) - gt.astype(np.float64)
    sq = d ** 2
    if mask is not None:
        sq = sq * mask[:, None]
    return np.sqrt(sq.sum(axis=-1))


def run_preset(preset, cases, raster_of, prefix_checks=None):
    S = len(cases["pred"])
    pred, gt, valid = cases["pred"], cases["gt"], cases["valid"]
    raw = {k: np.zeros((S, STEPS), dtype=np.uint8) for k in ("box", "point", "gt")}
    out = {"box_sum": np.zeros(STEPS, np.int64), "point_sum": np.zeros(STEPS, np.int64),
           "l2_sum": np.zeros(STEPS, np.float64), "any_box": np.zeros(3, np.int64),
           "any_point": np.zeros(3, np.int64)}
    lidar = preset in ("stp3", "uniad", "vad")
    horizons = [2, 4, 6]

    if preset == "stp3":
        metrics = [Stp3Metric(h) for h in horizons]
        probe = Stp3Metric(STEPS)
    elif preset == "uniad":
        metric = UniadMetric(STEPS)
        probe = UniadMetric(STEPS)
    elif preset == "vad":
        probe = VadMetric()
    else:
        probe = BevPlannerMetric()
    sums_l2 = np.zeros(3)
    sums_box = np.zeros(3)
    sums_point = np.zeros(3)
    up_l2, up_box, up_point = np.zeros(3), np.zeros(3), np.zeros(3)
    counted = 0
    for s in range(S):
        seg = to_reference_layout(preset, raster_of(s))
        full = bool(valid[s].all())
        if preset == "uniad" and not full:
            seg = seg.copy()
            seg[valid[s] == 0] = 255
        p = to_lidar(pred[s]) if lidar else pred[s]
        g = to_lidar(gt[s]) if lidar else gt[s]
        # raw checks of every sample through the reference's own evaluate_coll: from the driver's
        # 6-step call where there is one, else a call of its own (samples the driver skips)
        r = {}
        if not full and preset != "uniad":
            probe.evaluate_coll(torch.from_numpy(p.copy())[None], torch.from_numpy(g.copy())[None], seg[None], raw=r)
        if preset == "uniad":
            m = valid[s].astype(np.float32)
            mask = torch.from_numpy(np.repeat(m[:, None], 2, axis=1))[None]
            oc, ob = metric.obj_col.clone(), metric.obj_box_col.clone()
            metric.update(torch.from_numpy(p.copy())[None], torch.from_numpy(g.copy())[None], mask, seg[None], raw=r)
            out["box_sum"] += (metric.obj_box_col - ob).numpy().astype(np.int64)
            out["point_sum"] += (metric.obj_col - oc).numpy().astype(np.int64)
            out["l2_sum"] += l2_double(p, g, m)
            for k in raw:
                raw[k][s] = r[k]
            counted += 1
            continue
        if not full:
            for k in raw:
                raw[k][s] = r[k]
            continue   # stp3: its dataset has only complete futures; vad, bev_planner: fut_valid_flag
        counted += 1
        for hi, cur in enumerate(horizons):
            tp, tg = torch.from_numpy(p[:cur].copy()), torch.from_numpy(g[:cur].copy())
            if preset == "stp3":
                metrics[hi].update(tp[None], tg[None], seg[None, :cur], raw=r if cur == STEPS else None)
                if cur == STEPS:
                    out["l2_sum"] += l2_double(p, g)
                continue
            # evaluate_coll on the first cur steps is the first cur entries of the 6-step call
            # (a step's checks depend on that step, BEV-Planner's heading on the earlier ones
            # too): one call, sliced (--check verifies this on the first samples)
            if hi == 0:
                full_tp = torch.from_numpy(p.copy())
                oc6, ob6 = probe.evaluate_coll(full_tp[None], torch.from_numpy(g.copy())[None], seg[None], raw=r)
                if prefix_checks is not None and len(prefix_checks) < 10:
                    prefix_checks.append((p.copy(), g.copy(), seg.copy(), oc6.clone(), ob6.clone()))
            traj_l2 = probe.compute_L2(tp, tg)
            oc, ob = oc6[:cur], ob6[:cur]
            l2d = float(l2_double(p[:cur], g[:cur]).mean())
            if preset == "vad":
                up_l2[hi] += traj_l2
                up_point[hi] += oc.mean().item()
                up_box[hi] += ob.mean().item()
                sums_l2[hi] += l2d
                sums_point[hi] += float(oc.numpy().astype(np.int64).sum()) / cur
                sums_box[hi] += float(ob.numpy().astype(np.int64).sum()) / cur
            else:
                up_l2[hi] += traj_l2
                up_point[hi] += oc.max().item()
                up_box[hi] += ob.max().item()
                sums_l2[hi] += l2d
                sums_point[hi] += float(oc.max().item())
                sums_box[hi] += float(ob.max().item())
            out["any_box"][hi] += int(ob.max().item() > 0)
            out["any_point"][hi] += int(oc.max().item() > 0)
            if cur == STEPS:
                out["box_sum"] += ob.numpy().astype(np.int64)
                out["point_sum"] += oc.numpy().astype(np.int64)
                out["l2_sum"] += l2_double(p, g)
        for k in raw:
            raw[k][s] = r[k]

    n = counted
    if preset == "stp3":
        big = metrics[2]
        out["box_sum"] = big.obj_box_col.numpy().astype(np.int64)
        out["point_sum"] = big.obj_col.numpy().astype(np.int64)
        for hi, cur in enumerate(horizons):
            res = metrics[hi].compute()
            up_l2[hi] = res["L2"].mean().item()
            up_box[hi] = res["obj_box_col"].mean().item()
            up_point[hi] = res["obj_col"].mean().item()
            c = metrics[hi]
            sums_box[hi] = np.mean(c.obj_box_col.numpy().astype(np.float64) / int(c.total))
            sums_point[hi] = np.mean(c.obj_col.numpy().astype(np.float64) / int(c.total))
            sums_l2[hi] = np.mean(out["l2_sum"][:cur] / n)
            assert int(c.total) == n
        table = (sums_l2, sums_box, sums_point)
    elif preset == "uniad":
        res = metric.compute()
        steps_at = [h - 1 for h in horizons]
        up_l2 = res["L2"].numpy().astype(np.float64)[steps_at]
        up_box = res["obj_box_col"].numpy().astype(np.float64)[steps_at]
        up_point = res["obj_col"].numpy().astype(np.float64)[steps_at]
        table = (out["l2_sum"][steps_at] / n, out["box_sum"][steps_at].astype(np.float64) / n,
                 out["point_sum"][steps_at].astype(np.float64) / n)
        assert int(metric.total) == n == S
    else:
        up_l2, up_box, up_point = up_l2 / n, up_box / n, up_point / n
        table = (sums_l2 / n, sums_box / n, sums_point / n)
    # (sample, step) pairs the GT masking removes: valid steps of counted samples whose GT collides
    counted_rows = np.ones(S, bool) if preset == "uniad" else valid.all(axis=1)
    out["gt_masked"] = np.array([int((raw["gt"][counted_rows] & valid[counted_rows]).sum())], np.int64)
    out["counts"] = np.array([S, n], dtype=np.int64)
    out["table_l2"], out["table_box"], out["table_point"] = [np.asarray(v, np.float64) for v in table]
    out["upstream_l2"], out["upstream_box"], out["upstream_point"] = [
        np.asarray(v, np.float64) for v in (up_l2, up_box, up_point)]
    for k in raw:
        out["raw_" + k] = raw[k]
    return out


# ---- the cases --------------------------------------------------------------------------------------

class Grid:
    def __init__(self, res, offset):
        self.res, self.n, self.lo, self.offset = res, int(round(100.0 / res)), -50.0, offset

    def cell(self, v):
        return int(math.floor((v - self.lo) / self.res))


def f32(a):
    return np.asarray(a, dtype=np.float32)


def nudge(v, ulps):
    """v moved by ulps float32 steps (nextafter)."""
    v = np.float32(v)
    for _ in range(abs(ulps)):
        v = np.nextafter(v, np.float32(np.inf if ulps > 0 else -np.inf), dtype=np.float32)
    return v


def unicycle(rng, v, w, n=STEPS, dt=0.5, yaw0=0.0):
    xs, ys, x, y, yaw = [], [], 0.0, 0.0, yaw0
    for _ in range(n):
        yaw += w * dt
        x += v * dt * math.cos(yaw)
        y += v * dt * math.sin(yaw)
        xs.append(x)
        ys.append(y)
    return np.stack([xs, ys], axis=-1)


def ghost(x, y):
    """Where VAD's point check looks for the ego at (x, y): its -bx/2 (24.875 m at 0.5 m) puts the
    cell about 24.9 m ahead and 24.9 m to the left (metric_stp3.py evaluate_coll)."""
    h = 24.875
    return x + h, y + h


class CaseBuilder:
    def __init__(self, grid, rng):
        self.g, self.rng = grid, rng
        self.pred, self.gt, self.valid, self.kind, self.rects = [], [], [], [], []

    def rect(self, s, t, i0, i1, j0, j1):
        n = self.g.n
        i0, i1, j0, j1 = max(0, i0), min(n, i1), max(0, j0), min(n, j1)
        if i0 < i1 and j0 < j1:
            self.rects.append((s, t, i0, i1, j0, j1))

    def blob_at(self, s, t, x, y, size_m):
        """An occupied block of about size_m around (x, y) (ego frame)."""
        g = self.g
        hi = max(1, int(self.rng.integers(1, max(2, int(size_m / g.res) + 1))))
        hj = max(1, int(self.rng.integers(1, max(2, int(size_m / g.res) + 1))))
        ci, cj = g.cell(x), g.cell(y)
        self.rect(s, t, ci - hi // 2, ci - hi // 2 + hi, cj - hj // 2, cj - hj // 2 + hj)

    def sparse_ring(self, s, t, x, y, density, p_point):
        """Single occupied cells where a rounding either way decides: the rows and columns just
        outside the axis-aligned footprint's cells (density of them, a tenth as many on its edge
        cells) and, in p_point of the steps, the 3 x 3 cells around the point check's cell (VAD's
        too, see ghost())."""
        g, rng = self.g, self.rng
        lo_i = g.cell(x + g.offset - EGO_H / 2)
        hi_i = g.cell(x + g.offset + EGO_H / 2)
        lo_j, hi_j = g.cell(y - EGO_W / 2), g.cell(y + EGO_W / 2)
        ii, jj = np.meshgrid(np.arange(lo_i - 1, hi_i + 2), np.arange(lo_j - 1, hi_j + 2), indexing="ij")
        depth = np.minimum(np.minimum(ii - lo_i, hi_i - ii), np.minimum(jj - lo_j, hi_j - jj))
        u = rng.random(ii.shape)
        pick = ((depth == -1) & (u < density)) | ((depth == 0) & (u < density / 10))
        for i, j in zip(ii[pick], jj[pick]):
            self.rect(s, t, int(i), int(i) + 1, int(j), int(j) + 1)
        if rng.random() < p_point:
            for px, py in ((x, y), ghost(x, y)):
                pi, pj = g.cell(px), g.cell(py)
                for i in range(pi - 1, pi + 2):
                    for j in range(pj - 1, pj + 2):
                        if rng.random() < 0.4:
                            self.rect(s, t, i, i + 1, j, j + 1)

    def add(self, kind, pred, gt, valid=None):
        self.pred.append(f32(pred))
        self.gt.append(f32(gt))
        self.valid.append(np.ones(STEPS, np.uint8) if valid is None else np.asarray(valid, np.uint8))
        self.kind.append(KINDS.index(kind))
        return len(self.pred) - 1

    def background(self, s, count=2):
        for t in range(STEPS):
            for _ in range(count):
                self.blob_at(s, t, self.rng.uniform(-45, 45), self.rng.uniform(-45, 45), 3.0)

    def near_path(self, s, path, p_hit):
        for t in range(STEPS):
            if self.rng.random() < p_hit:
                x, y = path[t]
                self.blob_at(s, t, x + self.rng.uniform(-3, 3), y + self.rng.uniform(-2, 2),
                             self.rng.uniform(0.5, 4.0))
            if self.rng.random() < p_hit / 2:
                gx, gy = ghost(*path[t])
                self.blob_at(s, t, gx + self.rng.uniform(-1, 1), gy + self.rng.uniform(-1, 1), 2.0)

    def drive(self, vmax=15.0, wmax=0.3):
        rng = self.rng
        gt = unicycle(rng, rng.uniform(0, vmax), rng.uniform(-wmax, wmax))
        pred = gt + rng.normal(0, 1, gt.shape) * (0.1 + 0.25 * np.arange(1, STEPS + 1))[:, None]
        return pred, gt


def lattice_bases(grid):
    """(origin, unit) of the lattices where some reference's index math is integral: x / dx
    (multiples of res), (x - bx) / dx (bx + k res), VAD's (h - x) / dx with h = -bx/2 (h - k res),
    and the finer res/2, res/4, res/8."""
    bx = float(np.float32(grid.lo + grid.res / 2))
    h = float(np.float32(-np.float32(bx)) / np.float32(2))
    r = grid.res
    return [(0.0, r), (0.0, r / 2), (bx, r), (h, -r), (0.0, r / 4), (0.0, r / 8)]


def lattice_value(base, k):
    origin, unit = base
    return np.float32(origin + k * unit)


def lattice_k(base, target):
    origin, unit = base
    return int(round((target - origin) / unit))


def boundary_path(grid, rng):
    """Waypoints on the lattices, a hair (1-2 float32 ulps) either side or exactly on them. The
    steps are either straight ahead at one lateral offset or shorter than 1 m, so BEV-Planner's
    heading stays 0 after the first step and the ring of cells below sits on its footprint edge."""
    bases = lattice_bases(grid)
    ulps = [0, 0, 1, -1, 2, -2]
    bx_, by_ = bases[rng.integers(len(bases))], bases[rng.integers(len(bases))]
    if rng.random() < 0.5:
        kx = lattice_k(bx_, rng.uniform(-30, 10)) + np.cumsum(rng.integers(1, 12, STEPS)) * int(np.sign(bx_[1]))
        ky = np.full(STEPS, lattice_k(by_, rng.uniform(-40, 40)))
        xs = [nudge(lattice_value(bx_, k), int(rng.choice(ulps))) for k in kx]
        y0 = nudge(lattice_value(by_, ky[0]), int(rng.choice(ulps)))
        ys = [y0] * STEPS
    else:
        scale = max(1, int(round(0.3 / abs(bx_[1]))))
        kx = lattice_k(bx_, rng.uniform(-45, 45)) + np.cumsum(rng.integers(-1, 2, STEPS)) * scale
        ky = lattice_k(by_, rng.uniform(-45, 45)) + np.cumsum(rng.integers(-1, 2, STEPS)) * scale
        xs = [nudge(lattice_value(bx_, k), int(rng.choice(ulps))) for k in kx]
        ys = [nudge(lattice_value(by_, k), int(rng.choice(ulps))) for k in ky]
    return np.stack([np.array(xs, np.float32), np.array(ys, np.float32)], axis=-1)


def make_cases(preset, grid, seed, counts):
    rng = np.random.default_rng(seed)
    cb = CaseBuilder(grid, rng)
    for _ in range(counts["random"]):
        pred, gt = cb.drive()
        s = cb.add("random", pred, gt)
        cb.near_path(s, pred, 0.4)
        cb.near_path(s, gt, 0.08)
        cb.background(s)
    for _ in range(counts["boundary"]):
        pred = boundary_path(grid, rng)
        gt = pred + f32(rng.normal(0, 3, pred.shape))
        if rng.random() < 0.3:   # a GT just beside the path, itself on the lattices
            gt = boundary_path(grid, rng)
        s = cb.add("boundary", pred, gt)
        dens = 0.12 if grid.res >= 0.5 else 0.025
        for t in range(STEPS):
            cb.sparse_ring(s, t, float(pred[t, 0]), float(pred[t, 1]), dens, 0.3)
            if rng.random() < 0.2:
                cb.sparse_ring(s, t, float(gt[t, 0]), float(gt[t, 1]), dens, 0.0)
    for _ in range(counts["edge"]):
        pred, gt = cb.drive()
        for t in range(STEPS):
            if rng.random() < 0.6:
                axis = int(rng.integers(0, 2))
                v = rng.uniform(49.5, 51.0) if rng.random() < 0.85 else rng.uniform(51, 60)
                pred[t, axis] = v if rng.random() < 0.5 else -v
        s = cb.add("edge", pred, gt)
        n = grid.n
        for t in range(STEPS):
            # short strips on the border next to where the clipped footprint lands
            ci = min(max(grid.cell(float(pred[t, 0])), 0), n - 1)
            cj = min(max(grid.cell(float(pred[t, 1])), 0), n - 1)
            if rng.random() < 0.5:
                w, a = int(rng.integers(1, 3)), int(rng.integers(-12, 12))
                span = int(rng.integers(1, 6))
                side = rng.integers(0, 4)
                if side == 0:
                    cb.rect(s, t, 0, w, cj + a, cj + a + span)
                elif side == 1:
                    cb.rect(s, t, n - w, n, cj + a, cj + a + span)
                elif side == 2:
                    cb.rect(s, t, ci + a, ci + a + span, 0, w)
                else:
                    cb.rect(s, t, ci + a, ci + a + span, n - w, n)
            if rng.random() < 0.3:
                x, y = np.clip(pred[t], -49.9, 49.9)
                cb.blob_at(s, t, float(x), float(y), 2.0)
    for _ in range(counts["masked"]):
        pred, gt = cb.drive()
        valid = np.ones(STEPS, np.uint8)
        if rng.random() < 0.6:
            valid[int(rng.integers(1, STEPS)):] = 0          # the scene ends
        else:
            valid[rng.random(STEPS) < 0.3] = 0
            if valid.all():
                valid[int(rng.integers(0, STEPS))] = 0
        gt[valid == 0] = rng.uniform(-60, 60, (int((valid == 0).sum()), 2))   # garbage where invalid
        s = cb.add("masked", pred, gt, valid)
        cb.near_path(s, pred, 0.6)
        cb.background(s)
    for _ in range(counts["gt_collide"]):
        pred, gt = cb.drive()
        pred = gt + (pred - gt) * 0.3
        s = cb.add("gt_collide", pred, gt)
        for t in range(STEPS):
            if rng.random() < 0.5:
                cb.blob_at(s, t, float(gt[t, 0]), float(gt[t, 1]), 2.0)
            if rng.random() < 0.4:
                cb.blob_at(s, t, float(pred[t, 0]) + rng.uniform(-1, 1), float(pred[t, 1]), 1.5)
        cb.background(s, 1)
    for _ in range(counts["turning"]):
        choice = rng.random()
        if choice < 0.4:
            gt = unicycle(rng, rng.uniform(0, 4), rng.uniform(-1.2, 1.2), yaw0=rng.uniform(-math.pi, math.pi))
        elif choice < 0.7:
            gt = unicycle(rng, rng.uniform(4, 12), rng.uniform(-1.0, 1.0))
        elif choice < 0.85:   # waypoints alternating with the origin: every step is a float32 vector
            # within 3 ulp of 1 m ((0.28, 0.96), (0.6, 0.8) rotated and nudged), where torch's FMA norm
            # decides BEV-Planner's `delta.norm() < 1`
            gt = np.zeros((STEPS, 2))
            for t in range(0, STEPS, 2):
                bx_, by_ = ((0.28, 0.96), (0.6, 0.8))[int(rng.integers(0, 2))]
                th = float(rng.choice([0.0, rng.uniform(-math.pi, math.pi)]))
                v = f32(np.array([bx_ * math.cos(th) - by_ * math.sin(th), bx_ * math.sin(th) + by_ * math.cos(th)]))
                for k in range(2):
                    for _ in range(int(rng.integers(0, 4))):
                        v[k] = np.nextafter(v[k], np.float32(2.0 if rng.random() < 0.5 else -2.0))
                gt[t] = v.astype(np.float64)
            pick = None
        else:   # steps of about 1 m (0.6, 0.8), (1, 0), (0, -1) ... and backwards
            steps = np.array([[0.6, 0.8], [1.0, 0.0], [0.0, -1.0], [-0.6, 0.8], [-1.0, 0.0], [0.8, -0.6]])
            pick = steps[rng.integers(0, len(steps), STEPS)] * rng.choice([1.0, 0.999, 1.001], (STEPS, 1))
            gt = np.cumsum(pick, axis=0)
        pred = gt + rng.normal(0, 0.5, gt.shape)
        if 0.7 <= choice < 0.85:
            pred = gt.copy()  # the near-1 m steps themselves
        elif choice >= 0.85 and rng.random() < 0.5:
            pred = np.cumsum(f32(pick), axis=0, dtype=np.float32)
        s = cb.add("turning", pred, gt)
        # blocks at the heading-rotated footprint's corners
        pp = f32(pred).astype(np.float64)
        prev = np.zeros(2)
        for t in range(STEPS):
            d = pp[t] - prev
            prev = pp[t]
            th = math.atan2(d[1], d[0]) if math.hypot(*d) >= 1 else 0.0
            lon = rng.choice([-1, 1]) * EGO_H / 2 + grid.offset
            lat = rng.choice([-1, 1]) * EGO_W / 2
            cx = pp[t, 0] + lon * math.cos(th) - lat * math.sin(th)
            cy = pp[t, 1] + lon * math.sin(th) + lat * math.cos(th)
            cb.blob_at(s, t, cx + rng.uniform(-0.3, 0.3), cy + rng.uniform(-0.3, 0.3), 0.6)
        cb.background(s, 1)
    cases = {"pred": np.stack(cb.pred), "gt": np.stack(cb.gt), "valid": np.stack(cb.valid),
             "kind": np.array(cb.kind, np.int32),
             "rects": np.array(cb.rects, np.int32).reshape(-1, 6)}
    return cases


def raster_source(cases, n):
    rects = cases["rects"]
    order = np.argsort(rects[:, 0], kind="stable")
    rects = rects[order]
    starts = np.searchsorted(rects[:, 0], np.arange(len(cases["pred"]) + 1))
    buf = np.zeros((STEPS, n, n), dtype=np.uint8)
    state = {"last": None}

    def raster_of(s):
        if state["last"] is not None:   # clear the previous sample's cells
            for _, t, i0, i1, j0, j1 in rects[starts[state["last"]]:starts[state["last"] + 1]]:
                buf[t, i0:i1, j0:j1] = 0
        for _, t, i0, i1, j0, j1 in rects[starts[s]:starts[s + 1]]:
            buf[t, i0:i1, j0:j1] = 1
        state["last"] = s
        return buf
    cases["rects"] = rects
    return raster_of


PRESETS = {
    "stp3": dict(res=0.5, offset=0.5, seed=1501),
    "uniad": dict(res=0.5, offset=0.5, seed=1502),
    "vad": dict(res=0.5, offset=0.5, seed=1503),
    "bev_planner": dict(res=0.1, offset=0.5 + LIDAR_TO_IMU, seed=1504),
}
COUNTS = {"random": 120, "boundary": 100, "edge": 40, "masked": 30, "gt_collide": 30, "turning": 50}


def self_check(results, cases_of):
    ok = True

    def fail(msg):
        nonlocal ok
        ok = False
        print("check failed:", msg)

    # UniAD on (x, y) and canonical C is ST-P3 on the mirrored world (x, -y) and C[:, :, ::-1]:
    # same raw checks (the two differ on the same world, see README of the report: trunc acts on
    # the mirrored lateral coordinate)
    cases = cases_of["stp3"]
    raster_of = raster_source(copy.deepcopy(cases), 200)
    a, b = Stp3Metric(STEPS), UniadMetric(STEPS)
    neg = torch.tensor([-1, 1])
    for s in range(0, len(cases["pred"]), 2):   # every other sample: all kinds, half the time
        canon = raster_of(s)
        mirror = np.array([1, -1], np.float32)
        ra, rb = {}, {}
        p, g = to_lidar(cases["pred"][s]), to_lidar(cases["gt"][s])
        pm, gm = to_lidar(cases["pred"][s] * mirror), to_lidar(cases["gt"][s] * mirror)
        b.evaluate_coll(torch.from_numpy(p.copy())[None] * neg, torch.from_numpy(g.copy())[None] * neg,
                        to_reference_layout("uniad", canon)[None], raw=rb)
        a.evaluate_coll(torch.from_numpy(pm.copy())[None], torch.from_numpy(gm.copy())[None],
                        np.ascontiguousarray(canon[:, :, ::-1])[None], raw=ra)
        for k in ("box", "point", "gt"):
            if not np.array_equal(ra[k], rb[k]):
                fail(f"uniad vs mirrored stp3: raw {k} differ on sample {s}: {ra[k]} {rb[k]}")
    for preset in ("vad", "bev_planner"):
        probe = VadMetric() if preset == "vad" else BevPlannerMetric()
        for p, g, seg, oc6, ob6 in results[preset]["prefix_checks"]:
            for cur in (2, 4):
                oc, ob = probe.evaluate_coll(torch.from_numpy(p[:cur].copy())[None],
                                             torch.from_numpy(g[:cur].copy())[None], seg[None])
                if not (torch.equal(oc, oc6[:cur]) and torch.equal(ob, ob6[:cur])):
                    fail(f"{preset}: evaluate_coll on {cur} steps is not the 6-step call's prefix")
    fp = ego_footprint(EGO_H, EGO_W, 0.5, *gen_dx_bx(0.5)[:2])
    if len(fp) != 32:
        fail(f"footprint at 0.5 m has {len(fp)} cells, not 32")
    for preset, out in results.items():
        n = int(out["counts"][1])
        # float32 reporting vs the double recomputation: a few float32 roundings of values <= 60 m
        for name, tol in (("l2", 1e-4), ("box", 1e-6), ("point", 1e-6)):
            up, dbl = out["upstream_" + name], out["table_" + name]
            if not np.allclose(up, dbl, rtol=1e-5, atol=tol):
                fail(f"{preset} upstream {name} {up} vs double {dbl}")
        kinds = cases_of[preset]["kind"]
        for k, kname in enumerate(KINDS):
            sel = kinds == k
            hits = out["raw_box"][sel].mean()
            if not 0.02 < hits < 0.98:
                fail(f"{preset} kind {kname}: box collision rate {hits:.3f} (want both outcomes)")
        if n == 0 or out["box_sum"].sum() == 0 or out["point_sum"].sum() == 0:
            fail(f"{preset}: no collision counted")
    return ok


def main(argv):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--check", action="store_true")
    args = ap.parse_args(argv)
    os.makedirs(args.out, exist_ok=True)
    t0 = time.time()
    results, cases_of = {}, {}
    for preset, cfg in PRESETS.items():
        grid = Grid(cfg["res"], cfg["offset"])
        counts = dict(COUNTS)
        cases = make_cases(preset, grid, cfg["seed"], counts)
        raster_of = raster_source(cases, grid.n)
        prefix_checks = [] if args.check and preset in ("vad", "bev_planner") else None
        out = run_preset(preset, cases, raster_of, prefix_checks)
        results[preset], cases_of[preset] = dict(out, prefix_checks=prefix_checks), cases
        tensors = {k: cases[k] for k in ("pred", "gt", "valid", "kind", "rects")}
        tensors.update(out)
        meta = {"preset": preset, "grid": f"-50,{cfg['res']},{grid.n}", "seed": str(cfg["seed"]),
                "kinds": ",".join(KINDS), "steps": str(STEPS)}
        vdt_io.save_file(os.path.join(args.out, preset + ".safetensors"), tensors, meta)
        print(f"{preset}: {len(cases['pred'])} samples ({out['counts'][1]} counted), "
              f"{len(cases['rects'])} rects, box {out['box_sum'].tolist()} point {out['point_sum'].tolist()}, "
              f"L2 {np.round(out['table_l2'], 4).tolist()} box {np.round(out['table_box'], 4).tolist()}")
    if args.check and not self_check(results, cases_of):
        return 1
    print(f"done in {time.time() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
