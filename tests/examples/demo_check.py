#!/usr/bin/python3
"""The quick-start demo's run and its checks (ctest examples.demo; `cmake --workflow --preset demo`
shows its output).

usage: demo_check.py VDT_DEMO WORK_DIR

Runs `vdt_demo --quick --svg WORK_DIR/demo.svg` (the built-in scene) and prints its output, then
checks what it printed against numbers recomputed here from the printed values:
  - the plan table has 6 rows at t = 0.5 .. 3 s; every L2 column equals numpy's hypot of the
    printed plan (or proposal) minus the printed ground truth; the mean over the 6 steps and the
    ST-P3 values (the mean of the steps up to 1, 2, 3 s and their average) equal numpy's means of
    the printed per-step L2;
  - the VLM answer printed is JSON whose path is the printed proposal;
  - the plan is finite and not the proposal itself (the policy ran);
  - every stage has a finite, non-negative time;
  - the BEV grid is the one vdt_synth writes for the scene (the demo compares them: difference 0);
  - the SVG parses as XML and has its layers (the BEV grid's road and vehicle cells, lanes, agents,
    ego, ground truth, proposal, one polyline per denoising step as printed, the plan, scale,
    legend, the x(t) and y(t) charts with every path); the plan's polyline, mapped back to metres with the scale bar and the rear axle's
    dot, is the printed plan.
Then a seed whose simulated answer is broken on purpose (the simulator breaks ~2 %): the demo must
say so and start from constant velocity (x = v t, y = 0) with the printed speed.
"""
import json
import math
import os
import re
import subprocess
import sys
import xml.etree.ElementTree as ET

import numpy as np

SVG = "{http://www.w3.org/2000/svg}"
BROKEN_SEED = "1000012"  # its simulated answer has a word in place of a waypoint (vdt_synth_view shows it)


def run(cmd):
    r = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, timeout=60)
    if r.returncode != 0:
        raise AssertionError(f"{' '.join(cmd)}: exit {r.returncode}: {r.stderr.decode()[:600]}")
    return r.stdout.decode()


def table(out):
    """The plan table's rows: t, plan x, y, gt x, y, proposal x, y, L2 plan, L2 proposal."""
    rows = []
    for line in out.splitlines():
        m = re.match(r"^\s+(\d\.\d)\s+\|" + r"\s+(-?[\d.]+)\s+(-?[\d.]+)\s+\|" * 3 + r"\s+([\d.]+)\s+([\d.]+)\s*$", line)
        if m:
            rows.append([float(v) for v in m.groups()])
    assert len(rows) == 6, f"the plan table has {len(rows)} rows, not 6:\n{out}"
    return np.array(rows)


def number_after(out, pattern):
    m = re.search(pattern, out)
    assert m, f"no line matching {pattern!r} in the output"
    return [float(v) for v in m.groups()]


def check_scores(out, t):
    assert np.allclose(t[:, 0], 0.5 * np.arange(1, 7)), f"the table's times are {t[:, 0]}"
    plan, gt, prop = t[:, 1:3], t[:, 3:5], t[:, 5:7]
    # Printed at 3 decimals: each coordinate is off by <= 0.0005, so a recomputed distance is off
    # by <= sqrt(2) * 0.0005 * 2 (both points) plus the printed L2's own 0.0005: 0.002 covers it.
    for name, path, col in (("plan", plan, 7), ("proposal", prop, 8)):
        l2 = np.hypot(*(path - gt).T)
        assert np.allclose(t[:, col], l2, atol=2e-3), f"{name} L2 {t[:, col]} != numpy's {l2}"
    mean_plan, mean_prop = number_after(out, r"L2 mean over the 6 steps:\s+plan ([\d.]+) m, proposal ([\d.]+) m")
    # A mean of values printed to +-0.0005, itself printed to +-0.0005: 0.001 (+ float slack).
    assert abs(mean_plan - t[:, 7].mean()) <= 1.1e-3, (mean_plan, t[:, 7].mean())
    assert abs(mean_prop - t[:, 8].mean()) <= 1.1e-3, (mean_prop, t[:, 8].mean())
    for name, col in (("plan", 7), ("proposal", 8)):
        vals = number_after(out, r"\n  " + name + r"\s+([\d.]+) / ([\d.]+) / ([\d.]+); avg ([\d.]+) m")
        want = [t[:2, col].mean(), t[:4, col].mean(), t[:, col].mean()]
        want.append(np.mean(want))
        assert np.allclose(vals, want, atol=1.1e-3), f"{name}: ST-P3 L2 {vals} != numpy's {want}"
    assert np.all(np.isfinite(plan)), "the plan is not finite"
    assert np.abs(plan - prop).max() > 1e-3, "the plan is the proposal: the policy did not move it"
    return plan, prop


def check_stages(out):
    for stage in ("ray cast", "lift-splat", "map layers", "VLM text", "parse", "policy", "total"):
        m = re.search(r"\n  " + re.escape(stage) + r"\s+([\d.]+)\s+\[\s*([\d.]+)\]", out)
        assert m, f"no time for the stage {stage!r}"
        assert all(math.isfinite(float(v)) and float(v) >= 0 for v in m.groups()), m.group(0)


def classed(root, tag, cls):
    return [e for e in root.iter(SVG + tag) if e.get("class") == cls]


def points(e):
    return np.array([[float(v) for v in p.split(",")] for p in e.get("points").split()])


def check_svg(path, out, plan):
    root = ET.parse(path).getroot()
    for cls in ("bev-road", "bev-vehicle", "road", "agents", "ego", "gt-future", "proposal", "denoising", "plan",
                "scale", "legend", "chart-x", "chart-y"):
        assert classed(root, "g", cls), f"{path}: no layer (g class) {cls!r}"
    assert classed(root, "rect", "map"), "no map frame"
    assert list(classed(root, "g", "bev-road")[0]), "the BEV road layer is empty"
    steps = int(number_after(out, r"(\d+) denoising predictions")[0])
    assert steps >= 1, "no denoising steps"
    drawn = classed(root, "g", "denoising")[0].findall(SVG + "polyline")
    assert len(drawn) == steps, f"{len(drawn)} denoising polylines, the demo printed {steps} steps"
    for chart in ("chart-x", "chart-y"):  # every denoising step, the ground truth, the proposal and the plan
        lines = classed(root, "g", chart)[0].findall(SVG + "polyline")
        assert len(lines) == steps + 3, f"{chart}: {len(lines)} lines, not {steps} steps + 3 paths"
        assert all(len(points(e)) == 7 for e in lines), f"{chart}: a line without 0 s and the 6 waypoints"
    # Metres from the page: the 10 m scale bar gives pixels per metre, the rear-axle dot the origin;
    # x forward is up the page, y left is to the left.
    bar = classed(root, "g", "scale")[0].find(SVG + "line")
    scale = (float(bar.get("x2")) - float(bar.get("x1"))) / 10.0
    axle = classed(root, "circle", "rear-axle")[0]
    ox, oy = float(axle.get("cx")), float(axle.get("cy"))
    line = classed(root, "g", "plan")[0].find(SVG + "polyline")
    pts = points(line)
    assert len(pts) == 7, f"the plan's polyline has {len(pts)} points, not the rear axle and 6 waypoints"
    metres = np.stack([(oy - pts[:, 1]) / scale, (ox - pts[:, 0]) / scale], axis=1)
    # Pixels are written to 2 decimals (0.005 px = 0.0003 m at 16 px/m or more) and the table to
    # 3 decimals: 0.002 m.
    assert np.allclose(metres[0], 0, atol=2e-3), f"the plan does not start at the rear axle: {metres[0]}"
    assert np.allclose(metres[1:], plan, atol=2e-3), f"the SVG's plan {metres[1:]} != the printed {plan}"


def answer_text(out):
    m = re.search(r"VLM answer \(.*\):\n(.*)\n", out)
    assert m, "no VLM answer in the output"
    return m.group(1)


def main():
    demo, work = sys.argv[1], sys.argv[2]
    os.makedirs(work, exist_ok=True)
    svg = os.path.join(work, "demo.svg")
    if os.path.exists(svg):
        os.remove(svg)
    out = run([demo, "--quick", "--svg", svg])
    sys.stdout.write(out)
    sys.stdout.flush()
    t = table(out)
    plan, prop = check_scores(out, t)
    answer = json.loads(answer_text(out))
    assert np.allclose(np.array(answer["path"], dtype=float), prop, atol=6e-4), "the printed proposal is not the answer's path"
    check_stages(out)
    check_svg(svg, out, plan)
    # The pipeline's lift-splat (float geometry) plus the map layers must give the grid vdt_synth
    # writes for this scene (sim::Sensors::bev, double geometry): the policy sees what it trained on.
    diff = number_after(out, r"max \|difference\| ([-+.\de]+)\)")[0]
    assert diff == 0, f"the demo's BEV grid differs from vdt_synth's by {diff}"

    broken_svg = os.path.join(work, "demo_broken.svg")
    out = run([demo, "--quick", "--seed", BROKEN_SEED, "--svg", broken_svg])
    assert "BROKEN on purpose" in out and "parse error:" in out, "seed %s: the broken answer is not reported" % BROKEN_SEED
    speed = number_after(out, r"ego ([\d.]+) m/s")[0]
    t = table(out)
    # x = v t with v printed to 2 decimals (+-0.005 m/s over 3 s: 0.015 m) and x to 3.
    assert np.allclose(t[:, 5], speed * t[:, 0], atol=0.016) and np.all(t[:, 6] == 0), \
        f"seed {BROKEN_SEED}: the fallback proposal is not constant velocity at {speed} m/s: {t[:, 5:7]}"
    check_scores(out, t)
    ET.parse(broken_svg)
    print(f"\ndemo_check: ok (the printed L2, the answer's path and the SVG's plan agree; seed {BROKEN_SEED}'s broken "
          "answer falls back to constant velocity)")


if __name__ == "__main__":
    main()
