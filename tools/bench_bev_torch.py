#!/usr/bin/python3
"""Python torch peer of the bev splat benchmark: LSS's lift + voxel pooling, one thread.

usage: bench_bev_torch.py [--repeat N] [--config lss|bevdet|all] [--json]

Runs Lift-Splat-Shoot's pipeline as LSS runs it at inference (nv-tlabs/lift-splat-shoot
src/models.py: depth softmax, the lift depth.unsqueeze(1) * feat.unsqueeze(2), get_cam_feats'
permute, voxel_pooling with QuickCumsum's cumsum trick; the functions are those of
tools/gen_bev_reference.py) under torch.inference_mode on one thread
(torch.set_num_threads(1), OPENBLAS_NUM_THREADS=1 / OMP_NUM_THREADS=1 set before torch loads),
and prints the median wall and CPU (process) time in ms, and the minor page faults per call, of:
  lift+splat      softmax + lift + voxel_pooling, geometry precomputed (fixed calibration)
  forward         the same plus get_geometry each frame (what LSS's forward does)
  voxel_pooling   voxel_pooling alone on the lifted (N, D, fH, fW, C) features
  lift            softmax + lift + get_cam_feats' permute (the outer product materialised)
Configurations: lss = LSS's defaults (6 cameras, D = 41, 8x22 features, C = 64, a 200x200x1 grid);
bevdet = BEVDet-R50 256x704 (D = 59 from dbound 1..60, 16x44 features, C = 64, a 128x128x1 grid
of 0.8 m, z -5..3; HuangJunJie2017/BEVDet configs/bevdet/bevdet-r50.py) with LSS's test-time
augmentation formula at final_dim 256x704. Cameras: the nuScenes rig of gen_bev_reference.py.

Page faults. Each call allocates its tensors afresh; glibc serves blocks over its mmap threshold
(adaptive, at most 32 MiB) with new mappings, so every call faults them in again (BEVDet's lifted
tensor is 64 MB). Where faults are expensive (about 9 us each in the sandbox this was measured in)
that dominates and makes the timing depend on the allocator's state. --warm-allocator re-runs the
script with glibc told to keep freed memory, which times torch's work without the faults; report
both.
"""
import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse  # noqa: E402
import json  # noqa: E402
import resource  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import torch  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import gen_bev_reference as lss  # noqa: E402

CONFIGS = {
    "lss": dict(xbound=(-50.0, 50.0, 0.5), ybound=(-50.0, 50.0, 0.5), zbound=(-10.0, 10.0, 20.0),
                dbound=(4.0, 45.0, 1.0), final_dim=(128, 352), downsample=16, C=64),
    "bevdet": dict(xbound=(-51.2, 51.2, 0.8), ybound=(-51.2, 51.2, 0.8), zbound=(-5.0, 3.0, 8.0),
                   dbound=(1.0, 60.0, 1.0), final_dim=(256, 704), downsample=16, C=64),
}


def median_ms(fn, repeat):
    """(median wall ms, median CPU ms of this process, minor page faults per call): on a shared
    machine the CPU time is the one thread's own work, the wall time adds waiting for a core."""
    fn()  # warm up (allocator, first-call dispatch)
    wall, cpu = [], []
    f0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall.append((time.perf_counter() - t0) * 1e3)
        cpu.append((time.process_time() - c0) * 1e3)
    faults = (resource.getrusage(resource.RUSAGE_SELF).ru_minflt - f0) / repeat
    wall.sort(), cpu.sort()
    return wall[len(wall) // 2], cpu[len(cpu) // 2], faults


def run(name, cfg, repeat):
    rng = torch.Generator().manual_seed(7)
    import numpy as np
    aug = np.random.RandomState(7)
    rots, trans, intrins, post_rots, post_trans = [], [], [], [], []
    for cam in lss.CAMS:
        r, t, k = lss.camera(cam)
        resize, _, crop, flip, rotate = lss.sample_augmentation(cfg["final_dim"], False, aug)
        pr, pt = lss.img_transform(resize, crop, flip, rotate)
        rots.append(r), trans.append(t), intrins.append(k), post_rots.append(pr), post_trans.append(pt)
    cams = [torch.stack(v)[None] for v in (rots, trans, intrins, post_rots, post_trans)]
    dx, bx, nx = lss.gen_dx_bx(cfg["xbound"], cfg["ybound"], cfg["zbound"])
    frustum = lss.create_frustum(cfg["final_dim"], cfg["downsample"], cfg["dbound"])
    D, fH, fW, _ = frustum.shape
    N, C = len(lss.CAMS), cfg["C"]
    logits = torch.randn(N, D, fH, fW, generator=rng)
    feats = torch.randn(N, C, fH, fW, generator=rng)
    geom = lss.get_geometry(frustum, *cams)
    x, _ = lss.lift(logits, feats)
    x = x.contiguous()

    def lift_splat():
        y, _ = lss.lift(logits, feats)
        return lss.voxel_pooling(geom, y[None], dx, bx, nx)[0]

    def forward():
        g = lss.get_geometry(frustum, *cams)
        y, _ = lss.lift(logits, feats)
        return lss.voxel_pooling(g, y[None], dx, bx, nx)[0]

    def pool():
        return lss.voxel_pooling(geom, x[None], dx, bx, nx)[0]

    def lift():
        return lss.lift(logits, feats)[0].reshape(-1, C)

    out = {"config": name, "cams": N, "D": D, "fH": fH, "fW": fW, "C": C,
           "grid": [int(v) for v in nx], "points": N * D * fH * fW}
    with torch.inference_mode():
        kept = int(((lss.voxel_index(geom[0], dx, bx) >= 0) & (lss.voxel_index(geom[0], dx, bx) < nx)).all(-1).sum())
        out["kept"] = kept
        for label, fn in (("lift+splat", lift_splat), ("forward", forward), ("voxel_pooling", pool), ("lift", lift)):
            out[label] = median_ms(fn, repeat)
    return out


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--repeat", type=int, default=21, help="timed runs per measurement (default 21)")
    p.add_argument("--config", choices=["lss", "bevdet", "all"], default="all")
    p.add_argument("--json", action="store_true", help="one JSON object per configuration")
    p.add_argument("--warm-allocator", action="store_true",
                   help="re-run under glibc settings that keep freed memory (MALLOC_MMAP_MAX_=0, "
                        "MALLOC_TRIM_THRESHOLD_ 64 GiB, MALLOC_TOP_PAD_ 256 MiB): no page faults per call")
    a = p.parse_args(argv)
    if a.warm_allocator and os.environ.get("MALLOC_MMAP_MAX_") != "0":
        env = dict(os.environ, MALLOC_MMAP_MAX_="0", MALLOC_TRIM_THRESHOLD_=str(64 << 30),
                   MALLOC_TOP_PAD_=str(256 << 20))
        os.execve(sys.executable, [sys.executable, os.path.abspath(__file__)] + (argv if argv is not None else sys.argv[1:]), env)
    torch.set_num_threads(1)
    assert torch.get_num_threads() == 1
    for name in (CONFIGS if a.config == "all" else [a.config]):
        r = run(name, CONFIGS[name], a.repeat)
        if a.json:
            print(json.dumps(r))
        else:
            print(f"{name}: {r['cams']} cams, D={r['D']}, {r['fH']}x{r['fW']}, C={r['C']}, grid {'x'.join(map(str, r['grid']))}, "
                  f"{r['kept']}/{r['points']} points kept; median ms over {a.repeat} (torch {torch.__version__}, 1 thread):")
            print(f"  {'':14s} {'wall':>8s} {'cpu':>8s} {'faults':>8s}")
            for label in ("lift+splat", "forward", "voxel_pooling", "lift"):
                print(f"  {label:14s} {r[label][0]:8.2f} {r[label][1]:8.2f} {r[label][2]:8.0f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
