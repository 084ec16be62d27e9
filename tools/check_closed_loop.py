"""ctest examples.closed_loop: vdt_closed_loop checked in numpy and scipy (docs/closed_loop.md).

    check_closed_loop.py CLOSED_LOOP WORKDIR [COUNT [KEYFRAMES [SAMPLES [RUNS]]]]

Runs the program RUNS times (default 2) with --planner all (the shipped policy and sigma_VLM, a random AD-MLP
file) on COUNT held-out seeds (default 9, mix all) of KEYFRAMES keyframes (default 8), the
K-sample plan with SAMPLES samples (default 4), with --json --trace --plans --svg, and checks:
  - determinism (RUNS 2): the two runs' trace and plans files are equal byte for byte, and so are
    their JSON outputs without the "speed" timings;
  - the JSON's keys and counts; per episode PDMS = NC DAC (5 TTC + 5 EP + 2 C) / 12, EP =
    clip(progress / expert progress, 0, 1) (1 below 5 m), each planner's means;
  - the controller: a numpy transcription of docs/closed_loop.md's pure pursuit, PD speed loop
    and midpoint-rule bicycle replays every keyframe's plan from the trace's state at that
    keyframe and gives the trace's next 5 states (to 1e-9);
  - the limits on every state: |steer| <= 0.55 rad, steering rate <= 0.6 rad/s, acceleration in
    [-6, 3] m/s^2, v >= 0, yaw_rate = v tan(steer) / wheelbase;
  - comfort: scipy.signal.savgol_filter(5, 2, deriv=1, delta=0.1, mode="interp") of the trace's
    series gives the JSON's comfort_measures (to 1e-9), and C is 1 exactly when nuPlan's bounds hold;
  - the privileged expert row: no at-fault collision, DAC 1;
  - the SVG is well-formed XML with the driven path, the expert's and one plan per keyframe;
  - bad input: an unknown planner, ad_mlp without --mlp, a missing weights file: exit 1 and a message.
"""
import json
import math
import os
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET

import numpy as np
from scipy.signal import savgol_filter

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from check_evaluate_planner import write_mlp  # noqa: E402

DT, KDT = 0.1, 0.5
WHEELBASE, MAX_STEER, MAX_RATE, MAX_ACCEL, MAX_DECEL, MAX_SPEED = 2.588, 0.55, 0.6, 3.0, 6.0, 37.5
LOOK_T, LOOK_MIN, LOOK_MAX, K_POS, K_SPEED, STEPS = 0.8, 3.0, 20.0, 1.0, 2.0, 10
BOUNDS = dict(max_abs_jerk=8.37, max_abs_lat_accel=4.89, max_abs_lon_jerk=4.13, max_abs_yaw_accel=1.93,
              max_abs_yaw_rate=0.95)
TOP_KEYS = {"program", "command", "seed_begin", "count", "keyframes", "mix", "planners"}
PLANNER_KEYS = {"name", "kind", "file", "closed_loop", "open_loop", "speed", "episodes"}
failures = []


def check(cond, what):
    if not cond:
        failures.append(what)
        print("FAIL:", what)


def run(cmd, expect=0):
    p = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    if p.returncode != expect:
        print(" ".join(cmd), "\n", p.stderr)
    check(p.returncode == expect, f"exit {p.returncode} (expected {expect}): {' '.join(cmd[1:4])} ...")
    return p


def wrap(a):
    a = math.fmod(a + math.pi, 2 * math.pi)
    if a < 0:
        a += 2 * math.pi
    return a - math.pi


class Plan:
    """sim::TrackedPlan from the plans file's 7 points and the ego's yaw when it was made."""

    def __init__(self, pts, yaw):
        self.x, self.y = [float(v) for v in pts[:, 0]], [float(v) for v in pts[:, 1]]
        self.s = [0.0]
        for j in range(1, 7):
            self.s.append(self.s[-1] + math.hypot(self.x[j] - self.x[j - 1], self.y[j] - self.y[j - 1]))
        self.ec, self.es = math.cos(yaw), math.sin(yaw)
        for j in range(6, 0, -1):
            dx, dy = self.x[j] - self.x[j - 1], self.y[j] - self.y[j - 1]
            ln = math.hypot(dx, dy)
            if ln > 0.1:
                self.ec, self.es = dx / ln, dy / ln
                break

    def s_at(self, tau):
        u = tau / KDT
        if u <= 0:
            return 0.0
        if u >= 6:
            return self.s[6] + (u - 6) * (self.s[6] - self.s[5])
        j = int(u)
        return self.s[j] + (u - j) * (self.s[j + 1] - self.s[j])

    def speed_at(self, tau):
        u = tau / KDT - 0.5
        seg = [(self.s[j + 1] - self.s[j]) / KDT for j in range(6)]
        if u >= 5:
            return seg[5], 0.0
        j = 0 if u <= 0 else int(u)
        v, a = seg[j] + (u - j) * (seg[j + 1] - seg[j]), (seg[j + 1] - seg[j]) / KDT
        return (0.0, 0.0) if v < 0 else (v, a)

    def project(self, x, y):
        best, best_s = 1e300, 0.0
        for j in range(6):
            dx, dy = self.x[j + 1] - self.x[j], self.y[j + 1] - self.y[j]
            l2 = dx * dx + dy * dy
            u = ((x - self.x[j]) * dx + (y - self.y[j]) * dy) / l2 if l2 > 1e-12 else 0.0
            u = min(max(u, 0.0), 1.0)
            d2 = (self.x[j] + u * dx - x) ** 2 + (self.y[j] + u * dy - y) ** 2
            if d2 < best:
                best, best_s = d2, self.s[j] + u * (self.s[j + 1] - self.s[j])
        over = (x - self.x[6]) * self.ec + (y - self.y[6]) * self.es
        if over > 0 and (self.x[6] + over * self.ec - x) ** 2 + (self.y[6] + over * self.es - y) ** 2 <= best:
            best_s = self.s[6] + over
        return best_s

    def point(self, q):
        for j in range(6):
            ln = self.s[j + 1] - self.s[j]
            if q <= self.s[j + 1] and ln > 1e-12:
                u = min(max((q - self.s[j]) / ln, 0.0), 1.0)
                return self.x[j] + u * (self.x[j + 1] - self.x[j]), self.y[j] + u * (self.y[j + 1] - self.y[j])
        over = q - self.s[6]
        return self.x[6] + over * self.ec, self.y[6] + over * self.es


def control_step(plan, tau, e):
    """One 0.1 s period: e = [t, x, y, yaw, v, steer, accel, yaw_rate] -> the next state."""
    t, x, y, yaw, v, steer0 = e[:6]
    s_e = plan.project(x, y)
    L = min(max(LOOK_T * v, LOOK_MIN), LOOK_MAX)
    gx, gy = plan.point(s_e + L)
    c, sn = math.cos(yaw), math.sin(yaw)
    lx, ly = c * (gx - x) + sn * (gy - y), -sn * (gx - x) + c * (gy - y)
    d2 = lx * lx + ly * ly
    kappa = 2 * ly / d2 if d2 > 1e-6 else 0.0
    steer = min(max(math.atan(WHEELBASE * kappa), -MAX_STEER), MAX_STEER)
    steer = steer0 + min(max(steer - steer0, -MAX_RATE * DT), MAX_RATE * DT)
    v_ref, a_ref = plan.speed_at(tau)
    accel = min(max(a_ref + K_SPEED * (v_ref - v) + K_POS * (plan.s_at(tau) - s_e), -MAX_DECEL), MAX_ACCEL)
    h, ts, v0 = DT / STEPS, math.tan(steer), v
    for _ in range(STEPS):
        v1 = max(v + accel * h, 0.0)
        if v1 > MAX_SPEED:
            v1 = v if v > MAX_SPEED else MAX_SPEED
        vm = 0.5 * (v + v1)
        ym = yaw + 0.5 * h * vm * ts / WHEELBASE
        x += h * vm * math.cos(ym)
        y += h * vm * math.sin(ym)
        yaw = wrap(yaw + h * vm * ts / WHEELBASE)
        v = v1
    return [t + DT, x, y, yaw, v, steer, (v - v0) / DT, v * ts / WHEELBASE]


def comfort(states):
    """The comfort measures of one episode's states [n, 8] (docs/closed_loop.md), by scipy."""
    lon = states[1:, 6]
    lat = states[1:, 4] * states[1:, 7]
    yr = states[:, 7]
    m = dict(min_lon_accel=lon.min(), max_lon_accel=lon.max(), max_abs_lat_accel=np.abs(lat).max(),
             max_abs_yaw_rate=np.abs(states[1:, 7]).max(), max_abs_lon_jerk=0.0, max_abs_jerk=0.0,
             max_abs_yaw_accel=0.0)
    sg = dict(window_length=5, polyorder=2, deriv=1, delta=DT, mode="interp")
    if len(lon) >= 5:
        m["max_abs_lon_jerk"] = np.abs(savgol_filter(lon, **sg)).max()
        m["max_abs_jerk"] = np.abs(savgol_filter(np.hypot(lon, lat), **sg)).max()
    if len(yr) >= 5:
        m["max_abs_yaw_accel"] = np.abs(savgol_filter(yr, **sg)).max()
    return m


def main():
    prog, work = sys.argv[1], sys.argv[2]
    count = int(sys.argv[3]) if len(sys.argv) > 3 else 9
    keyframes = int(sys.argv[4]) if len(sys.argv) > 4 else 8
    samples = sys.argv[5] if len(sys.argv) > 5 else "4"
    runs = int(sys.argv[6]) if len(sys.argv) > 6 else 2
    shutil.rmtree(work, ignore_errors=True)
    os.makedirs(work)
    mlp = os.path.join(work, "mlp.safetensors")
    write_mlp(mlp, 5)
    outs = []
    for r in range(runs):
        d = os.path.join(work, f"run{r}")
        os.makedirs(d)
        p = run([prog, "--planner", "all", "--mlp", mlp, "--seed-begin", "1000000", "--count", str(count), "--mix", "all",
                 "--keyframes", str(keyframes), "--samples", samples, "--json", "--quiet", "--trace", d + "/trace.npy",
                 "--plans", d + "/plans.npy", "--svg", d + "/episode.svg"])
        outs.append((d, p.stdout))
    if failures:
        return
    for name in ("trace.npy", "plans.npy", "episode.svg"):
        for other in outs[1:]:
            with open(os.path.join(outs[0][0], name), "rb") as a, open(os.path.join(other[0], name), "rb") as b:
                check(a.read() == b.read(), f"{name}: the two runs differ")
    js = [json.loads(o[1]) for o in outs]
    for j in js:
        j.pop("command")  # names run0/ and run1/
        for p in j["planners"]:
            p.pop("speed")
    check(all(j == js[0] for j in js), "the runs' JSON differ (besides the timings)")
    j = json.loads(outs[0][1])
    check(set(j) == TOP_KEYS, f"top keys {sorted(j)}")
    kinds = [p["kind"] for p in j["planners"]]
    check(kinds == ["expert", "vdt", "vdt_k", "vlm", "cv", "ad_mlp"], f"planners {kinds}")
    trace = np.load(os.path.join(outs[0][0], "trace.npy"))
    plans = np.load(os.path.join(outs[0][0], "plans.npy"))
    check(trace.shape == (6, count, 1 + 5 * keyframes, 8), f"trace shape {trace.shape}")
    check(plans.shape == (6, count, keyframes, 7, 2), f"plans shape {plans.shape}")
    worst_state, n_replayed = 0.0, 0
    for pi, p in enumerate(j["planners"]):
        check(set(p) == PLANNER_KEYS, f"{p['name']}: keys {sorted(p)}")
        eps = p["episodes"]
        check(len(eps) == count and p["closed_loop"]["episodes"] == count, f"{p['name']}: {len(eps)} episodes")
        for key in ("pdms", "nc", "dac", "ttc", "ep", "comfort"):
            mean = sum(e[key] for e in eps) / count
            check(abs(mean - p["closed_loop"][key]) < 1e-12, f"{p['name']}: mean {key}")
        for ei, e in enumerate(eps):
            where = f"{p['name']} seed {e['seed']}"
            check(e["pdms"] == e["nc"] * e["dac"] * (5 * e["ttc"] + 5 * e["ep"] + 2 * e["comfort"]) / 12, f"{where}: PDMS")
            ep = 1.0 if e["expert_progress_m"] < 5 else min(max(e["progress_m"] / e["expert_progress_m"], 0.0), 1.0)
            check(abs(e["ep"] - ep) < 1e-12, f"{where}: EP {e['ep']} vs {ep}")
            st = trace[pi, ei]
            st = st[~np.isnan(st[:, 0])]
            check(len(st) >= 2 and abs(st[-1, 0] - e["end_time"]) < 1e-9, f"{where}: the trace ends at the end time")
            check(e["end"] != "completed" or len(st) == 1 + 5 * keyframes, f"{where}: a completed episode's states")
            # The limits.
            check(np.all(np.abs(st[:, 5]) <= MAX_STEER + 1e-12), f"{where}: steering limit")
            check(np.all(np.abs(np.diff(st[:, 5])) <= MAX_RATE * DT + 1e-12), f"{where}: steering rate")
            check(np.all(st[1:, 6] <= MAX_ACCEL + 1e-9) and np.all(st[1:, 6] >= -MAX_DECEL - 1e-9), f"{where}: acceleration")
            check(np.all(st[:, 4] >= 0) and np.all(st[:, 4] <= MAX_SPEED), f"{where}: 0 <= v <= {MAX_SPEED}")
            check(np.allclose(st[:, 7], st[:, 4] * np.tan(st[:, 5]) / WHEELBASE, rtol=0, atol=1e-12), f"{where}: yaw rate")
            # The controller, keyframe by keyframe from the trace's state.
            for k in range(keyframes):
                if 5 * k + 1 >= len(st) or np.isnan(plans[pi, ei, k, 0, 0]):
                    break
                plan = Plan(plans[pi, ei, k], st[5 * k, 3])
                e_state = list(st[5 * k])
                for i in range(5):
                    if 5 * k + i + 1 >= len(st):
                        break
                    e_state = control_step(plan, DT * i, e_state)
                    ref = st[5 * k + i + 1]
                    worst_state = max(worst_state, float(np.max(np.abs(np.array(e_state[1:]) - ref[1:]))))
                    n_replayed += 1
            # Comfort.
            m = comfort(st)
            for key, v in m.items():
                check(abs(v - e["comfort_measures"][key]) < 1e-9, f"{where}: {key} {e['comfort_measures'][key]} vs scipy {v}")
            ok = all(m[k] <= b for k, b in BOUNDS.items()) and -4.05 <= m["min_lon_accel"] and m["max_lon_accel"] <= 2.40
            check(e["comfort"] == (1.0 if ok else 0.0), f"{where}: C {e['comfort']} vs the bounds' {ok}")
        if p["kind"] == "expert":
            check(all(not e["at_fault"] and e["dac"] == 1 for e in eps), "the expert: an at-fault collision or off road")
    check(n_replayed > 0 and worst_state < 1e-9, f"the controller's replay: {n_replayed} states, worst {worst_state:.3g}")
    print(f"controller replay: {n_replayed} states, worst difference {worst_state:.3g}")
    # The picture.
    root = ET.parse(os.path.join(outs[0][0], "episode.svg")).getroot()
    classes = [el.get("class") for el in root.iter()]
    check(classes.count("driven") == 1 and classes.count("expert") == 1, "svg: the driven and expert paths")
    followed = int(np.sum(~np.isnan(plans[0, 0, :, 0, 0])))
    check(classes.count("plan") == followed, f"svg: {classes.count('plan')} plans drawn, {followed} followed")
    # Bad input.
    for args, what in ((["--planner", "tesla"], "unknown planner 'tesla'"), (["--planner", "ad_mlp"], "needs --mlp"),
                       (["--weights", os.path.join(work, "missing.safetensors")], "missing.safetensors")):
        p = run([prog, "--count", "1", "--keyframes", "1", "--quiet"] + args, expect=1)
        check(what in p.stderr, f"{args}: the message names it: {p.stderr.strip()}")


if __name__ == "__main__":
    main()
    if failures:
        print(f"{len(failures)} check(s) failed")
        sys.exit(1)
    print("vdt_closed_loop: all checks passed")
