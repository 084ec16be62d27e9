#!/usr/bin/python3
"""Test of tools/nuscenes_to_shards.py on the hand-made fixture tests/fixtures/nuscenes_mini
(ctest sim.nuscenes_to_shards). Every expected value below is derived by hand from the fixture's
tables (its README lists the poses, instances and sizes); none comes from the converter's output.

usage: test_nuscenes_to_shards.py [FIXTURE_DATAROOT]

Tolerance: the shards hold float32. The expected values are exact expressions evaluated in double,
so the only difference is the float32 rounding of a value below 64 in magnitude (half an ulp:
3.8e-6) plus the converter's double arithmetic (~1e-13): TOL = 1e-5.
"""
import contextlib
import io
import json
import math
import os
import runpy
import shutil
import sys
import tempfile

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
import nuscenes_to_shards  # noqa: E402
import sim_shards  # noqa: E402
import vdt_io  # noqa: E402

CONVERTER = os.path.join(HERE, "nuscenes_to_shards.py")
FIXTURE = sys.argv[1] if len(sys.argv) > 1 else os.path.join(HERE, "..", "tests", "fixtures", "nuscenes_mini")
TOL = 1e-5
R2 = math.sqrt(0.5)  # cos 45° = sin 45°
failures = []


def check(cond, what):
    if not cond:
        failures.append(what)
        print(f"FAIL: {what}")


def near(got, want, what):
    got, want = np.asarray(got, np.float64), np.asarray(want, np.float64)
    ok = got.shape == want.shape and bool(np.all(np.abs(got - want) <= TOL))
    check(ok, f"{what}: got {got.tolist()}, want {want.tolist()}")


def run(out, *extra):
    """The script as a program (its __main__ block, argv, exit status, stdout), run in this
    process: a subprocess would import numpy again, ~1 s on a loaded machine."""
    argv, sys.argv = sys.argv, [CONVERTER, "--dataroot", FIXTURE, "--out", out] + list(extra)
    stdout, stderr = io.StringIO(), io.StringIO()
    status = None
    try:
        with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr):
            runpy.run_path(CONVERTER, run_name="__main__")
    except SystemExit as e:
        status = e.code
    finally:
        sys.argv = argv
    return status, stdout.getvalue(), stderr.getvalue()


def load(out):
    """Every shard of out concatenated, in dataset.json's order, and dataset.json."""
    with open(os.path.join(out, "dataset.json")) as f:
        ds = json.load(f)
    parts, metas = [], []
    for sh in ds["shards"]:
        t, m = vdt_io.load_file(os.path.join(out, sh["file"]))
        check(len(t["seed"]) == sh["samples"], f"{sh['file']}: {len(t['seed'])} samples, dataset.json says {sh['samples']}")
        parts.append(t)
        metas.append(m)
    names = set(parts[0])
    return {k: np.concatenate([p[k] for p in parts]) for k in names}, metas, ds


def cells(occ):
    """The occupied (i, j) of one step's raster, as a sorted list."""
    return sorted((int(i), int(j)) for i, j in zip(*np.nonzero(occ)))


def block(i0, i1, j0, j1):
    return sorted((i, j) for i in range(i0, i1 + 1) for j in range(j0, j1 + 1))


def test_layout(t, metas, ds):
    # 9 samples at --shard-size 4: shards of 4, 4, 1.
    check([s["samples"] for s in ds["shards"]] == [4, 4, 1], f"shard sizes {[s['samples'] for s in ds['shards']]}")
    check(ds["counts"]["samples"] == 9, "dataset.json counts.samples")
    check([s["sample_token"] for s in ds["samples"]] == [f"s{k}" for k in range(9)], "samples in time order")
    for m in metas:
        check(m.get("format") == "vdt-sim-shard-1", f"metadata format {m.get('format')}")
        # docs/sim_shards.md "Metadata": channels a JSON list ([] without BEV), grid the JSON of
        # eval's canonical occupancy grid (200 x 200 cells of 0.5 m from -50 m, the occupancy
        # tensor's G), no "bev" object without a BEV tensor; path_origin the one documented extra key.
        check(set(m) == {"format", "channels", "grid", "generator", "path_origin"}, f"metadata keys {sorted(m)}")
        check(json.loads(m.get("channels", "null")) == [], f"metadata channels {m.get('channels')!r}, want the JSON []")
        check(json.loads(m.get("grid", "null")) == {"min": -50, "resolution": 0.5, "size": 200},
              f"metadata grid {m.get('grid')!r}")
        check(m.get("path_origin") == "rear_axle", f"metadata path_origin {m.get('path_origin')!r}")
        check(m.get("generator") == "nuscenes_to_shards (v1.0-mini, path origin rear_axle)", "metadata generator")
    # The reader checks that metadata: the old empty strings, a grid of another size and a "bev"
    # object without a bev tensor are refused, naming the key.
    shard = {k: v[:4] for k, v in t.items()}
    sim_shards.validate(shard, metas[0])
    for key, value, err in [("channels", "", "channels '' is not JSON"), ("grid", "", "grid '' is not JSON"),
                            ("grid", '{"min": -50, "resolution": 0.5, "size": 100}', "G = 200"),
                            ("grid", '{"min": -50, "resolution": 0.5, "size": 200, "bev": {}}', '"bev" object'),
                            ("channels", '["road"]', "lists 1 names")]:
        try:
            sim_shards.validate(shard, dict(metas[0], **{key: value}))
            check(False, f"sim_shards.validate took metadata {key} {value!r}")
        except sim_shards.ShardError as e:
            check(err in str(e), f"sim_shards.validate on {key} {value!r}: {e}")
    want = {  # the contract's table (no bev, no answer group) plus shards.hpp's past_valid; N = 9, T = 6, A = 32, G = 200
        "seed": ("int64", (9,)), "scenario": ("int32", (9,)), "gt_path": ("float32", (9, 6, 2)),
        "gt_valid": ("uint8", (9, 6)), "past_path": ("float32", (9, 4, 3)), "past_valid": ("uint8", (9, 4)),
        "ego_status": ("float32", (9, 3)), "gt_boxes": ("float32", (9, 6, 32, 5)),
        "gt_box_class": ("uint8", (9, 32)), "gt_box_valid": ("uint8", (9, 6, 32)),
        "occupancy": ("uint8", (9, 6, 200, 200)),
    }
    check(set(t) == set(want), f"tensor names {sorted(t)}")
    for k, (dt, shape) in want.items():
        if k in t:
            check(t[k].dtype == np.dtype(dt) and t[k].shape == shape, f"{k}: {t[k].dtype} {t[k].shape}, want {dt} {shape}")
    check(t["seed"].tolist() == list(range(9)), "seed = sample index")
    check(t["scenario"].tolist() == [-1] * 9, "scenario = -1")


def test_paths(t):
    # s0: ego at (100, 200) heading north (yaw 90°). A world offset (dx, dy) is (dy, -dx) in its
    # frame. s1..s5 are 5, 10, .., 25 m north -> (5, 0) .. (25, 0); s6 = (90 + 10/√2, 225 + 10/√2)
    # is (-2.929, 32.071) away -> (32.071, 2.929). The sweep pose at (100, 202.5) (not a keyframe)
    # would have made the first waypoint (2.5, 0).
    near(t["gt_path"][0], [[5, 0], [10, 0], [15, 0], [20, 0], [25, 0], [25 + 10 * R2, 10 - 10 * R2]], "s0 gt_path")
    check(t["gt_valid"][0].tolist() == [1] * 6, "s0 gt_valid")
    # s3: s4, s5 -> (5, 0), (10, 0); s6 -> (10 + 7.071, 2.929); s7 (90, 235) is (-10, 20) away ->
    # (20, 10); s8 (85, 235) is (-15, 20) away -> (20, 15); no 6th sample after s8.
    near(t["gt_path"][3], [[5, 0], [10, 0], [10 + 10 * R2, 10 - 10 * R2], [20, 10], [20, 15], [0, 0]], "s3 gt_path")
    check(t["gt_valid"][3].tolist() == [1, 1, 1, 1, 1, 0], "s3 gt_valid: the scene ends after 5 steps")
    # s5 (100, 225, 90°): s6 -> (7.071, 2.929); s7 (-10, 10) away -> (10, 10); s8 (-15, 10) -> (10, 15).
    near(t["gt_path"][5], [[10 * R2, 10 - 10 * R2], [10, 10], [10, 15], [0, 0], [0, 0], [0, 0]], "s5 gt_path")
    check(t["gt_valid"][5].tolist() == [1, 1, 1, 0, 0, 0], "s5 gt_valid: masked where the scene ends")
    # s6 (97.071, 232.071), yaw 135° (cos = -1/√2, sin = 1/√2): x = (-dx + dy)/√2, y = -(dx + dy)/√2.
    # s7: (dx, dy) = (-10/√2, 10 - 10/√2) = (-7.071, 2.929) -> (10/√2, (20/√2 - 10)/√2) =
    # (7.071, 2.929): the chord of the next 45° of the circle, as seen from s5.
    # s8: (-5 - 10/√2, 2.929) -> (15/√2, (20/√2 - 5)/√2) = (10.607, 10 - 5/√2) = (10.607, 6.464).
    near(t["gt_path"][6][:2], [[10 * R2, 10 - 10 * R2], [15 * R2, 10 - 5 * R2]], "s6 gt_path (yaw 135°)")
    # s7 (90, 235), yaw 180°: s8 is 5 m west = 5 m ahead -> (5, 0).
    near(t["gt_path"][7][0], [5, 0], "s7 gt_path[0] (yaw 180°)")
    check(t["gt_valid"][8].tolist() == [0] * 6 and not t["gt_path"][8].any(), "s8: the last sample has no future")

    # Past at s5: s1..s4 are 20, 15, 10, 5 m behind, same heading.
    near(t["past_path"][5], [[-20, 0, 0], [-15, 0, 0], [-10, 0, 0], [-5, 0, 0]], "s5 past_path")
    check(t["past_valid"][5].tolist() == [1, 1, 1, 1], "s5 past_valid")
    # s2: -2.0 s and -1.5 s are before the scene: they hold s0 (10 m behind); -1.0 s = s0, -0.5 s = s1.
    near(t["past_path"][2], [[-10, 0, 0], [-10, 0, 0], [-10, 0, 0], [-5, 0, 0]], "s2 past_path")
    check(t["past_valid"][2].tolist() == [0, 0, 1, 1], "s2 past_valid")
    # s8 (85, 235, 180°): s4 (100, 220, 90°) is (15, -15) away -> (-15, 15), yaw 90° - 180° = -90°;
    # s5 (100, 225) -> (-15, 10), -90°; s6 is (5 + 10/√2, 10/√2 - 10) away -> x = -dx = -12.071,
    # y = -dy = 2.929, yaw 135° - 180° = -45°; s7 (90, 235) -> (-5, 0), 0.
    near(t["past_path"][8], [[-15, 15, -math.pi / 2], [-15, 10, -math.pi / 2],
                             [-(5 + 10 * R2), 10 - 10 * R2, -math.pi / 4], [-5, 0, 0]], "s8 past_path (yaw 180°)")


def test_ego_status(t):
    # Backward differences over 0.5 s. s3: 5 m in 0.5 s -> 10 m/s, no change, no turn.
    near(t["ego_status"][3], [10, 0, 0], "s3 ego_status")
    # s0 takes the interval s0 -> s1 (10 m/s, no turn) and s2's accel (0).
    near(t["ego_status"][0], [10, 0, 0], "s0 ego_status")
    # s6: the chord of a 45° arc of radius 10 is 20 sin 22.5° = 7.6537 m -> 15.307 m/s;
    # accel (15.307 - 10) / 0.5 = 10.615; yaw rate (pi/4) / 0.5 = pi/2.
    v = 20 * math.sin(math.pi / 8) / 0.5
    near(t["ego_status"][6], [v, (v - 10) / 0.5, math.pi / 2], "s6 ego_status (in the turn)")
    # s8: 5 m west after the arc -> 10 m/s, accel (10 - 15.307) / 0.5, no turn.
    near(t["ego_status"][8], [10, (10 - v) / 0.5, 0], "s8 ego_status")


def test_ego_status_rule():
    # The rule on a straight line speeding up: positions 0, 4, 9, 15 m at 0.5 s. Interval speeds
    # 8, 10, 12 m/s; speed_k = the interval ending at k (sample 0 takes 0 -> 1): 8, 8, 10, 12;
    # accel_k = (speed_k - speed_(k-1)) / 0.5 for k >= 2: 4, 4; samples 0 and 1 take sample 2's: 4.
    times = [0, 500000, 1000000, 1500000]
    got = nuscenes_to_shards.ego_status([(0, 0, 0), (4, 0, 0), (9, 0, 0), (15, 0, 0)], times)
    near(got, [[8, 4, 0], [8, 4, 0], [10, 4, 0], [12, 4, 0]], "ego_status rule, accelerating")
    # Reversing (heading +x, moving -x 2 m per 0.5 s): speed -4; turning 0.1 rad per step: 0.2 rad/s.
    got = nuscenes_to_shards.ego_status([(0, 0, 0), (-2, 0, 0.1), (-4, 0, 0.2)], times[:3])
    near(got, [[-4, 0, 0.2], [-4, 0, 0.2], [-4, 0, 0.2]], "ego_status rule, reversing and turning")
    # Yaw rate across the +-pi cut: 179° -> -179° is +2°, not -358°.
    got = nuscenes_to_shards.ego_status([(0, 0, math.radians(179)), (-1, 0, math.radians(-179))], times[:2])
    near([g[2] for g in got], [math.radians(2) / 0.5] * 2, "ego_status yaw rate across pi")


def test_boxes(t):
    cls, valid, boxes = t["gt_box_class"], t["gt_box_valid"], t["gt_boxes"]
    # s0's agents, nearest first: the pedestrian (closest 15.3 m at s4), the car (24.3 m at s1),
    # the barrier (40.2 m): classes pedestrian 1, vehicle 0, other 2, then 255 padding.
    check(cls[0].tolist() == [1, 0, 2] + [255] * 29, f"s0 gt_box_class {cls[0][:4].tolist()}")
    # The pedestrian leaves after s4: valid at s1..s4 only; the car and the barrier at every step.
    check(valid[0][:, 0].tolist() == [1, 1, 1, 1, 0, 0], "s0 pedestrian gt_box_valid (leaves after s4)")
    check(valid[0][:, 1].tolist() == [1] * 6 and valid[0][:, 2].tolist() == [1] * 6, "s0 car/barrier valid")
    check(not valid[0][:, 3:].any() and not boxes[0][:, 3:].any(), "s0 padding agents")
    # The car at s1 is at (104, 224), heading north like the ego: (24, -4) ahead-right, yaw 0.
    # nuScenes size [w, l, h] = [2.0, 4.0, 1.5]: length 4.0 along its heading, width 2.0.
    near(boxes[0, 0, 1], [24, -4, 0, 4.0, 2.0], "s0 car at step 0 (x, y, yaw, length, width)")
    near(boxes[0, 5, 1], [44, -4, 0, 4.0, 2.0], "s0 car at step 5 (s6: (104, 244))")
    # The pedestrian at s1 is at (95.5, 215), heading east (world yaw 0): (15, 4.5), yaw 0 - 90°.
    near(boxes[0, 0, 0], [15, 4.5, -math.pi / 2, 0.8, 0.6], "s0 pedestrian at step 0")
    # The barrier at (96, 240): (40, 4), yaw -90°, length 0.6, width 2.4.
    near(boxes[0, 2, 2], [40, 4, -math.pi / 2, 0.6, 2.4], "s0 barrier at step 2")
    # s2: the pedestrian is annotated at s3, s4 only.
    k = cls[2].tolist().index(1)
    check(valid[2][:, k].tolist() == [1, 1, 0, 0, 0, 0], "s2 pedestrian gt_box_valid")
    # From s6 (yaw 135°) the car at s7, (104, 248), is (14 - 10/√2, 23 - 10/√2) = (6.929, 15.929)
    # away: x = (-dx + dy)/√2 = 9/√2 = 6.364, y = -(dx + dy)/√2 = -(37 - 20/√2)/√2 = 10 - 37/√2
    # = -16.163, yaw 90° - 135° = -45°.
    k = cls[6].tolist().index(0)
    near(boxes[6, 0, k], [9 * R2, 10 - 37 * R2, -math.pi / 4, 4.0, 2.0], "s6 car at step 0 (yaw 135° frame)")
    # s8: no future sample, no agent.
    check(cls[8].tolist() == [255] * 32 and not valid[8].any(), "s8 has no agents")


def test_occupancy(t):
    occ = t["occupancy"]
    # Cell (i, j) has its centre at (-49.75 + 0.5 i, -49.75 + 0.5 j).
    # s0 step 0: the car x in [22, 26], y in [-5, -3] -> i in [143.5, 151.5], j in [89.5, 93.5]:
    # i 144..151, j 90..93 (32 cells; with length and width swapped it would be 4 x 8).
    # The pedestrian at (15, 4.5), turned -90°: x +-0.3 (its width), y +-0.4 (its length):
    # x in [14.7, 15.3] -> i in [128.9, 130.1]: 129, 130; y in [4.1, 4.9] -> j in [107.7, 109.3]:
    # 108, 109. The barrier is "other": not drawn.
    car0, ped0 = block(144, 151, 90, 93), block(129, 130, 108, 109)
    check(cells(occ[0, 0]) == sorted(car0 + ped0), f"s0 step 0 occupancy: {len(cells(occ[0, 0]))} cells")
    # s0 step 3 (s4): the car at (36, -4): x in [34, 38] -> i 168..175; the pedestrian at (15, 3):
    # y in [2.6, 3.4] -> j in [104.7, 106.3]: 105, 106.
    check(cells(occ[0, 3]) == sorted(block(168, 175, 90, 93) + block(129, 130, 105, 106)), "s0 step 3 occupancy")
    # s0 step 4 (s5): the pedestrian has left; the car at (40, -4): i 176..183.
    check(cells(occ[0, 4]) == block(176, 183, 90, 93), "s0 step 4 occupancy (pedestrian gone)")
    # s5: steps 3..5 are past the scene's end: empty.
    check(not occ[5, 3:].any(), "s5 occupancy at invalid steps")
    # s5 step 0 (s6): the car at (104, 244) is (4, 19) from (100, 225): (19, -4) -> i in
    # [(17 + 49.75)/0.5, (21 + 49.75)/0.5] = [133.5, 141.5]: 134..141.
    check(cells(occ[5, 0]) == block(134, 141, 90, 93), "s5 step 0 occupancy")


def test_lidar_top(tmp):
    # --path-origin lidar_top: LIDAR_TOP at (1, 0) in the ego frame. At s5 the LiDAR is at
    # (100, 226); at s6 at s6 + 1 m along 135°: (97.071 - 0.707, 232.071 + 0.707) = (96.364, 232.778),
    # (-3.636, 6.778) away -> (6.778, 3.636) = the rear-axle waypoint + R(45°)(1, 0) - (1, 0).
    # At s7 the LiDAR is at (89, 235): (-11, 9) away -> (9, 11); at s8 at (84, 235) -> (9, 16).
    out = os.path.join(tmp, "lidar")
    status = nuscenes_to_shards.main(["--dataroot", FIXTURE, "--out", out, "--path-origin", "lidar_top"])
    check(status == 0, "lidar_top run failed")
    if status:
        return
    t, metas, _ = load(out)
    near(t["gt_path"][5][:3], [[10 * R2 + R2 - 1, 10 - 10 * R2 + R2], [9, 11], [9, 16]], "lidar_top s5 gt_path")
    check(metas[0]["path_origin"] == "lidar_top", "lidar_top metadata")
    # Boxes move with the origin: the car at s0 step 0 is 1 m nearer: (23, -4).
    near(t["gt_boxes"][0, 0, 1], [23, -4, 0, 4.0, 2.0], "lidar_top s0 car")


def test_bad_inputs(tmp):
    def broken(name, edit):
        root = os.path.join(tmp, name)
        shutil.copytree(FIXTURE, root)
        edit(os.path.join(root, "v1.0-mini"))
        out = os.path.join(tmp, name + "_out")
        err = io.StringIO()  # in-process (the CLI itself is exercised by the good runs): faster
        with contextlib.redirect_stderr(err):
            status = nuscenes_to_shards.main(["--dataroot", root, "--out", out])
        return status, err.getvalue(), out

    def rewrite(table, fn):
        def edit(d):
            p = os.path.join(d, table + ".json")
            with open(p) as f:
                rows = json.load(f)
            fn(rows)
            with open(p, "w") as f:
                json.dump(rows, f)
        return edit

    def set_field(token, key, value):
        def fn(rows):
            next(r for r in rows if r["token"] == token)[key] = value
        return fn

    cases = [
        ("missing_table", lambda d: os.remove(os.path.join(d, "ego_pose.json")),
         ["ego_pose.json", "missing"]),
        ("broken_next", rewrite("sample", set_field("s4", "next", "s-missing")),
         ["sample.json", "'s-missing'", "sample 's4' next"]),
        ("broken_prev", rewrite("sample", set_field("s5", "prev", "s3")),
         ["sample.json", "sample 's5' has prev 's3', expected 's4'"]),
        ("non_unit_quaternion", rewrite("ego_pose", set_field("ego-3", "rotation", [1, 0, 0, 1])),
         ["ego_pose.json", "ego_pose 'ego-3'", "norm 1.41421", "unit quaternion"]),
        ("annotation_quaternion", rewrite("sample_annotation", set_field("ann-ped-2", "rotation", [0.5, 0, 0, 0])),
         ["sample_annotation.json", "'ann-ped-2'", "norm 0.5"]),
        ("no_size", rewrite("sample_annotation", lambda rows: rows[0].pop("size")),
         ["sample_annotation.json", "'ann-car-0'", "no 'size'"]),
        ("two_keyframes", rewrite("sample_data", set_field("sd-lidar-sweep", "is_key_frame", True)),
         ["sample_data.json", "sample 's1' has two LIDAR_TOP keyframes", "'sd-lidar-sweep'"]),
        ("unknown_instance", rewrite("sample_annotation", set_field("ann-bar-4", "instance_token", "inst-x")),
         ["instance.json", "'inst-x'", "sample_annotation 'ann-bar-4'"]),
        ("no_keyframe", rewrite("sample_data", set_field("sd-lidar-3", "is_key_frame", False)),
         ["sample_data.json", "sample 's3' has no keyframe sample_data of LIDAR_TOP or CAM_FRONT"]),
        ("bad_json", lambda d: open(os.path.join(d, "instance.json"), "a").write("}"),
         ["instance.json", "not JSON"]),
    ]
    for name, edit, needles in cases:
        status, err, out = broken(name, edit)
        check(status == 2, f"{name}: exit status {status}, want 2 (stderr: {err.strip()})")
        for s in needles:
            check(s in err, f"{name}: {s!r} not in the error: {err.strip()}")
        check(not os.path.exists(out) or not os.listdir(out), f"{name}: files written despite the error")

    # CAM_FRONT fallback: s3's keyframe re-labelled a CAM_FRONT one (same ego pose): the same
    # waypoints as before from s3, and dataset.json says which channel the pose came from.
    status, err, out = broken("cam_front", rewrite("sample_data", set_field("sd-lidar-3", "calibrated_sensor_token",
                                                                             "cs-cam-front")))
    check(status == 0, f"cam_front fallback failed: {err.strip()}")
    if status == 0:
        t, _, ds = load(out)
        near(t["gt_path"][3][:2], [[5, 0], [10, 0]], "cam_front fallback s3 gt_path")
        check([x["pose_channel"] for x in ds["samples"]] == ["LIDAR_TOP"] * 3 + ["CAM_FRONT"] + ["LIDAR_TOP"] * 5,
              "dataset.json pose_channel")


def main():
    with tempfile.TemporaryDirectory() as tmp:
        out = os.path.join(tmp, "out")
        status, stdout, stderr = run(out, "--shard-size", "4")
        check(status == 0, f"converter failed: exit status {status}: {stderr}")
        check(stdout.startswith("nuscenes_to_shards: 9 samples from 1 scenes in 3 shards"), f"summary line {stdout!r}")
        if status == 0:
            t, metas, ds = load(out)
            test_layout(t, metas, ds)
            test_paths(t)
            test_ego_status(t)
            test_ego_status_rule()
            test_boxes(t)
            test_occupancy(t)
        test_lidar_top(tmp)
        test_bad_inputs(tmp)
    if failures:
        print(f"{len(failures)} check(s) failed")
        return 1
    print("nuscenes_to_shards: all checks passed")
    return 0


if __name__ == "__main__":
    sys.exit(main())
