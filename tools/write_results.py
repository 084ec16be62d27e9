#!/usr/bin/python3
"""Writes RESULTS.md, models/MODEL_CARD.md, models/sim_planner.json and models/training/loss.svg
from what tools/reproduce_results.sh measured (issue 18). Every number comes from a file of the run;
nothing is typed in by hand, and the prose that compares methods is generated from the numbers.

  write_results.py --work WORKDIR --models DIR --results RESULTS.md --command "..." \\
                   [--seconds S] [--programs TEXT]

Inputs (the layout reproduce_results.sh writes):
  WORKDIR/eval/heldout.{stp3,uniad}.json   vdt_evaluate_planner --json, every method
  WORKDIR/eval/ci.stp3.json                the same on CI's held-out subset, the shipped model alone
  WORKDIR/eval/ci.stp3.first<n>.json       ... on its first n seeds (--limit n: what a Debug build checks)
  WORKDIR/ks_report.txt                    vdt_ks_report's standard output (Table I)
  WORKDIR/data/{train,val,heldout,ci}/dataset.json   vdt_synth's summaries
  WORKDIR/variants/<run>.safetensors       the non-shipped runs (metadata vdt.training, vdt.planner.config)
  DIR/sim_planner.safetensors, DIR/sim_planner_weights.hpp, DIR/training/<run>.log.csv
The training log is a CSV with a header row; the columns used are `step` and every column whose
name holds `loss` (the training loss, and the validation loss when the trainer wrote one).
"""
import argparse
import datetime
import hashlib
import html
import json
import math
import os
import platform
import re
import struct
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import vdt_io  # noqa: E402

HORIZONS = ("1s", "2s", "3s", "avg")
CONVENTIONS = ("stp3", "uniad")
# The runs of reproduce_results.sh, in the order of the tables: (run, Table II switches TSE CAF CAP BFC).
ABLATION_SWITCHES = {
    "default": (1, 1, 1, 1), "default_short": (1, 1, 1, 1),
    "no_tse": (0, 1, 1, 1), "no_caf": (1, 0, 1, 1), "no_cap": (1, 1, 0, 1), "no_bfc": (1, 1, 1, 0),
}
RUN_ORDER = ("default", "default_short", "no_tse", "no_caf", "no_cap", "no_bfc", "gaussian_noise", "ad_mlp")
RUN_TEXT = {
    "default": "the shipped planner (sigma_VLM noise)",
    "default_short": "the shipped recipe at the ablations' schedule",
    "no_tse": "TSE off", "no_caf": "CAF off", "no_cap": "CAP off", "no_bfc": "BFC off",
    "gaussian_noise": "N(0, I) noise in place of sigma_VLM",
    "ad_mlp": "AD-MLP baseline (ego status and past path)",
}


def fail(msg):
    sys.exit(f"write_results.py: {msg}")


def read_json(path):
    try:
        with open(path) as f:
            return json.load(f)
    except (OSError, ValueError) as e:
        fail(f"{path}: {e}")


# ---- the weights files -------------------------------------------------------------------------------

def safetensors_info(path):
    """{bytes, header_bytes, tensors, values, policy_values, metadata, sha256} of a safetensors file."""
    with open(path, "rb") as f:
        buf = f.read()
    tensors, metadata = vdt_io.load_safetensors(buf)
    n = struct.unpack("<Q", buf[:8])[0]
    values = {name: int(math.prod(shape)) for name, (_, shape, _) in tensors.items()}
    meta = dict(metadata or {})
    out = {"file": path, "bytes": len(buf), "header_bytes": 8 + n, "tensors": len(tensors),
           "values": sum(values.values()), "sha256": hashlib.sha256(buf).hexdigest(), "metadata": meta,
           "dtypes": sorted({d for d, _, _ in tensors.values()})}
    for key in ("vdt.training", "vdt.planner.config"):
        if key in meta:
            try:
                out[key] = json.loads(meta[key])
            except ValueError as e:
                fail(f"{path}: metadata {key} is not JSON: {e}")
    if "options.sigma_start" in tensors:
        out["sigma_start"] = float(vdt_io.as_array(tensors["options.sigma_start"]).reshape(-1)[0])
    return out


def run_files(work, models):
    files = {"default": os.path.join(models, "sim_planner.safetensors")}
    for run in RUN_ORDER[1:]:
        p = os.path.join(work, "variants", run + ".safetensors")
        if os.path.exists(p):
            files[run] = p
    for run in ("no_tse", "no_caf", "no_cap", "no_bfc", "gaussian_noise", "ad_mlp"):
        if run not in files:
            fail(f"{os.path.join(work, 'variants', run + '.safetensors')} is missing: every variant is trained")
    return files


# ---- the training logs ----------------------------------------------------------------------------------

def read_log(path):
    """{column: [floats]} of a CSV log with a header row; blank and '#' lines ignored."""
    try:
        with open(path) as f:
            lines = [ln.strip() for ln in f if ln.strip() and not ln.startswith("#")]
    except OSError as e:
        fail(f"training log {path}: {e}")
    if len(lines) < 2:
        fail(f"training log {path}: no rows")
    head = [h.strip() for h in lines[0].split(",")]
    cols = {h: [] for h in head}
    for k, ln in enumerate(lines[1:], 2):
        cells = ln.split(",")
        if len(cells) != len(head):
            fail(f"training log {path}: line {k} has {len(cells)} cells, the header {len(head)}")
        for h, c in zip(head, cells):
            try:
                cols[h].append(float(c) if c.strip() != "" else math.nan)
            except ValueError:
                cols[h].append(math.nan)
    if "step" not in cols:
        fail(f"training log {path}: no 'step' column (columns: {', '.join(head)})")
    if not [h for h in head if "loss" in h]:
        fail(f"training log {path}: no loss column (columns: {', '.join(head)})")
    return cols


def loss_columns(cols):
    return [h for h in cols if "loss" in h]


def last_finite(xs):
    for v in reversed(xs):
        if math.isfinite(v):
            return v
    return math.nan


# ---- the loss plot (plain SVG; no matplotlib on this machine) -------------------------------------------

PALETTE = ["#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#8c564b", "#e377c2", "#ff7f0e", "#17becf", "#7f7f7f"]


def loss_svg(logs):
    """One polyline per run and loss column, step on x (linear), loss on y (log10)."""
    W, H, L, R, T, B = 860, 520, 70, 250, 40, 50
    series = []
    for run, cols in logs.items():
        for h in loss_columns(cols):
            pts = [(s, v) for s, v in zip(cols["step"], cols[h]) if math.isfinite(s) and math.isfinite(v) and v > 0]
            if pts:
                series.append((run, h, pts))
    if not series:
        fail("no finite positive loss in any training log")
    xmax = max(p[0] for _, _, pts in series for p in pts) or 1.0
    ys = [math.log10(p[1]) for _, _, pts in series for p in pts]
    ylo, yhi = math.floor(min(ys)), math.ceil(max(ys))
    if yhi == ylo:
        yhi = ylo + 1

    def X(s):
        return L + (W - L - R) * s / xmax

    def Y(v):
        return T + (H - T - B) * (yhi - math.log10(v)) / (yhi - ylo)

    o = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{W}" height="{H}" viewBox="0 0 {W} {H}" '
         'font-family="sans-serif" font-size="12">',
         f'<rect width="{W}" height="{H}" fill="white"/>',
         f'<text x="{L}" y="22" font-size="15">Eq. 2 loss (MSE + cumulative-sum MSE) per run: training (solid, '
         'mean of each logged window), validation (dashed)</text>']
    for e in range(ylo, yhi + 1):
        for m in (1, 2, 5):
            v = m * 10.0 ** e
            if math.log10(v) > yhi:
                break
            y = Y(v)
            o.append(f'<line x1="{L}" y1="{y:.1f}" x2="{W - R}" y2="{y:.1f}" stroke="{"#ccc" if m == 1 else "#eee"}"/>')
            o.append(f'<text x="{L - 8}" y="{y + 4:.1f}" text-anchor="end">{v:g}</text>')
    for k in range(6):
        s = xmax * k / 5
        x = X(s)
        o.append(f'<line x1="{x:.1f}" y1="{T}" x2="{x:.1f}" y2="{H - B}" stroke="#eee"/>')
        o.append(f'<text x="{x:.1f}" y="{H - B + 18}" text-anchor="middle">{s:.0f}</text>')
    o.append(f'<rect x="{L}" y="{T}" width="{W - L - R}" height="{H - T - B}" fill="none" stroke="black"/>')
    o.append(f'<text x="{(L + W - R) / 2:.0f}" y="{H - 12}" text-anchor="middle">training step</text>')
    o.append(f'<text x="18" y="{(T + H - B) / 2:.0f}" text-anchor="middle" '
             f'transform="rotate(-90 18 {(T + H - B) / 2:.0f})">loss (log scale)</text>')
    runs = list(logs)
    for k, (run, h, pts) in enumerate(series):
        colour = PALETTE[runs.index(run) % len(PALETTE)]
        dash = '' if h in ("loss", "train_loss") else ' stroke-dasharray="5 3"'
        path = " ".join(f"{X(s):.1f},{Y(v):.1f}" for s, v in pts)
        o.append(f'<polyline fill="none" stroke="{colour}" stroke-width="1.3"{dash} points="{path}"/>')
        ly = T + 14 + 18 * k
        o.append(f'<line x1="{W - R + 12}" y1="{ly - 4}" x2="{W - R + 38}" y2="{ly - 4}" stroke="{colour}" '
                 f'stroke-width="2"{dash}/>')
        o.append(f'<text x="{W - R + 44}" y="{ly}">{html.escape(run)} {html.escape(h)}</text>')
    o.append("</svg>")
    return "\n".join(o) + "\n"


# ---- Table I (vdt_ks_report's text) ---------------------------------------------------------------------

ROW = re.compile(r"^\s*(\d+) \|\s+(\d+)\s+(\d+)\s+(\d+)\s+([\d.]+)% \|\s+(\d+)\s+(\d+)\s+(\d+)\s+([\d.]+)%\s*$")


def read_ks_report(path):
    try:
        text = open(path).read()
    except OSError as e:
        fail(f"{path}: {e}")
    rows, notes, head = [], [], None
    for ln in text.splitlines():
        m = ROW.match(ln)
        if m:
            g = [int(v) if "." not in v else float(v) for v in m.groups()]
            rows.append({"paths": g[0], "paper": {"x": g[1], "y": g[2], "both": g[3], "pct": g[4]},
                         "lilliefors": {"x": g[5], "y": g[6], "both": g[7], "pct": g[8]}})
        elif ln.startswith("Normality"):
            head = ln.strip()
        elif ln.startswith(("untestable", "noise model", "sigma_VLM")):
            notes.append(ln.strip())
    if not rows:
        fail(f"{path}: no Table I row (is it vdt_ks_report's output?)")
    return {"title": head, "rows": rows, "notes": notes}


# ---- evaluation JSON --------------------------------------------------------------------------------------

def read_eval(path):
    d = read_json(path)
    if d.get("program") != "vdt_evaluate_planner" or not isinstance(d.get("methods"), list):
        fail(f"{path}: not vdt_evaluate_planner --json output")
    for m in d["methods"]:
        for key in ("name", "kind", "samples_counted", "l2_m", "collision_pct", "l2_avg_stderr_m"):
            if key not in m:
                fail(f"{path}: method {m.get('name')!r} lacks {key!r}")
        for key in ("l2_m", "collision_pct"):
            for h in HORIZONS:
                if not isinstance(m[key].get(h), (int, float)):
                    fail(f"{path}: method {m['name']!r} {key}.{h} is not a number")
    return d


def label_runs(evaluation, files):
    """Each planner method's run name (by its file), 'planner_k', 'vlm', 'constant_velocity'."""
    by_path = {os.path.realpath(p): run for run, p in files.items()}
    for m in evaluation["methods"]:
        if m["kind"] in ("planner", "ad_mlp"):
            f = m.get("file")
            run = by_path.get(os.path.realpath(f)) if f else None
            if run is None:
                fail(f"{evaluation['data']}: method {m['name']!r} ({f}) is none of the trained runs")
            m["run"] = run
        else:
            m["run"] = m["kind"]
    return evaluation


def method(evaluation, run):
    for m in evaluation["methods"]:
        if m["run"] == run:
            return m
    return None


def fmt(v, digits):
    return "n/a" if v is None or not math.isfinite(v) else f"{v:.{digits}f}"


def metric_cells(m):
    return [fmt(m["l2_m"][h], 3) for h in HORIZONS] + [fmt(m["collision_pct"][h], 2) for h in HORIZONS]


def display_name(m, runs):
    extra = ""
    if m["run"] in runs and "vdt.training" in runs[m["run"]]:
        extra = f" ({runs[m['run']]['vdt.training'].get('steps', '?')} steps)"
    return m["name"] + extra


TABLE_HEAD = ("| Method | L2 (m) 1s | 2s | 3s | Avg | Col. (%) 1s | 2s | 3s | Avg | exact col. Avg (%) | ± L2 Avg (m) "
              "| ms/scene |\n|:--|--:|--:|--:|--:|--:|--:|--:|--:|--:|--:|--:|")


def table_row(m, runs):
    exact = m.get("collision_exact_pct", {}).get("avg")
    return ("| " + " | ".join([display_name(m, runs)] + metric_cells(m) +
                              [fmt(exact, 2), fmt(m["l2_avg_stderr_m"], 3), fmt(m.get("ms_per_scene"), 2)]) + " |")


def table_iii(ev, runs):
    order = ["default", "planner_k", "default_short", "gaussian_noise", "ad_mlp", "vlm", "constant_velocity"]
    rows = [m for r in order for m in ev["methods"] if m["run"] == r]
    return "\n".join([TABLE_HEAD] + [table_row(m, runs) for m in rows])


def tick(on):
    return "✓" if on else "✗"


def steps_text(t):
    """The run's steps, with its batch when it is not the schedule's 256 (no_bfc's smaller run)."""
    steps, batch = t.get("steps", "?"), t.get("batch")
    return f"{steps} (batch {batch})" if batch not in (None, 256) else str(steps)


def table_ii(evs, runs):
    head = ("| TSE | CAF | CAP | BFC | run | steps | stp3 Avg L2 (m) | stp3 Avg Col. (%) | uniad Avg L2 (m) "
            "| uniad Avg Col. (%) |\n|:-:|:-:|:-:|:-:|:--|--:|--:|--:|--:|--:|")
    out = [head]
    for run in ("default", "default_short", "no_tse", "no_caf", "no_cap", "no_bfc"):
        ms = [method(evs[c], run) for c in CONVENTIONS]
        if ms[0] is None:
            continue
        sw = ABLATION_SWITCHES[run]
        cells = [tick(s) for s in sw] + [f"{ms[0]['name']}", steps_text(runs[run]["vdt.training"])]
        for m in ms:
            cells += [fmt(m["l2_m"]["avg"], 3), fmt(m["collision_pct"]["avg"], 2)]
        out.append("| " + " | ".join(cells) + " |")
    return "\n".join(out)


def table_i(ks):
    out = ["| Paths | KS fitted: x | y | both | both (%) | Lilliefors: x | y | both | both (%) |",
           "|--:|--:|--:|--:|--:|--:|--:|--:|--:|"]
    for r in ks["rows"]:
        p, q = r["paper"], r["lilliefors"]
        out.append(f"| {r['paths']} | {p['x']} | {p['y']} | {p['both']} | {p['pct']:.2f} | {q['x']} | {q['y']} "
                   f"| {q['both']} | {q['pct']:.2f} |")
    return "\n".join(out)


def sigma_table(path):
    """The fitted residual's mean and standard deviation per step (sigma_VLM's diagonal), metres."""
    t, meta = vdt_io.load_file(path)
    mean, cov = t["residual_mean"], t["residual_cov"]
    n = mean.shape[0] // 2
    out = [f"sigma_VLM (`{os.path.basename(path)}`, fitted on {(meta or {}).get('paths', '?')} paths): the residual's "
           "mean and standard deviation per step (m)", "",
           "| Step | t (s) | mean x | std x | mean y | std y |", "|--:|--:|--:|--:|--:|--:|"]
    for j in range(n):
        out.append(f"| {j + 1} | {0.5 * (j + 1):.1f} | {mean[2 * j]:.3f} | {math.sqrt(cov[2 * j, 2 * j]):.3f} "
                   f"| {mean[2 * j + 1]:.3f} | {math.sqrt(cov[2 * j + 1, 2 * j + 1]):.3f} |")
    return "\n".join(out)


def k_table(evs, runs):
    out = ["| Convention | Plan | Avg L2 (m) | ± (m) | Avg Col. (%) | exact col. Avg (%) | ms/scene |",
           "|:--|:--|--:|--:|--:|--:|--:|"]
    for c in CONVENTIONS:
        for run in ("default", "planner_k"):
            m = method(evs[c], run)
            if m is None:
                continue
            out.append(f"| {c} | {m['name']} | {fmt(m['l2_m']['avg'], 3)} | {fmt(m['l2_avg_stderr_m'], 3)} "
                       f"| {fmt(m['collision_pct']['avg'], 2)} | {fmt(m.get('collision_exact_pct', {}).get('avg'), 2)} "
                       f"| {fmt(m.get('ms_per_scene'), 2)} |")
    return "\n".join(out)


# ---- the comparisons, from the numbers ------------------------------------------------------------------

def l2_margin(a, b):
    """The smallest avg-L2 difference of a and b taken as real: twice the unpaired standard error of the
    difference (conservative: both are measured on the same scenes, so the paired error is smaller)."""
    return 2.0 * math.hypot(a["l2_avg_stderr_m"], b["l2_avg_stderr_m"])


def col_margin(a, b):
    """The same for the avg collision rate, treating each rate as a binomial proportion over the counted
    samples (approximate: a sample's steps are correlated)."""
    def se(m):
        p = m["collision_pct"]["avg"] / 100.0
        return math.sqrt(max(p * (1 - p), 0.0) / max(m["samples_counted"], 1)) * 100.0
    return 2.0 * math.hypot(se(a), se(b))


def compare(a, b):
    """A clause on a vs b: avg L2 and avg collision, with whether each difference is beyond the noise."""
    parts = []
    for key, unit, digits, margin in (("l2_m", "m", 3, l2_margin(a, b)), ("collision_pct", "%", 2, col_margin(a, b))):
        va, vb = a[key]["avg"], b[key]["avg"]
        d = va - vb
        what = "avg L2" if key == "l2_m" else "avg collision"
        if d == 0:
            parts.append(f"{what} {fmt(va, digits)} {unit} for both")
            continue
        word = "lower" if d < 0 else "higher"
        sig = "beyond" if abs(d) > margin else "within"
        parts.append(f"{what} {fmt(va, digits)} vs {fmt(vb, digits)} {unit} ({word} by {fmt(abs(d), digits)}, {sig} "
                     f"the noise of ±{fmt(margin, digits)})")
    return "; ".join(parts)


def beats(a, b):
    """For avg L2 and avg collision: 'lower', 'higher' or 'within the noise' (a vs b)."""
    out = []
    for key, margin in (("l2_m", l2_margin(a, b)), ("collision_pct", col_margin(a, b))):
        d = a[key]["avg"] - b[key]["avg"]
        out.append("lower" if d < -margin else "higher" if d > margin else "within the noise")
    return out


def where_it_loses(evs, runs):
    """The comparisons, generated from the numbers: the issue's aim, every column another method wins,
    the paper's central claim, the K-sample plan, and the ablations that do not hurt."""
    aim, columns, claim, ksample, ablation = [], [], [], [], []
    for c in CONVENTIONS:
        ev = evs[c]
        p = method(ev, "default")
        for base in ("vlm", "constant_velocity", "ad_mlp"):
            b = method(ev, base)
            if b is None:
                continue
            l2, col = beats(p, b)
            verdict = "clearly beats" if (l2, col) == ("lower", "lower") else "does not clearly beat"
            aim.append(f"- {c}: {p['name']} {verdict} {b['name']}: {compare(p, b)}.")
        for m in ev["methods"]:
            if m is p:
                continue
            cols = [f"L2 {h} ({fmt(m['l2_m'][h], 3)} < {fmt(p['l2_m'][h], 3)})" for h in HORIZONS
                    if m["l2_m"][h] < p["l2_m"][h]]
            cols += [f"collision {h} ({fmt(m['collision_pct'][h], 2)} < {fmt(p['collision_pct'][h], 2)})"
                     for h in HORIZONS if m["collision_pct"][h] < p["collision_pct"][h]]
            if cols:
                columns.append(f"- {c}: **{m['name']}** on " + ", ".join(cols) + ".")
        short, g = method(ev, "default_short"), method(ev, "gaussian_noise")
        ref = short if short is not None else p
        l2, col = beats(ref, g)
        claim.append(f"- {c}: {ref['name']} (sigma_VLM) vs {g['name']}, the same schedule: {compare(ref, g)}"
                     f" — {'supports' if (l2, col) == ('lower', 'lower') else 'does not clearly support'} the claim.")
        k = method(ev, "planner_k")
        if k is not None:
            ksample.append(f"- {c}: {k['name']} vs the single sample: {compare(k, p)}; "
                           f"{fmt(k.get('ms_per_scene'), 2)} vs {fmt(p.get('ms_per_scene'), 2)} ms per scene.")
        for run in ("no_tse", "no_caf", "no_cap", "no_bfc"):
            a = method(ev, run)
            if a is None:
                continue
            better = [w for w, key in (("avg L2", "l2_m"), ("avg collision", "collision_pct"))
                      if a[key]["avg"] <= ref[key]["avg"]]
            if better:
                ablation.append(f"- {c}: switching {a['name'][3:] if a['name'].startswith('no ') else a['name']} "
                                f"off does not hurt {' or '.join(better)}: {a['name']} vs {ref['name']}: {compare(a, ref)}.")
    out = ["**The aim: the planner against the VLM proposal, constant velocity and AD-MLP** (\"clearly\": both "
           "averages lower, each beyond the noise, i.e. more than twice the standard error of the difference):", ""]
    out += aim
    out += ["", "**Columns where another method is better than the shipped planner** (any margin):", ""]
    out += columns or ["- none: no method beats the shipped planner on any column."]
    out += ["", "**The paper's central claim: sigma_VLM noise against N(0, I)**:", ""] + claim
    if ksample:
        out += ["", "**The K-sample plan against the single sample**:", ""] + ksample
    out += ["", "**Ablations that do not hurt** (a switch whose removal leaves an average equal or better):", ""]
    out += ablation or ["- none: every switch off makes both averages worse under both conventions."]
    return "\n".join(out)


# ---- the files ----------------------------------------------------------------------------------------------

def machine():
    model = "unknown"
    try:
        for ln in open("/proc/cpuinfo"):
            if ln.startswith("model name"):
                model = ln.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"nproc": os.cpu_count(), "cpu": model, "system": f"{platform.system()} {platform.release()}",
            "python": platform.python_version()}


def dataset(work, name):
    p = os.path.join(work, "data", name, "dataset.json")
    if not os.path.exists(p):
        return None
    d = read_json(p)
    return {"seeds": d.get("seeds"), "mix": d.get("mix"), "grid": d.get("grid_name"), "samples": d["counts"]["samples"],
            "broken_answers": d["counts"].get("broken_answers"), "scenarios": d["counts"].get("scenarios"),
            "generator": f"{d.get('generator')} (generator_version {d.get('generator_version')})",
            "rig": d.get("rig"), "bev_dtype": d.get("bev_dtype")}


def finite_or_null(v):
    """The value with every NaN or infinity as None: strict JSON for any reader."""
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, dict):
        return {k: finite_or_null(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [finite_or_null(x) for x in v]
    return v


def rel(path, root):
    p = os.path.relpath(os.path.realpath(path), os.path.realpath(root))
    return path if p.startswith("..") else p


def seeds_text(d):
    s = d["seeds"]
    return f"{s[0]:,} .. {s[1] - 1:,}" if s else "?"


def main(argv):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--work", required=True)
    ap.add_argument("--models", required=True)
    ap.add_argument("--results", required=True)
    ap.add_argument("--command", required=True)
    ap.add_argument("--seconds", type=float, default=None, help="the whole run's wall time")
    ap.add_argument("--programs", default="a Release build", help="how the C++ programs were built")
    a = ap.parse_args(argv)
    repo = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    work, models = a.work, a.models

    files = run_files(work, models)
    runs = {r: safetensors_info(p) for r, p in files.items()}
    for r, info in runs.items():
        if "vdt.training" not in info:
            fail(f"{files[r]}: no metadata vdt.training")
    logs = {r: read_log(os.path.join(models, "training", r + ".log.csv")) for r in files}
    evs = {c: label_runs(read_eval(os.path.join(work, "eval", f"heldout.{c}.json")), files) for c in CONVENTIONS}
    ci = label_runs(read_eval(os.path.join(work, "eval", "ci.stp3.json")), files)
    ks = read_ks_report(os.path.join(work, "ks_report.txt"))
    for c in CONVENTIONS:
        for run in ("default", "gaussian_noise", "vlm", "constant_velocity"):
            if method(evs[c], run) is None:
                fail(f"heldout.{c}.json has no {run} method")
    ci_planner = method(ci, "default")
    if ci_planner is None:
        fail("ci.stp3.json has no method for the shipped model")
    # The first n of CI's seeds (ci.stp3.first<n>.json): what a Debug build evaluates.
    ci_subsets = {}
    for name in sorted(os.listdir(os.path.join(work, "eval"))):
        m = re.fullmatch(r"ci\.stp3\.first(\d+)\.json", name)
        if m:
            sub = method(label_runs(read_eval(os.path.join(work, "eval", name)), files), "default")
            if sub is None or sub["samples_counted"] > int(m.group(1)):
                fail(f"{name}: no shipped-model method on at most {m.group(1)} samples")
            ci_subsets[m.group(1)] = sub
    if not ci_subsets:
        fail(f"{work}/eval/ci.stp3.first<n>.json missing: the Debug build's reference numbers")

    shipped = runs["default"]
    header = os.path.join(models, "sim_planner_weights.hpp")
    header_bytes = os.path.getsize(header) if os.path.exists(header) else None
    train, heldout = dataset(work, "train"), dataset(work, "heldout")
    if train is None or heldout is None:
        fail(f"{work}/data/{{train,heldout}}/dataset.json missing")
    val, ci_data = dataset(work, "val"), dataset(work, "ci")
    if ci_data is None:
        fail(f"{work}/data/ci/dataset.json missing")
    ci_begin, ci_count = ci_data["seeds"][0], ci_data["seeds"][1] - ci_data["seeds"][0]
    with open(files["default"], "rb") as f:
        tensors, _ = vdt_io.load_safetensors(f.read())
    policy_values = sum(int(math.prod(s)) for n, (_, s, _) in tensors.items() if n.startswith("policy."))
    now = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    mach = machine()
    training = {r: dict(runs[r]["vdt.training"], log=rel(os.path.join(models, "training", r + ".log.csv"), repo),
                        final_losses={h: last_finite(logs[r][h]) for h in loss_columns(logs[r])})
                for r in files}

    # ---- models/sim_planner.json: the summary the card quotes and CI compares -----------------------------
    def metrics(m):
        keep = ("name", "kind", "samples_counted", "gt_collision_steps_masked", "l2_m", "collision_pct",
                "collision_exact_pct", "l2_avg_stderr_m")
        return {k: m[k] for k in keep if k in m}

    summary = {
        "model": "sim_planner",
        "file": rel(files["default"], repo),
        "bytes": shipped["bytes"], "safetensors_header_bytes": shipped["header_bytes"],
        "embedded_header": rel(header, repo), "embedded_header_bytes": header_bytes,
        "sha256": shipped["sha256"], "tensors": shipped["tensors"], "parameters": policy_values,
        "sigma_start": shipped.get("sigma_start"),
        "config": shipped.get("vdt.planner.config"), "training": training["default"],
        "data": {"train": train, "validation": val, "heldout": heldout},
        "heldout": {c: metrics(method(evs[c], "default")) for c in CONVENTIONS},
        "heldout_k_sample": {c: metrics(method(evs[c], "planner_k")) for c in CONVENTIONS
                             if method(evs[c], "planner_k") is not None},
        "ci": {"program": "vdt_evaluate_planner --json --convention stp3 --weights " + rel(files["default"], repo),
               "data": f"vdt_synth --grid coarse --seed-begin {ci_begin} --count {ci_count}",
               "seed_begin": ci_begin, "count": ci_count, "convention": ci["convention"],
               "samples": ci["samples"], "metrics": metrics(ci_planner),
               "first": {n: metrics(m) for n, m in ci_subsets.items()}},
        "variants": {r: dict(training[r], file=rel(files[r], repo), bytes=runs[r]["bytes"]) for r in files if r != "default"},
        "command": a.command, "date": now, "machine": mach,
    }
    os.makedirs(os.path.join(models, "training"), exist_ok=True)
    with open(os.path.join(models, "sim_planner.json"), "w") as f:
        json.dump(finite_or_null(summary), f, indent=1, sort_keys=False, allow_nan=False)
        f.write("\n")
    with open(os.path.join(models, "training", "loss.svg"), "w") as f:
        f.write(loss_svg({r: logs[r] for r in RUN_ORDER if r in logs}))

    # ---- RESULTS.md ----------------------------------------------------------------------------------------
    p_st = method(evs["stp3"], "default")
    n_held = p_st["samples_counted"]
    svg_rel = os.path.relpath(os.path.join(models, "training", "loss.svg"), os.path.dirname(os.path.abspath(a.results)))
    card_rel = os.path.relpath(os.path.join(models, "MODEL_CARD.md"), os.path.dirname(os.path.abspath(a.results)))
    cost_rows = ["| Run | what | variant | noise | steps | minutes | final loss |", "|:--|:--|:--|:--|--:|--:|--:|"]
    total_train = 0.0
    for r in RUN_ORDER:
        if r not in training:
            continue
        t = training[r]
        secs = float(t.get("train_seconds", math.nan))
        total_train += secs if math.isfinite(secs) else 0.0
        loss = t["final_losses"].get("loss", next(iter(t["final_losses"].values())))
        cost_rows.append(f"| {r} | {RUN_TEXT[r]} | {t.get('variant', '?')} | {t.get('noise') or '-'} | {steps_text(t)} "
                         f"| {fmt(secs / 60.0, 1)} | {fmt(loss, 4)} |")
    conv_text = "\n\n".join(f"Convention **{c}**, as vdt_evaluate_planner prints it:\n\n```text\n"
                            f"{evs[c].get('convention_text', '').strip()}\n```" for c in CONVENTIONS)
    se = p_st["l2_avg_stderr_m"]
    res = f"""# Results: the planner trained the paper's way on the synthetic benchmark (Tables I–III in miniature)

Written by `tools/write_results.py` from the files of one run of

```sh
{a.command}
```

on {now}, {mach['nproc']} cores ({mach['cpu']}, {mach['system']}){'' if a.seconds is None else f', {a.seconds / 3600:.2f} h in all'}.
Programs: {a.programs}.
Every number below is read from that run's files (vdt_evaluate_planner's JSON, vdt_ks_report's output,
the training logs and the weights' metadata); the comparisons in "Where it loses" are generated from them
by tools/write_results.py, not written by hand.
The shipped model and its training are described in [{card_rel}]({card_rel}); the recipe in
[docs/training.md](docs/training.md).

**Data** (`vdt_synth --grid coarse`, mix `{train['mix']}`): training seeds {seeds_text(train)} ({train['samples']:,} samples,
{train['broken_answers']} broken answers){'' if val is None else f'; validation seeds {seeds_text(val)} ({val["samples"]:,})'};
held-out seeds {seeds_text(heldout)} ({heldout['samples']:,} samples, {heldout['broken_answers']} broken answers: every method
still counts them, falling back to the constant-velocity proposal). Open-loop metrics under both conventions, adapted to the
sim as SIM.md describes (rear-axle waypoints, the sim's ego box); "Col." is each reference's raster box check
(obj_box_col), "exact col." the oriented-box check; "±" is the standard error of the avg L2 over scenes.

{conv_text}

## Noise: what a difference must exceed

The held-out standard error of the shipped planner's avg L2 is **{fmt(se, 3)} m** (stp3, {n_held} scenes). Two
methods' avg L2 differ meaningfully only when the difference exceeds about twice the standard error of the
difference, 2·sqrt(se_a² + se_b²) ≈ **{fmt(2 * math.sqrt(2) * se, 3)} m** for two methods of this spread (conservative:
every method sees the same scenes, so the paired error is smaller). For the collision rates the comparisons below use the
binomial standard error of each rate over the {n_held} scenes. Training is seeded (the seed is in each file's
`vdt.training`) and deterministic on one machine at a fixed thread count (CI's training.smoke checks that a resumed
run equals an uninterrupted one bit for bit); another machine or torch build rounds differently, so a re-run elsewhere
is expected to agree within the noise above, not bit for bit (not measured here).

## Table III in miniature: the planner against the baselines

Rows: the shipped planner; its K = {ks_k(evs)}-sample plan choosing the least BEV occupancy cost; the same recipe at the
ablations' schedule (when it differs from the shipped one); the planner trained with N(0, I) forward noise instead of
sigma_VLM (the paper's central claim, at the ablations' schedule); AD-MLP (ego status and past path, trained the same
way); the VLM proposal alone; constant velocity.

### stp3

{table_iii(evs['stp3'], runs)}

### uniad

{table_iii(evs['uniad'], runs)}

## Table II in miniature: the ablation

Each switch off in turn, retrained with the same recipe at the ablations' schedule; compare the rows with the ✓✓✓✓ row of
the same number of steps.

{table_ii(evs, runs)}

## The K-sample planner

{k_table(evs, runs)}

## Table I: normality of the simulated VLM residuals (the training set)

{ks['title'] or ''}. The residual proposal − ground truth of every training path with an answer, per coordinate over its
waypoints: the paper's test (KS against a normal fitted to the same values, ddof 0) and Lilliefors (ddof 1); a path passes
when x and y both do. Rows are growing prefixes of the training seeds, as the paper's Table I.

{table_i(ks)}

{chr(10).join('- ' + n for n in ks['notes'])}

{sigma_table(os.path.join(models, "sim_planner.sigma_vlm.safetensors"))}

## Where it loses, and where it wins

{where_it_loses(evs, runs)}

## Training cost

{chr(10).join(cost_rows)}

{fmt(total_train / 60.0, 1)} minutes of training in all (train_seconds of each file's `vdt.training`). The loss curves:
[{svg_rel}]({svg_rel}).

![loss curves]({svg_rel})
"""
    with open(a.results, "w") as f:
        f.write(res)

    # ---- models/MODEL_CARD.md ------------------------------------------------------------------------------
    cfg = shipped.get("vdt.planner.config") or {}
    tr = training["default"]
    cfg_rows = "\n".join(f"| `{k}` | {json.dumps(v)} |" for k, v in sorted(cfg.items()))
    tr_rows = "\n".join(f"| `{k}` | {json.dumps(v)} |" for k, v in sorted(tr.items()) if k not in ("final_losses",))
    held = []
    for c in CONVENTIONS:
        held += [f"\n{c}:\n", TABLE_HEAD]
        held += [table_row(method(evs[c], r), runs) for r in ("default", "planner_k", "vlm", "constant_velocity")
                 if method(evs[c], r) is not None]
    held_rows = "\n".join(held)
    ci_m = ci_planner
    scen = ", ".join(f"{k} {v}" for k, v in (train.get("scenarios") or {}).items())
    card = f"""# Model card: `sim_planner`

The VDT-Auto planner (diffusion Transformer over the BEV grid and the VLM's structured answer; the paper's §III) trained
on the repository's synthetic driving benchmark with the paper's recipe: the forward-process noise drawn from sigma_VLM
(the fitted distribution of the VLM proposal's residual), the model predicting the clean path, the loss Eq. 2 (MSE plus
the cumulative-sum MSE). Written by `tools/write_results.py` on {now}; the recipe: [docs/training.md](../docs/training.md);
all tables: [RESULTS.md](../RESULTS.md).

## Files

| file | what |
|:--|:--|
| `sim_planner.safetensors` | the weights: `policy.*` (F32, `vdt::planner::Policy<vdt::models::SimPlannerConfig>`'s names), `options.sigma_start` (F64 [1]); metadata `vdt.planner.config`, `vdt.training` |
| `sim_planner_weights.hpp` | the same tensors compiled in (`vdt_embed_weights --namespace vdt::models::sim_planner_weights`) |
| `sim_planner.hpp` | the config (`SimPlannerConfig`) and the ablation variants |
| `sim_planner.sigma_vlm.safetensors`, `sim_planner.residuals.safetensors` | sigma_VLM and the residuals it was fitted on (vdt_ks_report) |
| `sim_planner.json` | this card's numbers as JSON, and CI's reference numbers |
| `training/*.log.csv`, `training/loss.svg` | the training logs of every run and their loss curves |

## Size

{policy_values:,} parameters (values stored under `policy.`, buffers such as the fixed positional table included) in
{shipped['tensors']} tensors ({', '.join(shipped['dtypes'])}); the safetensors file is {shipped['bytes']:,} bytes, of which
{shipped['header_bytes']:,} are its header (length and JSON); the embedded header `sim_planner_weights.hpp` is
{'(missing)' if header_bytes is None else f'{header_bytes:,} bytes'} of C++. sigma_start = {fmt(shipped.get('sigma_start'), 4)}.
SHA-256 of the weights: `{shipped['sha256']}`.

## Training data

Generator: `vdt_synth --grid coarse` ({train['generator']}, rig {train['rig']}, BEV {train['bev_dtype']}, mix
`{train['mix']}`), seeds {seeds_text(train)}: {train['samples']:,} samples ({scen}); {train['broken_answers']} broken
VLM answers kept (the planner falls back to the constant-velocity proposal for them).
{'' if val is None else f'Validation: seeds {seeds_text(val)} ({val["samples"]:,} samples). '}Held-out evaluation: seeds
{seeds_text(heldout)} ({heldout['samples']:,} samples), never seen in training.

## Config

`vdt.planner.config` of the file (the fields of `vdt::planner::DefaultConfig`; `models/sim_planner.hpp`):

| field | value |
|:--|:--|
{cfg_rows}

## Training

The recipe ([docs/training.md](../docs/training.md)): per batch of {tr.get('batch', '?')} scenes, a timestep
t ~ U{{1 .. t_start = {tr.get('t_start', '?')}}}, forward noise drawn from sigma_VLM (`noise` {tr.get('noise', '?')}; the
C++ plan starts the proposal at sigma_start = {fmt(tr.get('sigma_start'), 4)}), the standardised noised path in, the clean
path out, the loss Eq. 2; AdamW at a peak learning rate {tr.get('lr', '?')} after {tr.get('warmup', '?')} warm-up steps,
gradient norm clipped at {tr.get('clip', '?')}; {tr.get('steps', '?')} steps, seed {tr.get('seed', '?')},
{tr.get('threads', '?')} threads, {fmt(float(tr.get('train_seconds', math.nan)) / 60.0, 1)} minutes (torch {tr.get('torch', '?')}).
The log (a row per logged window of steps) is `training/default.log.csv`; the curves of every run are `training/loss.svg`.

`vdt.training` of the file:

| field | value |
|:--|:--|
{tr_rows}

Final logged losses: {', '.join(f'{h} {fmt(v, 4)}' for h, v in tr['final_losses'].items())}.

## Metrics on held-out seeds

On the {heldout['samples']:,} held-out scenes, the shipped planner, its K-sample plan and the two simple baselines
(every method and the ablation: RESULTS.md):
{held_rows}

CI (`ctest -L training`, training.shipped_metrics) re-evaluates the shipped file on the first {ci_count} held-out seeds
(stp3): avg L2 {fmt(ci_m['l2_m']['avg'], 4)} m, avg collision {fmt(ci_m['collision_pct']['avg'], 3)} %,
{ci_m['samples_counted']} samples counted; it fails when the numbers drift beyond rounding.

## Intended use and limits

- A demonstration and test model for this library: the README's demo, the examples, the benchmarks and CI.
- Trained and evaluated on the synthetic world only (simulated cameras, a simulated VLM answer, scripted traffic).
  It has never seen real sensor data or a real VLM's answers; its numbers say nothing about real driving.
- **Not a driving model.** Open-loop metrics only; no closed-loop or safety evaluation was done; do not use it to
  control a vehicle.
- Small (d {cfg.get('hidden', '?')}, {cfg.get('depth', '?')} blocks) and trained for {tr.get('steps', '?')} steps on a 2-core CPU:
  see RESULTS.md, "Where it loses, and where it wins", for the methods that beat it.
"""
    with open(os.path.join(models, "MODEL_CARD.md"), "w") as f:
        f.write(card)
    print(f"wrote {a.results}, {models}/MODEL_CARD.md, {models}/sim_planner.json, {models}/training/loss.svg",
          file=sys.stderr)


def ks_k(evs):
    m = method(evs["stp3"], "planner_k")
    if m is None:
        return "?"
    k = re.search(r"K=(\d+)", m["name"])
    return k.group(1) if k else "?"


if __name__ == "__main__":
    main(sys.argv[1:])
