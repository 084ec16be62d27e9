#!/usr/bin/python3
"""nuScenes v1.0 tables -> the sim's safetensors shards (docs/sim_shards.md), numpy only.

usage: nuscenes_to_shards.py --dataroot DIR [--version v1.0-mini] --out DIR [--shard-size 256]
                             [--channel LIDAR_TOP] [--path-origin rear_axle|lidar_top]
                             [--scenes NAME,NAME,...]

Reads the JSON tables as nuScenes ships them in DIR/<version>/ (schema: nutonomy/nuscenes-devkit
docs/schema_nuscenes.md): scene, sample, sample_data, ego_pose, calibrated_sensor, sensor,
sample_annotation, instance, category. The other tables (log, map, attribute, visibility, ...) are
not read and may be missing; no sensor data file (images, point clouds) is opened. Writes
shard_00000.safetensors, ... (at most --shard-size samples each) and dataset.json into --out: one
sample per nuScenes sample (keyframe) of every selected scene, in scene.json order, each scene's
samples in time order.

Conventions
- Each scene's samples are walked from scene.first_sample_token along `next`; the chain must be
  consistent (prev/next mutual, same scene, ends at last_sample_token, nbr_samples long).
- A sample's pose is the ego_pose of its keyframe sample_data of --channel (LIDAR_TOP), or of
  CAM_FRONT when it has none (the channel from calibrated_sensor -> sensor). nuScenes
  localisation is 2-D: x, y of the translation and the yaw of the rotation (the devkit's
  quaternion_yaw: the heading of R * e_x); z, pitch and roll are dropped. Rotations must be unit
  quaternions (w, x, y, z) within 1e-3 (values rounded to 4 digits pass, broken ones do not).
- The frame of sample k is its ego frame: x forward, y left, origin at the ego pose (the rear
  axle), as include/vdt/sim/scene.hpp's Frame and eval's PathOrigin::rear_axle (BEV-Planner).
  With --path-origin lidar_top the origin moves to the LIDAR_TOP position of each sample
  (ego pose + its calibrated_sensor translation) and the axes stay the ego's, so gt_path and
  past_path are LiDAR positions relative to the current LiDAR position, as ST-P3 / UniAD / VAD's
  trajectories are (eval's PathOrigin::lidar_top); boxes and occupancy move with the origin.
- Those benchmarks store their files in the LiDAR frame (x right, y forward): with nuScenes'
  LIDAR_TOP mounted a quarter turn from the ego axes, x_lidar = -y, y_lidar = x,
  yaw_lidar = yaw + pi/2 (include/vdt/eval/frames.hpp ego_to_lidar). We write the ego axes.
  (The real mount is about 0.1 degree off the quarter turn, so their files differ from
  ego_to_lidar of ours by that rotation: about 5 cm at 30 m.)
- gt_path[t] (t = 0..5: +0.5 .. +3.0 s) is the position of sample k+1+t in sample k's frame
  (the next 6 samples by `next`, whatever their timestamps, as the benchmarks take them);
  gt_valid[t] = 0 and gt_path[t] = (0, 0) where the scene ends first (UniAD's gt_trajs_mask;
  ST-P3 keeps only fully valid samples at evaluation).
- past_path[p] (p = 0..3: -2.0 .. -0.5 s) is x, y, yaw of sample k-4+p in sample k's frame,
  yaw wrapped to (-pi, pi]. Before the scene's first sample it holds the first sample's pose and
  past_valid[p] = 0 (past_valid is in shards.hpp's layout, not in the contract's first table).
- ego_status = speed, accel, yaw_rate by backward differences over the sample interval (the
  ego_pose timestamps): speed_k = |p_k - p_(k-1)| / dt, signed by the displacement's direction
  along heading k; yaw_rate_k = wrap(yaw_k - yaw_(k-1)) / dt; accel_k = (speed_k -
  speed_(k-1)) / dt. Sample 0 takes speed and yaw rate of the interval 0 -> 1; samples 0 and 1
  take accel of sample 2 (0 when the scene is shorter). A 1-sample scene has all zeros.
- Boxes: sample_annotation translation (centre) and rotation, size = [width, length, height]
  (nuScenes order; the devkit's Box: length along the box's x, its heading). gt_boxes[t, a] =
  x, y, yaw, length, width of agent a in sample k+1+t's annotations, matched by instance_token,
  in sample k's frame. The agents of a sample: every instance annotated in one of its valid
  future samples whose centre lies inside the occupancy grid's square at one of those steps,
  ordered by the smallest centre distance to the origin over the steps (then token), the nearest
  32 kept. gt_box_class from the instance's category name: vehicle.* -> 0 (eval::BoxClass
  vehicle), human.* -> 1 (pedestrian), anything else -> 2 (other); 255 pads. gt_box_valid[t, a]
  = 1 when the agent is annotated at that valid step; padding boxes are 0. No visibility or
  lidar-point filter is applied.
- occupancy[t, i, j] (eval's canonical raster: 200 x 200 cells of 0.5 m from -50 m, i along x
  forward, j along y left, data[(t*200 + i)*200 + j]) is 1 where the centre of cell (i, j),
  (-50 + 0.5 (i + 0.5), -50 + 0.5 (j + 0.5)), lies inside or on (within 1e-9 m) the box of any
  vehicle or pedestrian annotated at that future step (all of them, not only the 32 agents):
  eval::RasterRule::cell_centre up to ties within 1e-9 m. All 0 at invalid steps (UniAD fills
  255 there; gt_valid says which).
- seed = the sample's index in the output (0, 1, ...), scenario = -1. No `bev` tensor (there
  are no camera features here), and the VLM fields (proposal, answer_ok, answer_text,
  answer_len, det_*, advice_*) are ABSENT (shards.hpp's read_shard takes both groups as
  optional): a converted set holds ground truth only; the answers come from running a VLM (or
  the simulated one) on the samples. dataset.json lists, per sample, its seed, scene name,
  sample token, timestamp, the channel whose pose it took, its shard and index there.
- Metadata of every shard (docs/sim_shards.md "Metadata"): format "vdt-sim-shard-1"; channels
  "[]" (the JSON list of BEV channels: no bev tensor); grid the JSON of the occupancy grid,
  {"min": -50, "resolution": 0.5, "size": 200}, as vdt_synth writes it but without its "bev"
  object; generator "nuscenes_to_shards (<version>, path origin <origin>)"; and one extra key,
  path_origin (rear_axle or lidar_top). dataset.json also names the source ("nuscenes <version>").

Errors (exit status 2, nothing written): a missing or unreadable table, a record without a field
it needs, a broken prev/next chain, a non-unit quaternion, a sample without a keyframe pose, an
unknown token - each message names the file and the token.
"""
import argparse
import json
import math
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import vdt_io  # noqa: E402

T = 6                    # future steps, 0.5 .. 3 s (scene.hpp kFutureSteps)
P = 4                    # past poses, -2 .. -0.5 s (kPastSteps)
A = 32                   # agents per sample (kMaxAgents)
G, GRID_MIN, GRID_RES = 200, -50.0, 0.5   # eval::GridSpec{} (ST-P3 / UniAD / VAD)
QUAT_TOL = 1e-3
EDGE_EPS = 1e-9          # a cell centre this close to a box edge counts as inside


class ConvertError(Exception):
    pass


def wrap(a):
    """Angle wrapped to (-pi, pi]."""
    a = math.fmod(a + math.pi, 2 * math.pi)
    if a <= 0:
        a += 2 * math.pi
    return a - math.pi


class Tables:
    """The JSON tables of DIR/<version>, indexed by token; every access names file and token."""

    def __init__(self, root):
        self.root = root
        self.by_token = {}

    def path(self, name):
        return os.path.join(self.root, name + ".json")

    def load(self, name):
        path = self.path(name)
        if not os.path.isfile(path):
            raise ConvertError(f"{path}: missing (the converter needs the {name} table)")
        try:
            with open(path, encoding="utf-8") as f:
                rows = json.load(f)
        except (OSError, UnicodeDecodeError) as e:
            raise ConvertError(f"{path}: cannot read: {e}") from None
        except json.JSONDecodeError as e:
            raise ConvertError(f"{path}: not JSON: {e.msg} at line {e.lineno} column {e.colno}") from None
        if not isinstance(rows, list):
            raise ConvertError(f"{path}: expected a JSON list of records, got {type(rows).__name__}")
        index = {}
        for n, r in enumerate(rows):
            if not isinstance(r, dict) or not isinstance(r.get("token"), str):
                raise ConvertError(f"{path}: record {n} is not an object with a string 'token'")
            if r["token"] in index:
                raise ConvertError(f"{path}: token '{r['token']}' appears twice")
            index[r["token"]] = r
        self.by_token[name] = index
        return rows

    def get(self, name, token, referrer):
        rec = self.by_token[name].get(token)
        if rec is None:
            raise ConvertError(f"{self.path(name)}: no record with token '{token}' ({referrer})")
        return rec

    def field(self, name, rec, key, kind=None):
        if key not in rec:
            raise ConvertError(f"{self.path(name)}: {name} '{rec['token']}' has no '{key}'")
        v = rec[key]
        if kind == "str" and not isinstance(v, str):
            raise ConvertError(f"{self.path(name)}: {name} '{rec['token']}' {key} is {v!r}, expected a string")
        return v

    def numbers(self, name, rec, key, n):
        v = self.field(name, rec, key)
        ok = isinstance(v, list) and len(v) == n and all(
            isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in v)
        if not ok:
            raise ConvertError(f"{self.path(name)}: {name} '{rec['token']}' {key} is {v!r}, "
                               f"expected {n} finite numbers")
        return [float(x) for x in v]

    def yaw(self, name, rec):
        """The devkit's quaternion_yaw of rec['rotation'] (w, x, y, z), a unit quaternion."""
        w, x, y, z = self.numbers(name, rec, "rotation", 4)
        norm = math.sqrt(w * w + x * x + y * y + z * z)
        if abs(norm - 1.0) > QUAT_TOL:
            raise ConvertError(f"{self.path(name)}: {name} '{rec['token']}' rotation {rec['rotation']} has norm "
                               f"{norm:.6g}, expected a unit quaternion (w, x, y, z) within {QUAT_TOL:g}")
        w, x, y, z = w / norm, x / norm, y / norm, z / norm
        # R * e_x = (1 - 2(y^2 + z^2), 2(xy + wz), 2(xz - wy)); its heading in the x-y plane.
        return math.atan2(2.0 * (x * y + w * z), 1.0 - 2.0 * (y * y + z * z))


def box_class(name):
    if name.startswith("vehicle."):
        return 0
    if name.startswith("human."):
        return 1
    return 2


def walk_scene(tab, scene):
    """The scene's sample records in time order, checking the prev/next chain."""
    sp = tab.path("sample")
    tok = scene["token"]
    first = tab.field("scene", scene, "first_sample_token", "str")
    last = tab.field("scene", scene, "last_sample_token", "str")
    out, seen, prev = [], set(), ""
    cur = first
    while cur != "":
        s = tab.get("sample", cur, f"scene '{tok}' first_sample_token" if prev == "" else f"sample '{prev}' next")
        if cur in seen:
            raise ConvertError(f"{sp}: sample '{cur}' is reached twice from scene '{tok}' (the next chain loops)")
        seen.add(cur)
        if tab.field("sample", s, "scene_token", "str") != tok:
            raise ConvertError(f"{sp}: sample '{cur}' has scene_token '{s['scene_token']}', "
                               f"but scene '{tok}' reaches it")
        if tab.field("sample", s, "prev", "str") != prev:
            raise ConvertError(f"{sp}: sample '{cur}' has prev '{s['prev']}', expected '{prev}' "
                               f"(the sample whose next it is)")
        out.append(s)
        prev, cur = cur, tab.field("sample", s, "next", "str")
    if prev != last:
        raise ConvertError(f"{sp}: scene '{tok}' chain from '{first}' ends at sample '{prev}', "
                           f"but last_sample_token is '{last}'")
    nbr = scene.get("nbr_samples")
    if nbr is not None and nbr != len(out):
        raise ConvertError(f"{tab.path('scene')}: scene '{tok}' has nbr_samples {nbr}, "
                           f"its chain has {len(out)} samples")
    return out


def local(ref, x, y):
    """World point (x, y) in the frame ref = (x0, y0, yaw0)."""
    dx, dy = x - ref[0], y - ref[1]
    c, s = math.cos(ref[2]), math.sin(ref[2])
    return c * dx + s * dy, -s * dx + c * dy


def ego_status(poses, times):
    """(speed, accel, yaw_rate) per sample by backward differences (module docstring)."""
    n = len(poses)
    if n < 2:
        return [(0.0, 0.0, 0.0)] * n
    u, w = [], []  # per interval j -> j+1
    for j in range(n - 1):
        dt = (times[j + 1] - times[j]) * 1e-6
        (x0, y0, a0), (x1, y1, a1) = poses[j], poses[j + 1]
        d = math.hypot(x1 - x0, y1 - y0)
        sign = -1.0 if (x1 - x0) * math.cos(a1) + (y1 - y0) * math.sin(a1) < 0 else 1.0
        u.append(sign * d / dt)
        w.append(wrap(a1 - a0) / dt)
    speed = [u[0]] + u
    rate = [w[0]] + w
    accel = [0.0] * n
    for k in range(2, n):
        accel[k] = (speed[k] - speed[k - 1]) / ((times[k] - times[k - 1]) * 1e-6)
    if n > 2:
        accel[0] = accel[1] = accel[2]
    return list(zip(speed, accel, rate))


def box_corners(x, y, yaw, length, width):
    c, s = math.cos(yaw), math.sin(yaw)
    return [(x + c * lx - s * ly, y + s * lx + c * ly)
            for lx, ly in ((length / 2, width / 2), (-length / 2, width / 2),
                           (-length / 2, -width / 2), (length / 2, -width / 2))]


def draw_box(occ, x, y, yaw, length, width):
    """Sets the cells of occ (G x G, i along x, j along y) whose centre is in the box."""
    cs = box_corners(x, y, yaw, length, width)
    lo = lambda v: max(0, int(math.floor((v - GRID_MIN) / GRID_RES - 0.5)))       # noqa: E731
    hi = lambda v: min(G - 1, int(math.ceil((v - GRID_MIN) / GRID_RES - 0.5)))    # noqa: E731
    i0, i1 = lo(min(p[0] for p in cs)), hi(max(p[0] for p in cs))
    j0, j1 = lo(min(p[1] for p in cs)), hi(max(p[1] for p in cs))
    if i0 > i1 or j0 > j1:
        return
    cx = GRID_MIN + GRID_RES * (np.arange(i0, i1 + 1) + 0.5)
    cy = GRID_MIN + GRID_RES * (np.arange(j0, j1 + 1) + 0.5)
    dx, dy = cx[:, None] - x, cy[None, :] - y
    c, s = math.cos(yaw), math.sin(yaw)
    along, across = c * dx + s * dy, -s * dx + c * dy
    inside = (np.abs(along) <= length / 2 + EDGE_EPS) & (np.abs(across) <= width / 2 + EDGE_EPS)
    occ[i0:i1 + 1, j0:j1 + 1] |= inside.astype(np.uint8)


def read_dataset(dataroot, version, channel, path_origin, scene_names):
    """Phase 1: every table read and checked. Returns a list of scenes, each a dict with the
    samples' tokens, timestamps, reference poses and annotations (world frame)."""
    root = os.path.join(dataroot, version)
    if not os.path.isdir(root):
        raise ConvertError(f"{root}: no such directory (--dataroot/--version)")
    tab = Tables(root)
    scenes = tab.load("scene")
    tab.load("sample")
    sample_data = tab.load("sample_data")
    tab.load("ego_pose")
    tab.load("calibrated_sensor")
    tab.load("sensor")
    annotations = tab.load("sample_annotation")
    tab.load("instance")
    tab.load("category")

    if scene_names is not None:
        known = {tab.field("scene", s, "name", "str"): s for s in scenes}
        missing = [n for n in scene_names if n not in known]
        if missing:
            raise ConvertError(f"{tab.path('scene')}: no scene named {', '.join(missing)}")
        scenes = [known[n] for n in scene_names]

    # Keyframe sample_data per sample and channel (channel via calibrated_sensor -> sensor).
    keyframes = {}
    for sd in sample_data:
        if not tab.field("sample_data", sd, "is_key_frame"):
            continue
        cs = tab.get("calibrated_sensor", tab.field("sample_data", sd, "calibrated_sensor_token", "str"),
                     f"sample_data '{sd['token']}' calibrated_sensor_token")
        sensor = tab.get("sensor", tab.field("calibrated_sensor", cs, "sensor_token", "str"),
                         f"calibrated_sensor '{cs['token']}' sensor_token")
        ch = tab.field("sensor", sensor, "channel", "str")
        per_channel = keyframes.setdefault(tab.field("sample_data", sd, "sample_token", "str"), {})
        if ch in per_channel:
            raise ConvertError(f"{tab.path('sample_data')}: sample '{sd['sample_token']}' has two {ch} keyframes, "
                               f"'{per_channel[ch][0]['token']}' and '{sd['token']}'")
        per_channel[ch] = (sd, cs)

    # Annotations per sample: (instance, class, x, y, yaw, length, width) in the world frame.
    class_of = {}
    by_sample = {}
    ap = tab.path("sample_annotation")
    for ann in annotations:
        st = tab.field("sample_annotation", ann, "sample_token", "str")
        tab.get("sample", st, f"sample_annotation '{ann['token']}' sample_token")
        inst = tab.field("sample_annotation", ann, "instance_token", "str")
        if inst not in class_of:
            irec = tab.get("instance", inst, f"sample_annotation '{ann['token']}' instance_token")
            cat = tab.get("category", tab.field("instance", irec, "category_token", "str"),
                          f"instance '{inst}' category_token")
            class_of[inst] = box_class(tab.field("category", cat, "name", "str"))
        x, y, _ = tab.numbers("sample_annotation", ann, "translation", 3)
        width, length, _h = tab.numbers("sample_annotation", ann, "size", 3)  # nuScenes: w, l, h
        if not (width > 0 and length > 0):
            raise ConvertError(f"{ap}: sample_annotation '{ann['token']}' size {ann['size']}: "
                               f"width and length must be > 0")
        yaw = tab.yaw("sample_annotation", ann)
        by_sample.setdefault(st, []).append((inst, class_of[inst], x, y, yaw, length, width))

    out = []
    for scene in scenes:
        samples = walk_scene(tab, scene)
        poses, times, channels = [], [], []
        for s in samples:
            kf = keyframes.get(s["token"], {})
            pick = kf.get(channel) or kf.get("CAM_FRONT")
            if pick is None:
                raise ConvertError(f"{tab.path('sample_data')}: sample '{s['token']}' has no keyframe "
                                   f"sample_data of {channel} or CAM_FRONT")
            sd, _ = pick
            channels.append(channel if kf.get(channel) else "CAM_FRONT")
            ep = tab.get("ego_pose", tab.field("sample_data", sd, "ego_pose_token", "str"),
                         f"sample_data '{sd['token']}' ego_pose_token")
            x, y, _ = tab.numbers("ego_pose", ep, "translation", 3)
            yaw = tab.yaw("ego_pose", ep)
            ts = tab.field("ego_pose", ep, "timestamp")
            if not isinstance(ts, int) or isinstance(ts, bool):
                raise ConvertError(f"{tab.path('ego_pose')}: ego_pose '{ep['token']}' timestamp {ts!r}, "
                                   f"expected an integer (microseconds)")
            if times and ts <= times[-1]:
                raise ConvertError(f"{tab.path('ego_pose')}: ego_pose '{ep['token']}' of sample '{s['token']}' "
                                   f"has timestamp {ts}, not after the previous sample's {times[-1]}")
            if path_origin == "lidar_top":
                lidar = kf.get("LIDAR_TOP")
                if lidar is None:
                    raise ConvertError(f"{tab.path('sample_data')}: sample '{s['token']}' has no LIDAR_TOP "
                                       f"keyframe (needed by --path-origin lidar_top)")
                ox, oy, _ = tab.numbers("calibrated_sensor", lidar[1], "translation", 3)
                x, y = x + math.cos(yaw) * ox - math.sin(yaw) * oy, y + math.sin(yaw) * ox + math.cos(yaw) * oy
            poses.append((x, y, yaw))
            times.append(ts)
        out.append({
            "name": tab.field("scene", scene, "name", "str"),
            "tokens": [s["token"] for s in samples],
            "times": times,
            "sample_times": [s.get("timestamp", ts) for s, ts in zip(samples, times)],
            "channels": channels,
            "poses": poses,
            "status": ego_status(poses, times),
            "annotations": [by_sample.get(s["token"], []) for s in samples],
        })
    return out


def sample_tensors(scene, k):
    """Phase 2: the contract's tensors of sample k of a scene (one row of each)."""
    poses, n = scene["poses"], len(scene["poses"])
    ref = poses[k]
    gt_path = np.zeros((T, 2), np.float32)
    gt_valid = np.zeros(T, np.uint8)
    for t in range(T):
        if k + 1 + t < n:
            gt_path[t] = local(ref, poses[k + 1 + t][0], poses[k + 1 + t][1])
            gt_valid[t] = 1
    past = np.zeros((P, 3), np.float32)
    past_valid = np.zeros(P, np.uint8)
    for p in range(P):
        j = k - P + p
        past_valid[p] = 1 if j >= 0 else 0
        q = poses[max(j, 0)]
        past[p, :2] = local(ref, q[0], q[1])
        past[p, 2] = wrap(q[2] - ref[2])

    occ = np.zeros((T, G, G), np.uint8)
    agents = {}  # instance -> (class, {t: (x, y, yaw, l, w)})
    lim = GRID_MIN + G * GRID_RES
    for t in range(T):
        if not gt_valid[t]:
            continue
        for inst, cls, x, y, yaw, length, width in scene["annotations"][k + 1 + t]:
            bx, by = local(ref, x, y)
            byaw = wrap(yaw - ref[2])
            if cls in (0, 1):
                draw_box(occ[t], bx, by, byaw, length, width)
            agents.setdefault(inst, (cls, {}))[1][t] = (bx, by, byaw, length, width)
    ranked = []
    for inst, (cls, steps) in agents.items():
        inside = [math.hypot(b[0], b[1]) for b in steps.values()
                  if GRID_MIN <= b[0] <= lim and GRID_MIN <= b[1] <= lim]
        if inside:
            ranked.append((min(inside), inst, cls, steps))
    ranked.sort(key=lambda r: (r[0], r[1]))
    boxes = np.zeros((T, A, 5), np.float32)
    box_valid = np.zeros((T, A), np.uint8)
    box_cls = np.full(A, 255, np.uint8)
    for a, (_, _, cls, steps) in enumerate(ranked[:A]):
        box_cls[a] = cls
        for t, b in steps.items():
            boxes[t, a] = b
            box_valid[t, a] = 1
    return {
        "gt_path": gt_path, "gt_valid": gt_valid, "past_path": past, "past_valid": past_valid,
        "ego_status": np.array(scene["status"][k], np.float32),
        "gt_boxes": boxes, "gt_box_class": box_cls, "gt_box_valid": box_valid, "occupancy": occ,
    }, len(ranked)


def convert(dataroot, version, out, shard_size=256, channel="LIDAR_TOP", path_origin="rear_axle",
            scene_names=None):
    scenes = read_dataset(dataroot, version, channel, path_origin, scene_names)
    os.makedirs(out, exist_ok=True)
    metadata = {  # docs/sim_shards.md "Metadata"; numbers as vdt_synth prints them (%.17g)
        "format": "vdt-sim-shard-1", "channels": "[]",
        "grid": f'{{"min": {GRID_MIN:.17g}, "resolution": {GRID_RES:.17g}, "size": {G}}}',
        "generator": f"nuscenes_to_shards ({version}, path origin {path_origin})",
        "path_origin": path_origin,
    }
    items = [(si, k) for si, sc in enumerate(scenes) for k in range(len(sc["tokens"]))]
    listing, shards, dropped = [], [], 0
    for b in range(0, len(items), shard_size):
        rows = []
        for seed, (si, k) in enumerate(items[b:b + shard_size], start=b):
            r, n_agents = sample_tensors(scenes[si], k)
            dropped += max(0, n_agents - A)
            rows.append(r)
            listing.append({"seed": seed, "scene": scenes[si]["name"], "sample_token": scenes[si]["tokens"][k],
                            "timestamp": scenes[si]["sample_times"][k], "pose_channel": scenes[si]["channels"][k],
                            "scenario": -1,
                            "shard": len(shards), "index": seed - b})
        tensors = {name: np.stack([r[name] for r in rows]) for name in rows[0]}
        tensors["seed"] = np.arange(b, b + len(rows), dtype=np.int64)
        tensors["scenario"] = np.full(len(rows), -1, np.int32)
        name = f"shard_{len(shards):05d}.safetensors"
        vdt_io.save_file(os.path.join(out, name), tensors, metadata)
        shards.append({"file": name, "samples": len(rows)})
    dataset = {
        "format": "vdt-sim-shard-1", "generator": "nuscenes_to_shards", "source": f"nuscenes {version}",
        "path_origin": path_origin, "keyframe_channel": channel,
        "frame": "ego: x forward, y left, yaw counter-clockwise from +x",
        "grid": {"min": GRID_MIN, "resolution": GRID_RES, "size": G}, "channels": [],
        "mix": None, "seeds": [0, len(items)],
        "counts": {"samples": len(items), "scenes": len(scenes), "shards": len(shards),
                   "agents_dropped_over_capacity": dropped},
        "shard_size": shard_size, "shards": shards, "samples": listing,
    }
    with open(os.path.join(out, "dataset.json"), "w", encoding="utf-8") as f:
        json.dump(dataset, f, indent=1)
        f.write("\n")
    return dataset


def main(argv):
    ap = argparse.ArgumentParser(prog="nuscenes_to_shards.py",
                                 description="nuScenes v1.0 tables -> vdt sim safetensors shards")
    ap.add_argument("--dataroot", required=True, help="the directory holding <version>/")
    ap.add_argument("--version", default="v1.0-mini")
    ap.add_argument("--out", required=True)
    ap.add_argument("--shard-size", type=int, default=256)
    ap.add_argument("--channel", default="LIDAR_TOP", help="keyframe channel of the ego pose (CAM_FRONT fallback)")
    ap.add_argument("--path-origin", choices=["rear_axle", "lidar_top"], default="rear_axle")
    ap.add_argument("--scenes", help="comma-separated scene names (default: every scene)")
    args = ap.parse_args(argv)
    if args.shard_size < 1:
        ap.error("--shard-size must be >= 1")
    try:
        d = convert(args.dataroot, args.version, args.out, args.shard_size, args.channel, args.path_origin,
                    args.scenes.split(",") if args.scenes else None)
    except ConvertError as e:
        print(f"nuscenes_to_shards: error: {e}", file=sys.stderr)
        return 2
    c = d["counts"]
    print(f"nuscenes_to_shards: {c['samples']} samples from {c['scenes']} scenes in {c['shards']} shards -> {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
