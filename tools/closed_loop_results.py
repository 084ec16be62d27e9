"""RESULTS.md's closed-loop section from vdt_closed_loop --json (tools/reproduce_results.sh step 8).

    closed_loop_results.py --json FILE --results RESULTS.md --command TEXT [--svg NAME]

Writes the section between the markers <!-- closed-loop:begin --> and <!-- closed-loop:end -->
(appended at the end when they are absent): the closed-loop table, PDMS by scenario, the open-loop
table of the same episodes, the gap between the two rankings, and the speed table. The prose that
interprets the numbers is computed from them (ranks, differences, counts), not written by hand.
"""
import argparse
import json
import math

BEGIN, END = "<!-- closed-loop:begin -->", "<!-- closed-loop:end -->"


def f(v, d=3):
    return "n/a" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.{d}f}"


def section(js, command, svg):
    P = js["planners"]
    L = []
    add = L.append
    add("## Closed loop: the planners drive the world")
    add("")
    add(f"{js['count']} held-out seeds ({js['seed_begin']} .. {js['seed_begin'] + js['count'] - 1}, mix "
        f"{js['mix']}), {js['keyframes']} keyframes ({js['keyframes'] * 0.5:.0f} s) per episode: each planner re-plans at "
        "every 0.5 s keyframe from that keyframe's cameras, VLM answer and ego status, and a pure-pursuit controller "
        "with a PD speed loop follows the plan at 10 Hz on a kinematic bicycle (steering ≤ 0.55 rad, ≤ 0.6 rad/s, "
        "acceleration −6 .. 3 m/s²); an episode ends early at a collision or when the ego box leaves the lanes. "
        "Scores in the spirit of NAVSIM's PDM score, PDMS = NC · DAC · (5 TTC + 5 EP + 2 C) / 12, averaged over "
        "episodes; [docs/closed_loop.md](docs/closed_loop.md) defines each and names the differences from NAVSIM. "
        "The privileged expert follows the world's own ground-truth future (an upper reference, not a planner).")
    add("")
    add("    " + command)
    add("")
    add("| Planner | PDMS | ± | NC | DAC | TTC | EP | C | collisions (at fault) | off road | completed |")
    add("|:--|--:|--:|--:|--:|--:|--:|--:|--:|--:|--:|")
    for p in P:
        c = p["closed_loop"]
        add(f"| {p['name']} | {f(c['pdms'])} | {f(c['pdms_stderr'])} | {f(c['nc'])} | {f(c['dac'])} | {f(c['ttc'])} | "
            f"{f(c['ep'])} | {f(c['comfort'])} | {c['collisions']} ({c['at_fault']}) | {c['off_road']} | "
            f"{c['completed']}/{c['episodes']} |")
    add("")
    add("± is the standard error of the mean PDMS over episodes. PDMS by scenario:")
    add("")
    scen = []
    for p in P:
        for s in p["closed_loop"]["pdms_by_scenario"]:
            if s not in scen:
                scen.append(s)
    add("| Planner | " + " | ".join(scen) + " |")
    add("|:--|" + "--:|" * len(scen))
    for p in P:
        by = p["closed_loop"]["pdms_by_scenario"]
        add(f"| {p['name']} | " + " | ".join(f(by.get(s)) for s in scen) + " |")
    add("")
    add("### The same episodes open loop")
    add("")
    add(f"Each planner on the expert's drive of the same seeds (log replay, as the nuScenes benchmarks): every keyframe "
        f"0 .. {js['keyframes'] - 1}, against the expert's 3 s future, the sim's ST-P3 convention (L2 the mean up to t; "
        "collision the exact oriented-box check, mean up to t).")
    add("")
    add("| Planner | L2 (m) 1s | 2s | 3s | Avg | Col. (%) 1s | 2s | 3s | Avg |")
    add("|:--|--:|--:|--:|--:|--:|--:|--:|--:|")
    for p in P:
        o = p["open_loop"]
        add(f"| {p['name']} | {f(o['l2_m']['1s'])} | {f(o['l2_m']['2s'])} | {f(o['l2_m']['3s'])} | {f(o['l2_m']['avg'])} | "
            f"{f(o['collision_pct']['1s'], 2)} | {f(o['collision_pct']['2s'], 2)} | {f(o['collision_pct']['3s'], 2)} | "
            f"{f(o['collision_pct']['avg'], 2)} |")
    add("")
    add("### What the difference says")
    add("")
    planners = [p for p in P if p["kind"] != "expert"]

    def by_open_first(ps):
        return min(ps, key=lambda p: p["open_loop"]["l2_m"]["avg"])

    by_open = sorted(planners, key=lambda p: p["open_loop"]["l2_m"]["avg"])
    by_closed = sorted(planners, key=lambda p: -p["closed_loop"]["pdms"])
    best_open, best_closed = by_open_first(planners), max(planners, key=lambda p: p["closed_loop"]["pdms"])
    if best_open is not best_closed:
        add(f"The open-loop ranking does not predict the closed-loop one: {best_open['name']} is best open loop and "
            f"{best_closed['name']} closed loop.")
        add("")
    mlp = next((p for p in planners if p["kind"] == "ad_mlp"), None)
    if mlp:
        c = mlp["closed_loop"]
        add(f"AD-MLP reads only the ego status and the past path: open loop that past is the expert's, closed loop it is "
            f"its own drive, so its errors feed back ({c['off_road']} of {c['episodes']} episodes off the road, "
            f"{c['at_fault']} at-fault collisions): the open-loop metric rewards the ego-status shortcut that Li et al. "
            "(CVPR 2024) warn about on nuScenes.")
        add("")
    vdts = [p for p in planners if p["kind"] == "vdt"]
    if len(vdts) >= 2:
        a, b = vdts[0], vdts[1]
        add(f"{a['name']} against {b['name']} (the paper's sigma_VLM forward noise against N(0, I)): PDMS "
            f"{f(a['closed_loop']['pdms'])} against {f(b['closed_loop']['pdms'])}, off the road in {a['closed_loop']['off_road']} "
            f"against {b['closed_loop']['off_road']} episodes; open loop L2 Avg {f(a['open_loop']['l2_m']['avg'])} against "
            f"{f(b['open_loop']['l2_m']['avg'])} m.")
    add("")
    add("- Ranked by open-loop L2 Avg: " + ", ".join(f"{p['name']} ({f(p['open_loop']['l2_m']['avg'])} m)" for p in by_open) + ".")
    add("- Ranked by closed-loop PDMS: " + ", ".join(f"{p['name']} ({f(p['closed_loop']['pdms'])})" for p in by_closed) + ".")
    for p in planners:
        c, o = p["closed_loop"], p["open_loop"]
        ro, rc = by_open.index(p) + 1, by_closed.index(p) + 1
        move = "the same rank in both" if ro == rc else (f"rank {ro} open loop, {rc} closed loop")
        fails = []
        if c["at_fault"]:
            fails.append(f"{c['at_fault']} at-fault collisions")
        if c["off_road"]:
            fails.append(f"{c['off_road']} episodes off the road")
        if c["ttc"] < 1:
            fails.append(f"TTC violated in {round((1 - c['ttc']) * c['episodes'])}")
        if c["comfort"] < 1:
            fails.append(f"uncomfortable in {round((1 - c['comfort']) * c['episodes'])}")
        add(f"- {p['name']}: {move}; open-loop L2 Avg {f(o['l2_m']['avg'])} m and collision {f(o['collision_pct']['avg'], 2)} %, "
            f"closed-loop PDMS {f(c['pdms'])} with " + (", ".join(fails) if fails else "no failure") +
            f" of {c['episodes']} episodes (EP {f(c['ep'])}).")
    bounds = [("max_abs_lon_jerk", "|longitudinal jerk| > 4.13 m/s³", lambda v: v > 4.13),
              ("max_abs_jerk", "|jerk| > 8.37 m/s³", lambda v: v > 8.37),
              ("min_lon_accel", "braking harder than 4.05 m/s²", lambda v: v < -4.05),
              ("max_lon_accel", "accelerating harder than 2.40 m/s²", lambda v: v > 2.40),
              ("max_abs_lat_accel", "|lateral acceleration| > 4.89 m/s²", lambda v: v > 4.89),
              ("max_abs_yaw_rate", "|yaw rate| > 0.95 rad/s", lambda v: v > 0.95),
              ("max_abs_yaw_accel", "|yaw acceleration| > 1.93 rad/s²", lambda v: v > 1.93)]
    add("- Comfort, bound by bound (episodes out of bounds; an episode can fail several), and the mean change of the "
        "acceleration from one 10 Hz state to the next where a new plan takes over against elsewhere:")
    for p in P:
        eps = p["episodes"]
        counts = [(text, sum(1 for e in eps if test(e["comfort_measures"][key]))) for key, text, test in bounds]
        counts = [f"{text} {n}" for text, n in counts if n]
        c = p["closed_loop"]
        add(f"  - {p['name']}: " + (", ".join(counts) if counts else "none") +
            f"; acceleration step {f(c['accel_step_replan'], 2)} m/s² at a re-plan, {f(c['accel_step_within'], 2)} m/s² "
            "between re-plans.")
    def stats(p, key, scenario=None):
        """The mean of an episode field and its standard error, over all or one scenario's episodes."""
        v = [e[key] for e in p["episodes"] if scenario is None or e["scenario"] == scenario]
        n = len(v)
        m = sum(v) / n if n else math.nan
        se = math.sqrt(sum((x - m) ** 2 for x in v) / (n - 1) / n) if n > 1 else math.nan
        return m, se

    def beats(p, q, key, scenario=None):
        """p's mean beats q's by more than twice the standard error of the difference."""
        (a, sa), (b, sb) = stats(p, key, scenario), stats(q, key, scenario)
        return a - b > 2 * math.sqrt(sa * sa + sb * sb), a, b

    vdt = next((p for p in P if p["kind"] == "vdt"), None)
    if vdt:
        vc = vdt["closed_loop"]
        lose = []
        for p in planners:
            if p is vdt:
                continue
            better = []
            for key, label in (("dac", "DAC"), ("ttc", "TTC"), ("ep", "EP"), ("comfort", "C")):
                won, a, b = beats(p, vdt, key)
                if won:
                    better.append(f"{label} ({f(a)} against {f(b)})")
            for sc in p["closed_loop"]["pdms_by_scenario"]:
                won, a, b = beats(p, vdt, "pdms", sc)
                if won:
                    better.append(f"{sc} PDMS ({f(a)} against {f(b)})")
            if better:
                lose.append(f"{p['name']} is better on " + ", ".join(better))
        if vdt["open_loop"]["l2_m"]["avg"] > min(p["open_loop"]["l2_m"]["avg"] for p in planners):
            best = min(planners, key=lambda p: p["open_loop"]["l2_m"]["avg"])
            lose.append(f"open loop, {best['name']} has the lower L2 Avg ({f(best['open_loop']['l2_m']['avg'])} against "
                        f"{f(vdt['open_loop']['l2_m']['avg'])} m)")
        add(f"- Where {vdt['name']} loses (a difference counts when it exceeds twice its standard error over the "
            "episodes): " + ("; ".join(lose) if lose else "nowhere") + ".")
        by = vc["pdms_by_scenario"]
        low = sorted(by, key=lambda s: by[s])[:3]
        add(f"- Its weakest scenarios closed loop: " + ", ".join(f"{s} ({f(by[s])})" for s in low) + ".")
    if svg:
        add("")
        add(f"![a closed-loop episode]({svg})")
    add("")
    add("### Speed")
    add("")
    add("Timed within this run, one thread (the machine's second core may have been busy: BENCHMARKS.md's \"Closed "
        "loop\" section is a quiet measurement); ms per keyframe of the closed loop and each stage's share (render: the six cameras ray-cast; "
        "lift_splat; map: the map layers drawn in; answer: the simulated VLM's text; parse: vlm::parse; plan: the "
        "planner; control: 5 controller periods, the world's step and the checks).")
    add("")
    stages = ["render", "lift_splat", "map", "answer", "parse", "plan", "control"]
    add("| Planner | episodes/s | ms/keyframe | " + " | ".join(f"{s} %" for s in stages) + " |")
    add("|:--|--:|--:|" + "--:|" * len(stages))
    for p in P:
        sp = p["speed"]
        total = sum(sp[s + "_ms"] for s in stages)
        add(f"| {p['name']} | {f(sp['episodes_per_s'], 2)} | {f(sp['ms_per_keyframe'], 3)} | " +
            " | ".join(f(100 * sp[s + '_ms'] / total if total > 0 else 0, 1) for s in stages) + " |")
    return "\n".join(L) + "\n"


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", required=True)
    ap.add_argument("--results", required=True)
    ap.add_argument("--command", required=True)
    ap.add_argument("--svg", default="")
    a = ap.parse_args()
    with open(a.json) as fh:
        js = json.load(fh)
    text = BEGIN + "\n" + section(js, a.command, a.svg) + END + "\n"
    with open(a.results) as fh:
        doc = fh.read()
    if BEGIN in doc and END in doc:
        i, j = doc.index(BEGIN), doc.index(END) + len(END) + 1
        doc = doc[:i] + text + doc[j:]
    else:
        doc = doc.rstrip("\n") + "\n\n" + text
    with open(a.results, "w") as fh:
        fh.write(doc)


if __name__ == "__main__":
    main()
