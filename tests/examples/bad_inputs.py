#!/usr/bin/python3
"""Throws bad inputs (and a few good ones) at every example program.

usage: bad_inputs.py BIN_DIR WORK_DIR CXX INCLUDE_DIR [-k SUBSTRING] [--list]

BIN_DIR holds the example programs, WORK_DIR receives the generated bad files, CXX and
INCLUDE_DIR compile a header written by vdt_embed_weights. Every case asserts that the program
did not crash (no signal), raised no sanitizer report, did not hang (a per-case timeout), exited
with the expected status (2 usage, 1 bad input or failed write, 0 success) and, for a failure,
named the cause on stderr. Good cases check their output too.
"""
import concurrent.futures
import json
import os
import re
import struct
import subprocess
import sys
import time

# Seconds per case; generous for ASan on a loaded machine, short enough to flag a hang. A cross
# build's ctest sets VDT_BAD_INPUTS_TIMEOUT to 120 (every program runs under qemu-user), the sanitizer
# build's to 60 (-O0, instrumented; tests/CMakeLists.txt).
TIMEOUT = int(os.environ.get("VDT_BAD_INPUTS_TIMEOUT", "20"))
SANITIZER_MARKS = ("runtime error", "AddressSanitizer", "LeakSanitizer", "UndefinedBehaviorSanitizer")


class Case:
    def __init__(self, name, prog, args, rc, err=None, stdin=b"", stdout=None, check=None):
        self.name, self.prog, self.args, self.rc, self.err = name, prog, list(args), rc, err
        self.stdin, self.stdout, self.check = stdin, stdout, check


# ---- writers of bad files --------------------------------------------------------------------------

def npy_bytes(descr, shape, data=b"", fortran=False):
    """An .npy (version 1.0) with any shape, even one numpy itself would refuse to allocate."""
    shape_text = "(" + "".join(f"{s}, " if len(shape) == 1 else f"{s}," for s in shape).rstrip(",") + ")"
    if len(shape) == 1:
        shape_text = f"({shape[0]},)"
    header = f"{{'descr': '{descr}', 'fortran_order': {fortran}, 'shape': {shape_text}, }}"
    header += " " * ((64 - (10 + len(header) + 1) % 64) % 64) + "\n"
    return b"\x93NUMPY\x01\x00" + struct.pack("<H", len(header)) + header.encode("latin-1") + data


def f32(values):
    return struct.pack(f"<{len(values)}f", *values)


def f64(values):
    return struct.pack(f"<{len(values)}d", *values)


def safetensors_bytes(tensors, metadata=None, raw_names=False):
    """tensors: [(name, dtype, shape, bytes)]; names are JSON string bodies when raw_names."""
    header, data = {}, b""
    entries = []
    for name, dtype, shape, blob in tensors:
        key = name if raw_names else json.dumps(name)[1:-1]
        entries.append(f'"{key}": {{"dtype": "{dtype}", "shape": {json.dumps(shape)}, '
                       f'"data_offsets": [{len(data)}, {len(data) + len(blob)}]}}')
        data += blob
    if metadata is not None:
        entries.insert(0, '"__metadata__": ' + json.dumps(metadata))
    text = ("{" + ", ".join(entries) + "}").encode()
    text += b" " * ((8 - len(text) % 8) % 8)
    return struct.pack("<Q", len(text)) + text + data


def make_files(work):
    os.makedirs(work, exist_ok=True)
    f = {}

    def put(name, blob):
        path = os.path.join(work, name)
        with open(path, "wb") as out:
            out.write(blob)
        f[name] = path

    d = 128
    rows = [[((i * 7 + j * 3) % 17 - 8) / 8.0 for j in range(d)] for i in range(8)]
    put("x8.npy", npy_bytes("<f4", (8, d), f32(sum(rows, []))))
    put("x8_f64.npy", npy_bytes("<f8", (1, 8, d), f64(sum(rows, []))))
    put("c.npy", npy_bytes("<f4", (d,), f32(rows[0])))
    put("ctx.npy", npy_bytes("<f4", (4, d), f32(sum(rows[:4], []))))
    put("zeros8.npy", npy_bytes("<f4", (8, d), f32([0.0] * (8 * d))))
    put("nan_x.npy", npy_bytes("<f4", (8, d), f32([float("nan")] + [0.5] * (8 * d - 1))))
    put("x_f64_past_float.npy", npy_bytes("<f8", (8, d), f64([0.5] * 9 + [1e300] + [0.5] * (8 * d - 10))))
    put("inf_c.npy", npy_bytes("<f4", (d,), f32([0.0] * 5 + [float("inf")] + [0.0] * (d - 6))))
    put("huge61.npy", npy_bytes("<f4", (2 ** 61, 0)))
    put("huge57.npy", npy_bytes("<f4", (2 ** 57, 0)))
    put("huge_rows128.npy", npy_bytes("<f4", (2 ** 57, 0, d)))
    put("wrap.npy", npy_bytes("<f4", (2 ** 32, 2 ** 32)))
    put("zero_rows.npy", npy_bytes("<f4", (0, d)))
    put("cols64.npy", npy_bytes("<f4", (8, 64), f32([0.0] * 512)))
    put("rows5000.npy", npy_bytes("<f4", (5000, d), b"\0" * (5000 * d * 4)))
    put("rank0.npy", npy_bytes("<f4", (), f32([1.0])))
    put("truncated.npy", npy_bytes("<f4", (8, d), f32([0.0] * 100)))
    put("trailing.npy", npy_bytes("<f4", (2,), f32([0.0] * 3)))
    put("header_only.npy", b"\x93NUMPY\x01\x00")
    put("not_npy.npy", b"hello, world\n" * 4)
    put("bad_dict.npy", b"\x93NUMPY\x01\x00" + struct.pack("<H", 54) + b"{'descr': '<f4', 'shape': (2,), }" + b" " * 19 + b"\n")
    put("empty.bin", b"")
    put("int_frac.npy", npy_bytes("<i8", (8, d), struct.pack(f"<{8 * d}q", *range(8 * d))))
    # Paths for vdt_ks_report: (paths, waypoints, 2)
    import random
    rng = random.Random(7)
    good = [rng.gauss(0, 1) for _ in range(40 * 6 * 2)]
    put("paths.npy", npy_bytes("<f8", (40, 6, 2), f64(good)))
    put("paths_zero.npy", npy_bytes("<f8", (40, 6, 2), f64([0.0] * 480)))
    put("paths_nan.npy", npy_bytes("<f8", (40, 6, 2), f64(good[:100] + [float("nan")] + good[101:])))
    put("paths_none.npy", npy_bytes("<f8", (0, 6, 2)))
    put("paths_huge61.npy", npy_bytes("<f8", (2 ** 61, 0, 2)))
    put("paths_huge57.npy", npy_bytes("<f8", (2 ** 57, 6, 0)))
    put("paths_wp3.npy", npy_bytes("<f8", (40, 3, 2), f64(good[:240])))
    put("paths_wp17.npy", npy_bytes("<f8", (10, 17, 2), f64([0.1] * 340)))
    put("paths_rank2.npy", npy_bytes("<f8", (40, 12), f64(good)))
    put("paths_30.npy", npy_bytes("<f8", (30, 6, 2), f64(good[:360])))
    csv = "\n".join(",".join(repr(v) for v in good[i * 12:(i + 1) * 12]) for i in range(40)) + "\n"
    put("paths.csv", csv.encode())
    put("paths_crlf.csv", csv.replace("\n", "\r\n").encode())
    put("csv_junk.csv", csv.replace("\n", "x\n", 3).encode())
    put("csv_nan.csv", ("nan," + csv[csv.index(",") + 1:]).encode())
    put("csv_inf.csv", csv.replace("\n", ",inf,1\n", 1).encode())
    put("csv_ragged.csv", (csv + "0.1,0.2\n").encode())
    put("csv_odd.csv", "\n".join(["0.1,0.2,0.3,0.4,0.5,0.6,0.7,0.8,0.9"] * 5).encode())
    put("csv_empty_field.csv", csv.replace(",", ",,", 1).encode())
    put("csv_nul.csv", csv.encode().replace(b"\n", b"\0\n", 2))
    put("csv_empty.csv", b"")
    put("csv_one_path.csv", csv.split("\n")[0].encode() + b"\n")
    put("paths_100.csv", (csv * 2 + "\n".join(csv.split("\n")[:20]) + "\n").encode())
    put("csv_long_line.csv", (csv + "1," * 700000 + "1\n").encode())
    put("csv_hex_words.csv", csv.replace(repr(good[0]), "0x", 1).encode())
    # Safetensors
    one = f32([1.0, 2.0, 3.0])
    put("good.safetensors", safetensors_bytes([("w", "F32", [3], one), ("b", "F64", [2], f64([0.5, -0.5]))],
                                              metadata={"format": "pt"}))
    weird = ['quote"d', "back\\slash", "tab\tname", "new\nline", "q??/mark", "ünïcode", "ctrl\x01\x1f", "sl/ash"]
    put("weird_names.safetensors", safetensors_bytes([(n, "F32", [3], one) for n in weird],
                                                     metadata={'k"ey': 'va\\l"ue\n', "x": "</script>"}))
    put("nul_name.safetensors", safetensors_bytes([("a\\u0000b", "F32", [3], one)], raw_names=True))
    put("st_huge61.safetensors", safetensors_bytes([("x", "F32", [2 ** 61, 0], b"")]))
    put("st_wrap.safetensors", safetensors_bytes([("x", "F32", [2 ** 32, 2 ** 32], b"")]))
    put("st_bad_offsets.safetensors", safetensors_bytes([("x", "F32", [3], b"\0" * 8)]))
    put("st_truncated.safetensors", safetensors_bytes([("x", "F32", [3], one)])[:-5])
    put("st_header_len.safetensors", struct.pack("<Q", 2 ** 63) + b"{}")
    put("st_dup.safetensors", safetensors_bytes([("x", "F32", [3], one), ("x", "F32", [3], one)]))
    put("st_empty.safetensors", safetensors_bytes([]))
    put("st_65536.safetensors", safetensors_bytes([(f"t{i}", "F32", [1], f32([float(i)])) for i in range(65536)]))
    put("st_bool_bytes.safetensors", safetensors_bytes([("mask", "BOOL", [4], bytes([0, 1, 2, 255]))]))
    put("st_nan.safetensors", safetensors_bytes([("w", "F32", [3], f32([float("nan"), 1.0, float("inf")]))]))
    put("st_wrong_weights.safetensors", safetensors_bytes([("in_proj_weight", "F32", [3], one)]))
    # MultiheadAttention's tensors under a 145-byte prefix, "out_proj.weight" stored as the
    # 159-byte cut "out_proj.weigh": a lookup of the cut name would bind it.
    long_prefix = "p" * 144 + "."
    put("st_mha_cut_name.safetensors", safetensors_bytes(
        [(long_prefix + n, "F32", s, f32([0.01] * (s[0] * (s[1] if len(s) > 1 else 1))))
         for n, s in [("in_proj_weight", [384, 128]), ("in_proj_bias", [384]), ("out_proj.weigh", [128, 128]),
                      ("out_proj.bias", [128])]]))
    sigma = safetensors_bytes([("residual_mean", "F64", [2], f64([0.1, 0.2])),
                               ("residual_cov", "F64", [2, 2], f64([1.0, 0.2, 0.2, 0.5]))])
    put("sigma.safetensors", sigma)
    put("sigma_nan.safetensors", safetensors_bytes([("residual_mean", "F64", [2], f64([0.1, 0.2])),
                                                    ("residual_cov", "F64", [2, 2], f64([float("nan"), 0, 0, 1]))]))
    put("sigma_shape.safetensors", safetensors_bytes([("residual_mean", "F64", [2], f64([0.1, 0.2])),
                                                      ("residual_cov", "F64", [3], f64([1, 0, 1]))]))
    put("sigma_missing.safetensors", safetensors_bytes([("residual_mean", "F64", [2], f64([0.1, 0.2]))]))
    put("sigma_huge.safetensors", safetensors_bytes([("residual_mean", "F64", [2 ** 61, 0], b""),
                                                     ("residual_cov", "F64", [2, 2], f64([1, 0, 0, 1]))]))
    put("noise_short.npy", npy_bytes("<f8", (3,), f64([0.1, 0.2, 0.3])))
    put("noise_nan.npy", npy_bytes("<f8", (200,), f64([float("nan")] * 200)))
    put("noise_good.npy", npy_bytes("<f8", (200,), f64([rng.gauss(0, 1) for _ in range(200)])))
    put("noise_huge.npy", npy_bytes("<f8", (2 ** 61, 0)))
    f["dir"] = os.path.join(work, "a_directory")
    os.makedirs(f["dir"], exist_ok=True)
    f["fifo"] = os.path.join(work, "a_fifo")
    if not os.path.exists(f["fifo"]):
        os.mkfifo(f["fifo"])
    f["missing"] = os.path.join(work, "does_not_exist.npy")
    f["no_dir_out"] = os.path.join(work, "no_such_dir", "out.file")
    f["out_dir"] = os.path.join(work, "out")
    os.makedirs(f["out_dir"], exist_ok=True)
    lift_splat_files(put)
    sft_files(put)  # vlm (sft)
    vlm_parse_files(put)  # vlm (fuzz)
    eval_files(put)  # eval (vdt_evaluate)
    plan_files(put)  # planner (plan)
    return f


def lift_splat_files(put):
    """LSS tensors for vdt_lift_splat: 2 cameras on the grid LS_GRID (D = 10, 4 x 11 features, C = 3)."""
    import math
    import random
    rng = random.Random(13)
    n, d, h, w, c = 2, 10, 4, 11, 3
    rots, trans, intrins = [], [], []
    for yaw, t in [(55.0, (1.52, 0.49, 1.51)), (0.0, (1.70, 0.016, 1.51))]:  # CAM_FRONT_LEFT, CAM_FRONT
        trans += list(t)
        intrins += [1266.4, 0.0, 816.3, 0.0, 1266.4, 491.5, 0.0, 0.0, 1.0]
        # camera -> ego: Rz(yaw) times CAM_FRONT's axes (z forward -> x, x right -> -y, y down -> -z)
        a = math.radians(yaw)
        ca, sa = math.cos(a), math.sin(a)
        rz = [[ca, -sa, 0.0], [sa, ca, 0.0], [0.0, 0.0, 1.0]]
        front = [[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]]
        rots += [sum(rz[i][k] * front[k][j] for k in range(3)) for i in range(3) for j in range(3)]
    post_rots = [0.22, 0.0, 0.0, 0.0, 0.22, 0.0, 0.0, 0.0, 1.0] * n
    post_trans = [0.0, -48.0, 0.0] * n
    logits = [rng.gauss(0, 1) for _ in range(n * d * h * w)]
    feats = [rng.gauss(0, 1) for _ in range(n * c * h * w)]

    def tensors(**change):
        t = {"rots": ("F32", [n, 3, 3], rots), "trans": ("F32", [n, 3], trans),
             "intrins": ("F32", [n, 3, 3], intrins), "post_rots": ("F32", [n, 3, 3], post_rots),
             "post_trans": ("F32", [n, 3], post_trans), "depth_logits": ("F32", [n, d, h, w], logits),
             "features": ("F32", [n, c, h, w], feats)}
        t.update(change)
        return safetensors_bytes([(k, v[0], v[1], f32(v[2])) for k, v in t.items() if v is not None],
                                 metadata={"dbound": "4,44,4", "final_dim": "128,352", "downsample": "32"})
    nan = float("nan")
    put("ls_good.safetensors", tensors())
    put("ls_f64.safetensors", safetensors_bytes(
        [(k, "F64", s, f64(v)) for k, s, v in [("rots", [n, 3, 3], rots), ("trans", [n, 3], trans),
                                               ("intrins", [n, 3, 3], intrins), ("post_rots", [n, 3, 3], post_rots),
                                               ("post_trans", [n, 3], post_trans),
                                               ("depth_logits", [n, d, h, w], logits),
                                               ("features", [n, c, h, w], feats)]]))
    put("ls_truncated.safetensors", tensors()[:-7])
    put("ls_depth_shape.safetensors", tensors(depth_logits=("F32", [n, d - 1, h, w], logits[:n * (d - 1) * h * w])))
    put("ls_features_rank.safetensors", tensors(features=("F32", [n, c, h * w], feats)))
    put("ls_features_cams.safetensors", tensors(features=("F32", [1, c, h, w], feats[:c * h * w])))
    put("ls_rots_shape.safetensors", tensors(rots=("F32", [n, 9], rots)))
    put("ls_no_post_trans.safetensors", tensors(post_trans=None))
    put("ls_nan_intrins.safetensors", tensors(intrins=("F32", [n, 3, 3], intrins[:9] + [nan] + intrins[10:])))
    put("ls_nan_trans.safetensors", tensors(trans=("F32", [n, 3], trans[:4] + [nan] + trans[5:])))
    put("ls_singular_intrins.safetensors", tensors(intrins=("F32", [n, 3, 3], [0.0] * 9 + intrins[9:])))
    put("ls_nan_logits.safetensors", tensors(depth_logits=("F32", [n, d, h, w], logits[:5] + [nan] + logits[6:])))
    put("ls_inf_features.safetensors", tensors(features=("F32", [n, c, h, w], feats[:7] + [float("inf")] + feats[8:])))
    m = 65
    put("ls_65_cams.safetensors", safetensors_bytes([("rots", "F32", [m, 3, 3], f32(rots[:9] * m))]))


# ---- vdt_sft_dataset (vlm, sft): ground-truth CSV files ----------------------------------------------

SFT_SAMPLE = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "vlm", "data", "sample_gt.csv")


def sft_text(future=None, objects=None, head="s1,sample,img/s1.jpg,8\n", extra=""):
    """One sample at 8 m/s straight ahead (line 1 the sample record, lines 2-7 the future at
    0.5 s steps, then the objects), with the future or object lines replaced when given."""
    fut = future if future is not None else [f"s1,ego_future,{0.5 * k},{4.0 * k},0,0,8" for k in range(1, 7)]
    obj = objects if objects is not None else ["s1,object,car,20,0.5,0.8,4.6,1.9,1.7,0"]
    return (head + "\n".join(fut + obj) + "\n" + extra).encode()


def sft_files(put):
    put("sft_good.csv", sft_text())
    put("sft_crlf.csv", sft_text().replace(b"\n", b"\r\n"))
    put("sft_comments_only.csv", b"# nothing here\n\n   \n")
    good = open(SFT_SAMPLE, "rb").read()
    put("sft_truncated.csv", good[:good.index(b"scene-0003_12,ego_future,1.5") + 40].rstrip(b"\n,")[:-3])
    fut = [f"s1,ego_future,{0.5 * k},{4.0 * k},0,0,8" for k in range(1, 7)]
    put("sft_nan.csv", sft_text(future=fut[:2] + ["s1,ego_future,1.5,nan,0,0,8"] + fut[3:]))
    put("sft_inf_object.csv", sft_text(objects=["s1,object,car,20,0.5,0.8,4.6,inf,1.7,0"]))
    put("sft_not_number.csv", sft_text(future=fut[:1] + ["s1,ego_future,1.0,8,0,zero,8"] + fut[2:]))
    put("sft_pose_columns.csv", sft_text(future=fut[:3] + ["s1,ego_future,2.0,16,0,0"] + fut[4:]))
    put("sft_object_columns.csv", sft_text(objects=["s1,object,car,20,0.5,0.8,4.6,1.9,1.7"]))
    put("sft_sample_columns.csv", sft_text(head="s1,sample,img/s1.jpg\n"))
    put("sft_unknown_class.csv", sft_text(objects=["s1,object,vehicle.car,20,0.5,0.8,4.6,1.9,1.7,0"]))
    put("sft_unsorted.csv", sft_text(future=fut[:3] + [fut[4], fut[3]] + fut[5:]))
    put("sft_future_t0.csv", sft_text(future=["s1,ego_future,0,0,0,0,8"] + fut))
    put("sft_past_positive.csv", sft_text(extra="s1,ego_past,0.5,-4,0,0,8\n"))
    put("sft_short_future.csv", sft_text(future=fut[:5]))
    put("sft_bad_size.csv", sft_text(objects=["s1,object,car,20,0.5,0.8,4.6,-1.9,1.7,0"]))
    put("sft_before_sample.csv", b"s1,ego_future,0.5,4,0,0,8\n" + sft_text())
    put("sft_not_contiguous.csv", sft_text() + sft_text(head="s2,sample,img/s2.jpg,8\n").replace(b"s1,", b"s2,")
        + b"s1,object,car,10,0,0.8,4.6,1.9,1.7,0\n")
    put("sft_duplicate.csv", sft_text() + sft_text())
    put("sft_unknown_kind.csv", sft_text(extra="s1,lidar,1,2,3\n"))
    put("sft_empty_id.csv", sft_text(extra=",object,car,20,0.5,0.8,4.6,1.9,1.7,0\n"))
    put("sft_empty_image.csv", sft_text(head="s1,sample, ,8\n"))
    put("sft_one_field.csv", sft_text(extra="s1\n"))
    put("sft_empty_kind.csv", sft_text(extra="s1, ,1,2\n"))
    put("sft_nul.csv", sft_text().replace(b"s1,object", b"s1,obj\0ct"))
    put("sft_camera_singular.csv", sft_text(extra="s1,camera,0.5,-0.5,0.5,-0.5,1.7,0.016,1.51,0,0,816,491\n"))
    put("sft_camera_twice.csv", sft_text(extra="s1,camera,0.5,-0.5,0.5,-0.5,1.7,0.016,1.51,1266,1266,816,491\n" * 2))
    put("sft_camera_zoom.csv", sft_text(objects=["s1,object,car,11.7,4.0,1.51,4.6,1.9,1.7,0"],
                                        extra="s1,camera,0.5,-0.5,0.5,-0.5,1.7,0.016,1.51,2532.8,2532.8,816.3,491.5\n"))
    put("sft_quoted_image.csv", sft_text(head='s1,sample,img/"odd" \\name ü.jpg,8\n'))
    put("sft_bad_utf8_image.csv", sft_text().replace(b"img/s1.jpg", b"img/\xff.jpg"))
    put("sft_many_objects.csv", sft_text(objects=[f"s1,object,pedestrian,{5 + 0.2 * k},0,1,0.6,0.6,1.7,0"
                                                  for k in range(130)]))


# ---- the cases ---------------------------------------------------------------------------------------

PROGRAMS = ["vdt_random", "vdt_demo", "vdt_tensor_info", "vdt_embed_weights", "vdt_ks_test", "vdt_ks_report",
            "vdt_schedule", "vdt_attention", "vdt_lift_splat"]
PROGRAMS += ["vdt_sft_dataset"]  # vlm (sft)
PROGRAMS += ["vdt_vlm_parse"]  # vlm (fuzz)
PROGRAMS += ["vdt_evaluate"]  # eval (vdt_evaluate)
PROGRAMS += ["vdt_plan"]  # planner (plan)
PROGRAMS += ["vdt_synth"]  # sim (dataset)
PROGRAMS += ["vdt_synth_view", "vdt_sim_report"]  # sim (view)
PROGRAMS += ["vdt_evaluate_planner"]  # eval_planner
PROGRAMS += ["vdt_closed_loop"]  # closed_loop

BAD_INTEGERS = ["", "1e10", "-1", "1.5", "nan", "0x", "12abc", " 1", "+1", "99999999999999999999999", "1 2", "0x1g",
                "inf", "1e3"]
BAD_REALS = ["", "nan", "inf", "-inf", "1e400", "-1e400", "1.5x", " 1", "0x", "1,5", "0.5.", "--", "nan(1)", "1e",
             "infinity"]


def json_check(keys):
    def check(out):
        obj = json.loads(out)
        missing = [k for k in keys if k not in obj]
        assert not missing, f"JSON lacks {missing}"
    return check


def lines_check(n):
    def check(out):
        got = out.decode().splitlines()
        assert len(got) == n, f"{len(got)} lines, expected {n}"
    return check


def cases(f, embed_compile):
    c = []

    def add(*a, **k):
        c.append(Case(*a, **k))

    # Every program: help, unknown options, stray arguments, a full standard output.
    for p in PROGRAMS:
        add(f"{p}.help", p, ["--help"], 0, check=lambda out: None if b"usage:" in out and b"Exit status" in out
            else (_ for _ in ()).throw(AssertionError("no usage/exit status in --help")))
        add(f"{p}.help_to_dev_full", p, ["--help"], 1, err="write error", stdout="/dev/full")
        add(f"{p}.unknown_option", p, ["--bogus"], 2, err="unknown option")
        add(f"{p}.unknown_short_option", p, ["-z"], 2, err="unknown option")
        add(f"{p}.equals_syntax", p, ["--seed=1"], 2, err="unknown option")

    def numeric(prog, flag, bad, base=(), extra_bad=()):
        for i, v in enumerate(list(bad) + list(extra_bad)):
            add(f"{prog}.{flag.strip('-')}_bad_{i}", prog, list(base) + [flag, v], 2, err=flag)
        add(f"{prog}.{flag.strip('-')}_missing_value", prog, list(base) + [flag], 2, err="needs a value")

    def twice(prog, flag, value, base=()):
        add(f"{prog}.{flag.strip('-')}_twice", prog, list(base) + [flag, value, flag, value], 2, err="given twice")

    # ---- vdt_random
    for flag in ["--seed", "--stream", "--start", "--count"]:
        numeric("vdt_random", flag, BAD_INTEGERS, extra_bad=["18446744073709551616", "0x10000000000000000", "-0"])
        twice("vdt_random", flag, "1")
    numeric("vdt_random", "--kind", ["", "U32", "normal", "u32 "])
    twice("vdt_random", "--kind", "u32")
    add("vdt_random.hex_twice", "vdt_random", ["--hex", "--hex"], 2, err="given twice")
    add("vdt_random.positional", "vdt_random", ["5"], 2, err="unexpected argument")
    add("vdt_random.flag_as_value", "vdt_random", ["--seed", "--count"], 2, err="needs a value")
    add("vdt_random.good_hex", "vdt_random", ["--count", "3", "--kind", "u32", "--hex"], 0, check=lines_check(3))
    add("vdt_random.good_count0", "vdt_random", ["--count", "0"], 0, check=lines_check(0))
    add("vdt_random.good_max_start", "vdt_random", ["--start", "0xffffffffffffffff", "--count", "4"], 0,
        check=lines_check(4))
    add("vdt_random.good_max_seed", "vdt_random", ["--seed", "18446744073709551615", "--stream", "0XFF"], 0,
        check=lines_check(8))
    add("vdt_random.endless_to_dev_full", "vdt_random", ["--count", "18446744073709551615"], 1, err="write error",
        stdout="/dev/full")
    add("vdt_random.small_to_dev_full", "vdt_random", ["--count", "5"], 1, err="write error", stdout="/dev/full")

    # ---- vdt_demo (the good run is examples.demo; the timings are too slow for this suite)
    numeric("vdt_demo", "--seed", BAD_INTEGERS)
    twice("vdt_demo", "--seed", "1")
    add("vdt_demo.quick_twice", "vdt_demo", ["--quick", "--quick"], 2, err="given twice")
    add("vdt_demo.positional", "vdt_demo", ["quick"], 2, err="unexpected argument")
    add("vdt_demo.to_dev_full", "vdt_demo", ["--quick", "--svg", "/dev/null"], 1, err="write error", stdout="/dev/full")
    # demo: the scene's flags and the SVG's path.
    numeric("vdt_demo", "--keyframe", BAD_INTEGERS, extra_bad=["15"])
    add("vdt_demo.scenario_unknown", "vdt_demo", ["--scenario", "parking"], 2, err="--scenario is one of cruise")
    add("vdt_demo.scenario_empty", "vdt_demo", ["--scenario", ""], 2, err="--scenario is one of")
    add("vdt_demo.svg_empty", "vdt_demo", ["--svg", ""], 2, err="--svg needs a path")
    add("vdt_demo.svg_no_dir", "vdt_demo", ["--quick", "--svg", "/nonexistent/demo.svg"], 1, err="cannot create")
    add("vdt_demo.svg_to_dev_full", "vdt_demo", ["--quick", "--svg", "/dev/full"], 1, err="cannot write")
    add("vdt_demo.write_inputs_empty", "vdt_demo", ["--write-inputs", ""], 2, err="--write-inputs needs a directory")
    add("vdt_demo.write_inputs_no_dir", "vdt_demo", ["--quick", "--svg", "/dev/null", "--write-inputs", "/nonexistent/dir"],
        1, err="cannot create '/nonexistent/dir/bev.npy'")
    # ---- end demo

    # ---- vdt_tensor_info
    ti = "vdt_tensor_info"
    add(f"{ti}.no_file", ti, [], 2, err="missing FILE")
    add(f"{ti}.second_file", ti, [f["good.safetensors"], f["good.safetensors"]], 2, err="second")
    add(f"{ti}.json_twice", ti, ["--json", "--json", f["good.safetensors"]], 2, err="given twice")
    add(f"{ti}.good_table", ti, [f["good.safetensors"]], 0, check=lambda out: None if b"2 tensors" in out else 1 / 0)
    add(f"{ti}.good_json", ti, ["--json", f["good.safetensors"]], 0, check=json_check(["tensors", "metadata"]))
    add(f"{ti}.good_npy_json", ti, ["--json", f["x8.npy"]], 0, check=json_check(["tensors"]))
    add(f"{ti}.good_nan_counted", ti, ["--json", f["st_nan.safetensors"]], 0,
        check=lambda out: None if json.loads(out)["tensors"][0]["non_finite"] == 2 else 1 / 0)
    # A BOOL byte of 2 or 255 is True (numpy's reading), not a number above 1.
    add(f"{ti}.good_bool_bytes_are_true", ti, ["--json", f["st_bool_bytes.safetensors"]], 0,
        check=lambda out: None if [json.loads(out)["tensors"][0][k] for k in ("min", "max", "mean")] == [0, 1, 0.75]
        else 1 / 0)
    add(f"{ti}.good_65536_tensors", ti, ["--json", f["st_65536.safetensors"]], 0,
        check=lambda out: None if len(json.loads(out)["tensors"]) == 65536 else 1 / 0)
    add(f"{ti}.good_empty_archive", ti, ["--json", f["st_empty.safetensors"]], 0, check=json_check(["tensors"]))

    def weird_json(out):
        obj = json.loads(out)
        names = [t["name"] for t in obj["tensors"]]
        want = ['quote"d', "back\\slash", "tab\tname", "new\nline", "q??/mark", "ünïcode", "ctrl\x01\x1f", "sl/ash"]
        assert sorted(names) == sorted(want), names
        assert obj["metadata"] == {'k"ey': 'va\\l"ue\n', "x": "</script>"}, obj["metadata"]
    add(f"{ti}.json_escapes_names_and_metadata", ti, ["--json", f["weird_names.safetensors"]], 0, check=weird_json)
    add(f"{ti}.table_weird_names", ti, [f["weird_names.safetensors"]], 0,
        check=lambda out: None if b"\n" not in out.split(b"new")[1][:4] else 1 / 0)
    odd_path = os.path.join(f["out_dir"], 'odd "name"\\.npy')
    with open(odd_path, "wb") as out:
        out.write(open(f["x8.npy"], "rb").read())
    add(f"{ti}.json_escapes_path", ti, ["--json", odd_path], 0,
        check=lambda out: None if json.loads(out)["file"] == odd_path else 1 / 0)
    add(f"{ti}.json_nul_name", ti, ["--json", f["nul_name.safetensors"]], 0,
        check=lambda out: None if json.loads(out)["tensors"][0]["name"] == "a\0b" else 1 / 0)
    add(f"{ti}.json_to_dev_full", ti, ["--json", f["good.safetensors"]], 1, err="write error", stdout="/dev/full")
    file_cases(add, ti, [], f, npy_ok=True)
    # (2^57, 0) is a valid empty array: listed, not refused.
    add(f"{ti}.good_huge57_empty", ti, ["--json", f["huge57.npy"]], 0,
        check=lambda out: None if json.loads(out)["tensors"][0]["shape"] == [2 ** 57, 0] else 1 / 0)
    for name, err in [("huge61.npy", "limit"), ("wrap.npy", ""),
                      ("st_huge61.safetensors", "limit"), ("st_wrap.safetensors", ""),
                      ("st_bad_offsets.safetensors", "shape_mismatch"), ("st_truncated.safetensors", ""),
                      ("st_header_len.safetensors", ""), ("st_dup.safetensors", "duplicate"),
                      ("int_frac.npy", None), ("trailing.npy", ""), ("bad_dict.npy", "")]:
        rc = 0 if name == "int_frac.npy" else 1
        add(f"{ti}.{name}", ti, [f[name]], rc, err=err)
        add(f"{ti}.json_{name}", ti, ["--json", f[name]], rc, err=err)

    # ---- vdt_embed_weights
    ew = "vdt_embed_weights"
    add(f"{ew}.no_file", ew, [], 2, err="missing FILE")
    add(f"{ew}.second_file", ew, [f["good.safetensors"], f["good.safetensors"]], 2, err="second")
    add(f"{ew}.o_missing_value", ew, [f["good.safetensors"], "-o"], 2, err="needs a value")
    add(f"{ew}.o_empty", ew, ["-o", "", f["good.safetensors"]], 2, err="-o")
    add(f"{ew}.o_twice", ew, ["-o", "a", "-o", "b", f["good.safetensors"]], 2, err="given twice")
    add(f"{ew}.namespace_twice", ew, ["--namespace", "a", "--namespace", "b", f["good.safetensors"]], 2,
        err="given twice")
    add(f"{ew}.namespace_missing_value", ew, [f["good.safetensors"], "--namespace"], 2, err="needs a value")
    for i, ns in enumerate(["", "1abc", "a::", "::a", "a:::b", "a::::b", "a b", "class", "a::int", "a-b", "a\nb",
                            "ünï", "a;b", "a::1b", "namespace", "a.b", "a::b::", "x{y}", "a//b"]):
        add(f"{ew}.bad_namespace_{i}", ew, ["--namespace", ns, f["good.safetensors"]], 2, err="--namespace")
    for i, ns in enumerate(["a::b_c", "_x", "A1::B2::c3", "int_", "classy"]):
        add(f"{ew}.good_namespace_{i}", ew, ["--namespace", ns, f["good.safetensors"]], 0,
            check=lambda out, ns=ns: None if f"namespace {ns} {{".encode() in out else 1 / 0)
    add(f"{ew}.nul_name", ew, [f["nul_name.safetensors"]], 1, err="NUL")
    add(f"{ew}.to_dev_full", ew, [f["good.safetensors"]], 1, err="write error", stdout="/dev/full")
    add(f"{ew}.o_dev_full", ew, ["-o", "/dev/full", f["good.safetensors"]], 1, err="/dev/full")
    add(f"{ew}.o_no_dir", ew, ["-o", f["no_dir_out"], f["good.safetensors"]], 1, err="cannot create")
    add(f"{ew}.o_directory", ew, ["-o", f["dir"], f["good.safetensors"]], 1, err="cannot create")
    add(f"{ew}.npy_input", ew, [f["x8.npy"]], 1)
    for name, err in [("st_huge61.safetensors", "limit"), ("st_wrap.safetensors", ""),
                      ("st_bad_offsets.safetensors", "shape_mismatch"), ("st_truncated.safetensors", ""),
                      ("st_header_len.safetensors", ""), ("st_dup.safetensors", "duplicate")]:
        add(f"{ew}.{name}", ew, [f[name]], 1, err=err)
    file_cases(add, ew, [], f)
    header = os.path.join(f["out_dir"], "weird.hpp")
    add(f"{ew}.weird_names_round_trip", ew, ["--namespace", "w::x_y", "-o", header, f["weird_names.safetensors"]], 0,
        check=embed_compile(header))

    # ---- vdt_ks_test
    ks = "vdt_ks_test"
    sample = b"0.1\n-0.4\n1.3\n0.2\n-1.1\n0.7\n"
    for flag, extra in [("--loc", []), ("--scale", ["0", "-0", "-1", "-5e-324"]), ("--alpha", ["0", "1", "-0.1", "1.5"])]:
        numeric(ks, flag, BAD_REALS, extra_bad=extra)
        twice(ks, flag, "0.5")
    numeric(ks, "--ddof", BAD_INTEGERS, base=["--fit", "plain"], extra_bad=["1000001"])
    for flag, bad, ok in [("--alternative", ["", "two_sided", "LESS"], "less"),
                          ("--method", ["", "exacts", "Auto"], "exact"), ("--fit", ["", "normal", "Plain"], "plain")]:
        numeric(ks, flag, bad)
        twice(ks, flag, ok)
    for name, args in [("loc_with_fit", ["--fit", "plain", "--loc", "1"]),
                       ("scale_with_fit", ["--fit", "lilliefors", "--scale", "2"]),
                       ("alternative_with_fit", ["--fit", "plain", "--alternative", "less"]),
                       ("ddof_without_fit", ["--ddof", "1"]),
                       ("method_with_lilliefors", ["--fit", "lilliefors", "--method", "exact"])]:
        add(f"{ks}.ignored_{name}", ks, args, 2, err="only used", stdin=sample)
    add(f"{ks}.positional", ks, ["data.txt"], 2, err="unexpected argument", stdin=sample)
    ks_keys = ["statistic", "pvalue", "n", "normality_not_rejected"]
    add(f"{ks}.good", ks, [], 0, stdin=sample, check=json_check(ks_keys))
    add(f"{ks}.good_flags", ks, ["--loc", "-0", "--scale", "4.9e-324", "--alpha", "1e-320", "--alternative", "less",
                                 "--method", "exact"], 0, stdin=sample, check=json_check(ks_keys))
    add(f"{ks}.good_subnormal_lines", ks, [], 0, stdin=b"4.9e-324\n-2.5e-320\n1e-310\n0.5\n-0\n",
        check=lambda out: None if json.loads(out)["n"] == 5 else 1 / 0)
    add(f"{ks}.good_crlf_and_blank", ks, [], 0, stdin=b"0.1\r\n\r\n  0.2\t\n0.3\r\n\n",
        check=lambda out: None if json.loads(out)["n"] == 3 else 1 / 0)
    add(f"{ks}.good_no_final_newline", ks, [], 0, stdin=b"0.1\n0.2\n0.3",
        check=lambda out: None if json.loads(out)["n"] == 3 else 1 / 0)
    add(f"{ks}.good_long_line", ks, ["--fit", "plain"], 0, stdin=sample + b" " * 2_000_000 + b"0.25\n",
        check=lambda out: None if json.loads(out)["n"] == 7 else 1 / 0)
    add(f"{ks}.good_lilliefors_ddof", ks, ["--fit", "lilliefors", "--ddof", "0"], 0, stdin=sample,
        check=json_check(["statistic", "pvalue"]))
    add(f"{ks}.good_many_lines", ks, [], 0, stdin=b"".join(b"%.6f\n" % ((i * 0.618) % 1 - 0.5) for i in range(100000)),
        check=lambda out: None if json.loads(out)["n"] == 100000 else 1 / 0)
    for i, (text, err) in enumerate([(b"0.1\nnan?\n", "line 2 is not a number"),
                                     (b"0.1\n1.5abc\n", "line 2"),
                                     (b"0.1\n0.2 0.3\n", "line 2"),
                                     (b"0.1\n0.2,0.3\n", "line 2"),
                                     (b"0.1\n0x\n", "line 2"),
                                     (b"0.1\n1e400\n", "line 2"),
                                     (b"0.1\n-\n", "line 2"),
                                     (b"0.1\n0.2\x00\n", "line 2 holds a NUL"),
                                     (b"\x000.1\n", "line 1 holds a NUL"),
                                     (b"0.1\n0.2\n0.3\x00", "line 3 holds a NUL"),
                                     (b"0.1\n\xff\xfe\n", "line 2"),
                                     (b"1" * 2_000_000 + b"\n", "line 1"),
                                     (b"0.5\n" + b"7" * 1_500_000 + b"x\n", "line 2"),
                                     (b"0.1\nnan\n0.3\n", "not_finite"),
                                     (b"0.1\ninf\n0.3\n", "not_finite"),
                                     (b"0.1\n-inf\n", "not_finite"),
                                     (b"", "empty"),
                                     (b"\n\n  \n", "empty")]):
        add(f"{ks}.bad_stdin_{i}", ks, [], 1, err=err, stdin=text)
    add(f"{ks}.stdin_directory", ks, [], 1, err="read error", stdin=("dir",))
    add(f"{ks}.nan_with_fit", ks, ["--fit", "lilliefors"], 1, err="not_finite", stdin=b"0.1\nnan\n0.3\n0.5\n0.9\n")
    add(f"{ks}.ddof_too_large", ks, ["--fit", "plain", "--ddof", "6"], 1, err="observations", stdin=sample)
    add(f"{ks}.lilliefors_too_few", ks, ["--fit", "lilliefors"], 1, err="", stdin=b"0.1\n0.2\n")
    add(f"{ks}.constant_sample_fit", ks, ["--fit", "plain"], 1, err="", stdin=b"1\n1\n1\n1\n")
    add(f"{ks}.to_dev_full", ks, [], 1, err="write error", stdin=sample, stdout="/dev/full")

    # ---- vdt_ks_report
    kr = "vdt_ks_report"
    good = ["--vlm", f["paths.npy"], "--gt", f["paths_zero.npy"]]
    add(f"{kr}.no_inputs", kr, [], 2, err="--vlm")
    add(f"{kr}.no_gt", kr, ["--vlm", f["paths.npy"]], 2, err="--gt")
    add(f"{kr}.positional", kr, good + ["extra"], 2, err="unexpected argument")
    for flag, value in [("--vlm", f["paths.npy"]), ("--gt", f["paths.npy"]), ("--sizes", "10"),
                        ("--sigma-out", "s.safetensors"), ("--alpha", "0.1")]:
        twice(kr, flag, value)
        add(f"{kr}.{flag.strip('-')}_missing_value", kr, [flag], 2, err="needs a value")
    for i, v in enumerate(BAD_REALS + ["0", "1", "-0.5", "2"]):
        add(f"{kr}.alpha_bad_{i}", kr, good + ["--alpha", v], 2, err="--alpha")
    for i, v in enumerate(["", "0", "1,,2", "2,1", "abc", "1e3", "-5", "10,", ",10", "10,10", "41", "1 0",
                           "99999999999999999999", "0x"]):
        add(f"{kr}.sizes_bad_{i}", kr, good + ["--sizes", v], 2, err="--sizes")
    report_check = lambda out: None if b"paths in" in out and b"Lilliefors" in out else 1 / 0
    add(f"{kr}.good_npy", kr, good + ["--sizes", "10,20", "--alpha", "0.1"], 0, check=report_check)
    add(f"{kr}.good_sizes_all", kr, good + ["--sizes", "1,39,40"], 0, check=report_check)
    # The report holds 64 rows: more sizes are refused, not dropped from the table.
    p100 = ["--vlm", f["paths_100.csv"], "--gt", f["paths_100.csv"]]
    rows_check = lambda n: lambda out: None if len(re.findall(rb"(?m)^ *[0-9]+ \|", out)) == n else 1 / 0
    add(f"{kr}.good_sizes_64_rows", kr, p100 + ["--sizes", ",".join(map(str, range(1, 64)))], 0, check=rows_check(64))
    add(f"{kr}.good_sizes_64_rows_last_is_all", kr, p100 + ["--sizes", ",".join(map(str, range(37, 101)))], 0,
        check=rows_check(64))
    add(f"{kr}.sizes_65_rows", kr, p100 + ["--sizes", ",".join(map(str, range(1, 65)))], 2, err="at most 64")
    add(f"{kr}.sizes_70_rows", kr, p100 + ["--sizes", ",".join(map(str, range(1, 71)))], 2, err="at most 64")
    add(f"{kr}.good_csv", kr, ["--vlm", f["paths.csv"], "--gt", f["paths_zero.npy"]], 0, check=report_check)
    add(f"{kr}.good_crlf_csv", kr, ["--vlm", f["paths_crlf.csv"], "--gt", f["paths.csv"]], 0, check=report_check)
    add(f"{kr}.good_sigma_out", kr, good + ["--sigma-out", os.path.join(f["out_dir"], "sigma.safetensors")], 0,
        check=report_check)
    add(f"{kr}.sigma_out_one_path", kr, ["--vlm", f["csv_one_path.csv"], "--gt", f["csv_one_path.csv"], "--sigma-out",
                                         os.path.join(f["out_dir"], "one.safetensors")], 1, err="at least 2 paths")
    add(f"{kr}.good_one_path", kr, ["--vlm", f["csv_one_path.csv"], "--gt", f["csv_one_path.csv"]], 0,
        check=report_check)
    add(f"{kr}.sigma_out_dev_full", kr, good + ["--sigma-out", "/dev/full"], 1, err="/dev/full")
    add(f"{kr}.sigma_out_no_dir", kr, good + ["--sigma-out", f["no_dir_out"]], 1, err="cannot create")
    add(f"{kr}.sigma_out_empty", kr, good + ["--sigma-out", ""], 2, err="--sigma-out")
    # --sigma-out's test counts and --residuals-out (planner noise rule, D)
    def st_header(path):
        blob = open(path, "rb").read()
        n = struct.unpack("<Q", blob[:8])[0]
        return json.loads(blob[8:8 + n])

    def sigma_counts_check(path):
        def check(out):
            meta = st_header(path)["__metadata__"]
            keys = ["alpha", "lilliefors_pass_both", "lilliefors_pass_x", "lilliefors_pass_y", "paper_pass_both",
                    "untestable_x", "untestable_y", "noise_rule_version"]
            missing = [k for k in keys if k not in meta]
            assert not missing, f"sigma_VLM file lacks {missing}"
            assert meta["alpha"] == "0.1" and meta["noise_rule_version"] == "1", meta
            assert int(meta["lilliefors_pass_both"]) <= min(int(meta["lilliefors_pass_x"]), int(meta["lilliefors_pass_y"]))
            assert b"noise model: " in out, "no noise-model line"
        return check

    def residuals_check(path, paths):
        def check(out):
            h = st_header(path)
            assert h["residuals"]["dtype"] == "F64" and h["residuals"]["shape"] == [paths, 12], h
            assert h["__metadata__"]["paths"] == str(paths), h
            assert b"residuals (" in out
        return check

    sig = os.path.join(f["out_dir"], "sigma_counts.safetensors")
    add(f"{kr}.good_sigma_out_counts", kr, good + ["--alpha", "0.1", "--sigma-out", sig], 0, check=sigma_counts_check(sig))
    res = os.path.join(f["out_dir"], "residuals.safetensors")
    add(f"{kr}.good_residuals_out", kr, good + ["--residuals-out", res], 0, check=residuals_check(res, 40))
    res1 = os.path.join(f["out_dir"], "residuals_one.safetensors")
    add(f"{kr}.good_residuals_out_one_path", kr, ["--vlm", f["csv_one_path.csv"], "--gt", f["csv_one_path.csv"],
                                                  "--residuals-out", res1], 0, check=residuals_check(res1, 1))
    twice(kr, "--residuals-out", "r.safetensors", base=good)
    add(f"{kr}.residuals-out_missing_value", kr, good + ["--residuals-out"], 2, err="needs a value")
    add(f"{kr}.residuals_out_empty", kr, good + ["--residuals-out", ""], 2, err="--residuals-out")
    add(f"{kr}.residuals_out_dev_full", kr, good + ["--residuals-out", "/dev/full"], 1, err="/dev/full")
    add(f"{kr}.residuals_out_no_dir", kr, good + ["--residuals-out", f["no_dir_out"]], 1, err="cannot create")
    add(f"{kr}.to_dev_full", kr, good, 1, err="write error", stdout="/dev/full")
    add(f"{kr}.count_mismatch", kr, ["--vlm", f["paths.npy"], "--gt", f["paths_30.npy"]], 1, err="--gt")
    for name, err in [("paths_nan.npy", "nan"), ("paths_none.npy", "no paths"), ("paths_huge61.npy", "limit"),
                      ("paths_huge57.npy", "limit"), ("paths_wp3.npy", "4 to 16"), ("paths_wp17.npy", "4 to 16"),
                      ("paths_rank2.npy", "expected shape"), ("csv_junk.csv", ":1: column"),
                      ("csv_nan.csv", "not a finite number"), ("csv_inf.csv", "not a finite number"),
                      ("csv_ragged.csv", ":41:"), ("csv_odd.csv", "9 values"), ("csv_empty_field.csv", "column 2"),
                      ("csv_nul.csv", "line 1 holds a NUL"), ("csv_empty.csv", "no paths"),
                      ("csv_long_line.csv", ":41:"), ("csv_hex_words.csv", "column 1"),
                      ("huge61.npy", "limit"), ("truncated.npy", ""), ("x8.npy", "expected shape")]:
        add(f"{kr}.vlm_{name}", kr, ["--vlm", f[name], "--gt", f["paths_zero.npy"]], 1, err=err)
        add(f"{kr}.gt_{name}", kr, ["--vlm", f["paths.npy"], "--gt", f[name]], 1, err=err)
    file_cases(add, kr, ["--gt", f["paths.npy"], "--vlm"], f)

    # ---- vdt_schedule
    sc = "vdt_schedule"
    sched_check = lambda out: None if out.startswith(b"# ") and b"step" in out else 1 / 0
    numeric(sc, "--steps", BAD_INTEGERS, extra_bad=["0", "1001", "2147483648", "-2147483649", "1e100"])
    numeric(sc, "--order", BAD_INTEGERS, base=["--scheduler", "ei"], extra_bad=["0", "3"])
    numeric(sc, "--samples", BAD_INTEGERS, base=["--demo", "ring"], extra_bad=["0", "1000001"])
    numeric(sc, "--seed", BAD_INTEGERS, base=["--demo", "ring"])
    for flag in ["--sigma-min", "--sigma-max"]:
        numeric(sc, flag, BAD_REALS, extra_bad=["0", "-0", "-1"])
    numeric(sc, "--eta", BAD_REALS, base=["--scheduler", "ddim", "--demo", "ring"], extra_bad=["-0.1", "1.5"])
    for flag, bad in [("--scheduler", ["", "DDIM", "euler"]), ("--sigmas", ["", "vp2", "Karras"]),
                      ("--demo", ["", "circle", "Ring"])]:
        numeric(sc, flag, bad)
    for flag, value in [("--steps", "5"), ("--scheduler", "ddim"), ("--config", "steps_offset=1"),
                        ("--sigmas", "karras"), ("--sigma-min", "0.1"), ("--order", "1")]:
        twice(sc, flag, value)
    twice(sc, "--svg", "a.svg", base=["--demo", "ring"])
    add(f"{sc}.check_twice", sc, ["--demo", "ring", "--check", "--check"], 2, err="given twice")
    add(f"{sc}.positional", sc, ["ddim"], 2, err="unexpected argument")
    for name, args in [("order_with_ddim", ["--scheduler", "ddim", "--order", "1"]),
                       ("sigmas_with_dpm", ["--scheduler", "dpm", "--sigmas", "vp"]),
                       ("sigma_min_with_vp", ["--sigmas", "vp", "--sigma-min", "0.1"]),
                       ("sigma_max_with_ddim", ["--scheduler", "ddim", "--sigma-max", "10"]),
                       ("config_with_karras", ["--config", "steps_offset=1"]),
                       ("seed_without_demo", ["--seed", "3"]),
                       ("samples_without_demo", ["--samples", "3"]),
                       ("svg_without_demo", ["--svg", "x.svg"]),
                       ("check_without_demo", ["--check"]),
                       ("noise_without_demo", ["--noise", f["noise_good.npy"]]),
                       ("sigma_vlm_without_demo", ["--sigma-vlm", f["sigma.safetensors"]]),
                       ("eta_with_ei", ["--demo", "ring", "--eta", "0.5"]),
                       ("eta_with_dpm", ["--scheduler", "dpm", "--demo", "ring", "--eta", "0.5"])]:
        add(f"{sc}.ignored_{name}", sc, args, 2, err="only used")
    for name, args in [("ei", []), ("ddim", ["--scheduler", "ddim", "--steps", "10"]),
                       ("ddim_trailing", ["--scheduler", "ddim", "--config", "timestep_spacing=trailing"]),
                       ("dpm", ["--scheduler", "dpm", "--steps", "25"]),
                       ("ei_vp", ["--sigmas", "vp", "--config", "steps_offset=1", "--steps", "50"]),
                       ("ei_log_uniform", ["--sigmas", "log_uniform", "--sigma-min", "4.9e-324", "--order", "1"]),
                       ("ddim_1000", ["--scheduler", "ddim", "--steps", "1000"]),
                       ("steps_1", ["--steps", "1"]),
                       ("subnormal_config", ["--scheduler", "ddim", "--config", "sample_max_value=4.9e-324"])]:
        add(f"{sc}.good_{name}", sc, args, 0, check=sched_check)
    for i, (args, err) in enumerate([
            (["--scheduler", "ddim", "--config", "steps_offset=2000"], "steps_offset"),
            (["--scheduler", "ddim", "--config", "steps_offset=1,timestep_spacing=leading", "--steps", "1000"],
             "steps_offset"),
            (["--scheduler", "ddim", "--config", "num_train_timesteps=0"], "num_train_timesteps"),
            (["--scheduler", "dpm", "--config", "num_train_timesteps=0"], "num_train_timesteps"),
            (["--scheduler", "ddim", "--config", "bogus=1"], "bogus"),
            (["--scheduler", "ddim", "--config", "timestep_spacing=sideways"], "timestep_spacing"),
            (["--scheduler", "ddim", "--config", "beta_start=nan"], "beta_start"),
            (["--scheduler", "ddim", "--config", "beta_end=inf"], "beta_end"),
            (["--scheduler", "ddim", "--config", "steps_offset=1e10"], "steps_offset"),
            (["--scheduler", "ddim", "--config", "steps_offset"], "steps_offset"),
            (["--scheduler", "ddim", "--config", "=1"], ""),
            (["--scheduler", "ddim", "--config", "steps_offset=1,steps_offset=2"], "steps_offset"),
            (["--scheduler", "ddim", "--steps", "5", "--config", "num_train_timesteps=3"], ""),
            (["--scheduler", "dpm", "--steps", "1000"], "repeat"),
            (["--scheduler", "dpm", "--config", "solver_order=7"], "solver_order"),
            (["--sigmas", "karras", "--sigma-min", "80", "--sigma-max", "0.002"], "sigma"),
            (["--sigmas", "karras", "--sigma-min", "1", "--sigma-max", "1"], "sigma"),
            (["--sigmas", "vp", "--config", "steps_offset=1", "--steps", "1000"], "steps_offset"),
            (["--scheduler", "ddim", "--config", "num_train_timesteps=2000"], "num_train_timesteps"),
            (["--scheduler", "dpm", "--config", "num_train_timesteps=1"], "num_inference_steps"),
            (["--scheduler", "ddim", "--config", "beta_end=1"], "alphas_cumprod"),
            (["--scheduler", "dpm", "--config", "beta_start=0,beta_end=0"], "sigmas"),
            (["--sigmas", "vp", "--config", "beta_end=1"], ""),
            (["--scheduler", "ddim", "--config", "prediction_type=x"], "prediction_type")]):
        add(f"{sc}.bad_schedule_{i}", sc, args, 2, err=err)
    quick = ["--samples", "8", "--steps", "4"]
    demo_check = lambda out: None if b"on data" in out else 1 / 0
    add(f"{sc}.good_demo", sc, ["--demo", "moons"] + quick, 0, check=demo_check)
    add(f"{sc}.good_demo_files", sc, ["--demo", "ring", "--noise", f["noise_good.npy"], "--sigma-vlm",
                                      f["sigma.safetensors"], "--svg", os.path.join(f["out_dir"], "ring.svg")] + quick,
        0, check=demo_check)
    add(f"{sc}.good_demo_ddim_eta", sc, ["--demo", "ring", "--scheduler", "ddim", "--eta", "1"] + quick, 0,
        check=demo_check)
    # The toy model answers in the --config prediction_type the scheduler reads (exact model: every
    # type lands on the data); with --sigmas vp the EI takes x0, so non-schedule fields are refused.
    for name, args in [("ddim_sample", ["--scheduler", "ddim", "--config", "prediction_type=sample"]),
                       ("ddim_v", ["--scheduler", "ddim", "--config", "prediction_type=v_prediction"]),
                       ("dpm_sample", ["--scheduler", "dpm", "--config", "prediction_type=sample"]),
                       ("dpm_v", ["--scheduler", "dpm", "--config", "prediction_type=v_prediction"])]:
        add(f"{sc}.good_demo_prediction_{name}", sc, ["--demo", "ring", "--samples", "16", "--steps", "20", "--check"]
            + args, 0, check=demo_check)
    for key in ["prediction_type=v_prediction", "clip_sample=true", "set_alpha_to_one=true", "thresholding=true"]:
        add(f"{sc}.ignored_config_{key.split('=')[0]}_with_vp", sc, ["--sigmas", "vp", "--config", key], 2,
            err="not used with --sigmas vp")
    add(f"{sc}.demo_svg_dev_full", sc, ["--demo", "ring", "--svg", "/dev/full"] + quick, 1, err="/dev/full")
    add(f"{sc}.demo_svg_no_dir", sc, ["--demo", "ring", "--svg", f["no_dir_out"]] + quick, 1, err="cannot create")
    add(f"{sc}.demo_svg_empty", sc, ["--demo", "ring", "--svg", ""] + quick, 2, err="needs a path")
    add(f"{sc}.to_dev_full", sc, [], 1, err="write error", stdout="/dev/full")
    add(f"{sc}.demo_to_dev_full", sc, ["--demo", "ring"] + quick, 1, err="write error", stdout="/dev/full")
    for name, err in [("noise_short.npy", ""), ("noise_nan.npy", "nan"), ("noise_huge.npy", "limit"),
                      ("truncated.npy", ""), ("not_npy.npy", "")]:
        add(f"{sc}.noise_{name}", sc, ["--demo", "ring", "--noise", f[name]] + quick, 1, err=err)
    for name, err in [("sigma_nan.safetensors", "nan"), ("sigma_shape.safetensors", "residual_cov"),
                      ("sigma_missing.safetensors", "residual_cov"), ("sigma_huge.safetensors", "limit"),
                      ("st_truncated.safetensors", "")]:
        add(f"{sc}.sigma_vlm_{name}", sc, ["--demo", "ring", "--sigma-vlm", f[name]] + quick, 1, err=err)
    file_cases(add, sc, ["--demo", "ring"] + quick + ["--noise"], f)
    file_cases(add, sc, ["--demo", "ring"] + quick + ["--sigma-vlm"], f, label="sigma_vlm")

    # ---- vdt_attention
    at = "vdt_attention"
    att_check = lambda out: None if b"time per forward" in out else 1 / 0
    numeric(at, "--tokens", BAD_INTEGERS, extra_bad=["0", "4097", "18446744073709551616"])
    numeric(at, "--cond", BAD_INTEGERS, extra_bad=["0", "4097"])
    numeric(at, "--repeat", BAD_INTEGERS, extra_bad=["0", "1000001", "2147483648"])
    numeric(at, "--seed", BAD_INTEGERS)
    numeric(at, "--block", ["", "MHA", "dit2", "cross-dit"])
    for flag, value in [("--tokens", "2"), ("--block", "mha"), ("--x", f["x8.npy"]), ("--weights", f["good.safetensors"]),
                        ("--repeat", "1")]:
        twice(at, flag, value)
    add(f"{at}.positional", at, [f["x8.npy"]], 2, err="unexpected argument")
    add(f"{at}.x_flag_as_value", at, ["--x", "--c", f["c.npy"]], 2, err="needs a value")
    for name, args in [("tokens_with_x", ["--x", f["x8.npy"], "--tokens", "8"]),
                       ("cond_with_context", ["--context", f["ctx.npy"], "--cond", "4"]),
                       ("context_with_dit", ["--block", "dit", "--context", f["ctx.npy"]]),
                       ("cond_with_dit", ["--block", "dit", "--cond", "4"]),
                       ("c_with_mha", ["--block", "mha", "--c", f["c.npy"]]),
                       ("prefix_without_weights", ["--prefix", "m."])]:
        add(f"{at}.ignored_{name}", at, args, 2, err="only used")
    for flag in ["--x", "--c", "--context", "--expect", "--weights"]:
        add(f"{at}.{flag.strip('-')}_empty_path", at, [flag, ""], 2, err="needs a path")
    one = ["--repeat", "1"]
    for name, args in [("mha", ["--block", "mha", "--tokens", "3", "--cond", "5"]),
                       ("dit", ["--block", "dit", "--tokens", "1"]),
                       ("cross_dit", ["--tokens", "2", "--cond", "1"]),
                       ("files", ["--x", f["x8.npy"], "--c", f["c.npy"], "--context", f["ctx.npy"]]),
                       ("f64_batch1", ["--block", "mha", "--x", f["x8_f64.npy"]]),
                       ("max_tokens", ["--block", "mha", "--tokens", "4096", "--cond", "1"])]:
        add(f"{at}.good_{name}", at, args + one, 0, check=att_check)
    add(f"{at}.expect_mismatch", at, ["--block", "dit", "--expect", f["zeros8.npy"]] + one, 1, err="differs")
    add(f"{at}.expect_nan", at, ["--block", "dit", "--expect", f["nan_x.npy"]] + one, 1, err="nan")
    add(f"{at}.expect_size", at, ["--block", "dit", "--tokens", "4", "--expect", f["zeros8.npy"]] + one, 1,
        err="--expect")
    add(f"{at}.x_nan", at, ["--x", f["nan_x.npy"]] + one, 1, err="nan")
    # 1e300 has no float: named as out of range, not as an infinity the file does not hold.
    add(f"{at}.x_f64_past_float", at, ["--x", f["x_f64_past_float.npy"]] + one, 1,
        err=f"--x '{f['x_f64_past_float.npy']}': tensor")
    add(f"{at}.x_f64_past_float_named", at, ["--x", f["x_f64_past_float.npy"]] + one, 1, err="element 9 (1e300) is outside")
    add(f"{at}.c_inf", at, ["--c", f["inf_c.npy"]] + one, 1, err="inf")
    add(f"{at}.c_is_matrix", at, ["--c", f["x8.npy"]] + one, 1, err="--c")
    add(f"{at}.to_dev_full", at, one, 1, err="write error", stdout="/dev/full")
    add(f"{at}.weights_wrong", at, ["--block", "mha", "--weights", f["st_wrong_weights.safetensors"]] + one, 1, err="")
    add(f"{at}.weights_name_past_capacity", at, ["--block", "mha", "--weights", f["st_mha_cut_name.safetensors"],
                                                 "--prefix", "p" * 144 + "."] + one, 1, err="longer than 159 bytes")
    add(f"{at}.weights_missing_all", at, ["--block", "dit", "--weights", f["good.safetensors"]] + one, 1, err="")
    for flag in ["--x", "--context", "--expect"]:
        for name, err in [("huge61.npy", "limit"), ("huge57.npy", "rows"), ("huge_rows128.npy", "limit"),
                          ("wrap.npy", ""), ("zero_rows.npy", "rows"), ("cols64.npy", "128"),
                          ("rows5000.npy", "4096"), ("rank0.npy", "rank"), ("truncated.npy", "")]:
            add(f"{at}.{flag.strip('-')}_{name}", at, ["--block", "cross_dit", flag, f[name]] + one, 1, err=err)
        file_cases(add, at, one + [flag], f, label=flag.strip("-"))
    add(f"{at}.good_integer_x", at, ["--x", f["int_frac.npy"]] + one, 0, check=att_check)
    add(f"{at}.expect_integer_mismatch", at, ["--expect", f["int_frac.npy"]] + one, 1, err="differs")
    file_cases(add, at, one + ["--weights"], f, label="weights")
    for name in ["st_truncated.safetensors", "st_header_len.safetensors", "st_huge61.safetensors", "st_dup.safetensors"]:
        add(f"{at}.weights_{name}", at, ["--weights", f[name]] + one, 1, err="")
    lift_splat_cases(add, numeric, twice, f)
    sft_dataset_cases(add, numeric, twice, f)  # vlm (sft)
    vlm_parse_cases(add, numeric, twice, f)  # vlm (fuzz)
    eval_cases(add, numeric, twice, f)  # eval (vdt_evaluate)
    plan_cases(add, numeric, twice, f)  # planner (plan)
    synth_cases(add, numeric, twice, f)  # sim (dataset)
    sim_view_cases(add, numeric, twice, f)  # sim (view)
    evaluate_planner_cases(add, numeric, twice, f)  # eval_planner
    closed_loop_cases(add, numeric, twice, f)  # closed_loop
    return c


LS_GRID = ["--dbound", "4", "44", "4", "--downsample", "32"]  # lift_splat_files' grid


def lift_splat_cases(add, numeric, twice, f):
    ls = "vdt_lift_splat"
    one = ["--repeat", "1"]
    ok = lambda out: None if b"non-zero cells" in out and b"per frame" in out else 1 / 0
    add(f"{ls}.good_scene", ls, one, 0, check=ok)
    add(f"{ls}.good_scene_fine_floor", ls, ["--final-dim", "256", "704", "--downsample", "8", "--voxel", "floor"] + one,
        0, check=ok)
    add(f"{ls}.good_file", ls, [f["ls_good.safetensors"]] + LS_GRID + one, 0, check=ok)
    add(f"{ls}.good_file_f64_comma_form", ls, [f["ls_f64.safetensors"], "--dbound", "4,44,4", "--downsample", "32",
                                                 "--xbound", "-50,50,0.5"] + one, 0, check=ok)
    add(f"{ls}.good_outputs", ls, LS_GRID + ["--out", os.path.join(f["out_dir"], "ls.npy"), "--image",
                                             os.path.join(f["out_dir"], "ls.svg")] + one, 0, check=ok)
    # The file's grid is not the default one: named, with the file's own metadata as a hint.
    add(f"{ls}.grid_mismatch", ls, [f["ls_good.safetensors"]] + one, 1, err="expected shape (2, 41, 8, 22)")
    add(f"{ls}.grid_mismatch_hint", ls, [f["ls_good.safetensors"]] + one, 1, err="__metadata__: dbound 4,44,4")
    for name, err in [("ls_truncated.safetensors", ""), ("ls_depth_shape.safetensors", "'depth_logits': expected shape (2, 10, 4, 11)"),
                      ("ls_features_rank.safetensors", "'features': expected shape"),
                      ("ls_features_cams.safetensors", "got (1, 3, 4, 11)"),
                      ("ls_rots_shape.safetensors", "'rots': expected shape (any, 3, 3)"),
                      ("ls_no_post_trans.safetensors", "no tensor 'post_trans' (expected shape (2, 3) = (N, 3))"),
                      ("ls_nan_intrins.safetensors", "'intrins' (N, 3, 3): element [1, 0, 0] is nan"),
                      ("ls_nan_trans.safetensors", "'trans' (N, 3): element [1, 1] is nan"),
                      ("ls_singular_intrins.safetensors", "camera 0: intrins is singular"),
                      ("ls_nan_logits.safetensors", "'depth_logits' (N, D, fH, fW): element [0, 0, 0, 5] is nan"),
                      ("ls_inf_features.safetensors", "'features' (N, C, fH, fW): element [0, 0, 0, 7] is inf"),
                      ("ls_65_cams.safetensors", "more than 64"), ("st_truncated.safetensors", ""),
                      ("good.safetensors", "no tensor 'rots'")]:
        add(f"{ls}.{name.split('.')[0]}", ls, [f[name]] + LS_GRID + one, 1, err=err)
    file_cases(add, ls, LS_GRID + one, f)
    add(f"{ls}.second_file", ls, [f["ls_good.safetensors"], f["ls_good.safetensors"]], 2, err="second")
    # The bound parser is one function for the four flags: every malformed form on --xbound, one
    # each on the others (the suite's time under ASan is bounded by its ctest TIMEOUT).
    for flag in ["--xbound", "--ybound", "--zbound", "--dbound"]:
        bad = [["1", "2"], ["1,2"], ["1,2,3,4"], ["a", "b", "c"], ["nan", "1", "2"], ["1", "inf", "2"], ["1,,2"], [""]]
        for i, v in enumerate(bad if flag == "--xbound" else bad[:1]):
            add(f"{ls}.{flag.strip('-')}_bad_{i}", ls, [flag] + v, 2, err=flag)
        add(f"{ls}.{flag.strip('-')}_inverted", ls, [flag, "5", "1", "1"], 2, err=flag.strip("-") + ": upper")
    add(f"{ls}.xbound_missing_value", ls, ["--xbound"], 2, err="needs a value")
    add(f"{ls}.dbound_zero_step", ls, ["--dbound", "1", "5", "0"], 2, err="step 0 must be positive")
    twice(ls, "--xbound", "1,5,1")
    for i, v in enumerate([["128"], ["0", "352"], ["128.5", "352"], ["a", "b"], ["9000", "352"], ["-128", "352"]]):
        add(f"{ls}.final_dim_bad_{i}", ls, ["--final-dim"] + v, 2, err="--final-dim")
    add(f"{ls}.downsample_not_dividing", ls, ["--downsample", "3"], 2, err="does not divide")
    add(f"{ls}.grid_too_many_cells", ls, ["--xbound", "-1e6", "1e6", "0.01"], 2, err="int32")
    numeric(ls, "--downsample", ["", "-1", "1.5", "x"], extra_bad=["0", "8193"])  # the shared parser's integers
    numeric(ls, "--repeat", ["", "-1"], extra_bad=["0"])
    numeric(ls, "--voxel", ["", "Trunc", "round", "floor "])
    for flag, value in [("--voxel", "floor"), ("--downsample", "16"), ("--out", "a.npy"), ("--final-dim", "128,352")]:
        twice(ls, flag, value)
    add(f"{ls}.image_png", ls, ["--image", os.path.join(f["out_dir"], "ls.png")], 2, err=".svg")
    for flag in ["--out", "--image"]:
        add(f"{ls}.{flag.strip('-')}_empty_path", ls, [flag, ""], 2, err="needs a path")
    # Outputs on the small grid (the scene is slow under ASan at LSS's).
    add(f"{ls}.out_dev_full", ls, ["--out", "/dev/full"] + LS_GRID + one, 1, err="/dev/full")
    add(f"{ls}.image_no_dir", ls, ["--image", f["no_dir_out"] + ".svg"] + LS_GRID + one, 1, err="cannot create")
    add(f"{ls}.out_no_dir", ls, ["--out", f["no_dir_out"]] + LS_GRID + one, 1, err="cannot create")
    add(f"{ls}.to_dev_full", ls, LS_GRID + one, 1, err="write error", stdout="/dev/full")


def sft_dataset_cases(add, numeric, twice, f):
    """vdt_sft_dataset (vlm, sft): bad ground truth named with its line and field, flags, outputs."""
    sd = "vdt_sft_dataset"

    def jsonl(n, check=None):
        def run(out):
            lines = out.decode().splitlines()
            assert len(lines) == n, f"{len(lines)} lines, expected {n}"
            objs = [json.loads(line) for line in lines]
            for o in objs:
                assert [m["role"] for m in o["messages"]] == ["system", "user", "assistant"], o
                json.loads(o["messages"][2]["content"])
            if check:
                check(objs)
        return run

    answer = lambda o: json.loads(o["messages"][2]["content"])
    add(f"{sd}.no_file", sd, [], 2, err="missing FILE.csv")
    add(f"{sd}.second_file", sd, [f["sft_good.csv"], f["sft_good.csv"]], 2, err="second")
    add(f"{sd}.good_sample", sd, [SFT_SAMPLE, "--quiet"], 0, check=jsonl(7))
    add(f"{sd}.good_one", sd, [f["sft_good.csv"]], 0,
        check=jsonl(1, lambda o: None if [d["class"] for d in answer(o[0])["detections"]] == ["car"] else 1 / 0))
    add(f"{sd}.good_crlf", sd, [f["sft_crlf.csv"]], 0, check=jsonl(1))
    add(f"{sd}.good_out_file", sd, [SFT_SAMPLE, "--out", os.path.join(f["out_dir"], "sft.jsonl")], 0)
    add(f"{sd}.good_waypoints_3_dt_1", sd, [f["sft_good.csv"], "--waypoints", "3", "--dt", "1"], 0,
        check=jsonl(1, lambda o: None if answer(o[0])["path"] == [[8, 0], [16, 0], [24, 0]] else 1 / 0))
    add(f"{sd}.good_no_reason", sd, [f["sft_good.csv"], "--no-reason"], 0,
        check=jsonl(1, lambda o: None if "reason" not in answer(o[0])["advice"] else 1 / 0))
    add(f"{sd}.good_any_corner", sd, [SFT_SAMPLE, "--visible-by", "any_corner"], 0, check=jsonl(7))
    # A 2x zoomed camera record hides the car at u = -193 that CAM_FRONT sees at u = 312.
    add(f"{sd}.good_camera_record", sd, [f["sft_camera_zoom.csv"]], 0,
        check=jsonl(1, lambda o: None if answer(o[0])["detections"] == [] else 1 / 0))
    add(f"{sd}.good_escaped_image", sd, [f["sft_quoted_image.csv"]], 0,
        check=jsonl(1, lambda o: None if o[0]["images"] == ['img/"odd" \\name ü.jpg'] else 1 / 0))
    add(f"{sd}.good_keep_nearest", sd, [f["sft_many_objects.csv"], "--keep-nearest"], 0,
        check=jsonl(1, lambda o: None if len(answer(o[0])["detections"]) == 128 else 1 / 0))
    add(f"{sd}.many_objects", sd, [f["sft_many_objects.csv"]], 1, err="130 objects are visible")
    add(f"{sd}.max_range_small", sd, [f["sft_good.csv"], "--max-range", "10"], 0,
        check=jsonl(1, lambda o: None if answer(o[0])["detections"] == [] else 1 / 0))
    for name, err in [("sft_truncated.csv", "sft_truncated.csv:42:"),
                      ("sft_truncated.csv", "an ego_future record has 7 fields (ID,KIND,T,X,Y,YAW,SPEED), this one 5"),
                      ("sft_nan.csv", ":4: x (field 4) must be finite"),
                      ("sft_inf_object.csv", ":8: width (field 8) must be finite"),
                      ("sft_not_number.csv", ":3: yaw (field 6) is not a number: 'zero'"),
                      ("sft_pose_columns.csv", ":5: an ego_future record has 7 fields"),
                      ("sft_object_columns.csv", ":8: an object record has 10 fields"),
                      ("sft_sample_columns.csv", ":1: a sample record has 4 fields"),
                      ("sft_unknown_class.csv", ":8: unknown class 'vehicle.car' (field 3;"),
                      ("sft_unsorted.csv", ":6: ego_future t 2 s is not after t 2.5 s of line 5"),
                      ("sft_future_t0.csv", ":2: ego_future t 0 s must be > 0"),
                      ("sft_past_positive.csv", ":9: ego_past t 0.5 s must be < 0"),
                      ("sft_short_future.csv", "ego_future ends at t 2.5 s"),
                      ("sft_bad_size.csv", ":8: object size 4.6 x -1.9 x 1.7 m must be positive"),
                      ("sft_before_sample.csv", ":1: an ego_future record of sample 's1' comes before its sample record"),
                      ("sft_not_contiguous.csv", ":17: a record of sample 's1' (line 1) after sample 's2' began"),
                      ("sft_duplicate.csv", ":9: sample 's1' again (first at line 1)"),
                      ("sft_unknown_kind.csv", ":9: unknown record kind 'lidar'"),
                      ("sft_empty_id.csv", ":9: empty sample id"),
                      ("sft_empty_image.csv", ":1: empty image path"),
                      ("sft_one_field.csv", ":9: expected ID,KIND"),
                      ("sft_empty_kind.csv", ":9: empty record kind (field 2)"),
                      ("sft_nul.csv", "line 8 holds a NUL"),
                      ("sft_camera_singular.csv", "intrins is singular"),
                      ("sft_camera_twice.csv", ":10: a second camera record"),
                      ("sft_bad_utf8_image.csv", "image path: byte 4"),
                      ("sft_comments_only.csv", "no sample records")]:
        add(f"{sd}.{name.split('.')[0]}_{len(err)}", sd, [f[name]], 1, err=err)
    file_cases(add, sd, [], f)
    add(f"{sd}.horizon_past_future", sd, [f["sft_good.csv"], "--horizon", "4"], 1, err="before t 4 s")
    add(f"{sd}.waypoints_past_future", sd, [f["sft_good.csv"], "--waypoints", "8"], 1, err="(path waypoint 6)")
    numeric(sd, "--waypoints", ["", "x", "-1", "1.5"], base=[f["sft_good.csv"]], extra_bad=["0", "17"])
    for flag in ["--dt", "--horizon", "--max-range"]:
        numeric(sd, flag, ["", "nan", "inf", "x", "-1"], base=[f["sft_good.csv"]], extra_bad=["0"])
    numeric(sd, "--visible-by", ["", "center", "corners"], base=[f["sft_good.csv"]])
    for flag, value in [("--out", "a.jsonl"), ("--waypoints", "6"), ("--dt", "0.5"), ("--visible-by", "centre")]:
        twice(sd, flag, value, base=[f["sft_good.csv"]])
    add(f"{sd}.quiet_twice", sd, [f["sft_good.csv"], "--quiet", "--quiet"], 2, err="given twice")
    add(f"{sd}.out_empty_path", sd, [f["sft_good.csv"], "--out", ""], 2, err="--out needs a path")
    add(f"{sd}.out_no_dir", sd, [f["sft_good.csv"], "--out", f["no_dir_out"]], 1, err="cannot create")
    add(f"{sd}.out_dev_full", sd, [SFT_SAMPLE, "--out", "/dev/full"], 1, err="/dev/full")
    add(f"{sd}.to_dev_full", sd, [SFT_SAMPLE], 1, err="write error", stdout="/dev/full")


# ---- vdt_vlm_parse (vlm, fuzz): VLM answers on stdin or in a file -------------------------------------

VLM_GOOD = (b'{"detections": [{"class": "car", "x": 12.5, "y": -3.2, "size": [4.6, 1.9]}], '
            b'"advice": {"speed": "keep", "direction": "straight", "reason": "the lane is clear"}, '
            b'"path": [[2.1, 0.0], [4.3, 0.1], [6.4, 0.2]]}')
VLM_TAGGED = (b'I see a car. <detections>[{"class": "car", "x": 12.5, "y": -3.2}]</detections>\n'
              b'<advice>{"speed": "keep", "direction": "straight"}</advice> <path>[[2.1, 0.0], [4.3, 0.1]]</path>')


def vlm_parse_files(put):
    put("vlm_good.txt", b"Here is my answer:\n```json\n" + VLM_GOOD + b"\n```\nDrive safely.\n")


def vlm_answer_check(waypoints=None, tagged=False):
    """The canonical JSON object (or the three tags) with the expected path length."""
    def check(out):
        text = out.decode("utf-8")
        assert text.endswith("\n") and text.count("\n") == (3 if tagged else 1), f"not one answer: {text[:200]!r}"
        if tagged:
            path = json.loads(text[text.index("<path>") + 6:text.index("</path>")])
            assert "<detections>" in text and "<advice>" in text, "a tag is missing"
        else:
            obj = json.loads(text)
            assert list(obj) == ["detections", "advice", "path"], f"keys {list(obj)}"
            assert obj["detections"][0]["class"] == "car" and obj["advice"]["speed"] == "keep", "values changed"
            path = obj["path"]
        if waypoints is not None:
            assert len(path) == waypoints, f"{len(path)} waypoints, expected {waypoints}"
    return check


def vlm_parse_cases(add, numeric, twice, f):
    vp = "vdt_vlm_parse"
    add(f"{vp}.good_stdin", vp, [], 0, stdin=VLM_GOOD, check=vlm_answer_check(3))
    add(f"{vp}.good_file_fenced", vp, [f["vlm_good.txt"]], 0, check=vlm_answer_check(3))
    add(f"{vp}.good_dash_stdin", vp, ["-"], 0, stdin=VLM_GOOD, check=vlm_answer_check(3))
    add(f"{vp}.good_tagged_input", vp, [], 0, stdin=VLM_TAGGED, check=vlm_answer_check(2))
    add(f"{vp}.good_tagged_output", vp, ["--tagged-output"], 0, stdin=VLM_GOOD, check=vlm_answer_check(3, tagged=True))
    add(f"{vp}.good_waypoints_exact", vp, ["--waypoints", "3"], 0, stdin=VLM_GOOD, check=vlm_answer_check(3))
    for how in ["time", "arc_length"]:
        add(f"{vp}.good_resample_{how}", vp, ["--waypoints", "6", "--resample", how, f["vlm_good.txt"]], 0,
            check=vlm_answer_check(6))
    add(f"{vp}.good_huge_whitespace", vp, [], 0, stdin=VLM_GOOD.replace(b", ", b"," + b" " * 300_000),
        check=vlm_answer_check(3))
    add(f"{vp}.good_crlf", vp, [], 0, stdin=VLM_GOOD.replace(b", ", b",\r\n"), check=vlm_answer_check(3))
    # Bad answers: exit 1 with the error's code named on stderr ("[truncated]"), never a crash.
    huge = b'{"detections": [' + b" " * 3_000_000 + b"x]"
    cut = VLM_GOOD.index(b"[6.4")
    bad = [("empty", b"", "[no_answer]"),
           ("whitespace_only", b" \n\t\r\n", "[no_answer]"),
           ("prose_only", b"I cannot see the road, sorry.\n", "[no_answer]"),
           ("binary_garbage", bytes((i * 37 + 11) % 256 for i in range(4096)), "vlm answer"),
           ("nul_byte", VLM_GOOD.replace(b", ", b",\0", 1), "[syntax]"),
           ("huge_line", huge, f"line 1, column {len(huge) - 1}"),
           ("huge_string", VLM_GOOD.replace(b"the lane is clear", b"r" * 1_000_000), "[capacity_exceeded]"),
           ("invalid_utf8", VLM_GOOD.replace(b"clear", b"cl\xffear"), "[invalid_utf8]"),
           ("overlong_utf8", VLM_GOOD.replace(b"clear", b"cl\xc0\xafear"), "[invalid_utf8]"),
           ("surrogate_utf8", VLM_GOOD.replace(b"clear", b"cl\xed\xa0\x80ear"), "[invalid_utf8]"),
           ("lone_surrogate_escape", VLM_GOOD.replace(b"clear", b"cl\\udc00ear"), "[invalid_utf8]"),
           ("truncated_mid_path", VLM_GOOD[:cut + 3], "[truncated]"),
           ("truncated_mid_number", VLM_GOOD[:cut + 2], "[truncated]"),
           ("truncated_mid_string", VLM_GOOD[:VLM_GOOD.index(b"clear") + 2], "[truncated]"),
           ("truncated_mid_escape", VLM_GOOD[:VLM_GOOD.index(b"clear")] + b"\\u00", "[truncated]"),
           ("truncated_mid_utf8", VLM_GOOD[:VLM_GOOD.index(b"clear")] + b"\xe2\x82", "[truncated]"),
           ("truncated_fence", b"```json\n" + VLM_GOOD[:60], "[truncated]"),
           ("truncated_tag", VLM_TAGGED[:-4], "[truncated]"),
           ("truncated_after_object_open", b"Sure: {", "[truncated]"),
           ("duplicate_key", VLM_GOOD.replace(b'"y": -3.2', b'"y": -3.2, "y": 1'), "[duplicate_key]"),
           ("missing_path", VLM_GOOD[:VLM_GOOD.index(b', "path"')] + b"}", "[missing_key]"),
           ("wrong_type", VLM_GOOD.replace(b'"x": 12.5', b'"x": [12.5]'), "[wrong_type]"),
           ("unknown_speed", VLM_GOOD.replace(b'"keep"', b'"fast"'), "[unknown_value]"),
           ("nan", VLM_GOOD.replace(b"[4.3, 0.1]", b"[NaN, 0.1]"), "[not_finite]"),
           ("overflow", VLM_GOOD.replace(b"[4.3, 0.1]", b"[1e999, 0.1]"), "[not_finite]"),
           ("feet", VLM_GOOD.replace(b'"x": 12.5', b'"x": "40 ft"'), "[unsupported_unit]"),
           ("empty_path", VLM_GOOD[:VLM_GOOD.index(b'"path"')] + b'"path": []}', "[too_few_waypoints]"),
           ("too_many_detections", VLM_GOOD.replace(b'"detections": [', b'"detections": ['
                                                    + b'{"class": "car", "x": 1, "y": 0}, ' * 32), "[capacity_exceeded]"),
           ("deep_unknown", VLM_GOOD.replace(b'{"detections"', b'{"deep": ' + b"[" * 100_000 + b', "detections"'),
            "[capacity_exceeded]")]
    for name, text, err in bad:
        add(f"{vp}.bad_stdin_{name}", vp, [], 1, err=err, stdin=text)
    add(f"{vp}.waypoints_too_many", vp, ["--waypoints", "2"], 1, err="[too_many_waypoints]", stdin=VLM_GOOD)
    add(f"{vp}.waypoints_too_few", vp, ["--waypoints", "6"], 1, err="[too_few_waypoints]", stdin=VLM_GOOD)
    add(f"{vp}.stdin_directory", vp, [], 1, err="read error", stdin=("dir",))
    add(f"{vp}.to_dev_full", vp, [], 1, err="write error", stdin=VLM_GOOD, stdout="/dev/full")
    file_cases(add, vp, [], f)
    # Flags.
    numeric(vp, "--waypoints", ["", "-1", "1.5", "x", "0x"], extra_bad=["0", "17"])
    numeric(vp, "--resample", ["", "linear", "Time"], base=["--waypoints", "6"])
    twice(vp, "--waypoints", "6")
    add(f"{vp}.tagged_output_twice", vp, ["--tagged-output", "--tagged-output"], 2, err="given twice", stdin=VLM_GOOD)
    add(f"{vp}.resample_without_waypoints", vp, ["--resample", "time"], 2, err="only used", stdin=VLM_GOOD)
    add(f"{vp}.two_files", vp, [f["vlm_good.txt"], f["vlm_good.txt"]], 2, err="second")


# ---- vdt_evaluate (eval): planning-metric inputs in safetensors and .npz ------------------------------

def eval_files(put):
    """pred/gt/valid/boxes/occupancy tensors for vdt_evaluate: a good pair of samples and one
    defect per file."""
    import zipfile
    s, t = 2, 6
    gt = [[(4.0 * (k + 1), 0.1 * k) for k in range(t)] for _ in range(s)]
    pred = [[(x + 0.3, y - 0.2) for x, y in row] for row in gt]

    def flat(rows):
        return [v for row in rows for xy in row for v in xy]
    boxes = [[0, 2, 0, 15.0, 3.5, 0.2, 4.5, 1.9], [1, 5, 1, 26.0, -0.1, 0.0, 0.7, 0.7], [1, 0, 2, 9.0, 6.0, 0.0, 1.0, 0.5]]

    def tensors(**change):
        d = {"pred": ("F32", [s, t, 2], f32(flat(pred))), "gt": ("F32", [s, t, 2], f32(flat(gt))),
             "valid": ("U8", [s, t], bytes([1] * (s * t - 1) + [0])),
             "boxes": ("F32", [len(boxes), 8], f32(sum(boxes, [])))}
        d.update(change)
        return safetensors_bytes([(k, v[0], v[1], v[2]) for k, v in d.items() if v is not None])
    nan, inf = float("nan"), float("inf")
    put("ev_good.safetensors", tensors())
    put("ev_f64_bool.safetensors", tensors(pred=("F64", [s, t, 2], f64(flat(pred))), gt=("F64", [s, t, 2], f64(flat(gt))),
                                           valid=("BOOL", [s, t], bytes([1] * (s * t))),
                                           boxes=("F64", [len(boxes), 8], f64(sum(boxes, [])))))
    put("ev_no_valid.safetensors", tensors(valid=None))
    put("ev_no_boxes_sources.safetensors", tensors(boxes=None))
    put("ev_zero_boxes.safetensors", tensors(boxes=("F32", [0, 8], b"")))
    put("ev_no_pred.safetensors", tensors(pred=None))
    put("ev_no_gt.safetensors", tensors(gt=None))
    put("ev_gt_samples.safetensors", tensors(gt=("F32", [3, t, 2], f32(flat(gt) + flat(gt[:1])))))
    put("ev_gt_steps.safetensors", tensors(gt=("F32", [s, 5, 2], f32(flat([r[:5] for r in gt])))))
    put("ev_pred_rank.safetensors", tensors(pred=("F32", [s, t * 2], f32(flat(pred)))))
    put("ev_pred_int.safetensors", tensors(pred=("I32", [s, t, 2], struct.pack(f"<{s * t * 2}i", *([1] * (s * t * 2))))))
    put("ev_valid_f32.safetensors", tensors(valid=("F32", [s, t], f32([1.0] * (s * t)))))
    put("ev_valid_shape.safetensors", tensors(valid=("U8", [s, t - 1], bytes([1] * (s * (t - 1))))))
    p = flat(pred)
    p[(1 * t + 3) * 2 + 1] = nan
    put("ev_nan_pred.safetensors", tensors(pred=("F32", [s, t, 2], f32(p))))
    g = flat(gt)
    g[(0 * t + 5) * 2] = inf
    put("ev_inf_gt.safetensors", tensors(gt=("F32", [s, t, 2], f32(g))))
    b = sum(boxes, [])
    b[8 + 4] = nan
    put("ev_nan_boxes.safetensors", tensors(boxes=("F32", [3, 8], f32(b))))
    for name, row, col, v in [("sample", 1, 0, 2.0), ("step", 0, 1, 6.0), ("class", 2, 2, 3.0), ("width", 1, 7, -0.7),
                              ("frac_step", 0, 1, 1.5)]:
        b = [list(r) for r in boxes]
        b[row][col] = v
        put(f"ev_box_{name}.safetensors", tensors(boxes=("F32", [3, 8], f32(sum(b, [])))))
    put("ev_boxes_cols.safetensors", tensors(boxes=("F32", [3, 7], f32([0.0] * 21))))
    put("ev_short_t.safetensors", tensors(pred=("F32", [s, 4, 2], f32(flat([r[:4] for r in pred]))),
                                          gt=("F32", [s, 4, 2], f32(flat([r[:4] for r in gt]))),
                                          valid=("U8", [s, 4], bytes([1] * (s * 4))), boxes=None))
    put("ev_t17.safetensors", tensors(pred=("F32", [1, 17, 2], f32([0.0] * 34)), gt=("F32", [1, 17, 2], f32([0.0] * 34)),
                                      valid=None, boxes=None))
    put("ev_empty_s.safetensors", tensors(pred=("F32", [0, t, 2], b""), gt=("F32", [0, t, 2], b""),
                                          valid=None, boxes=None))
    n = 200
    occ = bytearray(s * t * n * n)
    occ[((1 * t + 5) * n + 148) * n + 100] = 1  # one occupied cell ahead (x = 24.25 m) at the last step
    put("ev_occ.safetensors", tensors(occupancy=("U8", [s, t, n, n], bytes(occ)), boxes=None))
    put("ev_occ_and_boxes.safetensors", tensors(occupancy=("U8", [s, t, n, n], bytes(occ))))
    put("ev_occ_hw.safetensors", tensors(occupancy=("U8", [s, t, n, n // 2], bytes(occ[:len(occ) // 2])), boxes=None))
    put("ev_occ_f32.safetensors", tensors(occupancy=("F32", [s, t, 2, 2], f32([0.0] * (s * t * 4))), boxes=None))
    put("ev_occ_samples.safetensors", tensors(occupancy=("U8", [1, t, n, n], bytes(occ[:len(occ) // 2])), boxes=None))
    # np.savez's layout, written with the standard library's zipfile: stored .npy members.
    import io as _io

    def npz(members):
        buf = _io.BytesIO()
        with zipfile.ZipFile(buf, "w", zipfile.ZIP_STORED) as z:
            for k, v in members.items():
                z.writestr(k + ".npy", v)
        return buf.getvalue()
    good_npz = npz({"pred": npy_bytes("<f4", (s, t, 2), f32(flat(pred))), "gt": npy_bytes("<f8", (s, t, 2), f64(flat(gt))),
                    "valid": npy_bytes("|u1", (s, t), bytes([1] * (s * t))),
                    "boxes": npy_bytes("<f4", (3, 8), f32(sum(boxes, [])))})
    put("ev_good.npz", good_npz)
    put("ev_npz_no_gt.npz", npz({"pred": npy_bytes("<f4", (s, t, 2), f32(flat(pred)))}))
    put("ev_npz_truncated.npz", good_npz[:len(good_npz) - 30])  # the end of central directory record cut
    put("ev_occ_100.safetensors", tensors(occupancy=("U8", [s, t, 100, 100], bytes(s * t * 100 * 100)), boxes=None))

    def fortran(rows_):  # the C-order nested list's values in Fortran (column-major) order
        import itertools
        shape = []
        r = rows_
        while isinstance(r, (list, tuple)):
            shape.append(len(r))
            r = r[0]

        def at(idx):
            v = rows_
            for i in idx:
                v = v[i]
            return v
        return [at(tuple(reversed(idx))) for idx in itertools.product(*[range(n) for n in reversed(shape)])]
    # Sample 1's step 2 invalid (Fortran offset 1 + 2 * 2 = 5, which read as C order is sample 0's
    # step 5) and sample 1 off by (0.6, -0.2) instead of (0.3, -0.2): a reader ignoring
    # fortran_order counts sample 1 instead of sample 0 and reports another L2.
    valid_rows = [[1] * t for _ in range(s)]
    valid_rows[1][2] = 0
    pred_f = [pred[0], [(x + 0.6, y - 0.2) for x, y in gt[1]]]
    put("ev_fortran.npz", npz({"pred": npy_bytes("<f4", (s, t, 2), f32(fortran(pred_f)), fortran=True),
                               "gt": npy_bytes("<f8", (s, t, 2), f64(fortran(gt)), fortran=True),
                               "valid": npy_bytes("|u1", (s, t), bytes(fortran(valid_rows)), fortran=True),
                               "boxes": npy_bytes("<f4", (3, 8), f32(fortran(boxes)), fortran=True)}))
    t8 = 8
    gt8 = [[(4.0 * (k + 1), 0.1 * k) for k in range(t8)] for _ in range(s)]
    pred8 = [[(x + 0.3, y - 0.2) for x, y in row] for row in gt8]
    boxes8 = boxes + [[0, 7, 0, 30.0, 0.0, 0.0, 4.5, 1.9]]
    put("ev_t8.safetensors", safetensors_bytes([("pred", "F32", [s, t8, 2], f32(flat(pred8))),
                                                ("gt", "F32", [s, t8, 2], f32(flat(gt8))),
                                                ("boxes", "F32", [len(boxes8), 8], f32(sum(boxes8, [])))]))
    put(os.fsdecode(b"ev_\xff.safetensors"), tensors())


def eval_cases(add, numeric, twice, f):
    ev = "vdt_evaluate"
    good = f["ev_good.safetensors"]
    conventions = ["uniad", "stp3", "vad", "bev_planner"]

    def tables(n, names=None, contains=()):
        def check(out):
            text = out.decode()
            got = text.count("| Method | L2 (m) 1s | 2s | 3s | Avg | Col. (%) 1s | 2s | 3s | Avg |")
            assert got == n, f"{got} tables, expected {n}"
            for name in names or []:
                assert f"**Convention {name}**" in text and f"name: {name} -- " in text, f"no {name} table"
            for c in contains:
                assert c in text, f"no '{c}' in the output"
        return check

    def json_tables(names):
        def check(out):
            obj = json.loads(out)
            got = [t["convention"]["name"] for t in obj["tables"]]
            assert got == names, got
        return check

    def json_fields(names, samples_counted):
        def check(out):
            json_tables(names)(out)
            t = json.loads(out)["tables"][0]
            assert t["samples_counted"] == samples_counted, t["samples_counted"]
            # Sample 0 (sample 1's last step is invalid): |pred - gt| = |(0.3, -0.2)| at every step.
            want = (0.3 ** 2 + 0.2 ** 2) ** 0.5
            assert all(abs(v - want) < 1e-6 for v in t["l2"]), (t["l2"], want)  # float32 inputs: ~1e-7 m
        return check

    def json_label(want):
        def check(out):
            obj = json.loads(out.decode("utf-8"))  # strict: invalid UTF-8 raises
            assert obj["tables"][0]["label"] == want, obj["tables"][0]["label"]
        return check

    add(f"{ev}.no_file", ev, [], 2, err="missing FILE")
    add(f"{ev}.second_file", ev, [good, good], 2, err="second")
    numeric(ev, "--convention", ["", "UniAD", "st-p3", "all "], base=[good])
    numeric(ev, "--method", ["", "box", "Exact"], base=[good])
    numeric(ev, "--frame", ["", "imu", "LIDAR"], base=[good])
    numeric(ev, "--raster-rule", ["", "centre", "fillPoly", "rounded_corners", "stp3"], base=[good])
    for flag, value in [("--convention", "vad"), ("--method", "raster"), ("--frame", "ego"), ("--label", "x"),
                        ("--markdown", os.path.join(f["out_dir"], "ev.md")), ("--svg", os.path.join(f["out_dir"], "ev.svg"))]:
        twice(ev, flag, value, base=[good])
    add(f"{ev}.json_twice", ev, [good, "--json", "--json"], 2, err="given twice")
    add(f"{ev}.raster_rule_with_exact", ev, [good, "--method", "exact", "--raster-rule", "cell_centre"], 2,
        err="--raster-rule is only used with --method raster")
    add(f"{ev}.markdown_empty_path", ev, [good, "--markdown", ""], 2, err="--markdown needs a path")
    add(f"{ev}.svg_empty_path", ev, [good, "--svg", ""], 2, err="--svg needs a path")
    # Good runs.
    add(f"{ev}.good_all", ev, [good], 0, check=tables(4, conventions))
    add(f"{ev}.good_one", ev, [good, "--convention", "bev_planner"], 0, check=tables(1, ["bev_planner"]))
    add(f"{ev}.good_json", ev, [good, "--json"], 0, check=json_tables(conventions))
    add(f"{ev}.good_json_one", ev, [good, "--json", "--convention", "stp3"], 0, check=json_tables(["stp3"]))
    add(f"{ev}.good_f64_bool", ev, [f["ev_f64_bool.safetensors"]], 0, check=tables(4, conventions))
    add(f"{ev}.good_no_valid", ev, [f["ev_no_valid.safetensors"], "--convention", "stp3"], 0,
        check=tables(1, ["stp3"], ["2 of 2 samples counted"]))
    add(f"{ev}.good_invalid_step_filtered", ev, [good, "--convention", "vad"], 0,
        check=tables(1, ["vad"], ["1 of 2 samples counted"]))
    add(f"{ev}.good_zero_boxes", ev, [f["ev_zero_boxes.safetensors"]], 0, check=tables(4, conventions))
    add(f"{ev}.good_exact", ev, [good, "--method", "exact"], 0, check=tables(4, conventions, ["method: exact"]))
    add(f"{ev}.good_lidar", ev, [good, "--frame", "lidar", "--convention", "uniad"], 0, check=tables(1, ["uniad"]))
    add(f"{ev}.good_cell_centre", ev, [good, "--raster-rule", "cell_centre"], 0,
        check=tables(4, conventions, ["; raster rule cell_centre; input frame ego."]))
    add(f"{ev}.good_reference_rule", ev, [good, "--raster-rule", "reference"], 0,
        check=tables(4, conventions, [f"; raster rule {c}; input frame ego." for c in conventions]))
    add(f"{ev}.good_occupancy", ev, [f["ev_occ.safetensors"], "--convention", "uniad"], 0,
        check=tables(1, ["uniad"], ["collisions from tensor 'occupancy'; input frame ego."]))
    add(f"{ev}.good_occupancy_boxes_for_bev_planner", ev, [f["ev_occ_and_boxes.safetensors"]], 0,
        check=tables(4, conventions, ["collisions from tensor 'occupancy'; input frame ego.",
                                      "collisions from tensor 'boxes', rasterised; raster rule bev_planner;"]))
    # --convention all on a 200-cell occupancy without boxes: bev_planner (1000 cells) skipped.
    add(f"{ev}.good_all_skips_bev_planner", ev, [f["ev_occ.safetensors"], "--json"], 0,
        check=json_tables(conventions[:3]))
    add(f"{ev}.bad_occ_fits_none", ev, [f["ev_occ_100.safetensors"]], 1,
        err="no convention can be computed from")
    add(f"{ev}.bad_occ_named_bev_planner", ev, [f["ev_occ.safetensors"], "--convention", "bev_planner"], 1,
        err="convention 'bev_planner' uses a grid of 1000 x 1000 cells of 0.1 m")
    # Fortran-ordered .npz arrays (np.asfortranarray): the same numbers as the C-order file.
    add(f"{ev}.good_fortran_npz", ev, [f["ev_fortran.npz"], "--json", "--convention", "vad", "--method", "exact"], 0,
        check=json_fields(["vad"], samples_counted=1))
    # T = 8 with a box at step 7: the exact method ignores steps past the convention's 6.
    add(f"{ev}.good_exact_t8_box_step7", ev, [f["ev_t8.safetensors"], "--method", "exact", "--convention", "stp3",
                                              "--json"], 0, check=json_tables(["stp3"]))
    # A file name that is not UTF-8 (the default label): the JSON stays valid UTF-8.
    add(f"{ev}.good_latin1_name_json", ev, [f["ev_\udcff.safetensors"], "--json", "--convention", "stp3"], 0,
        check=json_label("ev_\ufffd.safetensors"))
    add(f"{ev}.good_npz", ev, [f["ev_good.npz"], "--json"], 0, check=json_tables(conventions))
    add(f"{ev}.good_outputs", ev, [good, "--markdown", os.path.join(f["out_dir"], "ev.md"), "--svg",
                                   os.path.join(f["out_dir"], "ev.svg"), "--label", 'a <"label"> & |pipe|'], 0,
        check=tables(4, conventions, ["| a <\"label\"> & \\|pipe\\| |"]))
    add(f"{ev}.no_samples", ev, [f["ev_empty_s.safetensors"], "--convention", "stp3", "--json"], 1,
        err="tensor 'pred' (0, 6, 2) holds no samples (S = 0)")
    # Bad inputs, each named.
    for name, err in [("ev_no_pred.safetensors", "no tensor 'pred'"), ("ev_no_gt.safetensors", "no tensor 'gt'"),
                      ("ev_gt_samples.safetensors", "tensor 'gt': expected shape (S, T, 2) = (2, 6, 2)"),
                      ("ev_gt_steps.safetensors", "tensor 'gt': expected shape (S, T, 2) = (2, 6, 2)"),
                      ("ev_pred_rank.safetensors", "tensor 'pred': expected shape (S, T, 2)"),
                      ("ev_pred_int.safetensors", "tensor 'pred': dtype I32, expected float32 or float64"),
                      ("ev_valid_f32.safetensors", "tensor 'valid': dtype F32, expected uint8 or bool"),
                      ("ev_valid_shape.safetensors", "tensor 'valid': expected shape (S, T) = (2, 6)"),
                      ("ev_nan_pred.safetensors", "tensor 'pred' (S, T, 2): element [1, 3, 1] is nan"),
                      ("ev_inf_gt.safetensors", "tensor 'gt' (S, T, 2): element [0, 5, 0] is inf"),
                      ("ev_nan_boxes.safetensors", "tensor 'boxes' (K, 8): element [1, 4] is nan"),
                      ("ev_box_sample.safetensors", "tensor 'boxes' row 1: sample 2 is not an index 0 .. S-1 = 1"),
                      ("ev_box_step.safetensors", "tensor 'boxes' row 0: step 6 is not a 0-based step index"),
                      ("ev_box_frac_step.safetensors", "tensor 'boxes' row 0: step 1.5 is not"),
                      ("ev_box_class.safetensors", "tensor 'boxes' row 2: class 3 is not 0 (vehicle)"),
                      ("ev_box_width.safetensors", "tensor 'boxes' row 1: length 0.7 and width -0.7 must be > 0"),
                      ("ev_boxes_cols.safetensors", "tensor 'boxes': expected shape (K, 8)"),
                      ("ev_short_t.safetensors", "T = 4 steps, convention 'uniad' needs 6"),
                      ("ev_t17.safetensors", "T = 17 steps, at most 16"),
                      ("ev_no_boxes_sources.safetensors", "needs the tensor 'occupancy' (S, T, H, W) or 'boxes'"),
                      ("ev_occ_hw.safetensors", "tensor 'occupancy': expected shape (S, T, H, W) = (2, 6, H, H)"),
                      ("ev_occ_f32.safetensors", "tensor 'occupancy': dtype F32"),
                      ("ev_occ_samples.safetensors", "tensor 'occupancy': expected shape"),
                      ("ev_npz_no_gt.npz", "no tensor 'gt'"), ("ev_npz_truncated.npz", "(.npz)")]:
        add(f"{ev}.bad_{name.split('.')[0][3:]}_{name.split('.')[1]}", ev, [f[name]], 1, err=err)
    add(f"{ev}.exact_without_boxes", ev, [f["ev_occ.safetensors"], "--method", "exact", "--convention", "vad"], 1,
        err="--method exact needs the tensor 'boxes'")
    file_cases(add, ev, [], f)
    add(f"{ev}.to_dev_full", ev, [good], 1, err="write error", stdout="/dev/full")
    add(f"{ev}.json_to_dev_full", ev, [good, "--json"], 1, err="write error", stdout="/dev/full")
    add(f"{ev}.markdown_no_dir", ev, [good, "--markdown", f["no_dir_out"]], 1, err="cannot create")
    add(f"{ev}.svg_no_dir", ev, [good, "--svg", f["no_dir_out"]], 1, err="cannot create")
    add(f"{ev}.svg_dev_full", ev, [good, "--svg", "/dev/full"], 1, err="cannot write")


# ---- vdt_plan (planner, plan): weights and case files of planner::Policy<DefaultConfig> -------------

PLAN_ANSWER = ('{"detections": [{"class": "car", "x": 12.5, "y": -3.2}], "advice": {"speed": "keep", '
               '"direction": "straight"}, "path": [[2.1, 0.0], [4.3, 0.1], [6.4, 0.2], [8.6, 0.3], [10.7, 0.4], '
               '[12.9, 0.6]]}')


def plan_files(put):
    """Case files for vdt_plan: bev_tokens (100, 128) (DefaultConfig's 10 x 10 BFC tokens, d 128), a
    proposal (6, 2) and the answer text; and weights files whose metadata disagrees or is not there."""
    import random
    rng = random.Random(16)
    tokens = [rng.gauss(0, 0.5) for _ in range(100 * 128)]
    proposal = [v for j in range(6) for v in (2.0 * (j + 1), 0.1 * j)]
    nan = float("nan")

    def case(answer=PLAN_ANSWER, **change):
        t = {"bev_tokens": ("F32", [100, 128], f32(tokens)), "proposal": ("F32", [6, 2], f32(proposal))}
        t.update(change)
        meta = {"vlm_answer": answer} if answer is not None else None
        return safetensors_bytes([(k, v[0], v[1], v[2]) for k, v in t.items() if v is not None], metadata=meta)
    put("plan_good.safetensors", case())
    put("plan_no_proposal.safetensors", case(proposal=None))
    put("plan_truncated.safetensors", case()[:-9])
    put("plan_proposal5.safetensors", case(proposal=("F32", [5, 2], f32(proposal[:10]))))
    put("plan_proposal_rank.safetensors", case(proposal=("F32", [12], f32(proposal))))
    put("plan_nan_proposal.safetensors", case(proposal=("F32", [6, 2], f32(proposal[:5] + [nan] + proposal[6:]))))
    put("plan_inf_tokens.safetensors", case(bev_tokens=("F32", [100, 128], f32(tokens[:300] + [float("inf")] + tokens[301:]))))
    put("plan_tokens_shape.safetensors", case(bev_tokens=("F32", [100, 64], f32(tokens[:6400]))))
    put("plan_i64_proposal.safetensors", case(proposal=("I64", [6, 2], struct.pack("<12q", *range(12)))))
    put("plan_f64_past_float.safetensors", case(proposal=("F64", [6, 2], f64(proposal[:3] + [1e300] + proposal[4:]))))
    put("plan_bad_answer.safetensors", case(answer=PLAN_ANSWER.replace("[6.4, 0.2]", "[6.4 0.2]")))
    put("plan_answer_5.safetensors", case(answer=PLAN_ANSWER.replace(", [12.9, 0.6]", "")))
    put("plan_no_answer.safetensors", case(answer=None))
    put("plan_both.safetensors", case(bev_grid=("F32", [64, 2, 2], f32([0.0] * 256))))
    put("plan_grid_shape.safetensors", case(bev_tokens=None, bev_grid=("F32", [64, 20, 20], f32([0.0] * 25600))))
    put("plan_no_bev.safetensors", case(bev_tokens=None))
    put("plan_unknown.safetensors", case(extra=("F32", [1], f32([0.0]))))
    put("plan_context.safetensors", case(context_embeddings=("F32", [2, 8], f32([0.0] * 16))))
    config = json.dumps({"hidden": 64, "waypoints": 6})
    put("plan_w_hidden.safetensors", safetensors_bytes([("x", "F32", [1], f32([0.0]))],
                                                        metadata={"vdt.planner.config": config}))
    put("plan_w_caf.safetensors", safetensors_bytes([("x", "F32", [1], f32([0.0]))],
                                                     metadata={"vdt.planner.config": '{"caf": false}'}))
    put("plan_w_unknown.safetensors", safetensors_bytes([("x", "F32", [1], f32([0.0]))],
                                                         metadata={"vdt.planner.config": '{"lora": 4}'}))
    put("plan_w_not_json.safetensors", safetensors_bytes([("x", "F32", [1], f32([0.0]))],
                                                          metadata={"vdt.planner.config": "hidden=128"}))
    put("plan_w_empty.safetensors", safetensors_bytes([("x", "F32", [1], f32([0.0]))],
                                                       metadata={"vdt.planner.config": '{"hidden": 128}'}))


def plan_cases(add, numeric, twice, f):
    """vdt_plan (planner, plan): bad weights and case files named, flags, outputs."""
    pl = "vdt_plan"
    rw = ["--random-weights", "3", "--repeat", "1"]
    good = f["plan_good.safetensors"]

    def ok(*want):
        def check(out):
            for w in want:
                assert w.encode() in out, f"no {w!r} in the output"
        return check
    add(f"{pl}.good_random_weights", pl, [good] + rw, 0, check=ok("waypoints (m):", "time: median", "proposal (m):"))
    add(f"{pl}.good_proposal_from_answer", pl, [f["plan_no_proposal.safetensors"]] + rw, 0,
        check=ok("from the answer's path", "waypoints (m):"))
    def svg_check(path, polylines):
        def check(out):
            import xml.etree.ElementTree as ET
            ok("waypoints (m", "svg: ")(out)
            lines = ET.parse(path).getroot().findall("{http://www.w3.org/2000/svg}polyline")
            assert len(lines) == polylines, f"{len(lines)} polylines in the SVG, expected {polylines}"
        return check
    svg = os.path.join(f["out_dir"], "plan_steps.svg")
    # The proposal, the start state, 10 steps' x0 predictions and the plan.
    add(f"{pl}.good_svg", pl, [good, "--svg", svg] + rw, 0, check=svg_check(svg, 13))
    add(f"{pl}.good_samples_svg", pl, [good, "--samples", "3", "--seed", "5", "--svg",
                                       os.path.join(f["out_dir"], "plan.svg")] + rw, 0,
        check=ok("3 samples (standard normal noise)", "sample 2:", "svg: "))
    for name, err in [("plan_truncated", ""), ("plan_proposal5", "proposal has 5 waypoints, the policy plans 6"),
                      ("plan_proposal_rank", "'proposal' has shape (12), the policy reads (any, 2)"),
                      ("plan_nan_proposal", "nan"), ("plan_inf_tokens", "inf"),
                      ("plan_tokens_shape", "'bev_tokens' has shape (100, 64), the policy reads (100, 128)"),
                      ("plan_i64_proposal", "is I64, not F32 or F64"), ("plan_f64_past_float", "proposal"),
                      ("plan_bad_answer", "metadata vlm_answer: vlm answer: syntax error at line 1, column 1"),
                      ("plan_answer_5", "too few waypoints"), ("plan_no_answer", "no metadata vlm_answer"),
                      ("plan_both", "both bev_grid and bev_tokens"),
                      ("plan_grid_shape", "'bev_grid' has shape (64, 20, 20), the policy reads (64, 200, 200)"),
                      ("plan_no_bev", "no bev_grid"), ("plan_unknown", "unknown tensor 'extra'"),
                      ("plan_context", "external context")]:
        add(f"{pl}.{name}", pl, [f[name + ".safetensors"]] + rw, 1, err=err)
    for name, err in [("plan_w_hidden", "has hidden 64, the compiled planner::DefaultConfig has 128"),
                      ("plan_w_caf", "has caf false, the compiled planner::DefaultConfig has true"),
                      ("plan_w_unknown", "the field 'lora'"), ("plan_w_not_json", "is not a JSON object"),
                      ("plan_w_empty", "bev.proj"), ("plan_truncated", "")]:
        add(f"{pl}.weights_{name}", pl, ["--weights", f[name + ".safetensors"], good, "--repeat", "1"], 1, err=err)
    add(f"{pl}.weights_missing", pl, ["--weights", f["missing"], good], 1, err="cannot open")
    add(f"{pl}.sigma_vlm_missing", pl, [good, "--sigma-vlm", f["missing"]] + rw, 1, err="cannot open")
    add(f"{pl}.sigma_vlm_not_one", pl, [good, "--sigma-vlm", f["plan_good.safetensors"]] + rw, 1, err="residual_mean")
    file_cases(add, pl, rw, f, label="case")
    add(f"{pl}.no_weights", pl, [good], 2, err="one of --weights")
    add(f"{pl}.both_weights", pl, [good, "--weights", good, "--random-weights", "1"], 2, err="one of --weights")
    add(f"{pl}.no_case", pl, rw, 2, err="missing CASE")
    add(f"{pl}.second_case", pl, [good, good] + rw, 2, err="second")
    add(f"{pl}.residuals_alone", pl, [good, "--residuals", good] + rw, 2, err="only used with --sigma-vlm")
    add(f"{pl}.seed_alone", pl, [good, "--seed", "1"] + rw, 2, err="only used with --samples")
    add(f"{pl}.prefix_random", pl, [good, "--prefix", "m."] + rw, 2, err="only used with --weights")
    add(f"{pl}.svg_empty_path", pl, [good, "--svg", ""] + rw, 2, err="needs a path")
    numeric(pl, "--samples", ["", "0", "17", "-1", "x"], base=[good] + rw)
    numeric(pl, "--sigma-start", ["0", "-1", "nan", "inf", "x"], base=[good] + rw)
    numeric(pl, "--repeat", ["0", "x"], base=[good, "--random-weights", "3"])
    twice(pl, "--svg", "a.svg", base=[good] + rw)
    add(f"{pl}.svg_no_dir", pl, [good, "--svg", f["no_dir_out"]] + rw, 1, err="cannot create")
    add(f"{pl}.svg_dev_full", pl, [good, "--svg", "/dev/full"] + rw, 1, err="cannot write")
    add(f"{pl}.to_dev_full", pl, [good] + rw, 1, err="write error", stdout="/dev/full")


# ---- sim (view): vdt_synth_view and vdt_sim_report -----------------------------------------------
def sim_view_cases(add, numeric, twice, f):
    """vdt_synth_view and vdt_sim_report (sim, view): flags, unknown mixes, keyframes past the
    episode, unwritable outputs, each named on stderr."""
    sv, sr = "vdt_synth_view", "vdt_sim_report"
    svg = os.path.join(f["out_dir"], "view.svg")
    view = ["--seed", "3", "--out", svg]

    def says(*want):
        def check(out):
            for w in want:
                assert w.encode() in out, f"no {w!r} in the output"
        return check
    # A few bad numbers per flag: the shared Cli parser meets the whole BAD_INTEGERS list elsewhere.
    bad = ["", "-1", "1.5", "12abc", "99999999999999999999999"]
    numeric(sv, "--seed", bad, base=["--out", svg], extra_bad=["18446744073709551616"])
    numeric(sv, "--keyframe", bad, base=view)
    numeric(sv, "--bev-channel", bad + ["8"], base=view)  # 8 channels: 0 .. 7
    numeric(sv, "--mix", [], base=view)
    numeric(sv, "--scenario", [], base=view)
    numeric(sv, "--out", [], base=["--seed", "3"])
    for flag, value in [("--seed", "3"), ("--mix", "all"), ("--scenario", "curve"), ("--keyframe", "1"),
                        ("--out", svg), ("--bev-channel", "1")]:
        twice(sv, flag, value, base=view)
    add(f"{sv}.no_seed", sv, ["--out", svg], 2, err="--seed is required")
    add(f"{sv}.no_out", sv, ["--seed", "3"], 2, err="--out")
    add(f"{sv}.empty_out", sv, ["--seed", "3", "--out", ""], 2, err="--out")
    add(f"{sv}.positional", sv, view + ["scene.svg"], 2, err="unexpected argument")
    add(f"{sv}.mix_and_scenario", sv, view + ["--mix", "all", "--scenario", "curve"], 2, err="exclude each other")
    add(f"{sv}.unknown_mix", sv, view + ["--mix", "highway"], 1, err="unknown scenario or mix 'highway'")
    add(f"{sv}.empty_mix", sv, view + ["--mix", ""], 1, err="empty mix")
    add(f"{sv}.bad_mix_weight", sv, view + ["--mix", "cruise:x"], 1, err="weight 'x' is not a number")
    add(f"{sv}.zero_mix", sv, view + ["--mix", "cruise:0"], 1, err="sum to 0")
    add(f"{sv}.unknown_scenario", sv, view + ["--scenario", "highway"], 1, err="unknown scenario 'highway'")
    add(f"{sv}.group_as_scenario", sv, view + ["--scenario", "junction"], 1, err="unknown scenario 'junction'")
    # The default episode has 20 keyframes; the last with a whole 3 s future is 14.
    add(f"{sv}.keyframe_past_episode", sv, view + ["--keyframe", "15"], 1, err="--keyframe 15 is past the episode")
    add(f"{sv}.keyframe_far_past", sv, view + ["--keyframe", "100000"], 1, err="past the episode")
    add(f"{sv}.unwritable_out", sv, ["--seed", "3", "--out", f["no_dir_out"]], 1, err="cannot create")
    add(f"{sv}.out_is_dir", sv, ["--seed", "3", "--out", f["out_dir"]], 1, err="cannot create")
    add(f"{sv}.out_dev_full", sv, ["--seed", "3", "--out", "/dev/full"], 1, err="cannot write")
    add(f"{sv}.summary_to_dev_full", sv, view, 1, err="write error", stdout="/dev/full")
    add(f"{sv}.good_last_keyframe", sv, view + ["--keyframe", "14"], 0, check=says("keyframe 14 ", "Wrote "))
    add(f"{sv}.good_first_keyframe_bev", sv, view + ["--keyframe", "0", "--bev-channel", "7"], 0,
        check=says("keyframe 0 ", "Wrote "))
    add(f"{sv}.good_weighted_mix", sv, view + ["--mix", "turn_left:1, junction_stop:0"], 0,
        check=says("scenario turn_left,"))

    report = ["--seed-begin", "0", "--count", "3"]
    numeric(sr, "--seed-begin", bad, base=["--count", "3"], extra_bad=["18446744073709551616"])
    numeric(sr, "--count", bad + ["0", "10000001"], base=["--seed-begin", "0"])  # -1 is the negative count
    numeric(sr, "--mix", [], base=report)
    numeric(sr, "--out", [], base=report)
    twice(sr, "--seed-begin", "0", base=["--count", "3"])
    twice(sr, "--count", "3", base=["--seed-begin", "0"])
    twice(sr, "--mix", "all", base=report)
    add(f"{sr}.json_twice", sr, report + ["--json", "--json"], 2, err="given twice")
    add(f"{sr}.no_bev_twice", sr, report + ["--no-bev", "--no-bev"], 2, err="given twice")
    add(f"{sr}.no_count", sr, ["--seed-begin", "0"], 2, err="--count is required")
    add(f"{sr}.no_seed_begin", sr, ["--count", "3"], 2, err="--seed-begin is required")
    add(f"{sr}.empty_out", sr, report + ["--out", ""], 2, err="--out needs a path")
    add(f"{sr}.seed_overflow", sr, ["--seed-begin", "18446744073709551615", "--count", "2"], 2, err="overflows")
    add(f"{sr}.positional", sr, report + ["SIM.md"], 2, err="unexpected argument")
    add(f"{sr}.unknown_mix", sr, report + ["--mix", "highway"], 1, err="unknown scenario or mix 'highway'")
    add(f"{sr}.unwritable_out", sr, report + ["--out", f["no_dir_out"]], 1, err="cannot create")
    add(f"{sr}.out_dev_full", sr, report + ["--no-bev", "--out", "/dev/full"], 1, err="cannot write")
    add(f"{sr}.json_to_dev_full", sr, report + ["--no-bev", "--json"], 1, err="write error", stdout="/dev/full")
    add(f"{sr}.markdown_to_dev_full", sr, report + ["--no-bev"], 1, err="write error", stdout="/dev/full")
    add(f"{sr}.good_json", sr, report + ["--json"], 0,
        check=json_check(["command", "scenarios", "metrics", "normality", "seconds"]))
    add(f"{sr}.good_last_seed", sr, ["--seed-begin", "18446744073709551615", "--count", "1", "--no-bev", "--mix",
                                     "lane_change"], 0, check=says("## Scenario counts", "lane_change_left"))
    add(f"{sr}.good_markdown_file", sr, report + ["--no-bev", "--out", os.path.join(f["out_dir"], "SIM.md")], 0,
        check=lambda out: None if out == b"" else 1 / 0)  # --out without --json: nothing on stdout
# ---- end sim (view) ------------------------------------------------------------------------------

# ---- sim (dataset): vdt_synth ------------------------------------------------------------------------
def synth_cases(add, numeric, twice, f):
    """vdt_synth (sim, dataset): flags, a bad mix, an --out that cannot be a directory, a good run."""
    sy = "vdt_synth"
    work = os.path.dirname(f["missing"])
    out = os.path.join(work, "synth_out")
    base = ["--seed-begin", "0", "--count", "2", "--grid", "coarse", "--quiet"]
    good = base + ["--out", out]
    add(f"{sy}.no_seed_begin", sy, ["--count", "2", "--out", out], 2, err="missing '--seed-begin'")
    add(f"{sy}.no_count", sy, ["--seed-begin", "0", "--out", out], 2, err="missing '--count'")
    add(f"{sy}.no_out", sy, base, 2, err="missing '--out'")
    add(f"{sy}.empty_out", sy, base + ["--out", ""], 2, err="--out needs a path")
    add(f"{sy}.positional", sy, good + ["extra"], 2, err="unexpected argument")
    numeric(sy, "--seed-begin", BAD_INTEGERS, base=["--count", "1", "--out", out],
            extra_bad=["9223372036854775808", "18446744073709551615"])
    numeric(sy, "--count", BAD_INTEGERS, base=["--seed-begin", "0", "--out", out], extra_bad=["0", "10000001"])
    numeric(sy, "--shard-size", BAD_INTEGERS, base=good, extra_bad=["0", "65537"])
    for flag, bad in (("--bev-dtype", ["f64", "F16", ""]), ("--rig", ["left", "6"])):
        numeric(sy, flag, bad, base=good)
    numeric(sy, "--grid", ["fine", ""], base=["--seed-begin", "0", "--count", "2", "--out", out])
    twice(sy, "--count", "2", base=["--seed-begin", "0", "--out", out])
    twice(sy, "--mix", "all", base=good)
    add(f"{sy}.quiet_twice", sy, good + ["--quiet"], 2, err="given twice")
    # A bad mix is a usage error (exit 2), named with its token (sim::mix_by_name's message).
    for i, (mix, err) in enumerate([("bogus", "--mix: sim::mix_by_name: token 1 'bogus' of 'bogus': unknown scenario or mix"),
                                    ("cruise:-1", "weight -1 must be finite and >= 0"), ("", "empty mix name"),
                                    ("cruise:x", "weight 'x' is not a number"), (":1", "unknown scenario or mix ''"),
                                    ("cruise:0", "sum to 0"),
                                    ("cruise:1e308,curve:1e308", "token 2 'curve:1e308'")]):
        add(f"{sy}.bad_mix_{i}", sy, good + ["--mix", mix], 2, err=err)
    add(f"{sy}.last_seed_past_i64", sy, ["--seed-begin", "9223372036854775807", "--count", "2", "--out", out], 2,
        err="at most 2^63-1")
    add(f"{sy}.good_last_seed", sy, ["--seed-begin", "9223372036854775806", "--count", "2", "--grid", "coarse",
        "--quiet", "--out", os.path.join(work, "synth_out5")], 0, check=lambda out: None if b"9223372036854775807" in out
        else (_ for _ in ()).throw(AssertionError("the last seed is not in the summary")))
    add(f"{sy}.shard_too_big", sy, ["--seed-begin", "0", "--count", "2000", "--shard-size", "2000", "--out", out],
        1, err="1 GiB")
    add(f"{sy}.out_is_a_file", sy, base + ["--out", f["x8.npy"]], 1, err="not a directory")
    add(f"{sy}.out_no_parent", sy, base + ["--out", os.path.join(work, "no_such_dir", "synth")], 1,
        err="cannot create")

    def good_check(out_dir, samples, shards):
        def check(stdout):
            text = stdout.decode()
            assert "scenes/s" in text and "broken answers:" in text, text
            ds = json.load(open(os.path.join(out_dir, "dataset.json")))
            assert ds["counts"]["samples"] == samples and len(ds["shards"]) == shards, ds["counts"]
            for s in ds["shards"]:
                assert os.path.getsize(os.path.join(out_dir, s["file"])) > 0
        return check
    add(f"{sy}.good", sy, good, 0, check=good_check(out, 2, 1))
    out3 = os.path.join(work, "synth_out3")
    add(f"{sy}.good_shards", sy, base + ["--out", out3, "--shard-size", "1", "--mix", "lane_change", "--rig", "front"],
        0, check=good_check(out3, 2, 2))
    add(f"{sy}.summary_to_dev_full", sy, base + ["--out", os.path.join(work, "synth_out4")], 1, err="write error",
        stdout="/dev/full")
# ---- end sim (dataset) ---------------------------------------------------------------------------------


# ---- eval_planner: vdt_evaluate_planner ---------------------------------------------------------
def evaluate_planner_cases(add, numeric, twice, f):
    """vdt_evaluate_planner (eval_planner): flags, the repeated --weights / --name pairs, missing
    files named (tools/check_evaluate_planner.py runs it on a real data set)."""
    ep = "vdt_evaluate_planner"
    data = ["--data", f["out_dir"]]
    numeric(ep, "--limit", ["", "0", "-1", "1.5", "12abc"], base=data)
    numeric(ep, "--samples", ["", "0", "17", "-1"], base=data + ["--weights", f["missing"], "--sigma-vlm", f["missing"]])
    numeric(ep, "--convention", ["", "vad", "STP3"], base=data)
    twice(ep, "--data", f["out_dir"])
    twice(ep, "--mlp", f["missing"], base=data)
    add(f"{ep}.no_data", ep, ["--json"], 2, err="--data is required")
    add(f"{ep}.empty_data", ep, ["--data", ""], 2, err="needs a path")
    add(f"{ep}.positional", ep, data + ["more"], 2, err="unexpected argument")
    add(f"{ep}.weights_no_value", ep, data + ["--weights"], 2, err="--weights needs a value")
    add(f"{ep}.weights_flag_value", ep, data + ["--weights", "--json"], 2, err="--weights needs a value")
    add(f"{ep}.name_first", ep, data + ["--name", "A", "--weights", f["missing"]], 2, err="there is none")
    add(f"{ep}.name_twice", ep, data + ["--weights", f["missing"], "--name", "A", "--name", "B"], 2,
        err="has a name already")
    add(f"{ep}.samples_no_weights", ep, data + ["--samples", "2", "--sigma-vlm", f["missing"]], 2,
        err="--samples plans with the first --weights")
    add(f"{ep}.samples_no_sigma", ep, data + ["--weights", f["missing"], "--samples", "2"], 2, err="--sigma-vlm")
    add(f"{ep}.sigma_without_samples", ep, data + ["--sigma-vlm", f["missing"]], 2, err="only used with --samples")
    add(f"{ep}.residuals_without_samples", ep, data + ["--residuals", f["missing"]], 2, err="only used with --samples")
    add(f"{ep}.dump_samples_without_samples", ep, data + ["--dump-samples", f["missing"]], 2,
        err="only used with --samples")
    add(f"{ep}.nothing_to_evaluate", ep, data + ["--no-baselines"], 2, err="nothing to evaluate")
    add(f"{ep}.missing_data", ep, ["--data", f["missing"]], 1, err="dataset.json")
    add(f"{ep}.no_dataset_json", ep, data, 1, err="dataset.json")
# ---- end eval_planner ----------------------------------------------------------------------------


# ---- closed_loop: vdt_closed_loop -----------------------------------------------------------------
def closed_loop_cases(add, numeric, twice, f):
    """vdt_closed_loop (closed_loop): flags, the planner list, the files each planner needs
    (tools/check_closed_loop.py runs it for real). The bad files fail before any episode runs."""
    cl = "vdt_closed_loop"
    quick = ["--count", "1", "--keyframes", "1", "--quiet"]
    numeric(cl, "--count", ["", "0", "-1", "1.5", "1000001", "12abc"])
    numeric(cl, "--keyframes", ["", "0", "55", "-1", "2.5"])
    numeric(cl, "--samples", ["", "0", "17"])
    numeric(cl, "--seed-begin", ["", "-1", "1e3", "9223372036854775808"])
    numeric(cl, "--noise-seed", ["", "-1", "nan"])
    twice(cl, "--planner", "cv")
    twice(cl, "--mix", "all")
    add(f"{cl}.positional", cl, ["episodes"], 2, err="unexpected argument")
    add(f"{cl}.planner_empty", cl, ["--planner", ""], 2, err="needs a planner name")
    add(f"{cl}.planner_blank", cl, ["--planner", "  "], 2, err="needs a planner name")
    add(f"{cl}.planner_unknown", cl, quick + ["--planner", "cv,tesla"], 1, err="unknown planner 'tesla'")
    add(f"{cl}.planner_trailing_comma", cl, quick + ["--planner", "cv,"], 1, err="unknown planner ''")
    add(f"{cl}.ad_mlp_without_mlp", cl, quick + ["--planner", "ad_mlp"], 1, err="needs --mlp")
    add(f"{cl}.mix_unknown", cl, quick + ["--mix", "parking"], 1, err="unknown scenario or mix 'parking'")
    add(f"{cl}.mix_bad_weight", cl, quick + ["--mix", "cruise:x"], 1, err="is not a number")
    add(f"{cl}.svg_empty", cl, ["--svg", ""], 2, err="needs a path: '--svg'")
    add(f"{cl}.trace_empty", cl, ["--trace", ""], 2, err="needs a path: '--trace'")
    add(f"{cl}.plans_empty", cl, ["--plans", ""], 2, err="needs a path: '--plans'")
    add(f"{cl}.mlp_empty", cl, ["--mlp", ""], 2, err="needs a path: '--mlp'")
    add(f"{cl}.weights_no_value", cl, ["--weights"], 2, err="--weights needs a value")
    add(f"{cl}.name_first", cl, ["--name", "A"], 2, err="there is none")
    add(f"{cl}.weights_missing", cl, quick + ["--weights", f["missing"]], 1, err="cannot open")
    add(f"{cl}.weights_garbage", cl, quick + ["--weights", f["not_npy.npy"]], 1, err="weights")
    add(f"{cl}.weights_directory", cl, quick + ["--weights", f["dir"]], 1, err="not a regular file")
    add(f"{cl}.mlp_missing", cl, quick + ["--planner", "ad_mlp", "--mlp", f["missing"]], 1, err="cannot open")
    add(f"{cl}.mlp_garbage", cl, quick + ["--planner", "ad_mlp", "--mlp", f["empty.bin"]], 1, err="AD-MLP")
    add(f"{cl}.sigma_missing", cl, quick + ["--planner", "vdt_k", "--sigma-vlm", f["missing"]], 1, err="sigma_VLM file")
    add(f"{cl}.svg_no_dir", cl, quick + ["--planner", "cv", "--svg", "/nonexistent/e.svg"], 1, err="cannot create")
    add(f"{cl}.svg_to_dev_full", cl, quick + ["--planner", "cv", "--svg", "/dev/full"], 1, err="cannot write")
    add(f"{cl}.trace_to_dev_full", cl, quick + ["--planner", "cv", "--trace", "/dev/full"], 1, err="cannot write")
    add(f"{cl}.to_dev_full", cl, quick + ["--planner", "cv"], 1, err="write error", stdout="/dev/full")
    add(f"{cl}.good_cv_json", cl, quick + ["--planner", "cv", "--json"], 0,
        check=json_check({"program", "command", "seed_begin", "count", "keyframes", "mix", "planners"}))
# ---- end closed_loop -----------------------------------------------------------------------------


def file_cases(add, prog, base, f, npy_ok=False, label="file"):
    """A path that is missing, a directory, a FIFO, a device, empty, truncated or not the format."""
    for name, path, err in [("missing", f["missing"], "cannot open"), ("directory", f["dir"], "not a regular file"),
                            ("fifo", f["fifo"], "not a regular file"), ("dev_zero", "/dev/zero", "not a regular file"),
                            ("dev_null", "/dev/null", "not a regular file"), ("empty", f["empty.bin"], ""),
                            ("header_only", f["header_only.npy"], ""), ("garbage", f["not_npy.npy"], ""),
                            ("truncated_npy", f["truncated.npy"], "")]:
        add(f"{prog}.{label}_{name}", prog, list(base) + [path], 1, err=err)


def embed_compile(cxx, include):
    """Compiles the header vdt_embed_weights wrote and checks that every tensor name round-trips."""
    def make(header):
        def check(out):
            src = header + ".check.cpp"
            want = ['quote"d', "back\\slash", "tab\tname", "new\nline", "q??/mark", "ünïcode", "ctrl\x01\x1f", "sl/ash"]
            lits = ", ".join('"' + "".join(f"\\{b:03o}" for b in n.encode()) + '"' for n in want)
            with open(src, "w") as s:
                s.write(f'#include "{header}"\n#include <cstring>\n#include <string_view>\n'
                        f"int main() {{\n  const char* want[] = {{{lits}}};\n"
                        f"  if (w::x_y::archive.count != {len(want)}) return 1;\n"
                        "  for (const char* n : want) if (w::x_y::archive.find(n) == nullptr) return 2;\n"
                        "  return w::x_y::archive.find(\"w\") == nullptr ? 0 : 3;\n}\n")
            exe = header + ".check"
            r = subprocess.run([cxx, "-std=c++17", "-Wall", "-Wextra", "-Werror", "-I", include, src, "-o", exe], capture_output=True, text=True, timeout=120)
            assert r.returncode == 0, "the generated header does not compile:\n" + r.stderr[-2000:]
            r = subprocess.run([exe], capture_output=True, timeout=30)
            assert r.returncode == 0, f"the compiled names do not round-trip (check returned {r.returncode})"
        return check
    return make


# ---- the runner --------------------------------------------------------------------------------------

def run_case(bin_dir, f, case):
    t0 = time.monotonic()
    problem = run_case_once(bin_dir, f, case)
    case.seconds = time.monotonic() - t0
    return problem


def run_case_once(bin_dir, f, case):
    cmd = [os.path.join(bin_dir, case.prog)] + case.args
    stdin = subprocess.DEVNULL
    opened = []
    if isinstance(case.stdin, tuple):
        stdin = os.open(f[case.stdin[0]], os.O_RDONLY)
        opened.append(stdin)
    stdout = subprocess.PIPE
    if case.stdout is not None:
        stdout = open(case.stdout, "wb")
        opened.append(stdout)
    try:
        r = subprocess.run(cmd, input=case.stdin if isinstance(case.stdin, bytes) else None,
                           stdin=None if isinstance(case.stdin, bytes) else stdin, stdout=stdout,
                           stderr=subprocess.PIPE, timeout=TIMEOUT)
    except subprocess.TimeoutExpired:
        return f"hang: no exit after {TIMEOUT} s"
    finally:
        for h in opened:
            if isinstance(h, int):
                os.close(h)
            else:
                h.close()
    err = r.stderr.decode("utf-8", "replace")
    problems = []
    if r.returncode < 0:
        problems.append(f"killed by signal {-r.returncode}")
    marks = [m for m in SANITIZER_MARKS if m in err]
    if marks:
        problems.append(f"sanitizer report ({', '.join(marks)})")
    if r.returncode != case.rc and r.returncode >= 0:
        problems.append(f"exit status {r.returncode}, expected {case.rc}")
    if case.rc != 0 and case.err and case.err.lower() not in err.lower():
        problems.append(f"stderr does not name the cause '{case.err}'")
    if case.rc != 0 and not err.strip():
        problems.append("nothing on stderr")
    if not problems and case.check is not None and r.returncode == 0:
        try:
            case.check(r.stdout if r.stdout is not None else b"")
        except Exception as e:  # the check's own message says what is wrong
            problems.append(f"bad output: {type(e).__name__}: {e}")
    if problems:
        return "; ".join(problems) + f"\n      stderr: {err.strip()[:600]!r}"
    return None


def main(argv):
    if len(argv) < 4:
        print(__doc__, file=sys.stderr)
        return 2
    bin_dir, work, cxx, include = argv[:4]
    rest = argv[4:]
    only = rest[rest.index("-k") + 1] if "-k" in rest else None
    f = make_files(work)
    all_cases = cases(f, embed_compile(cxx, include))
    names = [c.name for c in all_cases]
    dupes = {n for n in names if names.count(n) > 1}
    assert not dupes, f"duplicate case names: {sorted(dupes)}"
    if only:
        all_cases = [c for c in all_cases if only in c.name]
    if "--list" in rest:
        for c in all_cases:
            print(c.name, c.args)
        return 0
    t0 = time.monotonic()
    with concurrent.futures.ThreadPoolExecutor(max_workers=4) as pool:
        results = list(pool.map(lambda c: (c, run_case(bin_dir, f, c)), all_cases))
    failed = [(c, p) for c, p in results if p is not None]
    per_prog = {}
    for c, p in results:
        ok, total = per_prog.get(c.prog, (0, 0))
        per_prog[c.prog] = (ok + (p is None), total + 1)
    for c, p in failed:
        print(f"FAIL {c.name}: {c.prog} {' '.join(repr(a) if not a or ' ' in a else a for a in c.args)[:300]}\n"
              f"      {p}")
    for prog in PROGRAMS:
        ok, total = per_prog.get(prog, (0, 0))
        print(f"{prog:18s} {ok:4d}/{total:<4d} cases pass")
    slow = sorted(results, key=lambda r: -r[0].seconds)[:5]
    print("slowest: " + ", ".join(f"{c.name} {c.seconds:.1f} s" for c, _ in slow))
    print(f"{len(results) - len(failed)}/{len(results)} cases pass in {time.monotonic() - t0:.1f} s")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
