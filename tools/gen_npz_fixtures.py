#!/usr/bin/python3
"""NumPy-written .npz archives for vdt/io/npz.hpp (tests/io/test_npz.cpp) and the fuzz seeds.

usage: gen_npz_fixtures.py fixtures DIR   archives numpy writes, and DIR/expected.tsv
       gen_npz_fixtures.py seeds DIR      small archives for tests/fuzz/corpus/npz (run by hand)

Every archive below is written by numpy's own np.savez / np.savez_compressed (numpy 1.24, whose
_savez opens each member with force_zip64=True, so every local header carries a ZIP64 extra
field), or by zipfile where numpy cannot produce the case (a member that is not .npy, an archive
comment). expected.tsv has one line per array:
    file <TAB> array name <TAB> dtype (safetensors spelling) <TAB> shape "2x3" ("" for 0-d)
         <TAB> memory order C|F <TAB> int|float <TAB> values in C order
where the values are decimal integers for "int" and for "float" the IEEE bits of each element as a
float64 in hex (exact: every f16, f32 and f64 value is a double). Deterministic; < 1 s.
"""
import io
import os
import sys
import warnings
import zipfile

import numpy as np

DTYPES = {"bool": "BOOL", "uint8": "U8", "int8": "I8", "int16": "I16", "int32": "I32", "int64": "I64",
          "float16": "F16", "float32": "F32", "float64": "F64"}


def values(shape, dtype, seed):
    """Small deterministic values of every sign, with non-integers for the float types."""
    n = int(np.prod(shape, dtype=np.int64))
    v = ((np.arange(n, dtype=np.int64) * 37 + seed) % 23) - 11
    dt = np.dtype(dtype)
    if dt.kind == "b":
        return (v % 3 == 0).reshape(shape).astype(dt)
    if dt.kind == "u":
        v = v + 11
    if dt.kind == "f":
        return (v * 0.375 + 0.125).reshape(shape).astype(dt)
    return v.reshape(shape).astype(dt)


class Unseekable:
    """A write-only stream: zipfile then writes a data descriptor after each member (flag bit 3)."""

    def __init__(self):
        self.buf = io.BytesIO()

    def write(self, b):
        return self.buf.write(b)

    def flush(self):
        pass

    def read(self, *args):  # np.savez takes an object with read() as a file, not a path
        raise io.UnsupportedOperation("write-only")


def several():
    """The main archive: every dtype, both byte orders, both memory orders, 0-d and empty arrays,
    and a positional array (np.savez names it arr_0)."""
    arrays = {}
    for k, dt in enumerate(DTYPES):
        arrays[dt] = values((2, 3), dt, k)
    arrays["f64_be"] = values((4,), ">f8", 1)
    arrays["i32_be"] = values((3, 2), ">i4", 2)
    arrays["fortran_f32"] = np.asfortranarray(values((2, 3, 4), "<f4", 3))
    arrays["fortran_i16_be"] = np.asfortranarray(values((3, 5), ">i2", 4))
    arrays["scalar"] = np.float64(-2.75)
    arrays["scalar_i64"] = np.int64(-9007199254740993)  # past 2^53: read as an integer, not a double
    arrays["empty"] = np.zeros((0, 3), np.float32)
    arrays["empty_1d"] = np.zeros((0,), np.int64)
    arrays["caf\u00e9"] = values((2,), "<f8", 5)  # a UTF-8 name (zipfile sets flag bit 11)
    arrays["pred"] = values((5, 6, 2), "<f4", 6)  # the evaluate example's (S, 6, 2) trajectories
    return [values((3,), "<i8", 7)], arrays


def write(d, name, positional, named, compressed=False, stream=False):
    path = os.path.join(d, name)
    save = np.savez_compressed if compressed else np.savez
    if stream:
        s = Unseekable()
        save(s, *positional, **named)
        open(path, "wb").write(s.buf.getvalue())
    else:
        save(path, *positional, **named)
    arrays = dict(("arr_%d" % i, a) for i, a in enumerate(positional))
    arrays.update(named)
    return [(name, k, np.asanyarray(a)) for k, a in arrays.items()]


def expected_line(file, name, a):
    order = "F" if a.ndim > 1 and np.isfortran(a) else "C"  # what np.save records as fortran_order
    flat = np.ravel(a, order="C")
    if a.dtype.kind in "biu":
        kind, vals = "int", " ".join(str(int(x)) for x in flat)
    else:
        kind, vals = "float", " ".join("%016x" % np.float64(x).view(np.uint64) for x in flat)
    return "\t".join([file, name, DTYPES[a.dtype.name], "x".join(str(s) for s in a.shape), order, kind, vals])


def fixtures(d):
    os.makedirs(d, exist_ok=True)
    rows = []
    positional, named = several()
    rows += write(d, "several.npz", positional, named)
    rows += write(d, "streamed.npz", [], {"a": values((3,), "<f4", 8), "b": values((2, 2), ">i2", 9)}, stream=True)
    rows += write(d, "two.npz", [], {"a": values((3,), "<f4", 10), "b": values((2, 3), "<i2", 11)})
    write(d, "compressed.npz", [], {"a": values((3,), "<f4", 12)}, compressed=True)
    rows += write(d, "empty_archive.npz", [], {})
    # zipfile directly: what np.savez never writes, but a ZIP tool could.
    with zipfile.ZipFile(os.path.join(d, "with_notes.npz"), "w") as z:
        buf = io.BytesIO()
        np.save(buf, values((2,), "<f4", 13))
        z.writestr("a.npy", buf.getvalue())
        z.writestr("notes.txt", b"not an array\n")
    with zipfile.ZipFile(os.path.join(d, "commented.npz"), "w") as z:
        buf = io.BytesIO()
        np.save(buf, values((2,), "<f4", 14))
        z.writestr("a.npy", buf.getvalue())
        z.comment = b"written by zipfile"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # zipfile warns about the duplicate name, and writes it
        with zipfile.ZipFile(os.path.join(d, "duplicate.npz"), "w") as z:
            for seed in (15, 16):
                buf = io.BytesIO()
                np.save(buf, values((2,), "<f4", seed))
                z.writestr("a.npy", buf.getvalue())
    with open(os.path.join(d, "expected.tsv"), "w") as f:
        for file, name, a in rows:
            f.write(expected_line(file, name, a) + "\n")


def seeds(d):
    os.makedirs(d, exist_ok=True)
    small = {
        "f32_and_i16.npz": ([], {"a": values((3,), "<f4", 0), "b": values((2, 3), ">i2", 1)}),
        "all_dtypes.npz": ([], dict((dt, values((2,), dt, k)) for k, dt in enumerate(DTYPES))),
        "fortran.npz": ([], {"f": np.asfortranarray(values((2, 3), "<f8", 2))}),
        "scalar_empty.npz": ([], {"s": np.float32(1.5), "e": np.zeros((0, 2), np.float32)}),
        "positional.npz": ([values((2,), "<i8", 3), values((1,), "<f2", 4)], {}),
        "unicode.npz": ([], {"caf\u00e9": values((2,), "<f4", 5)}),
        "weight.npz": ([], {"weight": values((4, 3), "<f4", 6), "bias": values((4,), "<f4", 7)}),
        "mlp.npz": ([], {"mlp.fc1.weight": values((8, 4), "<f4", 8), "mlp.fc1.bias": values((8,), "<f4", 9),
                         "mlp.fc2.weight": values((4, 8), "<f4", 10), "mlp.fc2.bias": values((4,), "<f4", 11)}),
        "empty_archive.npz": ([], {}),
    }
    for name, (positional, named) in small.items():
        write(d, name, positional, named)
    write(d, "streamed.npz", [], {"a": values((3,), "<f4", 12)}, stream=True)
    write(d, "compressed.npz", [], {"a": values((3,), "<f4", 13)}, compressed=True)
    with zipfile.ZipFile(os.path.join(d, "with_notes.npz"), "w") as z:
        z.writestr("notes.txt", b"x")


def main(argv):
    if len(argv) != 3 or argv[1] not in ("fixtures", "seeds"):
        print(__doc__, file=sys.stderr)
        return 2
    (fixtures if argv[1] == "fixtures" else seeds)(argv[2])
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
