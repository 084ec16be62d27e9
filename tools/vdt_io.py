#!/usr/bin/python3
"""numpy-only safetensors reader and writer, and the io test data (no safetensors package here).

The writer follows huggingface/safetensors' own (safetensors/src/tensor.rs `prepare`): tensors
sorted by descending dtype alignment then name, compact JSON with "__metadata__" first, the
header padded with spaces to a multiple of 8. The reader checks that crate's rules.

Command line:
  vdt_io.py fixtures DIR     files Python writes for the C++ readers, and their expected values
  vdt_io.py check-cpp DIR    check the files the C++ io test wrote into DIR
  vdt_io.py bad DIR          the malformed-file suite: bad files plus DIR/manifest.tsv
  vdt_io.py corpus DIR       a fuzzing seed corpus (valid and malformed files) in DIR/{safetensors,npy}
  vdt_io.py checkpoint PATH  a planner-sized (~6 MB) state_dict as .safetensors, .pt and .npz
  vdt_io.py check-info PROGRAM DIR  run the example vdt_tensor_info on a torch checkpoint in DIR
"""
import io
import json
import os
import struct
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import vdt_random  # noqa: E402

# safetensors' Dtype order (increasing alignment); the writer sorts by it, descending.
DTYPE_ORDER = ["BOOL", "U8", "I8", "F8_E5M2", "F8_E4M3", "I16", "U16", "F16", "BF16", "I32",
               "U32", "F32", "F64", "I64", "U64"]
NUMPY_OF = {"BOOL": np.bool_, "U8": np.uint8, "I8": np.int8, "I16": np.int16, "F16": np.float16,
            "BF16": np.uint16, "I32": np.int32, "F32": np.float32, "F64": np.float64,
            "I64": np.int64}
DTYPE_OF = {np.dtype(v).str[1:]: k for k, v in NUMPY_OF.items() if k != "BF16"}


def save_safetensors(tensors, metadata=None):
    """tensors: {name: (dtype name, shape, bytes)} or {name: np.ndarray}. Returns the file bytes."""
    items = []
    for name, t in tensors.items():
        if isinstance(t, np.ndarray):
            a = np.array(t, order="C")  # (ascontiguousarray would make a scalar 1-d)
            t = (DTYPE_OF[a.dtype.str[1:]], list(a.shape), a.astype(a.dtype.newbyteorder("<")).tobytes())
        items.append((name, t))
    items.sort(key=lambda it: (-DTYPE_ORDER.index(it[1][0]), it[0].encode("utf-8")))
    header, offset = {}, 0
    if metadata:
        header["__metadata__"] = dict(sorted(metadata.items(), key=lambda kv: kv[0].encode("utf-8")))
    for name, (dtype, shape, data) in items:
        header[name] = {"dtype": dtype, "shape": list(shape), "data_offsets": [offset, offset + len(data)]}
        offset += len(data)
    text = json.dumps(header, separators=(",", ":"), ensure_ascii=False).encode("utf-8")
    text += b" " * ((8 - len(text) % 8) % 8)
    return struct.pack("<Q", len(text)) + text + b"".join(d for _, (_, _, d) in items)


def load_safetensors(buf):
    """Returns ({name: (dtype, shape, bytes)}, metadata) after huggingface/safetensors' checks."""
    if len(buf) < 8:
        raise ValueError("HeaderTooSmall")
    n = struct.unpack("<Q", buf[:8])[0]
    if n > 100_000_000:
        raise ValueError("HeaderTooLarge")
    if 8 + n > len(buf):
        raise ValueError("InvalidHeaderLength")
    header = json.loads(buf[8:8 + n].decode("utf-8"))
    metadata = header.pop("__metadata__", None)
    data = buf[8 + n:]
    tensors, end = {}, 0
    for name, info in sorted(header.items(), key=lambda kv: tuple(kv[1]["data_offsets"])):
        b, e = info["data_offsets"]
        if b != end or e < b:
            raise ValueError(f"InvalidOffset({name})")
        size = int(np.prod(info["shape"], dtype=np.uint64)) * np.dtype(NUMPY_OF[info["dtype"]]).itemsize
        if e - b != size:
            raise ValueError("TensorInvalidInfo")
        tensors[name] = (info["dtype"], tuple(info["shape"]), bytes(data[b:e]))
        end = e
    if end != len(data):
        raise ValueError("MetadataIncompleteBuffer")
    return tensors, metadata


def as_array(t):
    dtype, shape, data = t
    return np.frombuffer(data, dtype=np.dtype(NUMPY_OF[dtype]).newbyteorder("<")).reshape(shape)


def save_file(path, tensors, metadata=None):
    """Writes {name: np.ndarray} (or save_safetensors' tuples) to path, with string metadata."""
    with open(path, "wb") as f:
        f.write(save_safetensors(tensors, metadata))


def load_file(path):
    """({name: np.ndarray}, metadata or None) of the safetensors file at path."""
    with open(path, "rb") as f:
        tensors, metadata = load_safetensors(f.read())
    return {k: as_array(v) for k, v in tensors.items()}, metadata


def npy_bytes(a, version=None):
    b = io.BytesIO()
    if version is None:
        np.save(b, a)
    else:
        np.lib.format.write_array(b, a, version=version)
    return b.getvalue()


# ---- what the C++ test writes (tests/io/test_io.cpp builds the same from the Philox stream) ----

def cpp_written_tensors():
    def words(seed, n):
        return vdt_random.PhiloxStream(seed).u32(n)
    return {
        "encoder.weight": ("F32", [3, 4], vdt_random.PhiloxStream(1).normal_float(12).tobytes()),
        "encoder.bias": ("F64", [4], vdt_random.PhiloxStream(2).normal_double(4).tobytes()),
        "steps": ("I64", [2], np.array([-3, 1 << 40], "<i8").tobytes()),
        "mask": ("BOOL", [5], np.array([1, 0, 1, 1, 0], np.uint8).tobytes()),
        "half": ("F16", [2, 2], (words(3, 4) & 0xFFFF).astype("<u2").tobytes()),
        "bhalf": ("BF16", [3], (words(4, 3) >> 16).astype("<u2").tobytes()),
        "empty": ("F32", [0, 3], b""),
        "scalar": ("F32", [], np.array([0.5], "<f4").tobytes()),
        "n\u00e4me/\u00fc": ("I8", [2], np.array([-1, 2], np.int8).tobytes()),
        'q"uote': ("U8", [1], bytes([7])),
    }


CPP_METADATA = {"format": "pt", "producer": "vdt"}


def cpp_written_npy():
    w = vdt_random.PhiloxStream(5).normal_float(6).reshape(2, 3)
    return {"c.npy": w, "fortran.npy": np.asfortranarray(w),
            "big.npy": np.arange(-2, 2, dtype=">i2"), "scalar.npy": np.array(2.5)}


def check_cpp(d):
    want = save_safetensors(cpp_written_tensors(), CPP_METADATA)
    got = open(os.path.join(d, "cpp_written.safetensors"), "rb").read()
    if got != want:
        first = next((i for i, (x, y) in enumerate(zip(got, want)) if x != y), min(len(got), len(want)))
        print(f"cpp_written.safetensors differs from the Python writer at byte {first} "
              f"({len(got)} vs {len(want)} bytes)", file=sys.stderr)
        return 1
    tensors, meta = load_safetensors(got)
    ref = cpp_written_tensors()
    assert meta == CPP_METADATA and set(tensors) == set(ref)
    for name, (dtype, shape, data) in ref.items():
        assert tensors[name] == (dtype, tuple(shape), data), name
    for name, a in cpp_written_npy().items():
        path = os.path.join(d, name)
        raw = open(path, "rb").read()
        if raw != npy_bytes(a):
            print(f"{name} differs from np.save's bytes", file=sys.stderr)
            return 1
        b = np.load(path)
        if b.dtype != a.dtype or b.shape != a.shape or not np.array_equal(b, a) or \
                b.flags.f_contiguous != a.flags.f_contiguous:
            print(f"{name}: np.load gives {b!r}, expected {a!r}", file=sys.stderr)
            return 1
    print("the files C++ wrote are byte-identical to the Python/numpy writers and load back exactly")
    return 0


# ---- what Python writes for the C++ readers ---------------------------------------------------

def fixtures(d):
    os.makedirs(d, exist_ok=True)
    rng = vdt_random.PhiloxStream(11)
    tensors = {
        "f32": rng.normal_float(24).reshape(2, 3, 4),
        "f64": rng.normal_double(5),
        "f16": rng.normal_float(6).astype(np.float16).reshape(3, 2),
        "i64": np.array([-(1 << 53), -1, 0, 1 << 53], np.int64),
        "i64_extremes": np.array([np.iinfo(np.int64).min, np.iinfo(np.int64).max], np.int64),
        "i32": np.array([[-7, 8], [2**31 - 1, -2**31]], np.int32),
        "i16": np.array([-32768, 32767, 3], np.int16),
        "i8": np.array([-128, 127], np.int8),
        "u8": np.array([0, 255, 9], np.uint8),
        "bool": np.array([True, False, True]),
        "scalar": np.array(3.25, np.float32),
        "empty": np.zeros((0, 4), np.float32),
        "unicode_\u00e9\u4e2d": np.array([1.5], np.float32),
        "with \"quote\" and \\": np.array([2.5], np.float32),
        "enc.weight": rng.normal_float(12).reshape(4, 3),
        "enc.bias": rng.normal_float(4),
    }
    f32_for_bf16 = rng.normal_float(4)
    bf16 = (f32_for_bf16.view(np.uint32) >> 16).astype("<u2")  # truncation: exact in float
    raw = {name: a for name, a in tensors.items()}
    raw["bf16"] = ("BF16", [4], bf16.tobytes())
    open(os.path.join(d, "py_written.safetensors"), "wb").write(
        save_safetensors(raw, {"framework": "pt", "note": "caf\u00e9 \"quoted\""}))
    # The same values as .npy in every layout the reader must handle.
    base = tensors["f32"]
    npys = {
        "v1_c_le_f32.npy": (base, (1, 0)),
        "v2_c_le_f32.npy": (base, (2, 0)),
        "v3_c_le_f32.npy": (base, (3, 0)),
        "v1_f_le_f32.npy": (np.asfortranarray(base), (1, 0)),
        "v1_c_be_f32.npy": (base.astype(">f4"), (1, 0)),
        "v1_f_be_f64.npy": (np.asfortranarray(base.astype(">f8")), (1, 0)),
        "v1_c_le_i64.npy": (tensors["i64"], (1, 0)),
        "v1_c_be_i16.npy": (tensors["i16"].astype(">i2"), (1, 0)),
        "v1_c_le_f16.npy": (tensors["f16"], (1, 0)),
        "v1_c_le_bool.npy": (tensors["bool"], (1, 0)),
        "v1_scalar.npy": (tensors["scalar"], (1, 0)),
        "v1_empty.npy": (tensors["empty"], (1, 0)),
    }
    for name, (a, version) in npys.items():
        open(os.path.join(d, name), "wb").write(npy_bytes(a, version))
    # Expected values: per tensor, the float64 bit patterns in C order (exact for every dtype
    # here but i64 beyond 2^53, whose values are listed as integers).
    with open(os.path.join(d, "expected.txt"), "w") as f:
        for name, a in list(tensors.items()) + [("bf16", None)]:
            if name == "bf16":
                vals = (bf16.astype(np.uint32) << 16).view(np.float32).astype(np.float64)
                shape, dtype = (4,), "BF16"
            else:
                vals, shape, dtype = a.astype(np.float64).reshape(-1), a.shape, DTYPE_OF[a.dtype.str[1:]]
            if name == "i64_extremes":
                body = " ".join(str(int(v)) for v in a)
                kind = "int"
            else:
                body = " ".join(format(int(v), "016x") for v in np.ascontiguousarray(vals).view(np.uint64))
                kind = "f64bits"
            shape_s = ",".join(str(s) for s in shape) or "-"
            f.write(f"tensor\t{name}\t{dtype}\t{shape_s}\t{kind}\t{body}\n")
        for name, (a, version) in npys.items():
            vals = np.ascontiguousarray(a).astype(np.float64).reshape(-1).view(np.uint64)
            shape_s = ",".join(str(s) for s in a.shape) or "-"
            order = "F" if (a.flags.f_contiguous and not a.flags.c_contiguous) else "C"
            f.write(f"npy\t{name}\t{a.dtype.str}\t{shape_s}\t{order}\t" +
                    " ".join(format(int(v), "016x") for v in vals) + "\n")
    return 0


# ---- the malformed-file suite -----------------------------------------------------------------

def st(header, data=b"", n=None):
    """A safetensors file from header text (str or bytes) and data; n overrides the length."""
    h = header.encode("utf-8") if isinstance(header, str) else header
    return struct.pack("<Q", len(h) if n is None else n) + h + data


def entry(name, dtype, shape, b, e):
    return json.dumps({name: {"dtype": dtype, "shape": shape, "data_offsets": [b, e]}},
                      separators=(",", ":"))


def bad_files():
    """(file name, bytes, expected Errc name, fragment of the expected message)."""
    ok = entry("x", "F32", [2], 0, 8)
    two = '{"a":{"dtype":"F32","shape":[2],"data_offsets":[0,8]},' \
          '"b":{"dtype":"F32","shape":[2],"data_offsets":[%d,%d]}}'
    many = "{" + ",".join(f'"t{i}":{{"dtype":"U8","shape":[1],"data_offsets":[{i},{i + 1}]}}'
                          for i in range(65)) + "}"
    cases = [
        ("empty.safetensors", b"", "parse_error", "fewer than the 8-byte header length"),
        ("five_bytes.safetensors", b"\x01\x02\x03\x04\x05", "parse_error", "the file has 5 bytes"),
        ("length_past_end.safetensors", st(ok, b"\0" * 8, n=4096), "out_of_range", "runs past the end"),
        ("huge_length.safetensors", st(ok, b"\0" * 8, n=1 << 63), "capacity_exceeded", "exceeds the 100000000-byte limit"),
        ("length_just_over_limit.safetensors", st(ok, b"\0" * 8, n=100_000_001), "capacity_exceeded", "header length 100000001"),
        ("truncated_header.safetensors", st(ok, n=len(ok))[:20], "out_of_range", "runs past the end"),
        ("invalid_utf8_header.safetensors", st(b'{"\xff":{}}'), "parse_error", "invalid UTF-8 at byte 2"),
        ("not_an_object.safetensors", st("[1,2]"), "parse_error", "does not start with '{'"),
        ("missing_colon.safetensors", st('{"x" {"dtype":"F32"}}'), "parse_error", "expected ':' after a tensor name"),
        ("trailing_comma.safetensors", st(ok[:-1] + ",}", b"\0" * 8), "parse_error", "expected a string for a tensor name"),
        ("unterminated_string.safetensors", st('{"abc'), "parse_error", "unterminated string"),
        ("text_after_object.safetensors", st(ok + "{}", b"\0" * 8), "parse_error", "unexpected text after the header object"),
        ("overlap.safetensors", st(two % (4, 12), b"\0" * 12), "out_of_range", "overlapping the data before 8"),
        ("gap.safetensors", st(two % (12, 20), b"\0" * 20), "out_of_range", "leaving a gap after 8"),
        ("end_before_begin.safetensors", st(entry("x", "F32", [0], 8, 4), b"\0" * 8), "out_of_range", "before it begins"),
        ("not_from_zero.safetensors", st(entry("x", "F32", [2], 4, 12), b"\0" * 12), "out_of_range", "starts at 4, leaving a gap after 0"),
        ("shape_size_mismatch.safetensors", st(entry("x", "F32", [3], 0, 8), b"\0" * 8), "shape_mismatch", "holds 8 bytes but its shape and dtype need 12"),
        ("unknown_dtype.safetensors", st(entry("x", "F33", [2], 0, 8), b"\0" * 8), "parse_error", "unknown dtype 'F33'"),
        ("unsupported_dtype.safetensors", st(entry("x", "U16", [2], 0, 4), b"\0" * 4), "unsupported", "dtype U16, valid safetensors but not supported"),
        ("negative_dim.safetensors", st('{"x":{"dtype":"F32","shape":[-2],"data_offsets":[0,8]}}', b"\0" * 8), "parse_error", "negative dimension"),
        ("dim_overflows_u64.safetensors", st('{"x":{"dtype":"F32","shape":[18446744073709551616],"data_offsets":[0,8]}}', b"\0" * 8), "out_of_range", "dimension in tensor 'x' overflows 64 bits"),
        ("shape_product_overflow.safetensors", st(entry("x", "F32", [1 << 32, 1 << 32, 16], 0, 8), b"\0" * 8), "out_of_range", "the shape of tensor 'x' overflows 64 bits"),
        ("byte_size_overflow.safetensors", st(entry("x", "F64", [1 << 62], 0, 8), b"\0" * 8), "out_of_range", "the byte size of tensor 'x' overflows 64 bits"),
        ("duplicate_names.safetensors", st('{"a":{"dtype":"F32","shape":[2],"data_offsets":[0,8]},"a":{"dtype":"F32","shape":[2],"data_offsets":[8,16]}}', b"\0" * 16), "parse_error", "duplicate tensor name 'a'"),
        ("duplicate_names_escaped.safetensors", st('{"ab":{"dtype":"F32","shape":[2],"data_offsets":[0,8]},"a\\u0062":{"dtype":"F32","shape":[2],"data_offsets":[8,16]}}', b"\0" * 16), "parse_error", "duplicate tensor name 'a\\u0062'"),
        ("name_invalid_utf8.safetensors", st(b'{"w\xc3\x28":{"dtype":"F32","shape":[2],"data_offsets":[0,8]}}', b"\0" * 8), "parse_error", "invalid UTF-8 at byte 3"),
        ("name_overlong_utf8.safetensors", st(b'{"\xc0\xaf":{"dtype":"F32","shape":[2],"data_offsets":[0,8]}}', b"\0" * 8), "parse_error", "invalid UTF-8 at byte 2"),
        ("name_bad_escape.safetensors", st('{"a\\x":{"dtype":"F32","shape":[2],"data_offsets":[0,8]}}', b"\0" * 8), "parse_error", "invalid escape sequence in a tensor name"),
        ("name_lone_surrogate.safetensors", st('{"a\\ud800":{"dtype":"F32","shape":[2],"data_offsets":[0,8]}}', b"\0" * 8), "parse_error", "invalid escape sequence in a tensor name"),
        ("name_control_char.safetensors", st('{"a\tb":{"dtype":"F32","shape":[2],"data_offsets":[0,8]}}', b"\0" * 8), "parse_error", "unescaped control character (9)"),
        ("trailing_bytes.safetensors", st(ok, b"\0" * 12), "parse_error", "4 trailing bytes after the last tensor"),
        ("truncated_data.safetensors", st(ok, b"\0" * 5), "out_of_range", "need 8 data bytes but the file has 5 (truncated)"),
        ("metadata_not_string.safetensors", st('{"__metadata__":{"k":1}}'), "parse_error", "__metadata__ value of 'k' is not a string"),
        ("metadata_duplicate.safetensors", st('{"__metadata__":{},"__metadata__":{}}'), "parse_error", "duplicate __metadata__"),
        ("metadata_duplicate_key.safetensors", st('{"__metadata__":{"k":"a","k":"b"}}'), "parse_error", "duplicate __metadata__ key 'k'"),
        ("missing_offsets.safetensors", st('{"x":{"dtype":"F32","shape":[2]}}'), "parse_error", "tensor 'x' has no data_offsets"),
        ("missing_dtype.safetensors", st('{"x":{"shape":[2],"data_offsets":[0,8]}}', b"\0" * 8), "parse_error", "tensor 'x' has no dtype"),
        ("unknown_field.safetensors", st('{"x":{"dtype":"F32","shape":[2],"offsets":[0,8]}}', b"\0" * 8), "parse_error", "unknown field 'offsets' in tensor 'x'"),
        ("duplicate_field.safetensors", st('{"x":{"dtype":"F32","dtype":"F32","shape":[2],"data_offsets":[0,8]}}', b"\0" * 8), "parse_error", "duplicate field 'dtype' in tensor 'x'"),
        ("float_dim.safetensors", st('{"x":{"dtype":"F32","shape":[2.0],"data_offsets":[0,8]}}', b"\0" * 8), "parse_error", "non-integer dimension in tensor 'x'"),
        ("leading_zero.safetensors", st('{"x":{"dtype":"F32","shape":[02],"data_offsets":[0,8]}}', b"\0" * 8), "parse_error", "leading zero in dimension"),
        ("rank_9.safetensors", st(entry("x", "U8", [1] * 9, 0, 1), b"\0"), "capacity_exceeded", "more than 8 dimensions"),
        ("three_offsets.safetensors", st('{"x":{"dtype":"F32","shape":[2],"data_offsets":[0,8,16]}}', b"\0" * 8), "parse_error", "expected ']' after the two data_offsets"),
        ("too_many_tensors.safetensors", st(many, b"\0" * 65), "capacity_exceeded", "more than 64 tensors"),
        ("dtype_not_string.safetensors", st('{"x":{"dtype":4,"shape":[2],"data_offsets":[0,8]}}', b"\0" * 8), "parse_error", "expected a string for dtype"),
    ]
    good = npy_bytes(np.zeros((2, 3), np.float32))
    hdr = lambda text, major=1: b"\x93NUMPY" + bytes([major, 0]) + \
        (struct.pack("<H", len(text)) if major == 1 else struct.pack("<I", len(text))) + text
    pad = lambda s: (s + " " * (118 - len(s)) + "\n").encode()
    npy = [
        ("bad_magic.npy", b"\x93NUMPX" + good[6:], "parse_error", "missing the \\x93NUMPY magic"),
        ("version_4.npy", good[:6] + b"\x04\x00" + good[8:], "unsupported", "format version 4.0"),
        ("npy_length_past_end.npy", good[:8] + struct.pack("<H", 5000) + good[10:], "out_of_range", "header length 5000 runs past the end"),
        ("npy_huge_header.npy", hdr(b" " * 10001 + b"\n", 2), "capacity_exceeded", "exceeds numpy's 10000-byte limit"),
        ("npy_no_newline.npy", hdr(b"{'descr': '<f4', 'fortran_order': False, 'shape': (2,), }   "), "parse_error", "does not end with a newline"),
        ("npy_unknown_key.npy", hdr(pad("{'descr': '<f4', 'fortran_order': False, 'shape': (2,), 'foo': 1, }")) + b"\0" * 8, "parse_error", "unknown key 'foo'"),
        ("npy_missing_shape.npy", hdr(pad("{'descr': '<f4', 'fortran_order': False, }")) + b"\0" * 8, "parse_error", "needs 'descr', 'fortran_order' and 'shape'"),
        ("npy_shape_not_tuple.npy", hdr(pad("{'descr': '<f4', 'fortran_order': False, 'shape': (2), }")) + b"\0" * 8, "parse_error", "shape (n) is not a tuple"),
        ("npy_complex.npy", npy_bytes(np.zeros(2, np.complex64)), "unsupported", "dtype '<c8' is not supported"),
        ("npy_bad_byte_order.npy", hdr(pad("{'descr': '!f4', 'fortran_order': False, 'shape': (2,), }")) + b"\0" * 8, "parse_error", "descr '!f4' has an invalid byte order"),
        ("npy_truncated.npy", good[:-3], "out_of_range", "the array needs 24 bytes, the file has 21 (truncated)"),
        ("npy_trailing.npy", good + b"\0\0", "parse_error", "2 trailing bytes after the array"),
        ("npy_fortran_order_maybe.npy", hdr(pad("{'descr': '<f4', 'fortran_order': Maybe, 'shape': (2,), }")) + b"\0" * 8, "parse_error", "fortran_order must be True or False"),
        ("npy_negative_dim.npy", hdr(pad("{'descr': '<f4', 'fortran_order': False, 'shape': (-2,), }")) + b"\0" * 8, "parse_error", "negative dimension"),
        ("npy_object.npy", hdr(pad("{'descr': '|O', 'fortran_order': False, 'shape': (2,), }")) + b"\0" * 16, "unsupported", "dtype '|O' is not supported"),
    ]
    return cases + npy


def bad(d):
    os.makedirs(d, exist_ok=True)
    with open(os.path.join(d, "manifest.tsv"), "w") as m:
        for name, data, code, fragment in bad_files():
            open(os.path.join(d, name), "wb").write(data)
            m.write(f"{name}\t{code}\t{fragment}\n")
    return 0


def corpus(d):
    for sub in ("safetensors", "npy"):
        os.makedirs(os.path.join(d, sub), exist_ok=True)
    fixtures(os.path.join(d, "_tmp"))
    tmp = os.path.join(d, "_tmp")
    seeds = {"valid_py_written.safetensors": open(os.path.join(tmp, "py_written.safetensors"), "rb").read(),
             "valid_cpp_style.safetensors": save_safetensors(cpp_written_tensors(), CPP_METADATA)}
    for name in os.listdir(tmp):
        if name.endswith(".npy"):
            seeds["valid_" + name] = open(os.path.join(tmp, name), "rb").read()
    for name, data, _, _ in bad_files():
        seeds[name] = data
    for name, data in seeds.items():
        sub = "npy" if name.endswith(".npy") else "safetensors"
        open(os.path.join(d, sub, name), "wb").write(data)
    for name in os.listdir(tmp):
        os.remove(os.path.join(tmp, name))
    os.rmdir(tmp)
    return 0


def checkpoint(path):
    """A DiT-planner-sized state_dict (~6 MB of float32), saved three ways for the load benchmark."""
    import torch
    rng = vdt_random.PhiloxStream(2026)
    d, sd = 256, {}
    for b in range(2):  # two DiT blocks at d = 256: 24 tensors, 6.3 MB
        p = f"blocks.{b}."
        for name, shape in [("attn.qkv.weight", (3 * d, d)), ("attn.qkv.bias", (3 * d,)),
                            ("attn.proj.weight", (d, d)), ("attn.proj.bias", (d,)),
                            ("cross.q.weight", (d, d)), ("cross.kv.weight", (2 * d, d)),
                            ("mlp.fc1.weight", (2 * d, d)), ("mlp.fc1.bias", (2 * d,)),
                            ("mlp.fc2.weight", (d, 2 * d)), ("mlp.fc2.bias", (d,)),
                            ("adaLN_modulation.1.weight", (6 * d, 64)),
                            ("adaLN_modulation.1.bias", (6 * d,))]:
            sd[p + name] = rng.normal_float(int(np.prod(shape))).reshape(shape) * np.float32(0.02)
    base = os.path.splitext(path)[0]
    open(base + ".safetensors", "wb").write(save_safetensors(sd, {"format": "pt"}))
    torch.save({k: torch.from_numpy(v) for k, v in sd.items()}, base + ".pt")
    np.savez(base + ".npz", **sd)
    total = sum(v.nbytes for v in sd.values())
    print(f"{len(sd)} tensors, {total / 2**20:.2f} MiB -> {base}.{{safetensors,pt,npz}}")
    return 0


def check_info(program, d):
    """vdt_tensor_info --json on a checkpoint made from torch tensors matches torch's own stats."""
    import subprocess
    import torch
    os.makedirs(d, exist_ok=True)
    checkpoint(os.path.join(d, "planner"))
    out = subprocess.run([program, "--json", os.path.join(d, "planner.safetensors")], check=True,
                         capture_output=True, text=True).stdout
    info = json.loads(out)
    sd = torch.load(os.path.join(d, "planner.pt"))
    got = {t["name"]: t for t in info["tensors"]}
    assert set(got) == set(sd), "tensor names differ"
    for name, w in sd.items():
        t = got[name]
        assert t["dtype"] == "F32" and t["shape"] == list(w.shape), name
        for key, ref in (("min", w.min()), ("max", w.max()), ("mean", w.double().mean())):
            assert abs(t[key] - float(ref)) <= 1e-6 * max(1.0, abs(float(ref))), (name, key, t[key], float(ref))
        assert t["non_finite"] == 0
    assert info["bytes"] == sum(w.numel() * 4 for w in sd.values())
    bad_path = os.path.join(d, "bad.safetensors")
    open(bad_path, "wb").write(st(entry("x", "F32", [3], 0, 8), b"\0" * 8))
    r = subprocess.run([program, bad_path], capture_output=True, text=True)
    assert r.returncode == 1 and "shape_mismatch" in r.stderr and "tensor 'x'" in r.stderr, r.stderr
    print(f"vdt_tensor_info matches torch on {len(sd)} tensors and rejects a bad file: {r.stderr.strip()}")
    return 0


def main(argv):
    commands = {"fixtures": fixtures, "check-cpp": check_cpp, "bad": bad, "corpus": corpus,
                "checkpoint": checkpoint}
    if len(argv) == 3 and argv[0] == "check-info":
        return check_info(argv[1], argv[2])
    if len(argv) != 2 or argv[0] not in commands:
        print(__doc__, file=sys.stderr)
        return 2
    return commands[argv[0]](argv[1])


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
