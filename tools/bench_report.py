#!/usr/bin/python3
"""Turns Catch2 v2 XML benchmark results into the BENCHMARKS.md tables.

usage: bench_report.py RESULT.xml [RESULT.xml ...] [PEER.json ...]

Each file is one run of one benchmark executable (`-r xml`). A benchmark that appears in several
runs is summarised by the median over runs of Catch2's per-run mean, so one disturbed run does
not move the table. Ratios compare ours and the peer from the same runs.
"""
import os
import re
import statistics
import sys
import xml.etree.ElementTree as ET


def load(paths):
    """{executable: {benchmark: (median of per-run means in ns, number of runs)}}"""
    times = {}
    for path in paths:
        if path.endswith("_facts.json"):  # arithmetic a benchmark wrote (planner_facts.json)
            import json
            times.setdefault("facts_" + os.path.basename(path)[:-len("_facts.json")], {}).update(
                {k: [v] for k, v in json.load(open(path)).items()})
            continue
        if path.endswith(".json"):  # Python peers: {name: median seconds}
            import json
            # io_peer.json -> "python", <module>_peer.json -> "python_<module>"
            module = os.path.basename(path).split("_peer")[0]
            peers = times.setdefault("python" if module == "io" else "python_" + module, {})
            for name, sec in json.load(open(path)).items():
                peers.setdefault(name, []).append(sec * 1e9)
            continue
        root = ET.parse(path).getroot()
        exe = times.setdefault(root.get("name"), {})
        for res in root.iter("BenchmarkResults"):
            mean = float(res.find("mean").get("value"))  # nanoseconds
            exe.setdefault(res.get("name"), []).append(mean)
    return {exe: {name: (statistics.median(v) if not isinstance(v[0], str) else v[0], len(v))
                  for name, v in bench.items()}
            for exe, bench in times.items()}


def gemm_table(t):
    sizes = sorted({int(m.group(1)) for n in t for m in [re.match(r"eigen gemm (\d+)$", n)] if m})
    if not sizes:
        return []
    rows = ["| n | Eigen | Eigen GFLOP/s | torch::mm | torch GFLOP/s | torch time / Eigen time |",
            "|---:|---:|---:|---:|---:|---:|"]
    for n in sizes:
        e = t[f"eigen gemm {n}"][0]
        flops = 2.0 * n ** 3
        cells = [str(n), fmt_time(e), f"{flops / e:.1f}"]
        tm = t.get(f"torch::mm {n}")
        if tm:
            cells += [fmt_time(tm[0]), f"{flops / tm[0]:.1f}", f"{tm[0] / e:.2f}"]
        else:
            cells += ["-", "-", "-"]
        rows.append("| " + " | ".join(cells) + " |")
    return rows


def bandwidth_table(t):
    rows = []
    for name, size in (("memcpy 64MiB", 64 << 20), ("memset 64MiB", 64 << 20), ("memcpy 4MiB (L3)", 4 << 20),
                       ("read 4MiB (L3)", 4 << 20)):
        if name in t:
            gbps = size / t[name][0]
            rows.append(f"| {name} | {fmt_time(t[name][0])} | {gbps:.1f} GB/s |")
    if rows:
        rows = ["| operation | time | bytes written (read: bytes read) per second |", "|---|---:|---:|"] + rows
    return rows


def io_table(ours, peers):
    base = ours.get("vdt read+parse+bind")
    if not base:
        return []
    rows = ["| loader | time | time / vdt read+parse+bind |", "|---|---:|---:|"]
    for name in ("vdt read+parse+bind", "vdt parse+bind (in memory)", "vdt parse only (in memory)"):
        if name in ours:
            rows.append(f"| {name} | {fmt_time(ours[name][0])} | {ours[name][0] / base[0]:.3f} |")
    for name, (ns, _) in peers.items():
        rows.append(f"| {name} | {fmt_time(ns)} | {ns / base[0]:.1f} |")
    return rows


def stats_table(ours, peers):
    base = next(((k, v) for k, v in ours.items() if k.startswith("vdt report")), None)
    if not base:
        return []
    rows = ["| implementation | time | time / vdt report |", "|---|---:|---:|"]
    for name, (ns, _) in ours.items():
        rows.append(f"| {name} | {fmt_time(ns)} | {ns / base[1][0]:.2f} |")
    for name, (ns, _) in peers.items():
        rows.append(f"| {name} | {fmt_time(ns)} | {ns / base[1][0]:.0f} |")
    return rows


def diffusion_table(ours, peers):
    rows = ["| operation | vdt | torch (Python) | torch time / vdt time |", "|---|---:|---:|---:|"]
    for name, (ns, _) in ours.items():
        peer = peers.get(name)
        cells = [name, fmt_time(ns)] + ([fmt_time(peer[0]), f"{peer[0] / ns:.0f}"] if peer else ["-", "-"])
        rows.append("| " + " | ".join(cells) + " |")
    return rows if ours else []


def nn_flops(name):
    """Multiply-add FLOPs of one nn benchmark, from its name (the GEMM-like work only)."""
    m = re.match(r"linear (\d+)x(\d+), (\d+) tokens", name)
    if m:
        i, o, t = map(int, m.groups())
        return 2 * t * i * o
    fixed = {"mlp 128-512-128, d=128, 8 tokens": 2 * 2 * 8 * 128 * 512,
             "self-attention h=8, d=128, 8 tokens": 2 * 8 * 128 * 4 * 128 + 2 * 2 * 8 * 8 * 128,
             "DiT block h=8, d=128, 8 tokens": 2 * 128 * 6 * 128 + 2 * 8 * 128 * 4 * 128 + 2 * 2 * 8 * 8 * 128
             + 2 * 2 * 8 * 128 * 512,
             "final layer 128->2, d=128, 8 tokens": 2 * 128 * 256 + 2 * 8 * 128 * 2,
             "timestep embedder 256->128": 2 * 256 * 128 + 2 * 128 * 128,
             "conv2d 3x3 64->64 stride 2, 64x64": 2 * 64 * 32 * 32 * 64 * 9}
    if name in fixed:
        return fixed[name]
    m = re.search(r"d=(\d+) h=\d+, (\d+) tokens, (\d+) cond", name)
    if not m:
        return None
    d, t, n = map(int, m.groups())
    kv = 0 if "cached" in name else 2 * n * d * 2 * d
    cross = 2 * t * d * d * 2 + 2 * 2 * t * n * d + kv
    if name.startswith("cross-attention"):
        return cross
    return 2 * d * 9 * d + (2 * t * d * 3 * d + 2 * 2 * t * t * d + 2 * t * d * d) + cross + 2 * 2 * t * d * 4 * d


def nn_table(t):
    peak = t.get("eigen gemm 256")
    if not peak:
        return []
    peak_gflops = 2 * 256 ** 3 / peak[0]
    rows = [f"| operation | vdt | LibTorch | LibTorch time / vdt time | vdt GFLOP/s | fraction of Eigen's GEMM peak ({peak_gflops:.0f} GFLOP/s) |",
            "|---|---:|---:|---:|---:|---:|"]
    for name, (ns, _) in t.items():
        if not name.startswith("vdt "):
            continue
        op = name[4:]
        # The peer doing the same work; a cached-K/V step is also set against LibTorch's block as
        # torch.nn.MultiheadAttention runs it (the condition tokens' K/V recomputed every call).
        peers = [("", "torch " + op.replace(" (cached K/V)", "") if "(step," not in op else "torch " + op)]
        if "(step, cached K/V)" in op:
            peers.append((" against LibTorch recomputing K/V", "torch " + op.replace(" (step, cached K/V)", " (with K/V)")))
        flops = nn_flops(op)
        for label, peer_name in peers:
            peer = t.get(peer_name)
            cells = [op + label, fmt_time(ns), fmt_time(peer[0]) if peer else "-", f"{peer[0] / ns:.1f}" if peer else "-",
                     f"{flops / ns:.1f}" if flops else "-", f"{flops / ns / peak_gflops:.0%}" if flops else "-"]
            rows.append("| " + " | ".join(cells) + " |")
    return rows


def plain_table(t):
    """Any other executable's benchmarks, in their order, against the first one."""
    if not t:
        return []
    first = next(iter(t.values()))[0]
    rows = ["| benchmark | time | time / first row |", "|---|---:|---:|"]
    for name, (ns, _) in t.items():
        rows.append(f"| {name} | {fmt_time(ns)} | {ns / first:.2f} |")
    return rows


def planner_tables(t, peers, facts):
    """The planner (bench/planner.cpp): times, FLOP rates against the Linear and GEMM peaks of the same
    run, the ratios the issue targets, the compute and cache-bandwidth floors, and the footprint."""
    base = t.get("vdt plan from BEV tokens")
    if not base or not facts:
        return []
    f = {k: v[0] for k, v in facts.items()}
    steps, k = f["steps"], f["batch"]
    plan_flops = steps * f["step_flops"] + f["kv_flops"]
    flops = {"vdt plan from BEV tokens": plan_flops, "vdt plan from BEV grid (BFC inside)": plan_flops + f["bfc_flops"],
             "vdt BFC alone (grid to tokens)": f["bfc_flops"],
             "vdt plan_batch K=16": k * steps * f["step_flops"] + f["kv_flops"],
             "vdt 16 single plans (renoised)": k * plan_flops}
    linear = t.get("vdt linear 256x256, 64 tokens")
    gemm = t.get("eigen gemm 256")
    linear_gflops = 2 * 64 * 256 * 256 / linear[0] if linear else None
    gemm_gflops = 2 * 256 ** 3 / gemm[0] if gemm else None
    rows = [f"| operation | time | time / vdt plan from tokens | GFLOP/s | of our Linear peak ({linear_gflops or 0:.0f} GFLOP/s) "
            f"| of Eigen's GEMM ({gemm_gflops or 0:.0f} GFLOP/s) |", "|---|---:|---:|---:|---:|---:|"]
    entries = [(name, ns) for name, (ns, _) in t.items() if name.startswith(("vdt plan", "vdt BFC", "vdt 16", "torch"))]
    entries += [(name, ns) for name, (ns, _) in peers.items()]
    for name, ns in entries:
        fl = flops.get(name)
        rate = fl / ns if fl else None
        cells = [name, fmt_time(ns), f"{ns / base[0]:.2f}", f"{rate:.1f}" if rate else "-",
                 f"{rate / linear_gflops:.0%}" if rate and linear_gflops else "-",
                 f"{rate / gemm_gflops:.0%}" if rate and gemm_gflops else "-"]
        rows.append("| " + " | ".join(cells) + " |")
    out = [("Planner, " + f["config"] + ", float, one thread", rows)]

    ratios = ["| ratio | value | target |", "|---|---:|---:|"]
    def ratio(label, num, den, target):
        a, b = t.get(num) or peers.get(num), t.get(den) or peers.get(den)
        if a and b:
            ratios.append(f"| {label} | {a[0] / b[0]:.2f} | {target} |")
    ratio("frozen TorchScript (C++) / vdt plan from tokens", "torchscript frozen plan from BEV tokens",
          "vdt plan from BEV tokens", ">= 15")
    ratio("frozen TorchScript (Python) / vdt plan from tokens", "python torchscript frozen plan", "vdt plan from BEV tokens", "")
    ratio("eager PyTorch (Python) / vdt plan from tokens", "python eager plan", "vdt plan from BEV tokens", "")
    ratio("LibTorch (ATen ops) / vdt plan from tokens", "torch plan from BEV tokens", "vdt plan from BEV tokens", "")
    ratio("16 single plans / plan_batch K=16", "vdt 16 single plans (renoised)", "vdt plan_batch K=16", ">= 2")
    ratio("LibTorch K=16 / vdt plan_batch K=16", "torch plan K=16 (one batched call)", "vdt plan_batch K=16", "")
    if base:
        ratios.append(f"| vdt plan from tokens | {fmt_time(base[0])} | <= 1 ms |")
    out.append(("Planner targets (same run)", ratios))

    read = t.get("read 4MiB (L3)")
    l3 = (4 << 20) / read[0] if read else None  # bytes per ns = GB/s
    step_bytes = f["step_weight_bytes"] + f["step_cache_bytes"]
    bounds = ["| quantity | value |", "|---|---:|"]
    bounds.append(f"| FLOPs per plan from tokens (10 steps + K/V once; adaLN and TSE precomputed) | {plan_flops / 1e6:.1f} M |")
    bounds.append(f"| of which one step / the K/V precompute | {f['step_flops'] / 1e6:.2f} M / {f['kv_flops'] / 1e6:.1f} M |")
    bounds.append(f"| adaLN + TSE per step, removed by the precompute | {f['adaln_flops'] / 1e6:.2f} M FLOPs, "
                  f"{f['adaln_weight_bytes'] / 1e6:.2f} MB of weights |")
    bounds.append(f"| weights + K/V caches read per step | {f['step_weight_bytes'] / 1e6:.2f} MB + "
                  f"{f['step_cache_bytes'] / 1e6:.2f} MB = {step_bytes / 1e6:.2f} MB |")
    if linear_gflops:
        bounds.append(f"| compute floor at our Linear peak | {fmt_time(plan_flops / linear_gflops)} |")
    if gemm_gflops:
        bounds.append(f"| compute floor at Eigen's GEMM | {fmt_time(plan_flops / gemm_gflops)} |")
    if l3:
        bounds.append(f"| cache-resident read rate (read 4MiB) | {l3:.1f} GB/s |")
        bounds.append(f"| weight-stream floor, {steps} steps at that rate | {fmt_time(steps * step_bytes / l3)} |")
    out.append(("Planner arithmetic and floors", bounds))

    foot = ["| memory | bytes |", "|---|---:|",
            f"| weights (every tensor once, float) | {f['weights_bytes']:,.0f} |",
            f"| sizeof(Policy) (Owned: torch layout + packed copies, schedules, modulation tables) | {f['policy_bytes']:,.0f} |",
            f"| workspace_size(1) | {f['workspace_1_bytes']:,.0f} |",
            f"| workspace_size(16) | {f['workspace_16_bytes']:,.0f} |"]
    out.append(("Planner footprint", foot))

    stages = [(name, ns) for name, (ns, _) in t.items() if name.startswith("pipeline ")]
    run = t.get("pipeline run (whole frame)")
    if stages and run:
        rows = ["| stage | time | share of the whole frame |", "|---|---:|---:|"]
        rows += [f"| {name[len('pipeline '):]} | {fmt_time(ns)} | {ns / run[0]:.0%} |" for name, ns in stages]
        out.append(("Pipeline per frame, LSS config, stage by stage", rows))
    return out


def fmt_time(ns):
    for unit, scale in (("s", 1e9), ("ms", 1e6), ("µs", 1e3)):
        if ns >= scale:
            return f"{ns / scale:.3g} {unit}"
    return f"{ns:.3g} ns"


def main(paths):
    if not paths:
        print(__doc__, file=sys.stderr)
        return 2
    results = load(paths)
    # GEMM ratios come from the peer executable, where Eigen and torch ran side by side.
    gemm = results.get("vdt_bench_torch_mm") or results.get("vdt_bench_machine", {})
    machine = results.get("vdt_bench_machine", {})
    io_ours = results.get("vdt_bench_io", {})
    for title, t, rows in (("GEMM, float, one thread", gemm, gemm_table(gemm)),
                           ("Memory bandwidth", machine, bandwidth_table(machine)),
                           ("Checkpoint load, 6.3 MB", io_ours, io_table(io_ours, results.get("python", {}))),
                           ("Table I report, 111,384 paths x 2 coordinates", results.get("vdt_bench_stats", {}),
                            stats_table(results.get("vdt_bench_stats", {}), results.get("python_stats", {}))),
                           ("nn blocks against LibTorch, float, one thread", results.get("vdt_bench_torch_nn", {}),
                            nn_table(results.get("vdt_bench_torch_nn", {}))),
                           ("Scheduler steps, float, one thread", results.get("vdt_bench_diffusion", {}),
                            diffusion_table(results.get("vdt_bench_diffusion", {}), results.get("python_diffusion", {})))):
        if rows:
            print_table(title, t, rows)
    planner = results.get("vdt_bench_planner", {})
    for title, rows in planner_tables(planner, results.get("python_planner", {}), results.get("facts_planner", {})):
        print_table(title, planner, rows)
    # Executables without a table of their own (a new benchmark shows up before it gets one).
    tabled = {"vdt_bench_torch_mm", "vdt_bench_machine", "vdt_bench_io", "vdt_bench_stats", "vdt_bench_torch_nn",
              "vdt_bench_diffusion", "python", "python_stats", "python_diffusion", "python_planner", "facts_planner"}
    if planner and results.get("facts_planner"):
        tabled.add("vdt_bench_planner")
    for exe, t in results.items():
        if exe not in tabled and t:
            print_table(exe, t, plain_table(t))
    return 0


def print_table(title, t, rows):
    runs = max(n for _, n in t.values())
    print(f"{title} (median over {runs} runs of Catch2's mean per run):\n")
    print("\n".join(rows) + "\n")


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
