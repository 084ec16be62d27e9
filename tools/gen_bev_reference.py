#!/usr/bin/python3
"""Parity data for vdt/bev: LSS's lift-splat in torch 1.13 (float32, one thread).

usage: gen_bev_reference.py --out DIR [--check] [--case NAME]...

Implements, from the published formulas, Lift-Splat-Shoot's (nv-tlabs/lift-splat-shoot)
  create_frustum, get_geometry, voxel_pooling   src/models.py (class LiftSplatShoot)
  gen_dx_bx, QuickCumsum (cumsum_trick)         src/tools.py
  img_transform / get_rot                       src/tools.py
  sample_augmentation                           src/data.py (NuscData)
and the lift of CamEncode (src/models.py: depth softmax over D, depth.unsqueeze(1) * feat.unsqueeze(2)).
Batch B = 1 throughout; the tensors below drop the batch dimension.

Writes DIR/<case>.safetensors per case (float32 unless said):
  rots (N,3,3) trans (N,3) intrins (N,3,3) post_rots (N,3,3) post_trans (N,3)   LSS's inputs
  depth_logits (N,D,fH,fW) features (N,C,fH,fW)    seeded normal draws (torch.Generator)
  depth (N,D,fH,fW)                                depth_logits.softmax(dim=1), float32
  frustum (D,fH,fW,3)  geom (N,D,fH,fW,3)          create_frustum / get_geometry outputs
  voxel_index (N,D,fH,fW,3) int64   ((geom - (bx - dx/2)) / dx).long() per axis (x, y, z), before
                                    filtering: trunc toward zero, as LSS's .long()
  kept (N,D,fH,fW) int64            1 where 0 <= voxel_index < nx on all three axes, else 0
  cells (N,D,fH,fW) int64           (ix*ny + iy)*nz + iz of a kept point, else -1 (= LSS's rank, B = 1)
  cells_floor (N,D,fH,fW) int64     the same with floor() instead of trunc (the geometric grid)
  bev (Z*C,X,Y)                     LSS voxel_pooling: argsort, QuickCumsum, scatter, collapse Z
  bev_direct (Z*C,X,Y) float64      direct per-voxel sum of the same kept points: products and sums
                                    in float64 of the float32 depth and features (the products are
                                    exact in double: 24 + 24 significant bits < 53)
  bev_bound (Z*C,X,Y)               per cell, a bound on |bev - bev_direct| from float32 rounding:
                                    u * (sum_run |fl(d*f)| + |X_end| + |X_before| + |bev|) with
                                    u = 2^-24; X_end, X_before the float32 prefix sums (torch's
                                    cumsum) at the run's last point and just before it (0 for the
                                    first run); see cumsum_bound().
and __metadata__: xbound ybound zbound dbound ("lower,upper,step"), final_dim ("H,W"), downsample,
voxel ("trunc"), cams, seed, augmentation, sort.

Tie order. LSS sorts with ranks.argsort(), which is not stable: points of one voxel may come in
any order. The voxel's value is X_end - X_before, and torch's CPU cumsum accumulates float in
double and rounds each prefix to float, so neither prefix depends on the order inside the run
except through double rounding (relative 2^-53 per step), far below the float32 bound above. This
script uses argsort() as LSS does; --check recomputes with argsort(stable=True) and a reversed tie
order and asserts all three agree within bev_bound.

--check: bev equals bev_direct within bev_bound in every cell (and the bound is not vacuous: it is
below 1e-5 of the channel's sum of |products| in every cell), the tie orders agree, voxel_index
and cells match an independent numpy recomputation, the test-time post_rot/post_tran are LSS's
diag(0.22, 0.22, 1) / (0, -48, 0); exits 1 on any failure.
"""
import argparse
import math
import os
import sys

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import vdt_io  # noqa: E402

torch.set_num_threads(1)
U32 = 2.0 ** -24  # float32 unit roundoff (round to nearest)

# nuScenes, LSS's camera order (src/train.py `cams`). fx = fy, cx, cy of the raw 1600x900 images
# (log n015-2018-07-18-11-07-57+0800 calibrated_sensor, as in BEVDet's
# tests/data/nuscenes/nus_infos_mono3d.coco.json). Extrinsics are a representative mounting, not
# one log's: CAM_FRONT's rotation (camera x right, y down, z forward -> ego x forward, y left, z up)
# and translation as nuScenes' CAM_FRONT; the others are CAM_FRONT yawed about ego z, with
# translations near nuScenes' mounting points.
CAMS = ["CAM_FRONT_LEFT", "CAM_FRONT", "CAM_FRONT_RIGHT", "CAM_BACK_LEFT", "CAM_BACK", "CAM_BACK_RIGHT"]
INTRINSICS = {
    "CAM_FRONT": (1266.417, 816.267, 491.507),
    "CAM_FRONT_LEFT": (1272.598, 826.615, 479.752),
    "CAM_FRONT_RIGHT": (1260.847, 807.968, 495.334),
    "CAM_BACK": (809.221, 829.220, 481.778),
    "CAM_BACK_LEFT": (1256.741, 792.113, 492.776),
    "CAM_BACK_RIGHT": (1259.514, 807.253, 501.196),
}
YAW_DEG = {"CAM_FRONT": 0.0, "CAM_FRONT_LEFT": 55.0, "CAM_FRONT_RIGHT": -55.0,
           "CAM_BACK_LEFT": 110.0, "CAM_BACK": 180.0, "CAM_BACK_RIGHT": -110.0}
TRANS = {"CAM_FRONT": (1.70, 0.016, 1.51), "CAM_FRONT_LEFT": (1.52, 0.49, 1.51),
         "CAM_FRONT_RIGHT": (1.55, -0.49, 1.50), "CAM_BACK_LEFT": (1.04, 0.48, 1.59),
         "CAM_BACK": (0.03, 0.0, 1.58), "CAM_BACK_RIGHT": (1.01, -0.48, 1.56)}
FRONT_ROT = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
RAW_H, RAW_W = 900, 1600

# LSS's data_aug_conf (src/train.py defaults).
AUG = dict(resize_lim=(0.193, 0.225), bot_pct_lim=(0.0, 0.22), rot_lim=(-5.4, 5.4), rand_flip=True)


def camera(name):
    """(rot, tran, intrin) as LSS holds them: torch.Tensor (float32) of float64 values."""
    h = math.radians(YAW_DEG[name])
    yaw = np.array([[math.cos(h), -math.sin(h), 0.0], [math.sin(h), math.cos(h), 0.0], [0.0, 0.0, 1.0]])
    f, cx, cy = INTRINSICS[name]
    intrin = np.array([[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]])
    return torch.Tensor(yaw @ FRONT_ROT), torch.Tensor(TRANS[name]), torch.Tensor(intrin)


# ---- augmentation: src/data.py NuscData.sample_augmentation, src/tools.py img_transform --------

def sample_augmentation(final_dim, train, rng):
    """(resize, resize_dims, crop, flip, rotate); rng: np.random.RandomState (LSS uses np.random)."""
    fH, fW = final_dim
    if train:
        resize = rng.uniform(*AUG["resize_lim"])
        newW, newH = int(RAW_W * resize), int(RAW_H * resize)
        crop_h = int((1 - rng.uniform(*AUG["bot_pct_lim"])) * newH) - fH
        crop_w = int(rng.uniform(0, max(0, newW - fW)))
        flip = bool(AUG["rand_flip"] and rng.choice([0, 1]))
        rotate = rng.uniform(*AUG["rot_lim"])
    else:
        resize = max(fH / RAW_H, fW / RAW_W)
        newW, newH = int(RAW_W * resize), int(RAW_H * resize)
        crop_h = int((1 - np.mean(AUG["bot_pct_lim"])) * newH) - fH
        crop_w = int(max(0, newW - fW) / 2)
        flip, rotate = False, 0
    crop = (crop_w, crop_h, crop_w + fW, crop_h + fH)
    return resize, (newW, newH), crop, flip, rotate


def get_rot(h):
    return torch.Tensor([[np.cos(h), np.sin(h)], [-np.sin(h), np.cos(h)]])


def img_transform(resize, crop, flip, rotate):
    """The 3x3 post_rot and 3-vector post_tran of LSS (the image itself is not needed here)."""
    post_rot2, post_tran2 = torch.eye(2), torch.zeros(2)
    post_rot2 *= resize
    post_tran2 -= torch.Tensor(crop[:2])
    if flip:
        A = torch.Tensor([[-1, 0], [0, 1]])
        b = torch.Tensor([crop[2] - crop[0], 0])
        post_rot2 = A.matmul(post_rot2)
        post_tran2 = A.matmul(post_tran2) + b
    A = get_rot(rotate / 180 * np.pi)
    b = torch.Tensor([crop[2] - crop[0], crop[3] - crop[1]]) / 2
    b = A.matmul(-b) + b
    post_rot2 = A.matmul(post_rot2)
    post_tran2 = A.matmul(post_tran2) + b
    post_rot, post_tran = torch.eye(3), torch.zeros(3)
    post_rot[:2, :2] = post_rot2
    post_tran[:2] = post_tran2
    return post_rot, post_tran


# ---- the model: src/tools.py gen_dx_bx, src/models.py LiftSplatShoot -----------------------------

# src/tools.py gen_dx_bx: cell size dx, first cell centre bx, cell counts nx (int() truncates).
def gen_dx_bx(xbound, ybound, zbound):
    dx = torch.Tensor([row[2] for row in (xbound, ybound, zbound)])
    bx = torch.Tensor([row[0] + row[2] / 2.0 for row in (xbound, ybound, zbound)])
    nx = torch.LongTensor([int((row[1] - row[0]) / row[2]) for row in (xbound, ybound, zbound)])
    return dx, bx, nx


# src/models.py LiftSplatShoot.create_frustum: linspace pixel positions (first 0, last ogfW - 1),
# not cell centres; (D, fH, fW, 3) in (u, v, d) order.
def create_frustum(final_dim, downsample, dbound):
    ogfH, ogfW = final_dim
    fH, fW = ogfH // downsample, ogfW // downsample
    ds = torch.arange(*dbound, dtype=torch.float).view(-1, 1, 1).expand(-1, fH, fW)
    D = ds.shape[0]
    xs = torch.linspace(0, ogfW - 1, fW, dtype=torch.float).view(1, 1, fW).expand(D, fH, fW)
    ys = torch.linspace(0, ogfH - 1, fH, dtype=torch.float).view(1, fH, 1).expand(D, fH, fW)
    return torch.stack((xs, ys, ds), -1)


# src/models.py LiftSplatShoot.get_geometry (torch.inverse in float32, as LSS).
def get_geometry(frustum, rots, trans, intrins, post_rots, post_trans):
    """(B, N, D, fH, fW, 3) ego points: undo the augmentation, scale by depth, rot K^-1, + trans."""
    B, N, _ = trans.shape
    points = frustum - post_trans.view(B, N, 1, 1, 1, 3)
    points = torch.inverse(post_rots).view(B, N, 1, 1, 1, 3, 3).matmul(points.unsqueeze(-1))
    points = torch.cat((points[:, :, :, :, :, :2] * points[:, :, :, :, :, 2:3],
                        points[:, :, :, :, :, 2:3]), 5)
    combine = rots.matmul(torch.inverse(intrins))
    points = combine.view(B, N, 1, 1, 1, 3, 3).matmul(points).squeeze(-1)
    points += trans.view(B, N, 1, 1, 1, 3)
    return points


# src/models.py CamEncode.get_depth_feat (softmax over D, outer product) and LiftSplatShoot.get_cam_feats.
def lift(depth_logits, features):
    """CamEncode's lift for (B*N, D, fH, fW) logits and (B*N, C, fH, fW) context features, then
    get_cam_feats' permute: (B*N, D, fH, fW, C) float32, and the softmaxed depth."""
    depth = depth_logits.softmax(dim=1)
    new_x = depth.unsqueeze(1) * features.unsqueeze(2)  # (BN, C, D, fH, fW)
    return new_x.permute(0, 2, 3, 4, 1), depth


def cumsum_trick(x, geom_feats, ranks):
    """QuickCumsum's forward (src/tools.py): prefix sums, keep each run's last row, differences."""
    x = x.cumsum(0)
    kept = torch.ones(x.shape[0], device=x.device, dtype=torch.bool)
    kept[:-1] = ranks[1:] != ranks[:-1]
    x, geom_feats = x[kept], geom_feats[kept]
    x = torch.cat((x[:1], x[1:] - x[:-1]))
    return x, geom_feats


# src/models.py voxel_pooling's voxel index: .long() truncates toward zero (x in (-50.5, -49.5) -> 0).
def voxel_index(geom, dx, bx):
    return ((geom - (bx - dx / 2.0)) / dx).long()


# src/models.py LiftSplatShoot.voxel_pooling (use_quickcumsum: QuickCumsum.apply, whose forward is
# cumsum_trick above; B = 1 here).
def voxel_pooling(geom_feats, x, dx, bx, nx, sort=lambda r: r.argsort()):
    """LSS voxel_pooling for x (B, N, D, fH, fW, C): (B, Z*C, X, Y), and the sorted kept products
    x and their ranks, which cumsum_bound needs."""
    B, N, D, H, W, C = x.shape
    Nprime = B * N * D * H * W
    x = x.reshape(Nprime, C)
    geom_feats = voxel_index(geom_feats, dx, bx).view(Nprime, 3)
    batch_ix = torch.cat([torch.full([Nprime // B, 1], ix, dtype=torch.long) for ix in range(B)])
    geom_feats = torch.cat((geom_feats, batch_ix), 1)
    kept = (geom_feats[:, 0] >= 0) & (geom_feats[:, 0] < nx[0]) \
        & (geom_feats[:, 1] >= 0) & (geom_feats[:, 1] < nx[1]) \
        & (geom_feats[:, 2] >= 0) & (geom_feats[:, 2] < nx[2])
    x, geom_feats = x[kept], geom_feats[kept]
    ranks = geom_feats[:, 0] * (nx[1] * nx[2] * B) + geom_feats[:, 1] * (nx[2] * B) \
        + geom_feats[:, 2] * B + geom_feats[:, 3]
    sorts = sort(ranks)
    x, geom_feats, ranks = x[sorts], geom_feats[sorts], ranks[sorts]
    pooled, gf = cumsum_trick(x, geom_feats, ranks)
    final = torch.zeros((B, C, nx[2], nx[0], nx[1]), device=x.device)
    final[gf[:, 3], :, gf[:, 2], gf[:, 0], gf[:, 1]] = pooled
    final = torch.cat(final.unbind(dim=2), 1)
    return final, dict(x=x, ranks=ranks)


def cumsum_bound(sorted_x, ranks, nx, bev):
    """Per cell of (Z*C, X, Y): u * (sum_run |x_i| + |X_end| + |X_before| + |bev|).

    bev = fl(X_end - X_before) with X = fl(prefix sums) of fl(d*f): the products carry u|x_i|
    each (x_i = fl(d*f)), each rounded prefix u|X|, the subtraction u|bev|; torch's double
    accumulation adds a relative 2^-53 per step, k*2^-53 * sum|x| <= 43296 * 2^-53 (< 1e-11) of
    the first term's scale, covered by the 1.001 slack the caller applies.
    """
    C = sorted_x.shape[1]
    X = sorted_x.cumsum(0).double().abs()
    last = torch.ones(ranks.shape[0], dtype=torch.bool)
    last[:-1] = ranks[1:] != ranks[:-1]
    end_idx = torch.nonzero(last).squeeze(1)
    X_end = X[end_idx]
    X_before = torch.cat((torch.zeros(1, C, dtype=torch.float64), X_end[:-1]))
    cells = ranks[end_idx]
    run_abs = torch.zeros(int(nx.prod()), C, dtype=torch.float64).index_add_(0, ranks, sorted_x.double().abs())
    bound = torch.zeros(int(nx.prod()), C, dtype=torch.float64)
    bound[cells] = run_abs[cells] + X_end + X_before
    # cell (ix*ny + iy)*nz + iz -> (Z*C, X, Y) with channel z*C + c
    bound = bound.view(int(nx[0]), int(nx[1]), int(nx[2]), C).permute(2, 3, 0, 1).reshape(-1, int(nx[0]), int(nx[1]))
    return U32 * (bound + bev.double().abs())


def direct_sum(depth, features, cells, nx):
    """float64 out[z*C + c, x, y] = sum over kept points p of depth(p) * feature(p, c)."""
    N, D, H, W = depth.shape
    C = features.shape[1]
    prod = depth.double().unsqueeze(1) * features.double().unsqueeze(2)  # (N, C, D, H, W), exact
    prod = prod.permute(0, 2, 3, 4, 1).reshape(-1, C)
    flat = cells.reshape(-1)
    keep = flat >= 0
    out = torch.zeros(int(nx.prod()), C, dtype=torch.float64).index_add_(0, flat[keep], prod[keep])
    return out.view(int(nx[0]), int(nx[1]), int(nx[2]), C).permute(2, 3, 0, 1).reshape(-1, int(nx[0]), int(nx[1]))


def cells_of(idx, nx):
    """(ix*ny + iy)*nz + iz where 0 <= idx < nx on every axis, else -1."""
    inside = ((idx >= 0) & (idx < nx)).all(-1)
    c = (idx[..., 0] * nx[1] + idx[..., 1]) * nx[2] + idx[..., 2]
    return torch.where(inside, c, torch.full_like(c, -1)), inside


# ---- the cases -----------------------------------------------------------------------------------

LSS_GRID = dict(xbound=(-50.0, 50.0, 0.5), ybound=(-50.0, 50.0, 0.5), zbound=(-10.0, 10.0, 20.0),
                dbound=(4.0, 45.0, 1.0), final_dim=(128, 352), downsample=16)
CASES = {
    # LSS's evaluation setting: 6 cameras, test-time augmentation, the default grid, C = 64.
    "lss_default": dict(LSS_GRID, cams=CAMS, C=64, train=False, seed=1),
    # Train-style augmentation (resize, crop, flip, rotate drawn per camera as LSS's NuscData;
    # all six cameras, where LSS's training samples 5 of them with choose_cams).
    "augmented": dict(LSS_GRID, cams=CAMS, C=16, train=True, seed=2),
    # Four z cells, so Z is folded into channels as z*C + c; a finer x/y grid over a smaller area.
    "multi_z": dict(LSS_GRID, xbound=(-32.0, 32.0, 0.5), ybound=(-32.0, 32.0, 0.5), zbound=(-8.0, 8.0, 4.0),
                    cams=CAMS, C=8, train=False, seed=3),
    # Fast to debug: 2 cameras, 10 depth bins, a 4x11 feature map, C = 8, a 20x20 grid of 4 m cells.
    "small": dict(xbound=(-40.0, 40.0, 4.0), ybound=(-40.0, 40.0, 4.0), zbound=(-10.0, 10.0, 20.0),
                  dbound=(4.0, 44.0, 4.0), final_dim=(128, 352), downsample=32,
                  cams=["CAM_FRONT_LEFT", "CAM_FRONT"], C=8, train=False, seed=4),
    # The paper's zero-shot real-world mode: CAM_FRONT alone, LSS's grid.
    "front_only": dict(LSS_GRID, cams=["CAM_FRONT"], C=16, train=False, seed=5),
}


def fmt(v):
    return ",".join(f"{x:g}" for x in v)


def build(cfg):
    """Everything one case writes, as torch tensors, plus what --check needs."""
    gen = torch.Generator().manual_seed(cfg["seed"])
    rng = np.random.RandomState(cfg["seed"])
    rots, trans, intrins, post_rots, post_trans, augs = [], [], [], [], [], []
    for name in cfg["cams"]:
        r, t, k = camera(name)
        resize, _, crop, flip, rotate = sample_augmentation(cfg["final_dim"], cfg["train"], rng)
        pr, pt = img_transform(resize, crop, flip, rotate)
        rots.append(r), trans.append(t), intrins.append(k), post_rots.append(pr), post_trans.append(pt)
        augs.append(f"{name}:resize={float(resize)!r},crop={crop[0]}/{crop[1]},flip={int(flip)},rotate={float(rotate)!r}")
    rots, trans, intrins = torch.stack(rots), torch.stack(trans), torch.stack(intrins)
    post_rots, post_trans = torch.stack(post_rots), torch.stack(post_trans)
    N = len(cfg["cams"])

    dx, bx, nx = gen_dx_bx(cfg["xbound"], cfg["ybound"], cfg["zbound"])
    frustum = create_frustum(cfg["final_dim"], cfg["downsample"], cfg["dbound"])
    D, fH, fW, _ = frustum.shape
    geom = get_geometry(frustum, rots[None], trans[None], intrins[None], post_rots[None], post_trans[None])

    depth_logits = torch.randn(N, D, fH, fW, generator=gen)
    features = torch.randn(N, cfg["C"], fH, fW, generator=gen)
    x, depth = lift(depth_logits, features)
    bev, aux = voxel_pooling(geom, x[None], dx, bx, nx)
    bev = bev[0]

    idx = voxel_index(geom[0], dx, bx)
    cells, inside = cells_of(idx, nx)
    floor_idx = torch.floor((geom[0] - (bx - dx / 2.0)) / dx).long()
    cells_floor, _ = cells_of(floor_idx, nx)
    bev_direct = direct_sum(depth, features, cells, nx)
    bound = cumsum_bound(aux["x"], aux["ranks"], nx, bev)

    tensors = dict(rots=rots, trans=trans, intrins=intrins, post_rots=post_rots, post_trans=post_trans,
                   depth_logits=depth_logits, features=features, depth=depth, frustum=frustum, geom=geom[0],
                   voxel_index=idx, kept=inside.long(), cells=cells, cells_floor=cells_floor,
                   bev=bev, bev_direct=bev_direct, bev_bound=(bound * 1.001).float())
    meta = {"xbound": fmt(cfg["xbound"]), "ybound": fmt(cfg["ybound"]), "zbound": fmt(cfg["zbound"]),
            "dbound": fmt(cfg["dbound"]), "final_dim": fmt(cfg["final_dim"]), "downsample": str(cfg["downsample"]),
            "voxel": "trunc", "cams": ",".join(cfg["cams"]), "seed": str(cfg["seed"]),
            "augmentation": ("train " if cfg["train"] else "test ") + ";".join(augs),
            "sort": "torch.argsort (not stable, as LSS)"}
    extra = dict(x=x, geom=geom, dx=dx, bx=bx, nx=nx, bound=bound)
    return tensors, meta, extra


def check(name, cfg, t, extra):
    """Self-test of one case; returns a list of failure messages."""
    bad = []
    bev, direct, bound = t["bev"].double(), t["bev_direct"], extra["bound"]
    err = (bev - direct).abs()
    over = err > bound
    if over.any():
        i = int(torch.nonzero(over.reshape(-1))[0])
        bad.append(f"{name}: |bev - bev_direct| exceeds the cumsum bound in {int(over.sum())} cells, "
                   f"first flat index {i}: {float(err.reshape(-1)[i]):.3e} > {float(bound.reshape(-1)[i]):.3e}")
    # the bound is meaningful: it stays below 1e-5 of the channel's total |product| mass
    C = t["features"].shape[1]
    mass = t["depth"].double().unsqueeze(1).mul(t["features"].double().unsqueeze(2)).abs()
    mass = mass.sum(dim=(0, 2, 3, 4))  # per channel
    Z = bev.shape[0] // C
    scale = mass.repeat(Z).view(-1, 1, 1)
    if (bound > 1e-5 * scale).any():
        bad.append(f"{name}: the cumsum bound exceeds 1e-5 of the channel's |product| sum somewhere")
    # other tie orders: stable, and stable with ties reversed (sort by rank, then by -index)
    dx, bx, nx = extra["dx"], extra["bx"], extra["nx"]
    for label, sort in (("stable", lambda r: r.argsort(stable=True)),
                        ("reversed ties", lambda r: torch.from_numpy(
                            np.lexsort((-np.arange(r.shape[0]), r.numpy()))))):
        other, _ = voxel_pooling(extra["geom"], extra["x"][None], dx, bx, nx, sort=sort)
        if ((other[0].double() - bev).abs() > 2 * bound).any():
            bad.append(f"{name}: the {label} tie order differs from argsort() beyond the bound")
    # voxel indices and cells against numpy (trunc toward zero)
    g = t["geom"].numpy().astype(np.float32)
    lower = (bx - dx / 2.0).numpy()
    idx = np.trunc((g - lower) / dx.numpy()).astype(np.int64)
    if not np.array_equal(idx, t["voxel_index"].numpy()):
        bad.append(f"{name}: voxel_index differs from numpy's trunc")
    n = nx.numpy()
    inside = ((idx >= 0) & (idx < n)).all(-1)
    cells = np.where(inside, (idx[..., 0] * n[1] + idx[..., 1]) * n[2] + idx[..., 2], -1)
    if not np.array_equal(cells, t["cells"].numpy()):
        bad.append(f"{name}: cells differ from the numpy recomputation")
    if int(inside.sum()) == 0 or not bool((t["bev"] != 0).any()):
        bad.append(f"{name}: no point lands in the grid")
    if not cfg["train"] and tuple(cfg["final_dim"]) == (128, 352):
        want_rot = torch.diag(torch.Tensor([0.22, 0.22, 1.0]))
        want_tran = torch.Tensor([0.0, -48.0, 0.0])
        if not (torch.allclose(t["post_rots"], want_rot.expand_as(t["post_rots"]), rtol=0, atol=1e-7) and
                torch.equal(t["post_trans"], want_tran.expand_as(t["post_trans"]))):
            bad.append(f"{name}: test-time post_rot/post_tran are not LSS's diag(0.22, 0.22, 1) / (0, -48, 0)")
    rel = float((err / scale).max())
    print(f"  {name}: {int(inside.sum())} of {inside.size} points kept, {int(t['cells'][t['cells'] >= 0].unique().numel())} cells occupied, "
          f"max |bev - direct| = {float(err.max()):.3e} ({rel:.2e} of the channel |product| sum), "
          f"max err/bound = {float((err / bound.clamp_min(1e-300)).max()):.3f}")
    return bad


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0],
                                epilog="Writes DIR/<case>.safetensors; see the module docstring for the tensors.")
    p.add_argument("--out", required=True, metavar="DIR", help="directory to write the cases into")
    p.add_argument("--check", action="store_true", help="also self-test every case (exit 1 on failure)")
    p.add_argument("--case", action="append", choices=sorted(CASES), help="only these cases (default: all)")
    a = p.parse_args(argv)
    os.makedirs(a.out, exist_ok=True)
    failures = []
    for name in a.case or CASES:
        cfg = CASES[name]
        tensors, meta, extra = build(cfg)
        arrays = {k: v.contiguous().numpy() for k, v in tensors.items()}
        vdt_io.save_file(os.path.join(a.out, name + ".safetensors"), arrays, meta)
        if a.check:
            failures += check(name, cfg, tensors, extra)
    for f in failures:
        print("FAIL " + f, file=sys.stderr)
    print(f"wrote {len(a.case or CASES)} cases to {a.out}" + (" (checked)" if a.check and not failures else ""))
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
