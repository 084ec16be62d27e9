#!/usr/bin/python3
"""Reader of the sim dataset shards (docs/sim_shards.md), numpy only: the input meant for the trainer.

A dataset directory holds dataset.json and shard_00000.safetensors, ... (examples/synth.cpp
writes them, tools/nuscenes_to_shards.py writes the same layout from nuScenes). Every shard is
checked against LAYOUT (the table of docs/sim_shards.md and include/vdt/sim/shards.hpp): names,
dtypes, ranks, the fixed extents, the free ones (N, C, X, Y, L, A, G) equal across tensors, the
optional groups (bev; the answer tensors) whole or absent, metadata "format" "vdt-sim-shard-1",
"channels" a JSON list (one name per BEV channel) and "grid" JSON (its "size" = G, "bev" with a BEV).

  load_dataset(DIR)          -> (dataset.json as a dict, [(file name, tensors, metadata), ...])
  load_shard(PATH)           -> (tensors {name: np.ndarray}, metadata), checked
  concatenate(shards)        -> {name: array over every shard's samples} (answer_text padded to the longest)
  iterate(DIR, batch_size)   -> yields batches {name: array} of batch_size samples in order (the last
                                smaller), one shard loaded at a time: what a training loop consumes
  answer(tensors, i)         -> sample i's parsed answer as the dict json.loads makes of its canonical
                                text (what tools/vdt_torch/vlm.py StructuredContextEncoder.encode takes),
                                or None for a broken answer
  answer_text(tensors, i)    -> the answer's text (str)

usage: sim_shards.py --summary DIR       scenario counts, broken answers, shapes
       sim_shards.py --check DIR         every check below; exit 1 naming the first failure
       sim_shards.py --check-synth PROGRAM WORKDIR
                                         runs vdt_synth (PROGRAM) into WORKDIR/*: the same arguments
                                         give the same bytes, other seeds other bytes, a sample's
                                         tensors depend on its seed only (not on the range or the
                                         shard size), iterate() batches across shards,
                                         F16 BEV = numpy's float16 of the F32 BEV, --mix
                                         and --rig are honoured, --check passes on every output, and
                                         answer() gives vdt_torch.vlm.answer_inputs what the text does
--check: the layout; dataset.json agrees with the shards (counts, per-sample seed and scenario);
unbroken answers have finite proposals, in-range classes and advice, and their text, read with
json.loads, says exactly what the parsed tensors say (numbers compared as float32); broken answers
have NaN proposals, no detections and advice -1.
"""
import argparse
import json
import math
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import vdt_io  # noqa: E402

FORMAT = "vdt-sim-shard-1"
T, P, D = 6, 4, 32  # future steps, past steps, detections
SPEEDS = ("accelerate", "decelerate", "keep", "stop")
DIRECTIONS = ("straight", "left", "right", "lane_change_left", "lane_change_right")
CLASSES = ("car", "truck", "construction_vehicle", "bus", "trailer", "barrier", "motorcycle", "bicycle",
           "pedestrian", "traffic_cone")
SCENARIOS = ("cruise", "curve", "accelerate", "brake_for_obstacle", "junction_stop", "turn_left", "turn_right",
             "lane_change_left", "lane_change_right")

# name: (dtypes, shape with free extents as letters, group). docs/sim_shards.md's table.
LAYOUT = {
    "seed": (("I64",), ("N",), "always"),
    "scenario": (("I32",), ("N",), "always"),
    "bev": (("F16", "F32"), ("N", "C", "X", "Y"), "bev"),
    "gt_path": (("F32",), ("N", T, 2), "always"),
    "gt_valid": (("U8",), ("N", T), "always"),
    "past_path": (("F32",), ("N", P, 3), "always"),
    "past_valid": (("U8",), ("N", P), "always"),
    "ego_status": (("F32",), ("N", 3), "always"),
    "proposal": (("F32",), ("N", T, 2), "answer"),
    "answer_ok": (("U8",), ("N",), "answer"),
    "answer_text": (("U8",), ("N", "L"), "answer"),
    "answer_len": (("I32",), ("N",), "answer"),
    "det_count": (("I32",), ("N",), "answer"),
    "det_class": (("I32",), ("N", D), "answer"),
    "det_xy": (("F32",), ("N", D, 2), "answer"),
    "det_distance": (("F32",), ("N", D), "answer"),
    "det_heading": (("F32",), ("N", D), "answer"),
    "det_size": (("F32",), ("N", D, 3), "answer"),
    "advice_speed": (("I32",), ("N",), "answer"),
    "advice_direction": (("I32",), ("N",), "answer"),
    "gt_boxes": (("F32",), ("N", T, "A", 5), "always"),
    "gt_box_class": (("U8",), ("N", "A"), "always"),
    "gt_box_valid": (("U8",), ("N", T, "A"), "always"),
    "occupancy": (("U8",), ("N", T, "G", "G"), "always"),
}
DTYPE_NAME = {np.dtype(v): k for k, v in vdt_io.NUMPY_OF.items() if k != "BF16"}


class ShardError(ValueError):
    pass


def validate(tensors, metadata, where="shard"):
    """Checks one shard's tensors ({name: array}) and metadata against LAYOUT; returns the free
    extents {"N": .., "A": .., ...}. Raises ShardError naming the tensor."""
    if not metadata or metadata.get("format") != FORMAT:
        got = (metadata or {}).get("format")
        raise ShardError(f"{where}: __metadata__ format is {got!r}, expected {FORMAT!r}")
    for name in tensors:
        if name not in LAYOUT:
            raise ShardError(f"{where}: unexpected tensor '{name}'")
    has_answers = "proposal" in tensors
    free = {}
    for name, (dtypes, shape, group) in LAYOUT.items():
        if name not in tensors:
            if group == "bev" or (group == "answer" and not has_answers):
                continue
            raise ShardError(f"{where}: tensor '{name}' is missing"
                             + (" (the answer tensors come all or none)" if group == "answer" else ""))
        if group == "answer" and not has_answers:
            raise ShardError(f"{where}: tensor '{name}' without 'proposal' (the answer tensors come all or none)")
        a = tensors[name]
        dtype = DTYPE_NAME.get(a.dtype.newbyteorder("="), str(a.dtype))
        if dtype not in dtypes:
            raise ShardError(f"{where}: tensor '{name}' has dtype {dtype}, expected {' or '.join(dtypes)}")
        if a.ndim != len(shape):
            raise ShardError(f"{where}: tensor '{name}' has rank {a.ndim}, expected {len(shape)}")
        for r, (want, got) in enumerate(zip(shape, a.shape)):
            if isinstance(want, int):
                if got != want:
                    raise ShardError(f"{where}: tensor '{name}' has extent {got} at dimension {r}, expected {want}")
            elif free.setdefault(want, got) != got:
                raise ShardError(f"{where}: tensor '{name}' has {want} = {got} at dimension {r}, "
                                 f"other tensors {free[want]}")
    if free.get("N", 0) == 0:
        raise ShardError(f"{where}: 0 samples")
    _validate_metadata(metadata, free, "bev" in tensors, where)
    return free


def _metadata_json(metadata, key, where):
    try:
        return json.loads(metadata.get(key, ""))
    except ValueError:
        raise ShardError(f"{where}: __metadata__ {key} {metadata.get(key)!r} is not JSON") from None


def _validate_metadata(metadata, free, has_bev, where):
    """docs/sim_shards.md "Metadata": channels a JSON list of strings, C of them with a BEV and
    none without; grid a JSON object whose min, resolution, size are numbers, size = G, and whose
    "bev" object is there with a BEV only."""
    channels = _metadata_json(metadata, "channels", where)
    if not isinstance(channels, list) or not all(isinstance(c, str) for c in channels):
        raise ShardError(f"{where}: __metadata__ channels {metadata['channels']!r} is not a JSON list of names")
    if len(channels) != (free["C"] if has_bev else 0):
        raise ShardError(f"{where}: __metadata__ channels lists {len(channels)} names, the bev tensor has "
                         f"{free['C'] if has_bev else 0} channels")
    grid = _metadata_json(metadata, "grid", where)
    if not isinstance(grid, dict):
        raise ShardError(f"{where}: __metadata__ grid {metadata['grid']!r} is not a JSON object")
    for key in ("min", "resolution", "size"):
        v = grid.get(key)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ShardError(f"{where}: __metadata__ grid has {key} {v!r}, expected a number")
    if grid["size"] != free["G"] or not grid["resolution"] > 0:
        raise ShardError(f"{where}: __metadata__ grid size {grid['size']}, resolution {grid['resolution']}: "
                         f"the occupancy tensor has G = {free['G']} (and the resolution must be > 0)")
    if ("bev" in grid) != has_bev:
        raise ShardError(f"{where}: __metadata__ grid {'has' if 'bev' in grid else 'lacks'} a \"bev\" object, "
                         f"the shard {'has' if has_bev else 'has no'} bev tensor")


def load_shard(path):
    tensors, metadata = vdt_io.load_file(path)
    validate(tensors, metadata, os.path.basename(path))
    return tensors, metadata


def load_dataset(directory):
    with open(os.path.join(directory, "dataset.json"), encoding="utf-8") as f:
        dataset = json.load(f)
    shards = []
    for entry in dataset["shards"]:
        tensors, metadata = load_shard(os.path.join(directory, entry["file"]))
        shards.append((entry["file"], tensors, metadata))
    return dataset, shards


def concatenate(shards):
    """{name: array} over every shard's samples; answer_text padded with zeros to the longest."""
    names = [n for n in LAYOUT if all(n in t for _, t, _ in shards)]
    out = {}
    for n in names:
        parts = [t[n] for _, t, _ in shards]
        if n == "answer_text":
            width = max(p.shape[1] for p in parts)
            parts = [np.pad(p, ((0, 0), (0, width - p.shape[1]))) for p in parts]
        out[n] = np.concatenate(parts)
    return out


def iterate(directory, batch_size):
    """Batches of batch_size samples ({name: array}, as concatenate gives) in dataset.json's order,
    across shard boundaries, the last one smaller; one shard in memory at a time, each checked."""
    if not isinstance(batch_size, int) or batch_size < 1:
        raise ShardError(f"iterate: batch_size {batch_size!r}, expected an integer >= 1")
    with open(os.path.join(directory, "dataset.json"), encoding="utf-8") as f:
        entries = json.load(f)["shards"]
    pending, count = [], 0
    for entry in entries:
        tensors, metadata = load_shard(os.path.join(directory, entry["file"]))
        n, start = tensors["seed"].shape[0], 0
        while start < n:
            take = min(n - start, batch_size - count)
            pending.append((entry["file"], {k: v[start:start + take] for k, v in tensors.items()}, metadata))
            start, count = start + take, count + take
            if count == batch_size:
                yield concatenate(pending)
                pending, count = [], 0
    if pending:
        yield concatenate(pending)


def answer_text(tensors, i):
    return bytes(tensors["answer_text"][i, :tensors["answer_len"][i]]).decode("utf-8", errors="replace")


def _num(v):
    return float(v)


def answer(tensors, i):
    """Sample i's parsed answer as json.loads makes of its canonical text (docs/vlm_format.md),
    without the advice's reason (not stored), or None when the answer is broken."""
    if not tensors["answer_ok"][i]:
        return None
    dets = []
    for k in range(int(tensors["det_count"][i])):
        d = {"class": CLASSES[int(tensors["det_class"][i, k])],
             "x": _num(tensors["det_xy"][i, k, 0]), "y": _num(tensors["det_xy"][i, k, 1])}
        if not math.isnan(tensors["det_distance"][i, k]):
            d["distance"] = _num(tensors["det_distance"][i, k])
        if not math.isnan(tensors["det_heading"][i, k]):
            d["heading"] = _num(tensors["det_heading"][i, k])
        size = [_num(v) for v in tensors["det_size"][i, k] if not math.isnan(v)]
        if size:
            d["size"] = size
        dets.append(d)
    return {"detections": dets,
            "advice": {"speed": SPEEDS[int(tensors["advice_speed"][i])],
                       "direction": DIRECTIONS[int(tensors["advice_direction"][i])]},
            "path": [[_num(x), _num(y)] for x, y in tensors["proposal"][i]]}


def _f32(v):
    return float(np.float32(v))


def _same_answer(from_text, from_tensors):
    """The text's JSON answer (numbers rounded to float32, reason dropped) vs answer()."""
    want = {"detections": [], "advice": {"speed": from_text["advice"]["speed"],
                                         "direction": from_text["advice"]["direction"]},
            "path": [[_f32(x), _f32(y)] for x, y in from_text["path"]]}
    for d in from_text["detections"]:
        e = {k: (_f32(v) if k in ("x", "y", "distance", "heading") else v) for k, v in d.items()}
        if "size" in e:
            e["size"] = [_f32(v) for v in e["size"]]
        want["detections"].append(e)
    return want == from_tensors


def check_answers(tensors, where):
    """Unbroken: finite proposal, valid enums, the text says what the tensors say. Broken: NaN, -1."""
    n_broken = 0
    for i in range(tensors["answer_ok"].shape[0]):
        at = f"{where} sample {i} (seed {int(tensors['seed'][i])})"
        if tensors["answer_len"][i] > tensors["answer_text"].shape[1] or tensors["answer_len"][i] < 0:
            raise ShardError(f"{at}: answer_len {tensors['answer_len'][i]} outside the text")
        if tensors["answer_ok"][i] not in (0, 1):
            raise ShardError(f"{at}: answer_ok is {tensors['answer_ok'][i]}")
        if not tensors["answer_ok"][i]:
            n_broken += 1
            if not np.isnan(tensors["proposal"][i]).all():
                raise ShardError(f"{at}: a broken answer with a proposal")
            if tensors["det_count"][i] != 0 or tensors["advice_speed"][i] != -1 or tensors["advice_direction"][i] != -1:
                raise ShardError(f"{at}: a broken answer with detections or advice")
            continue
        if not np.isfinite(tensors["proposal"][i]).all():
            raise ShardError(f"{at}: proposal is not finite: {tensors['proposal'][i].tolist()}")
        n = int(tensors["det_count"][i])
        if not 0 <= n <= D or not ((tensors["det_class"][i, :n] >= 0) & (tensors["det_class"][i, :n] < 10)).all() \
                or (tensors["det_class"][i, n:] != -1).any():
            raise ShardError(f"{at}: det_count {n} / det_class {tensors['det_class'][i].tolist()} inconsistent")
        if not 0 <= tensors["advice_speed"][i] < len(SPEEDS) or not 0 <= tensors["advice_direction"][i] < len(DIRECTIONS):
            raise ShardError(f"{at}: advice out of range")
        text = answer_text(tensors, i)
        try:
            from_text = json.loads(text)
        except ValueError:
            continue  # the tagged variant: not JSON, nothing more to compare here
        if not _same_answer(from_text, answer(tensors, i)):
            raise ShardError(f"{at}: the parsed tensors differ from the text:\n{text}\n{answer(tensors, i)}")
    return n_broken


def check(directory):
    dataset, shards = load_dataset(directory)
    if dataset.get("format") != FORMAT:
        raise ShardError(f"dataset.json: format {dataset.get('format')!r}, expected {FORMAT!r}")
    total = sum(t["seed"].shape[0] for _, t, _ in shards)
    if total != dataset["counts"]["samples"] or len(dataset["samples"]) != total:
        raise ShardError(f"dataset.json: {dataset['counts']['samples']} samples and {len(dataset['samples'])} "
                         f"listed, the shards hold {total}")
    all_t = concatenate(shards)
    for i, s in enumerate(dataset["samples"]):
        if s["seed"] != int(all_t["seed"][i]) or s["scenario"] != int(all_t["scenario"][i]):
            raise ShardError(f"dataset.json sample {i}: seed {s['seed']} scenario {s['scenario']}, the shard says "
                             f"{int(all_t['seed'][i])} {int(all_t['scenario'][i])}")
    if not ((all_t["gt_box_class"] <= 2) | (all_t["gt_box_class"] == 255)).all():
        raise ShardError("gt_box_class holds a value that is neither a BoxClass nor 255")
    if not np.isin(all_t["occupancy"], (0, 1)).all():
        raise ShardError("occupancy holds values other than 0 and 1")
    broken = 0
    for name, t, _ in shards:
        if "proposal" in t:
            broken += check_answers(t, name)
    want = dataset["counts"].get("broken_answers")
    if want is not None and want != broken:
        raise ShardError(f"dataset.json: {want} broken answers, the shards hold {broken}")
    return dataset, shards, broken


def summary(directory, out=sys.stdout):
    dataset, shards = load_dataset(directory)
    t = concatenate(shards)
    n = t["seed"].shape[0]
    print(f"{directory}: {n} samples in {len(shards)} shards ({dataset.get('generator')})", file=out)
    for name in LAYOUT:
        if name in t:
            print(f"  {name:17s} {DTYPE_NAME.get(t[name].dtype.newbyteorder('='), t[name].dtype)} {list(t[name].shape)}",
                  file=out)
    values, counts = np.unique(t["scenario"], return_counts=True)
    for v, c in zip(values, counts):
        label = SCENARIOS[v] if 0 <= v < len(SCENARIOS) else "nuScenes" if v == -1 else str(v)
        print(f"  scenario {label:20s} {c:6d} ({100.0 * c / n:.1f}%)", file=out)
    if "answer_ok" in t:
        print(f"  broken answers {int(n - t['answer_ok'].sum())} of {n}", file=out)


def _run_synth(program, out, *args):
    import subprocess
    cmd = [program, "--out", out, "--quiet", *args]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    if r.returncode != 0:
        raise ShardError(f"{' '.join(cmd)} exited {r.returncode}: {r.stderr.strip()}")
    return r.stdout


def _files(directory):
    return sorted(os.listdir(directory))


def check_synth(program, work):
    """vdt_synth's determinism and options (see the usage)."""
    os.makedirs(work, exist_ok=True)
    d = {k: os.path.join(work, k) for k in ("a", "b", "other", "sub", "f32", "junction")}
    base = ["--grid", "coarse", "--shard-size", "4"]
    out_a = _run_synth(program, d["a"], "--seed-begin", "0", "--count", "10", *base)
    _run_synth(program, d["b"], "--seed-begin", "0", "--count", "10", *base)
    _run_synth(program, d["other"], "--seed-begin", "10", "--count", "10", *base)
    _run_synth(program, d["sub"], "--seed-begin", "5", "--count", "3", "--grid", "coarse", "--shard-size", "2")
    _run_synth(program, d["f32"], "--seed-begin", "0", "--count", "4", "--grid", "coarse", "--bev-dtype", "f32")
    _run_synth(program, d["junction"], "--seed-begin", "100", "--count", "6", "--grid", "coarse", "--mix", "junction",
               "--rig", "front")
    for k, v in d.items():
        dataset, _, _ = check(v)
        if dataset["counts"]["simulator_parser_disagreements"] != 0:
            raise ShardError(f"{v}: the parser and the simulator disagree on "
                             f"{dataset['counts']['simulator_parser_disagreements']} answers")
    # 1. The same arguments give the same bytes: every file.
    if _files(d["a"]) != ["dataset.json", "shard_00000.safetensors", "shard_00001.safetensors",
                          "shard_00002.safetensors"]:
        raise ShardError(f"{d['a']}: files {_files(d['a'])}, expected dataset.json and 3 shards (4 + 4 + 2)")
    for f in _files(d["a"]):
        if open(os.path.join(d["a"], f), "rb").read() != open(os.path.join(d["b"], f), "rb").read():
            raise ShardError(f"{f}: two runs with the same arguments wrote different bytes")
    # 2. Other seeds, other bytes (in every tensor that depends on the scene).
    _, sa = load_dataset(d["a"])
    _, so = load_dataset(d["other"])
    for name in ("seed", "bev", "gt_path", "occupancy", "answer_text"):
        if np.array_equal(sa[0][1][name], so[0][1][name]):
            raise ShardError(f"'{name}' of seeds 0-3 and 10-13 are equal")
    # 3. A sample depends on its seed only: seeds 5-7 alone, in shards of 2, equal samples 5-7 of a.
    ta = concatenate(sa)
    _, ss = load_dataset(d["sub"])
    tsub = concatenate(ss)
    for name in LAYOUT:
        x, y = ta[name][5:8], tsub[name]
        if name == "answer_text":
            w = min(x.shape[1], y.shape[1])
            if (x[:, w:] != 0).any() or (y[:, w:] != 0).any():
                raise ShardError("answer_text: padding past the shorter width is not zero")
            x, y = x[:, :w], y[:, :w]
        if not np.array_equal(x, y, equal_nan=x.dtype.kind == "f"):
            raise ShardError(f"'{name}' of seeds 5-7 differs between --seed-begin 0 and --seed-begin 5")
    # 3b. iterate() in batches of 3 over shards of 4, 4, 2: sizes 3, 3, 3, 1, the samples of
    # concatenate() in order (answer_text padded to each batch's longest, zeros past it).
    lo, sizes = 0, []
    for batch in iterate(d["a"], 3):
        n = batch["seed"].shape[0]
        sizes.append(n)
        if set(batch) != set(ta):
            raise ShardError(f"iterate: batch tensors {sorted(batch)}, concatenate gives {sorted(ta)}")
        for name, x in batch.items():
            y = ta[name][lo:lo + n]
            if name == "answer_text":
                if (y[:, x.shape[1]:] != 0).any():
                    raise ShardError("iterate: a batch's answer_text is narrower than its longest text")
                y = y[:, :x.shape[1]]
            if not np.array_equal(x, y, equal_nan=x.dtype.kind == "f"):
                raise ShardError(f"iterate: '{name}' of samples {lo} .. {lo + n - 1} differs from concatenate()")
        lo += n
    if sizes != [3, 3, 3, 1]:
        raise ShardError(f"iterate(batch_size 3) over 10 samples gave batches of {sizes}, expected 3, 3, 3, 1")
    # 4. The F16 grid is the F32 grid rounded to nearest even (numpy's astype), bit for bit.
    _, sf = load_dataset(d["f32"])
    b32, b16 = sf[0][1]["bev"], ta["bev"][:4]
    if b32.dtype != np.float32 or b16.dtype != np.float16:
        raise ShardError(f"bev dtypes {b32.dtype} and {b16.dtype}, expected float32 and float16")
    if not np.array_equal(b32.astype(np.float16).view(np.uint16), b16.view(np.uint16)):
        raise ShardError("the F16 BEV grid is not numpy's float16 of the F32 grid")
    if not (b32 != 0).any():
        raise ShardError("the BEV grid is all zeros")
    # 5. --mix junction picks junction scenarios only; --rig front has the same channels.
    dj, sj = load_dataset(d["junction"])
    names = {SCENARIOS[s] for s in concatenate(sj)["scenario"]}
    if not names <= {"junction_stop", "turn_left", "turn_right"}:
        raise ShardError(f"--mix junction gave scenarios {sorted(names)}")
    if dj["mix"] != "junction" or dj["rig"] != "front":
        raise ShardError(f"dataset.json: mix {dj['mix']!r}, rig {dj['rig']!r}")
    # 6. The answer dicts feed the training encoder's inputs exactly as the texts do.
    import torch
    from vdt_torch.vlm import answer_inputs
    used = 0
    for _, t, _ in sa:
        for i in range(t["seed"].shape[0]):
            a = answer(t, i)
            if a is None:
                continue
            want, got = answer_inputs(json.loads(answer_text(t, i))), answer_inputs(a)
            if not all(torch.equal(x, y) for x, y in zip(want, got)):
                raise ShardError(f"seed {int(t['seed'][i])}: answer_inputs of answer() differs from its text's")
            used += 1
    if used == 0:
        raise ShardError("no unbroken answer to feed vdt_torch.vlm.answer_inputs")
    speed = [line for line in out_a.splitlines() if line.startswith("speed:")]
    return speed[0] if speed else ""


def main(argv):
    ap = argparse.ArgumentParser(prog="sim_shards.py", description=__doc__.split("\n")[0])
    mode = ap.add_mutually_exclusive_group(required=True)
    mode.add_argument("--summary", metavar="DIR")
    mode.add_argument("--check", metavar="DIR")
    mode.add_argument("--check-synth", nargs=2, metavar=("PROGRAM", "WORKDIR"))
    args = ap.parse_args(argv)
    try:
        if args.summary:
            summary(args.summary)
        elif args.check_synth:
            speed = check_synth(*args.check_synth)
            print("vdt_synth: same bytes, seed-only samples, iterate() batches, F16 = float16(F32), "
                  f"mix and rig honoured; {speed}")
        else:
            dataset, shards, broken = check(args.check)
            n = sum(t["seed"].shape[0] for _, t, _ in shards)
            print(f"{args.check}: {n} samples in {len(shards)} shards: layout, dataset.json and answers ok "
                  f"({broken} broken)")
    except (ShardError, OSError, ValueError, KeyError) as e:
        print(f"sim_shards.py: {e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
