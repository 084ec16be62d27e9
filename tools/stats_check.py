#!/usr/bin/python3
"""The stats examples against scipy/statsmodels, the report data, and the report's Python peers.

usage:
  stats_check.py paths DIR P               DIR/vlm.npy, DIR/gt.npy: P synthetic 6-waypoint paths
  stats_check.py check-ks-test PROGRAM     pipe samples into examples/ks_test and scipy.stats.kstest
  stats_check.py check-report PROGRAM DIR  run examples/ks_report and recount with scipy/statsmodels
  stats_check.py bench-peer DIR OUT.json   time scipy's kstest loop and a vectorised numpy statistic

The synthetic paths: ground truth x = 2i, y = 0.1 i^2 (i = 0..5); residuals from one Philox
stream (tools/vdt_random.py), N(0, 0.25) for most paths, cubed for every 5th (heavy tails).
"""
import json
import os
import statistics
import subprocess
import sys
import time

import numpy as np
from scipy import stats
from statsmodels.stats.diagnostic import lilliefors

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import vdt_random  # noqa: E402

W = 6


def make_paths(p):
    r = vdt_random.PhiloxStream(2024).normal_double(p * W * 2).reshape(p, W, 2) * 0.5
    r[::5] = r[::5] ** 3
    i = np.arange(W, dtype=np.float64)
    gt = np.empty((p, W, 2))
    gt[:, :, 0] = i * 2.0
    gt[:, :, 1] = 0.1 * i * i
    return gt + r, gt


def paths(d, p):
    os.makedirs(d, exist_ok=True)
    vlm, gt = make_paths(int(p))
    np.save(os.path.join(d, "vlm.npy"), vlm)
    np.save(os.path.join(d, "gt.npy"), gt)
    print(f"{vlm.shape[0]} paths -> {d}/vlm.npy, gt.npy")
    return 0


def run_json(cmd, data):
    out = subprocess.run(cmd, input="\n".join(repr(float(v)) for v in data) + "\n", capture_output=True,
                         text=True, check=True).stdout
    return json.loads(out)


def close(a, b, rtol):
    return abs(a - b) <= rtol * max(abs(b), 1e-300)


def check_ks_test(program):
    cases = 0
    for seed, n, shift in [(1, 5, 0.0), (2, 30, 0.2), (3, 200, 0.0), (4, 8, 1.0), (5, 1000, 0.05)]:
        x = vdt_random.PhiloxStream(seed).normal_double(n) + shift
        for alt in ["two-sided", "less", "greater"]:
            for method in ["auto", "exact", "asymp", "approx"]:
                if alt != "two-sided" and method in ("asymp", "approx"):
                    continue
                for loc, scale in [(0.0, 1.0), (0.1, 1.3)]:
                    got = run_json([program, "--loc", repr(loc), "--scale", repr(scale), "--alternative", alt,
                                    "--method", method], x)
                    ref = stats.kstest(x, "norm", args=(loc, scale), alternative=alt, method=method)
                    assert close(got["statistic"], ref.statistic, 1e-13), (seed, alt, method, got, ref)
                    assert close(got["pvalue"], ref.pvalue, 1e-10), (seed, alt, method, got, ref)
                    assert got["statistic_sign"] == ref.statistic_sign
                    cases += 1
        got = run_json([program, "--fit", "lilliefors"], x)
        d, p = lilliefors(x, dist="norm", pvalmethod="table")
        assert close(got["statistic"], d, 1e-12) and close(got["pvalue"], p, 1e-12), (seed, got, d, p)
        got = run_json([program, "--fit", "plain"], x)
        ref = stats.kstest(x, "norm", args=(x.mean(), x.std()))
        assert close(got["statistic"], ref.statistic, 1e-12) and close(got["pvalue"], ref.pvalue, 1e-10)
        cases += 2
    bad = subprocess.run([program], input="0.1\nnan?\n", capture_output=True, text=True)
    assert bad.returncode == 1 and "line 2 is not a number" in bad.stderr, bad.stderr
    nan = subprocess.run([program], input="0.1\nnan\n0.3\n", capture_output=True, text=True)
    assert nan.returncode == 1 and "not_finite" in nan.stderr, nan.stderr
    print(f"vdt_ks_test agrees with scipy.stats.kstest / statsmodels lilliefors on {cases} cases")
    return 0


def python_counts(vlm, gt, alpha=0.05):
    res = vlm - gt
    both = {"paper": 0, "lilliefors": 0}
    for k in range(res.shape[0]):
        ok = {"paper": True, "lilliefors": True}
        for c in range(2):
            x = res[k, :, c]
            ok["paper"] &= stats.kstest(x, "norm", args=(x.mean(), x.std())).pvalue >= alpha
            ok["lilliefors"] &= lilliefors(x, dist="norm", pvalmethod="table")[1] >= alpha
        for t in both:
            both[t] += ok[t]
    return both


def check_report(program, d):
    paths(d, 3000)
    sigma = os.path.join(d, "sigma.safetensors")
    out = subprocess.run([program, "--vlm", os.path.join(d, "vlm.npy"), "--gt", os.path.join(d, "gt.npy"),
                          "--sizes", "1000,3000", "--sigma-out", sigma], capture_output=True, text=True,
                         check=True).stdout
    rows = [ln.split("|") for ln in out.splitlines() if ln.strip()[:1].isdigit() and "|" in ln]
    assert len(rows) == 2, out
    vlm, gt = np.load(os.path.join(d, "vlm.npy")), np.load(os.path.join(d, "gt.npy"))
    for row, n in zip(rows, (1000, 3000)):
        assert int(row[0]) == n
        ref = python_counts(vlm[:n], gt[:n])
        assert int(row[1].split()[2]) == ref["paper"], (row, ref)
        assert int(row[2].split()[2]) == ref["lilliefors"], (row, ref)
    import vdt_io
    tensors, meta = vdt_io.load_safetensors(open(sigma, "rb").read())
    flat = (vlm - gt).reshape(vlm.shape[0], -1)
    mean = vdt_io.as_array(tensors["residual_mean"])
    cov = vdt_io.as_array(tensors["residual_cov"])
    assert np.allclose(mean, flat.mean(axis=0), rtol=1e-12, atol=1e-14)
    assert np.allclose(cov, np.cov(flat, rowvar=False), rtol=1e-12, atol=1e-14)
    assert meta["paths"] == "3000" and meta["waypoints"] == "6"
    print("vdt_ks_report's Table I rows equal scipy/statsmodels counts; sigma_VLM equals numpy's mean and cov")
    print(out)
    return 0


def bench_peer(d, out):
    vlm, gt = np.load(os.path.join(d, "vlm.npy")), np.load(os.path.join(d, "gt.npy"))
    res = vlm - gt
    total = res.shape[0]
    sub = 2000  # scipy's loop on a subset, projected to all paths (it would take about a minute)
    t0 = time.perf_counter()
    for k in range(sub):
        for c in range(2):
            x = res[k, :, c]
            stats.kstest(x, "norm", args=(x.mean(), x.std()))
    scipy_loop = (time.perf_counter() - t0) / sub * total
    t0 = time.perf_counter()
    for k in range(sub // 4):
        for c in range(2):
            lilliefors(res[k, :, c], dist="norm", pvalmethod="table")
    sm_loop = (time.perf_counter() - t0) / (sub // 4) * total

    def vectorised():  # the paper's D statistic only (no p-values), all paths at once
        z = (res - res.mean(axis=1, keepdims=True)) / res.std(axis=1, keepdims=True)
        f = stats.norm.cdf(np.sort(z, axis=1))
        i = np.arange(1, W + 1)[None, :, None]
        return np.maximum((i / W - f).max(axis=1), (f - (i - 1) / W).max(axis=1))

    vec = statistics.median(min(timeitn(vectorised, 1) for _ in range(1)) for _ in range(5))
    results = {"scipy kstest loop, paper's test (projected)": scipy_loop,
               "statsmodels lilliefors loop (projected)": sm_loop,
               "numpy vectorised D statistic only": vec}
    json.dump(results, open(out, "w"), indent=1)
    for k, v in results.items():
        print(f"{k}: {v * 1e3:.1f} ms")
    return 0


def timeitn(fn, n):
    t0 = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - t0) / n


def main(argv):
    cmds = {"paths": (paths, 2), "check-ks-test": (check_ks_test, 1), "check-report": (check_report, 2),
            "bench-peer": (bench_peer, 2)}
    if not argv or argv[0] not in cmds or len(argv) - 1 != cmds[argv[0]][1]:
        print(__doc__, file=sys.stderr)
        return 2
    return cmds[argv[0]][0](*argv[1:])


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
