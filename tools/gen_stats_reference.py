#!/usr/bin/python3
"""Reference vectors for vdt/stats from scipy 1.10 (Debian), one case per line.

usage: gen_stats_reference.py OUT.txt

Line format: `func arg... = expected` with every float as a hex bit pattern (float.hex), so
nothing is lost in printing. Samples for the tests are drawn from the Philox mirror
(tools/vdt_random.py), which the C++ test regenerates bit for bit, so scipy and vdt see the same
data. The grids cover every branch of scipy's kstwo dispatch: Ruben-Gambino edges, Durbin/MTW,
Pomeranz, 2*smirnov (exact and Miller), Pelz-Good above n = 140, and the sf cut-offs.
"""
import sys

import numpy as np
from scipy import special, stats

sys.path.insert(0, __file__.rsplit("/", 1)[0])
import vdt_random  # noqa: E402


def h(v):
    return float(v).hex()


def report_paths(paths, waypoints=6):
    """Synthetic VLM and ground-truth paths, (paths, waypoints, 2): normal residuals, every 5th
    path with cubed (heavy-tailed) residuals, every 97th with an exact x proposal (untestable)."""
    vlm = np.empty((paths, waypoints, 2))
    gt = np.empty((paths, waypoints, 2))
    i = np.arange(waypoints, dtype=np.float64)
    for k in range(paths):
        r = vdt_random.PhiloxStream(7, k).normal_double(2 * waypoints).reshape(waypoints, 2) * 0.5
        if k % 5 == 0:
            r = r * r * r
        if k % 97 == 0:
            r[:, 0] = 0.0
        gt[k, :, 0] = i * 2.0 + k * 0.01
        gt[k, :, 1] = 0.1 * i * i
        vlm[k] = gt[k] + r
    return vlm, gt


def main(out_path):
    lines = []

    def add(func, args, expected):
        lines.append(f"{func} {' '.join(str(a) if isinstance(a, int) else h(a) for a in args)} = "
                     f"{' '.join(h(e) if not isinstance(e, int) else str(e) for e in expected)}")

    for x in np.concatenate([np.linspace(-38, 38, 153), [-1e-3, 1e-3, -0.7, 0.7, -0.71, 0.71, 8.3, -8.3]]):
        add("ndtr", [x], [special.ndtr(x)])
    ps = np.concatenate([10.0 ** -np.arange(1, 300, 7.3), [0.5, 0.3, 0.1, 0.02425, 0.025, 0.7, 0.9, 0.975],
                         1 - 10.0 ** -np.arange(1, 16, 1.0)])
    for p in ps:
        add("ndtri", [p], [special.ndtri(p)])

    for x in np.concatenate([np.linspace(0.0, 3.0, 61), [0.04, 0.041, 0.05, 0.1, 0.5, 0.8199, 0.82, 0.8201, 5, 8]]):
        add("kolmogorov", [x], [special.kolmogorov(x)])
        add("kolmogc", [x], [stats.kstwobign.cdf(x)])
    for p in [1e-12, 1e-6, 0.001, 0.01, 0.05, 0.1, 0.25, 0.5, 0.75, 0.9, 0.95, 0.99, 0.999999]:
        add("kolmogi", [p], [special.kolmogi(p)])

    for n in [1, 2, 3, 5, 6, 10, 20, 50, 100, 140, 141, 500, 1600, 10000]:
        for d in np.concatenate([np.linspace(0.0, 1.0, 41), [0.5 / n, 1.0 / n, 1.5 / n, 1 - 1.0 / n, 0.5]]):
            d = float(min(max(d, 0.0), 1.0))
            add("smirnov", [n, d], [special.smirnov(n, d)])
        for p in [0.001, 0.05, 0.5, 0.9]:
            add("smirnovi", [n, p], [special.smirnovi(n, p)])

    for n in [1, 2, 3, 4, 5, 6, 8, 10, 12, 20, 32, 50, 100, 139, 140, 141, 200, 500, 1000, 1600, 5000, 10000]:
        ds = set()
        for r in np.linspace(0.0, 1.0, 51):
            ds.add(float(r))
        for t in [0.4, 0.5, 0.6, 0.75, 1.0, 1.2, 2.0, 3.5, n - 1.5, n - 1.0, n - 0.5]:
            ds.add(t / n)
        for nx2 in [0.1, 0.5, 0.754, 0.755, 1.5, 2.19, 2.21, 3.9, 4.1, 10, 17.9, 18.1, 100, 369, 371]:
            ds.add(float(np.sqrt(nx2 / n)))
        for c in [0.5, 1.0, 1.39, 1.41, 2.0]:  # n x^1.5 around the DMTW/Pelz-Good cut-off
            ds.add(float((c / n) ** (2 / 3)))
        for d in sorted(ds):
            if 0.0 <= d <= 1.0:
                add("kstwo_cdf", [n, d], [stats.kstwo.cdf(d, n)])
                add("kstwo_sf", [n, d], [stats.kstwo.sf(d, n)])

    # Tests on Philox samples: normal, shifted, and lognormal data, every alternative and method.
    for seed, n, kind in [(1, 6, "normal"), (2, 10, "normal"), (3, 10, "shifted"), (4, 40, "lognormal"),
                          (5, 100, "normal"), (6, 139, "shifted"), (7, 500, "normal"), (8, 2000, "lognormal")]:
        z = vdt_random.PhiloxStream(seed).normal_double(n)
        x = {"normal": z, "shifted": z + 0.3, "lognormal": np.exp(z)}[kind]
        for alt in ["two-sided", "less", "greater"]:
            for method in ["auto", "exact", "asymp", "approx"]:
                if alt != "two-sided" and method in ("asymp", "approx"):
                    continue
                r = stats.ks_1samp(x, special.ndtr, alternative=alt, method=method)
                add(f"ks_1samp:{kind}:{alt}:{method}", [seed, n],
                    [r.statistic, r.pvalue, r.statistic_location, int(r.statistic_sign)])
        for ddof in (0, 1):
            m, s = x.mean(), x.std(ddof=ddof)
            r = stats.ks_1samp(x, lambda v: special.ndtr((v - m) / s))
            add(f"ks_fitted:{kind}:{ddof}", [seed, n], [r.statistic, r.pvalue])

    # Lilliefors (statsmodels 0.13) from n = 4 to 5000, both p-value methods, normal data (the
    # interpolated interior and the 0.99 clip), heavy-tailed and lognormal data (the 0.001 clip).
    from statsmodels.stats.diagnostic import lilliefors
    for seed, n, kind in [(11, 4, "normal"), (12, 5, "normal"), (13, 6, "normal"), (14, 6, "lognormal"),
                          (15, 7, "shifted"), (16, 13, "lognormal"), (17, 22, "normal"), (18, 33, "lognormal"),
                          (19, 64, "normal"), (20, 150, "lognormal"), (21, 399, "normal"), (22, 1600, "normal"),
                          (23, 1601, "lognormal"), (24, 2500, "normal"), (25, 5000, "normal"), (26, 5000, "cubed")]:
        z = vdt_random.PhiloxStream(seed).normal_double(n)
        x = {"normal": z, "shifted": z + 0.3, "lognormal": np.exp(z), "cubed": z ** 3}[kind]
        for method in ["table", "approx"]:
            d, p = lilliefors(x, dist="norm", pvalmethod=method)
            add(f"lilliefors:{kind}:{method}", [seed, n], [d, p])
    # Two-sample tests: equal and unequal sizes, every alternative, exact and asymptotic.
    for seed, n1, n2, shift in [(31, 5, 5, 0.0), (32, 6, 8, 0.5), (33, 10, 10, 0.3), (34, 7, 13, 0.0),
                                (35, 50, 60, 0.2), (36, 100, 100, 0.1), (37, 200, 150, 0.0), (38, 40, 25, 1.0),
                                (39, 1000, 900, 0.05), (40, 3, 1, 0.0)]:
        x = vdt_random.PhiloxStream(seed).normal_double(n1)
        y = vdt_random.PhiloxStream(seed, 1).normal_double(n2) + shift
        for alt in ["two-sided", "less", "greater"]:
            for method in ["auto", "exact", "asymp"]:
                r = stats.ks_2samp(x, y, alternative=alt, method=method)
                add(f"ks_2samp:{alt}:{method}", [seed, n1, n2, shift],
                    [r.statistic, r.pvalue, r.statistic_location, int(r.statistic_sign)])

    # The Table I report on synthetic paths (report_paths() is mirrored in tests/stats).
    paths = 400
    vlm, gt = report_paths(paths)
    res = vlm - gt
    counts = {"paper": [0, 0, 0], "lilliefors": [0, 0, 0]}
    untestable = [0, 0]
    for k in range(paths):
        ok = {"paper": [False, False], "lilliefors": [False, False]}
        for c in range(2):
            x = res[k, :, c]
            if np.all(x == x[0]):
                untestable[c] += 1
                continue
            m, sd = x.mean(), x.std(ddof=0)
            ok["paper"][c] = stats.kstest(x, "norm", args=(m, sd)).pvalue >= 0.05
            ok["lilliefors"][c] = lilliefors(x, dist="norm", pvalmethod="table")[1] >= 0.05
        for t in counts:
            counts[t][0] += ok[t][0]
            counts[t][1] += ok[t][1]
            counts[t][2] += ok[t][0] and ok[t][1]
    flat = res.reshape(paths, -1)
    add("report", [paths], [int(v) for v in untestable + counts["paper"] + counts["lilliefors"]])
    add("report_mean", [paths], list(flat.mean(axis=0)))
    add("report_cov", [paths], list(np.cov(flat, rowvar=False, ddof=1).reshape(-1)))

    open(out_path, "w").write("\n".join(lines) + "\n")
    print(f"{len(lines)} reference cases -> {out_path}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
