#!/usr/bin/python3
"""Checks of the sim view programs (vdt_synth_view, vdt_sim_report) on small counts.

usage: sim_view_check.py svg SYNTH_VIEW WORK_DIR
       sim_view_check.py report SIM_REPORT WORK_DIR

svg:    vdt_synth_view draws a few seeds (the default occupancy layer, a BEV channel, a named
        scenario at a chosen keyframe); each SVG must parse as XML and hold the drawing's parts
        (lane strips and edges, the ego box, the ground-truth future with its 6 waypoints, one
        oriented box per agent now plus 6 faint future boxes each, the BEV layer, and either the
        proposal with 6 waypoints or the 'BROKEN' note); two runs of one command give the same
        bytes; the summary on standard output names the scenario and the proposal's L2 or the
        broken answer.
report: vdt_sim_report on 20 seeds with --json: the JSON parses; the scenario counts sum to 20;
        in every table the ground truth's L2 is exactly 0 at every horizon and step, constant
        velocity's L2 is > 0 and grows with the horizon, every rate is a fraction in [0, 1]; every
        intact answer parsed and no corrupted one did; the
        normality rows count at most 20 paths and end with all of them; the markdown written to
        --out holds the command line and the four tables.
"""
import json
import os
import subprocess
import sys
import xml.etree.ElementTree as ET

SVG = "{http://www.w3.org/2000/svg}"


def run(cmd):
    r = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, timeout=60)
    if r.returncode != 0:
        raise AssertionError(f"{' '.join(cmd)}: exit {r.returncode}: {r.stderr.decode()[:400]}")
    return r.stdout.decode()


def classed(root, tag, cls):
    return [e for e in root.iter(SVG + tag) if e.get("class") == cls]


def group(root, cls):
    found = [e for e in root.iter(SVG + "g") if e.get("class") == cls]
    assert len(found) == 1, f"{len(found)} <g class='{cls}'> groups, expected 1"
    return found[0]


def check_svg(path, summary):
    root = ET.parse(path).getroot()
    assert root.tag == SVG + "svg", f"root element {root.tag}"
    lanes = classed(root, "polyline", "lane")
    edges = classed(root, "polyline", "lane-edge")
    assert lanes, "no lane strips"
    assert len(edges) == 2 * len(lanes), f"{len(edges)} lane edges for {len(lanes)} lanes, expected two each"
    assert len(classed(root, "polygon", "ego-box")) == 1, "not one ego box"
    assert len(classed(root, "polygon", "ego-future")) == 6, "not 6 future ego boxes"
    agents = classed(root, "polygon", "agent")
    futures = classed(root, "polygon", "agent-future")
    assert len(futures) == 6 * len(agents), f"{len(futures)} future boxes for {len(agents)} agents, expected 6 each"
    for a in agents:  # an oriented box: 4 corners
        assert len(a.get("points").split()) == 4, f"agent polygon {a.get('points')!r}"
    gt = group(root, "gt-future")
    assert len(list(gt.iter(SVG + "circle"))) == 6, "the ground-truth future has not 6 waypoints"
    assert len(list(group(root, "bev").iter(SVG + "rect"))) > 0, "the BEV layer is empty"
    proposals = [e for e in root.iter(SVG + "g") if e.get("class") == "proposal"]
    broken = [e for e in root.iter(SVG + "text") if e.get("class") == "broken"]
    assert len(proposals) + len(broken) == 1, f"{len(proposals)} proposals and {len(broken)} broken notes"
    if proposals:
        assert len(list(proposals[0].iter(SVG + "circle"))) == 6, "the proposal has not 6 waypoints"
        assert "the VLM proposal's L2" in summary, "the summary gives no L2"
    else:
        assert "BROKEN" in (broken[0].text or ""), "the broken note does not say BROKEN"
        assert "BROKEN" in summary, "the summary does not say the answer is broken"
    return len(agents), bool(proposals)


def svg_mode(prog, work):
    os.makedirs(work, exist_ok=True)
    runs = [(["--seed", str(s)], f"seed{s}") for s in range(8)]
    runs += [(["--seed", "5", "--scenario", "turn_left", "--keyframe", "6", "--bev-channel", "0"], "turn_left_bev0"),
             (["--seed", "9", "--mix", "junction", "--bev-channel", "7"], "junction_bev7")]
    proposals = broken = 0
    for args, name in runs:
        path = os.path.join(work, name + ".svg")
        summary = run([prog] + args + ["--out", path])
        scenario = summary.split("scenario ")[1].split(",")[0]
        if "--scenario" in args:
            assert scenario == "turn_left", f"{name}: scenario {scenario}"
        if "--keyframe" in args:
            assert "keyframe 6 " in summary, f"{name}: not keyframe 6: {summary[:200]}"
        _, has_proposal = check_svg(path, summary)
        proposals += has_proposal
        broken += not has_proposal
        print(f"{name}: {scenario}, {'proposal' if has_proposal else 'broken answer'}")
    assert proposals > 0, "no run drew a proposal"
    # Deterministic: the same command gives the same bytes.
    for args, name in runs[:1] + runs[-2:]:
        again = os.path.join(work, name + ".again.svg")
        run([prog] + args + ["--out", again])
        with open(os.path.join(work, name + ".svg"), "rb") as a, open(again, "rb") as b:
            assert a.read() == b.read(), f"{name}: two runs differ"
    print(f"svg: {len(runs)} drawings well formed ({proposals} with a proposal, {broken} broken), deterministic")


def report_mode(prog, work):
    os.makedirs(work, exist_ok=True)
    md_path = os.path.join(work, "SIM_20.md")
    n = 20
    out = run([prog, "--seed-begin", "100", "--count", str(n), "--json", "--out", md_path])
    d = json.loads(out)
    assert d["count"] == n and d["seed_begin"] == 100
    counts = sum(s["count"] for s in d["scenarios"].values())
    assert counts == n, f"scenario counts sum to {counts}, expected {n}"
    # The parser reads back every answer the simulator left intact and none it corrupted.
    assert d["intact_but_failed"] == 0 and d["corrupted_but_parsed"] == 0, d
    assert sum(s["broken"] for s in d["scenarios"].values()) == d["broken_answers"]
    assert len(d["metrics"]) == 4, f"{len(d['metrics'])} metric tables, expected 4"
    for m in d["metrics"]:
        rows = {t["label"]: t for t in m["report"]["tables"]}
        assert set(rows) == {"constant velocity", "VLM proposal", "ground truth"}, sorted(rows)
        gt, cv = rows["ground truth"], rows["constant velocity"]
        # The GT planner is the GT path itself: every L2 is exactly 0, not merely small.
        assert gt["l2"] == [0, 0, 0] and gt["l2_avg"] == 0, f"{m['title']}: GT L2 {gt['l2']}"
        assert all(v == 0 for v in gt["per_step"]["l2"]), f"{m['title']}: GT per-step L2 {gt['per_step']['l2']}"
        # Constant velocity ignores every speed change and turn: its error is positive and grows.
        assert all(v > 0 for v in cv["l2"]), f"{m['title']}: constant velocity L2 {cv['l2']}"
        assert cv["l2"][0] < cv["l2"][1] < cv["l2"][2], f"{m['title']}: constant velocity L2 {cv['l2']} not growing"
        for t in rows.values():
            assert t["samples_seen"] == n, f"{m['title']}: {t['samples_seen']} samples seen"
            for v in t["box_collision"] + t["point_collision"]:
                assert 0 <= v <= 1, f"{m['title']}: a collision rate {v} outside [0, 1]"
        # The GT path's own collisions are masked: its masked box rate is 0 by the definition.
        if m["report"]["tables"][0]["convention"]["mask_gt_collisions"]:
            assert gt["box_collision"] == [0, 0, 0], f"{m['title']}: masked GT collisions {gt['box_collision']}"
    norm = d["normality"]
    assert 0 < norm["paths"] <= n and norm["rows"][-1]["paths"] == norm["paths"], norm
    assert norm["paths"] == n - d["broken_answers"], f"{norm['paths']} residual paths, {d['broken_answers']} broken of {n}"
    for row in norm["rows"]:
        for test in ("paper", "lilliefors"):
            assert row[test]["pass_both"] <= min(row[test]["pass_x"], row[test]["pass_y"]) <= row["paths"], row
    assert d["seconds"]["scenes_per_cpu_second"] > 0 and d["seconds"]["scenes"] == n
    with open(md_path) as f:
        md = f.read()
    assert "vdt_sim_report --seed-begin 100 --count 20 --json --out" in md, "the markdown lacks the command"
    for title in ("### stp3, raster", "### stp3, exact", "### uniad, raster", "### uniad, exact", "## Scenario counts",
                  "## Normality", "## Generation speed"):
        assert title in md, f"the markdown lacks {title!r}"
    print(f"report: {n} seeds, {d['broken_answers']} broken answers, GT L2 0, constant velocity L2 "
          f"{d['metrics'][0]['report']['tables'][0]['l2']} (stp3)")


def main(argv):
    if len(argv) != 3 or argv[0] not in ("svg", "report"):
        print(__doc__, file=sys.stderr)
        return 2
    (svg_mode if argv[0] == "svg" else report_mode)(argv[1], argv[2])
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
