"""The firmware C example (examples/firmware/main.c over the C API of vdt_firmware.h), end to end:

  python3 check_c_api.py PLAN NOMALLOC DEMO OUT_DIR X86_PLAN [--cross]

- the compiled-in sample scene is planned (exit 0) and the plan matches vdt_demo's plan of the same
  scene, which sample_scene.h records (tolerance below);
- the same scene read from files (vdt_demo --write-inputs: bev.npy, answer.txt) gives the same plan
  bit for bit; natively, the sample_scene.h vdt_demo writes today is the committed one (in a cross
  build vdt_demo's own float kernels differ: the largest difference of its grid is printed);
- vdt_firmware_nomalloc (every allocation function wrapped to abort, linked statically) prints the
  same plan, and dies naming malloc when told to allocate (so the wrapping is in force);
- bad input: a broken answer plans from the fallback (exit 1, the parser's message), a NaN in the
  grid, a wrong .npy shape, a truncated .npy and unknown options are errors (exit 2) naming what;
- the plan equals the x86-64 one (X86_PLAN, tests/firmware/plan_x86_64.txt: `vdt_firmware_plan --hex`
  on x86-64), bit for bit; on x86-64 that says the file is current, in a cross build that the
  platforms agree. The largest difference is printed either way.
"""
import os
import re
import struct
import subprocess
import sys

import numpy as np


def run(args, expect_rc):
    p = subprocess.run(args, capture_output=True, text=True, timeout=600)
    if p.returncode != expect_rc:
        raise SystemExit(f"FAIL: {' '.join(args)} exited {p.returncode}, expected {expect_rc}\n"
                         f"stdout: {p.stdout}\nstderr: {p.stderr}")
    return p


def hex_plan(text):
    rows = re.findall(r"^\s+\d\.\d s\s+(\S+) (\S+)$", text, re.M)
    if len(rows) != 6:
        raise SystemExit(f"FAIL: expected 6 waypoints in the output, got:\n{text}")
    return np.array([[float.fromhex(x), float.fromhex(y)] for x, y in rows], dtype=np.float64)


def sample_plan(header_path):
    text = open(header_path).read()
    body = re.search(r"vdt_fw_sample_plan\[12\] = \{([^}]*)\}", text).group(1)
    return np.array([float.fromhex(v.strip().rstrip("f")) for v in body.split(",")]).reshape(6, 2)


def write_npy(path, array):
    np.save(path, array)


def check_no_heap(nomalloc, ours):
    p = run([nomalloc, "--hex"], 0)
    if not np.array_equal(hex_plan(p.stdout), ours):
        raise SystemExit("FAIL: vdt_firmware_nomalloc planned differently")
    p = run([nomalloc, "--allocate"], 134)
    if "allocation by malloc" not in p.stderr:
        raise SystemExit(f"FAIL: the wrapped malloc did not refuse: {p.stderr}")
    print("vdt_firmware_nomalloc: the same plan with every allocation function wrapped to abort (and --allocate dies)")


def main(plan, nomalloc, demo, out, x86_plan, cross=None):
    os.makedirs(out, exist_ok=True)
    here = os.path.dirname(os.path.abspath(__file__))
    header = os.path.join(here, "..", "..", "examples", "firmware", "sample_scene.h")

    # 1. The compiled-in sample, against vdt_demo's plan of the same scene. The demo's policy is
    # Owned with packed weights and Eigen's kernels, the firmware's Borrowed on torch's layout with
    # the plain loops and no FMA contraction: the same float math summed in other orders. Ten
    # Euler steps of a 4-block network, each re-rounding ~1e-7 relative, leave about 1e-6 m on
    # waypoints of up to 40 m; 1e-4 m is a hundred times that and still far below anything a
    # planner could notice (the plan's error against the ground truth is ~0.4 m).
    p = run([plan, "--hex"], 0)
    ours = hex_plan(p.stdout)
    demo_plan = sample_plan(header)
    diff = np.abs(ours - demo_plan).max()
    print(f"sample scene: firmware plan vs vdt_demo's, max |diff| = {diff:.3g} m")
    if not diff <= 1e-4:
        raise SystemExit(f"FAIL: the firmware plan differs from vdt_demo's by {diff} m\n{ours}\n{demo_plan}")

    # 2. The same scene from files.
    run([demo, "--quick", "--svg", os.path.join(out, "demo.svg"), "--write-inputs", out], 0)
    bev, answer = os.path.join(out, "bev.npy"), os.path.join(out, "answer.txt")
    speed = re.search(r"vdt_fw_sample_ego_speed = (\S+)f;", open(header).read()).group(1)
    files = hex_plan(run([plan, "--hex", "--bev", bev, "--answer", answer, "--speed", str(float.fromhex(speed))], 0).stdout)
    if not np.array_equal(files, ours):
        raise SystemExit(f"FAIL: the scene read from files plans differently:\n{files}\n{ours}")
    print("the same scene from bev.npy + answer.txt: the same plan, bit for bit")
    written = open(os.path.join(out, "sample_scene.h")).read()
    if cross is None:
        if written != open(header).read():
            raise SystemExit("FAIL: examples/firmware/sample_scene.h is stale: `vdt_demo --write-inputs DIR` writes "
                             f"another one ({out}/sample_scene.h); copy it over")
        print("examples/firmware/sample_scene.h is what vdt_demo --write-inputs writes today")
    else:
        committed = np.load(bev)  # this platform's grid, against the x86-64 one compiled in
        body = re.search(r"vdt_fw_sample_bev\[8 \* 50 \* 50\] = \{([^}]*)\}", open(header).read()).group(1)
        x86 = np.array([float.fromhex(v.strip().rstrip("f")) if v.strip() != "0" else 0.0
                        for v in body.split(",") if v.strip()]).reshape(8, 50, 50)
        print(f"vdt_demo's BEV grid here vs x86-64's: max |diff| {np.abs(committed - x86).max():.3g}")

    # 3. No allocation anywhere.
    if nomalloc == "-":
        print("vdt_firmware_nomalloc: not in this build (a sanitizer build cannot link statically and replaces the "
              "allocator); dev and aarch64 run it")
    else:
        check_no_heap(nomalloc, ours)

    # 4. Bad input.
    broken = os.path.join(out, "broken.txt")
    open(broken, "w").write('{"detections": [}\n')
    p = run([plan, "--bev", bev, "--answer", broken, "--speed", "10"], 1)
    if "did not parse" not in p.stderr or "line 1" not in p.stderr:
        raise SystemExit(f"FAIL: the fallback is not explained: {p.stderr}")
    grid = np.load(bev)
    nan = grid.copy()
    nan[3, 10, 20] = np.nan
    write_npy(os.path.join(out, "nan.npy"), nan)
    p = run([plan, "--bev", os.path.join(out, "nan.npy"), "--answer", answer], 2)
    if "NaN" not in p.stderr and "nan" not in p.stderr:
        raise SystemExit(f"FAIL: a NaN in the grid is not named: {p.stderr}")
    write_npy(os.path.join(out, "shape.npy"), grid[:, :, :49].copy())
    p = run([plan, "--bev", os.path.join(out, "shape.npy"), "--answer", answer], 2)
    if "(8, 50, 50)" not in p.stderr:
        raise SystemExit(f"FAIL: a wrong shape is not named: {p.stderr}")
    data = open(bev, "rb").read()
    open(os.path.join(out, "short.npy"), "wb").write(data[: len(data) - 100])
    p = run([plan, "--bev", os.path.join(out, "short.npy"), "--answer", answer], 2)
    if "truncated" not in p.stderr:
        raise SystemExit(f"FAIL: a truncated grid is not named: {p.stderr}")
    run([plan, "--speed"], 2)
    run([plan, "--bogus"], 2)
    p = run([plan, "--speed", "nan"], 2)
    print("bad input: broken answer -> fallback (exit 1); NaN, wrong shape, truncated file, bad options -> exit 2 naming it")

    # 5. Cross-platform: this build's plan against x86-64's.
    if True:
        ref = hex_plan(open(x86_plan).read())
        d = np.abs(ours - ref)
        ulps = np.abs(ours.astype(np.float32).view(np.int32).astype(np.int64) - ref.astype(np.float32).view(np.int32))
        print(f"against x86-64 (tests/firmware/plan_x86_64.txt): max |diff| {d.max():.3g} m, {int(ulps.max())} ulp")
        if not np.array_equal(ours, ref):
            raise SystemExit(f"FAIL: the plan differs from x86-64's:\n{ours}\n{ref}")
    print("ok")


if __name__ == "__main__":
    main(*sys.argv[1:])
