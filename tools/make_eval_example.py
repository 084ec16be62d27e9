#!/usr/bin/python3
"""A small demo input for examples/evaluate (vdt_evaluate), and the check of its output.

usage:
  make_eval_example.py write OUT.safetensors [--samples S] [--seed N] [--lidar] [--npz] [--fortran]
      a seeded synthetic scene: S samples (default 32) of 6 future waypoints at 0.5 s, the
      tensors pred (S,6,2) f32, gt (S,6,2) f32, valid (S,6) u8 and boxes (K,8) f32
      [sample, step, class, x, y, yaw, length, width] in the ego frame (x forward, y left, m),
      or in the nuScenes LiDAR frame (x right, y forward) with --lidar; an .npz with --npz, its
      arrays Fortran-ordered (np.asfortranarray, fortran_order: True) with --fortran.
  make_eval_example.py check PROGRAM DIR
      writes the scene into DIR as safetensors, .npz and LiDAR-frame files, runs PROGRAM on
      them and checks: four markdown tables, one per convention, each with its convention's
      heading and its describe() block; the JSON has the four conventions and every field; the
      L2 cells equal L2 computed here with numpy from the file (UniAD at_t over all samples,
      invalid steps adding 0; ST-P3/VAD/BEV-Planner mean_to_t over fully valid samples); the
      .npz, the Fortran-ordered .npz and the LiDAR-frame file give the same JSON as the ego-frame
      safetensors (the frame conversion is exact; only the provenance's frame differs); each
      JSON table's provenance names the method, the collision source, the raster rule (the
      convention's own builder by default, cell_centre with --raster-rule) and the frame; the SVG is well formed with four polylines of six points; a
      2000-sample file reports its progress on standard error.

The scene: the ego drives at 2-10 m/s with a small yaw rate; the prediction is the ground truth
plus noise growing with the horizon; parked vehicles line the road, pedestrians walk, and a few
samples have a vehicle ahead in the lane (the prediction drives into it) or one sitting on the
ground-truth path itself (a ground-truth collision, which every convention masks). Two samples
have invalid last steps.
"""
import json
import math
import os
import subprocess
import sys
import xml.etree.ElementTree as ET

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import vdt_io  # noqa: E402

STEPS, DT = 6, 0.5
CONVENTIONS = ["uniad", "stp3", "vad", "bev_planner"]


def scene(samples=32, seed=15):
    rng = np.random.RandomState(seed)
    pred = np.zeros((samples, STEPS, 2))
    gt = np.zeros((samples, STEPS, 2))
    valid = np.ones((samples, STEPS), np.uint8)
    boxes = []
    for s in range(samples):
        v, w = rng.uniform(2.0, 10.0), rng.uniform(-0.08, 0.08)
        yaw, x, y = 0.0, 0.0, 0.0
        for t in range(STEPS):
            yaw += w * DT
            x += v * DT * math.cos(yaw)
            y += v * DT * math.sin(yaw)
            gt[s, t] = (x, y)
        sigma = 0.08 * np.arange(1, STEPS + 1)[:, None]
        pred[s] = gt[s] + rng.normal(0.0, 1.0, (STEPS, 2)) * sigma
        for k in range(rng.randint(2, 5)):  # parked vehicles on both sides, the same every step
            side = 1 if rng.rand() < 0.5 else -1
            # Parked at an angle of up to 0.6 rad: a quarter-turn error in a yaw conversion would
            # swap the box's length and width and change the tables.
            px, py, yaw = rng.uniform(-10, 40), side * rng.uniform(4.5, 9.0), rng.uniform(-0.6, 0.6)
            for t in range(STEPS):
                boxes.append((s, t, 0, px, py, yaw, 4.5, 1.9))
        for k in range(rng.randint(0, 3)):  # pedestrians crossing far ahead
            px, py, vy = rng.uniform(15, 45), rng.uniform(-12, 12), rng.uniform(-1.5, 1.5)
            for t in range(STEPS):
                boxes.append((s, t, 1, px, py + vy * DT * (t + 1), math.pi / 2, 0.7, 0.7))
        if rng.rand() < 0.3:  # a barrier ('other') near the road
            boxes.append((s, int(rng.randint(0, STEPS)), 2, rng.uniform(5, 30), rng.uniform(-6, 6), 0.0, 1.0, 0.5))
        if s % 5 == 2:  # a stopped vehicle ahead: the prediction runs on, 1.5 m further each step from step 4, into it
            end = gt[s, STEPS - 1]
            pred[s, 3:] = gt[s, 3:] + np.array([1.5, 0.0]) * np.arange(1, STEPS - 2)[:, None]
            for t in range(STEPS):
                boxes.append((s, t, 0, end[0] + 6.0, end[1], 0.0, 4.5, 1.9))
        if s % 7 == 3:  # a vehicle on the ground-truth path at step 3: masked by every convention
            for t in range(STEPS):
                boxes.append((s, t, 0, gt[s, 3, 0] + 0.5, gt[s, 3, 1], 0.0, 4.5, 1.9))
    valid[1, 4:] = 0
    valid[6, 5:] = 0
    return (pred.astype(np.float32), gt.astype(np.float32), valid,
            np.array(boxes, np.float32).reshape(-1, 8))


def to_lidar(pred, gt, boxes):
    """The inverse of vdt::eval::lidar_to_ego: x_right = -y, y_forward = x, yaw_lidar = yaw + pi/2."""
    def path(a):
        out = np.empty_like(a)
        out[..., 0], out[..., 1] = -a[..., 1], a[..., 0]
        return out
    b = boxes.copy()
    b[:, 3], b[:, 4] = -boxes[:, 4], boxes[:, 3]
    # The positions convert exactly; the float32 yaw does not (yaw - pi/2 + pi/2 may differ by an
    # ulp, ~1e-7 rad, moving a 4.5 m box's corner by ~5e-7 m): far from any cell edge here.
    b[:, 5] = boxes[:, 5] + np.float32(math.pi / 2)
    return path(pred), path(gt), b


def write(path, samples=32, seed=15, lidar=False, npz=False, fortran=False):
    pred, gt, valid, boxes = scene(samples, seed)
    if lidar:
        pred, gt, boxes = to_lidar(pred, gt, boxes)
    tensors = {"pred": pred, "gt": gt, "valid": valid, "boxes": boxes}
    if fortran:  # the same numbers, stored column-major: a reader ignoring fortran_order misreads them
        tensors = {k: np.asfortranarray(v) for k, v in tensors.items()}
        assert all(v.flags.f_contiguous and not v.flags.c_contiguous for v in tensors.values())
    if npz:
        np.savez(path, **tensors)
    else:
        vdt_io.save_file(path, tensors, metadata={"frame": "lidar" if lidar else "ego", "seed": str(seed)})


def expected_l2(pred, gt, valid):
    """L2 at 1, 2, 3 s: UniAD's at_t over all samples (invalid steps add 0) and the mean_to_t of
    ST-P3/VAD/BEV-Planner over fully valid samples, in float64 from the file's float32 values."""
    d = np.sqrt(((pred.astype(np.float64) - gt.astype(np.float64)) ** 2).sum(-1))
    at_t = [float((d[:, h - 1] * valid[:, h - 1]).sum() / len(d)) for h in (2, 4, 6)]
    full = d[valid.all(1).astype(bool)]
    mean_to_t = [float(full[:, :h].mean()) for h in (2, 4, 6)]
    return {"uniad": at_t, "stp3": mean_to_t, "vad": mean_to_t, "bev_planner": mean_to_t}


def run(program, args, stderr=False):
    r = subprocess.run([program] + args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, timeout=300)
    if r.returncode != 0:
        raise SystemExit(f"FAIL: {program} {' '.join(args)} exited {r.returncode}: {r.stderr.decode()}")
    return (r.stdout.decode(), r.stderr.decode()) if stderr else r.stdout.decode()


def fail(message):
    raise SystemExit("FAIL: " + message)


def check(program, out_dir):
    os.makedirs(out_dir, exist_ok=True)
    ego = os.path.join(out_dir, "eval_example.safetensors")
    npz = os.path.join(out_dir, "eval_example.npz")
    lid = os.path.join(out_dir, "eval_example_lidar.safetensors")
    npz_f = os.path.join(out_dir, "eval_example_fortran.npz")
    svg = os.path.join(out_dir, "eval_example.svg")
    md = os.path.join(out_dir, "eval_example.md")
    write(ego)
    write(npz, npz=True)
    write(lid, lidar=True)
    write(npz_f, npz=True, fortran=True)
    pred, gt, valid, _ = scene()

    # Markdown: four tables, each convention's heading and its describe() block.
    text = run(program, [ego, "--svg", svg, "--markdown", md])
    header = "| Method | L2 (m) 1s | 2s | 3s | Avg | Col. (%) 1s | 2s | 3s | Avg |"
    if text.count(header) != 4:
        fail(f"{text.count(header)} tables, expected 4:\n{text}")
    for name in CONVENTIONS:
        for line in [f"## {name}", f"**Convention {name}**: ", f"name: {name} -- "]:
            if sum(1 for ln in text.splitlines() if ln.startswith(line)) != 1:
                fail(f"no single line starting '{line}' in the markdown output")
    if open(md).read() != text:
        fail("--markdown OUT.md differs from the markdown on standard output")
    # The row's L2 cells, two decimals, against numpy.
    want = expected_l2(pred, gt, valid)
    sections = text.split("\n## ")[1:]
    for sec in sections:
        name = sec.split("\n", 1)[0]
        row = [ln for ln in sec.splitlines() if ln.startswith("| eval_example.safetensors |")]
        if len(row) != 1:
            fail(f"{name}: no single row for the file")
        cells = [c.strip() for c in row[0].strip("|").split("|")]
        l2 = want[name] + [sum(want[name]) / 3]
        if cells[1:5] != [f"{v:.2f}" for v in l2]:
            fail(f"{name}: L2 cells {cells[1:5]}, numpy gives {[f'{v:.2f}' for v in l2]}")

    # JSON: four tables, every field, L2 at full precision against numpy.
    j = json.loads(run(program, [ego, "--json"]))
    tables = j["tables"]
    if [t["convention"]["name"] for t in tables] != CONVENTIONS:
        fail(f"JSON conventions {[t['convention']['name'] for t in tables]}")
    keys = {"label", "convention", "provenance", "samples_seen", "samples_counted", "gt_collisions_masked", "steps", "dt",
            "horizon_steps", "horizon_seconds", "l2", "l2_avg", "box_collision", "box_collision_avg",
            "point_collision", "point_collision_avg", "per_step"}
    for t in tables:
        name = t["convention"]["name"]
        if set(t) != keys:
            fail(f"{name}: JSON keys {sorted(set(t) ^ keys)} differ")
        if t["samples_seen"] != len(pred):
            fail(f"{name}: samples_seen {t['samples_seen']}")
        counted = len(pred) if name == "uniad" else int(valid.all(1).sum())
        if t["samples_counted"] != counted:
            fail(f"{name}: samples_counted {t['samples_counted']}, expected {counted}")
        # Sums of up to 32 x 6 terms in another order: 1e-9 m is far above their rounding (~1e-14).
        if max(abs(a - b) for a, b in zip(t["l2"], want[name])) > 1e-9:
            fail(f"{name}: L2 {t['l2']}, numpy {want[name]}")
        if not 0 <= t["box_collision_avg"] <= 1:
            fail(f"{name}: box collision {t['box_collision_avg']}")
        # Enough to recompute the row: the scene has boxes and no occupancy, so every convention
        # rasterises them with its own reference's builder (the default --raster-rule reference).
        prov = {"method": "raster", "collisions": "tensor 'boxes', rasterised", "raster_rule": name, "frame": "ego"}
        if t["provenance"] != prov:
            fail(f"{name}: provenance {t['provenance']}, expected {prov}")
    j_cc = json.loads(run(program, [ego, "--json", "--raster-rule", "cell_centre", "--convention", "stp3"]))
    if j_cc["tables"][0]["provenance"]["raster_rule"] != "cell_centre":
        fail(f"--raster-rule cell_centre: provenance {j_cc['tables'][0]['provenance']}")
    # The scene puts a vehicle in the predicted path of every 5th sample: some collision must show.
    if max(t["box_collision"][2] for t in tables) <= 0:
        fail("no convention saw a collision at 3 s, though the scene has predictions driving into a vehicle")
    if min(t["gt_collisions_masked"] for t in tables) <= 0:
        fail("no ground-truth collision was masked, though the scene puts a vehicle on the ground-truth path")

    # The same file as .npz, and in the LiDAR frame: the same tables.
    j_npz = json.loads(run(program, [npz, "--json", "--label", "eval_example.safetensors"]))
    if j_npz != j:
        fail("the .npz gives other tables than the safetensors file")
    # Fortran order: valid is misread without it (samples 1 and 6's invalid steps move), and
    # pred, gt and boxes too.
    j_f = json.loads(run(program, [npz_f, "--json", "--label", "eval_example.safetensors"]))
    if j_f != j:
        fail("the Fortran-ordered .npz gives other tables than the C-order file")
    j_lid = json.loads(run(program, [lid, "--json", "--frame", "lidar", "--label", "eval_example.safetensors"]))
    for t in j_lid["tables"]:
        if t["provenance"]["frame"] != "lidar":
            fail(f"--frame lidar: provenance {t['provenance']}")
        t["provenance"]["frame"] = "ego"
    if j_lid != j:
        fail("the LiDAR-frame file with --frame lidar gives other tables than the ego-frame file")

    # An occupancy tensor (200 x 200 at 0.5 m, no boxes), C and Fortran order: the same tables
    # (a reader ignoring fortran_order reads another raster: other collision rates). Under the
    # default --convention all, bev_planner's 1000-cell grid cannot be served: it is skipped,
    # named on standard error, and the three others are computed.
    rng = np.random.RandomState(7)
    occ = (rng.rand(len(pred), STEPS, 200, 200) < 0.05).astype(np.uint8)
    base = {"pred": pred, "gt": gt, "valid": valid}
    occ_c, occ_f = os.path.join(out_dir, "eval_occ_c.npz"), os.path.join(out_dir, "eval_occ_fortran.npz")
    np.savez(occ_c, occupancy=occ, **base)
    np.savez(occ_f, occupancy=np.asfortranarray(occ), **{k: np.asfortranarray(v) for k, v in base.items()})
    out_c, err_c = run(program, [occ_c, "--json", "--label", "occ"], stderr=True)
    out_f, err_f = run(program, [occ_f, "--json", "--label", "occ"], stderr=True)
    t_c = json.loads(out_c)["tables"]
    if [t["convention"]["name"] for t in t_c] != CONVENTIONS[:3]:
        fail(f"occupancy file: conventions {[t['convention']['name'] for t in t_c]}, expected {CONVENTIONS[:3]}")
    if "skipping convention 'bev_planner'" not in err_c or "1000 x 1000" not in err_c:
        fail(f"occupancy file: bev_planner not named as skipped on stderr: {err_c!r}")
    if any(t["provenance"]["collisions"] != "tensor 'occupancy'" or t["provenance"]["raster_rule"] is not None
           for t in t_c):
        fail(f"occupancy file: provenance {[t['provenance'] for t in t_c]}")
    if min(t["box_collision"][2] for t in t_c) <= 0:
        fail("occupancy file: 5 % of the cells occupied but no collision at 3 s")
    if json.loads(out_f) != json.loads(out_c):
        fail("the Fortran-ordered occupancy .npz gives other tables than the C-order one")

    # The SVG: well formed, four polylines of six points.
    root = ET.parse(svg).getroot()
    lines = [e for e in root.iter() if e.tag.endswith("polyline")]
    if len(lines) != 4 or any(len(e.get("points").split()) != STEPS for e in lines):
        fail(f"SVG: {len(lines)} polylines with {[len(e.get('points').split()) for e in lines]} points")

    # The exact method on the same boxes runs and names itself.
    text = run(program, [ego, "--method", "exact", "--convention", "stp3"])
    if "method: exact" not in text or text.count(header) != 1:
        fail("--method exact: no single table with 'method: exact'")
    # A large file reports its progress on standard error, every tenth of the samples.
    big = os.path.join(out_dir, "eval_example_2000.safetensors")
    write(big, samples=2000)
    out, err = run(program, [big, "--convention", "uniad", "--json"], stderr=True)
    want = [f"vdt_evaluate: uniad: {k * 200} / 2000 samples" for k in range(1, 10)]
    want.append("vdt_evaluate: done, 2000 samples x 1 conventions")
    if err.splitlines() != want:
        fail(f"progress on stderr: {err.splitlines()}, expected {want}")
    if json.loads(out)["tables"][0]["samples_seen"] != 2000:
        fail("the 2000-sample file: samples_seen")
    print(f"ok: 4 conventions, L2 as numpy, provenance, .npz (C and Fortran order) and LiDAR frame identical, SVG 4 x {STEPS} points, progress")


def main(argv):
    if len(argv) >= 2 and argv[1] == "write":
        args = argv[2:]
        if not args:
            raise SystemExit(__doc__)
        path, samples, seed = args[0], 32, 15
        if "--samples" in args:
            samples = int(args[args.index("--samples") + 1])
        if "--seed" in args:
            seed = int(args[args.index("--seed") + 1])
        write(path, samples, seed, lidar="--lidar" in args, npz="--npz" in args, fortran="--fortran" in args)
        return 0
    if len(argv) == 4 and argv[1] == "check":
        check(argv[2], argv[3])
        return 0
    raise SystemExit(__doc__)


if __name__ == "__main__":
    sys.exit(main(sys.argv))
