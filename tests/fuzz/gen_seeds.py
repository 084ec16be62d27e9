#!/usr/bin/env python3
"""Writes the hand-made fuzz seeds (large tensor tables and binding targets) into
tests/fuzz/corpus/{safetensors,npy}. Deterministic; run by hand when the seeds change:
    python3 tests/fuzz/gen_seeds.py tests/fuzz/corpus
The other file seeds come from tools/vdt_io.py corpus."""
import json
import os
import struct
import sys

F32 = ("F32", "<f", 4)
F64 = ("F64", "<d", 8)
F16 = ("F16", "<e", 2)
I64 = ("I64", "<q", 8)


def safetensors(entries, metadata=None, raw_names=None):
    """entries: [(name, dtype, shape, values)] in listing order; data in the same order."""
    header, data = [], b""
    if metadata:
        header.append('"__metadata__":' + json.dumps(metadata, separators=(",", ":")))
    for k, (name, (dt, fmt, size), shape, values) in enumerate(entries):
        blob = b"".join(struct.pack(fmt, v) for v in values)
        stored = raw_names[k] if raw_names and k in raw_names else json.dumps(name)[1:-1]
        header.append('"%s":{"dtype":"%s","shape":%s,"data_offsets":[%d,%d]}'
                      % (stored, dt, json.dumps(shape, separators=(",", ":")), len(data), len(data) + len(blob)))
        data += blob
    text = ("{" + ",".join(header) + "}").encode()
    text += b" " * (-len(text) % 8)
    return struct.pack("<Q", len(text)) + text + data


def npy(dtype_descr, shape, values, fmt, fortran=False):
    d = "{'descr': '%s', 'fortran_order': %s, 'shape': (%s), }" % (
        dtype_descr, "True" if fortran else "False", "".join("%d, " % s for s in shape) if len(shape) != 1 else "%d," % shape[0])
    head = d + " " * (-(10 + len(d) + 1) % 64) + "\n"
    return b"\x93NUMPY\x01\x00" + struct.pack("<H", len(head)) + head.encode() + b"".join(struct.pack(fmt, v) for v in values)


def values(n, scale=0.25):
    return [((i * 7) % 11 - 5) * scale for i in range(n)]


def large(n, dup=None, escaped=False):
    order = [(k * 2459 + 3) % n for k in range(n)]  # a scrambled listing order (2459 is odd, n a power of 2)
    entries = [("t.%d" % i, ("U8", "<B", 1), [1], [i % 251]) for i in order]
    raw = {}
    if dup is not None:
        entries[-1] = (entries[dup][0],) + entries[-1][1:]
        if escaped:
            name = entries[dup][0]
            raw[len(entries) - 1] = name[:2] + "\\u%04x" % ord(name[2]) + name[3:]
    return safetensors(entries, raw_names=raw)


def main(out):
    st_dir, npy_dir = os.path.join(out, "safetensors"), os.path.join(out, "npy")
    os.makedirs(st_dir, exist_ok=True)
    os.makedirs(npy_dir, exist_ok=True)
    tiny = [("weight", F32, [4, 3], values(12)), ("bias", F32, [4], values(4)), ("steps", I64, [2], [3, -1])]
    mlp = [("mlp.fc1.weight", F32, [8, 4], values(32)), ("mlp.fc1.bias", F32, [8], values(8)),
           ("mlp.fc2.weight", F32, [4, 8], values(32)), ("mlp.fc2.bias", F32, [4], values(4)),
           ("ln.weight", F32, [4], [1.0] * 4), ("ln.bias", F32, [4], values(4))]
    seeds = {
        "large_4096.safetensors": large(4096),
        "large_1024_duplicate.safetensors": large(1024, dup=5),
        "large_1024_escaped_duplicate.safetensors": large(1024, dup=17, escaped=True),
        "bind_tiny.safetensors": safetensors(tiny, {"format": "pt"}),
        "bind_tiny_prefixed.safetensors": safetensors([("m." + n, d, s, v) for n, d, s, v in tiny] +
                                                      [("m.extra", F32, [1], [0.0])]),
        "bind_tiny_problems.safetensors": safetensors([("weight", F32, [3, 4], values(12)), ("bias", F64, [4], values(4)),
                                                       ("m.bias", F32, [4], [0.0, float("nan"), 1.0, 2.0])]),
        "bind_mlp.safetensors": safetensors(mlp + [tiny[0]]),
        "bind_mlp_f16.safetensors": safetensors([(n, F16, s, v) for n, _, s, v in mlp]),
        "bind_mlp_f64_inf.safetensors": safetensors([(n, F64, s, v) for n, _, s, v in mlp[:3]] +
                                                    [("mlp.fc2.bias", F64, [4], [0.0, float("inf"), 0.0, 0.0])]),
    }
    for name, data in seeds.items():
        open(os.path.join(st_dir, name), "wb").write(data)
    npys = {
        "weight_4x3_f32.npy": npy("<f4", [4, 3], values(12), "<f"),
        "weight_4x3_f64_fortran.npy": npy("<f8", [4, 3], values(12), "<d", fortran=True),
        "weight_4x3_f16_be.npy": npy(">f2", [4, 3], values(12), ">e"),
        "weight_4x3_i64.npy": npy("<i8", [4, 3], list(range(12)), "<q"),
        "weight_3x4_f32.npy": npy("<f4", [3, 4], values(12), "<f"),
        "weight_4x3_nan.npy": npy("<f4", [4, 3], [float("nan")] + values(11), "<f"),
        "weight_4_f32.npy": npy("<f4", [4], values(4), "<f"),
        "weight_zero_rows.npy": npy("<f4", [0, 3], [], "<f"),
    }
    for name, data in npys.items():
        open(os.path.join(npy_dir, name), "wb").write(data)


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else os.path.join(os.path.dirname(__file__), "corpus"))
