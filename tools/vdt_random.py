#!/usr/bin/python3
"""numpy mirror of vdt/core/random.hpp: the Philox4x32-10 stream, uniform and normal samples.

Every function reproduces the C++ bits exactly (see the header comment of random.hpp for the
specification). Only numpy is needed, so PyTorch runs (parity data, training) can draw the noise a C++ run
draws: torch.from_numpy(PhiloxStream(seed).normal_double(n)).

Command line:
  vdt_random.py kat FILE               check Philox against Random123 kat_vectors lines in FILE
  vdt_random.py generate OUT           write the stream fixture the C++ tests read
  vdt_random.py check-binary PROGRAM   run the C++ example vdt_random on every fixture case and
                                       compare its output with this mirror, bit for bit
"""
import argparse
import math
import subprocess
import sys

import numpy as np

M0, M1 = np.uint64(0xD2511F53), np.uint64(0xCD9E8D57)
W0, W1 = np.uint32(0x9E3779B9), np.uint32(0xBB67AE85)
MASK32 = np.uint64(0xFFFFFFFF)


def philox4x32(ctr, key, rounds=10):
    """ctr: uint32 array (..., 4); key: uint32 array (..., 2) or (2,). Returns uint32 (..., 4)."""
    c = [np.asarray(ctr[..., i], dtype=np.uint64) for i in range(4)]
    key = np.asarray(key, dtype=np.uint32)
    k0 = np.broadcast_to(key[..., 0], c[0].shape).astype(np.uint32)
    k1 = np.broadcast_to(key[..., 1], c[0].shape).astype(np.uint32)
    with np.errstate(over="ignore"):
        for r in range(rounds):
            if r > 0:
                k0 = k0 + W0
                k1 = k1 + W1
            p0 = M0 * c[0]
            p1 = M1 * c[2]
            c = [
                (p1 >> np.uint64(32)) ^ c[1] ^ k0.astype(np.uint64),
                p1 & MASK32,
                (p0 >> np.uint64(32)) ^ c[3] ^ k1.astype(np.uint64),
                p0 & MASK32,
            ]
    return np.stack(c, axis=-1).astype(np.uint32)


def uniform_float(w):
    """[0, 1) float32 from uint32 words: (w >> 8) * 2^-24."""
    return (np.asarray(w, dtype=np.uint32) >> np.uint32(8)).astype(np.float32) * np.float32(2.0**-24)


def uniform_double(u):
    """[0, 1) float64 from uint64: (u >> 11) * 2^-53."""
    return (np.asarray(u, dtype=np.uint64) >> np.uint64(11)).astype(np.float64) * 2.0**-53


def uniform_double_open0(u):
    """(0, 1] float64 from uint64: ((u >> 11) + 1) * 2^-53."""
    return ((np.asarray(u, dtype=np.uint64) >> np.uint64(11)) + np.uint64(1)).astype(np.float64) * 2.0**-53


_SQRT_HALF = float.fromhex("0x1.6a09e667f3bcdp-1")
_LN2_HI = float.fromhex("0x1.62e42feep-1")
_LN2_LO = float.fromhex("0x1.a39ef35793c76p-33")
_HALF_PI = float.fromhex("0x1.921fb54442d18p+0")
# (-1)^k / (2k+1)! and (-1)^k / (2k)!, each factorial exact in float64, as in the C++ tables.
_SIN = [(-1.0) ** k / float(math.factorial(2 * k + 1)) for k in range(1, 10)]
_COS = [(-1.0) ** k / float(math.factorial(2 * k)) for k in range(1, 11)]


def portable_log(x):
    """vdt::detail::portable_log, operation for operation."""
    x = np.asarray(x, dtype=np.float64)
    m, e = np.frexp(x)
    small = m < _SQRT_HALF
    m = np.where(small, m * 2.0, m)
    e = np.where(small, e - 1, e)
    f = m - 1.0
    s = f / (2.0 + f)
    z = s * s
    p = np.full_like(z, 1.0 / 23.0)
    for k in range(10, 0, -1):
        p = p * z + 1.0 / float(2 * k + 1)
    two_s = 2.0 * s
    log1pf = two_s + (two_s * z) * p
    de = e.astype(np.float64)
    return de * _LN2_HI + (log1pf + de * _LN2_LO)


def portable_cos_sin_2pi(u):
    """vdt::detail::portable_cos_sin_2pi, operation for operation. Returns (cos, sin)."""
    u = np.asarray(u, dtype=np.float64)
    t = u * 4.0
    kd = np.floor(t + 0.5)
    d = t - kd
    x = d * _HALF_PI
    y = x * x
    ps = np.full_like(y, _SIN[8])
    for i in range(7, -1, -1):
        ps = ps * y + _SIN[i]
    pc = np.full_like(y, _COS[9])
    for i in range(8, -1, -1):
        pc = pc * y + _COS[i]
    sx = x + (x * y) * ps
    cx = 1.0 + y * pc
    q = kd.astype(np.int64) & 3
    cos = np.select([q == 0, q == 1, q == 2], [cx, -sx, -cx], sx)
    sin = np.select([q == 0, q == 1, q == 2], [sx, cx, -sx], -cx)
    return cos, sin


def normal_pair(w):
    """w: uint32 (..., 4) -> float64 (..., 2), as vdt::normal_pair."""
    w = np.asarray(w, dtype=np.uint64)
    a = w[..., 0] | (w[..., 1] << np.uint64(32))
    b = w[..., 2] | (w[..., 3] << np.uint64(32))
    u1 = uniform_double_open0(a)
    u2 = uniform_double(b)
    r = np.sqrt(-2.0 * portable_log(u1))
    c, s = portable_cos_sin_2pi(u2)
    return np.stack([r * c, r * s], axis=-1)


class PhiloxStream:
    """vdt::PhiloxStream: seed -> key, stream id in the counter's high words, a flat word stream.

    The methods return whole arrays; the stream position advances exactly as the C++ draws of
    the same kinds and counts do (normal draws use 4 words per pair, as in C++).
    """

    def __init__(self, seed=0, stream=0):
        self.key = np.array([seed & 0xFFFFFFFF, (seed >> 32) & 0xFFFFFFFF], dtype=np.uint32)
        self.stream = stream
        self.position = 0
        self._spare = None

    def seek(self, word_index):
        """As C++ seek(): jump to a word and drop a cached normal deviate."""
        self.position = word_index % 2**64
        self._spare = None

    def words_at(self, start, n):
        """Words start .. start+n-1 of the stream (the 64-bit position wraps, as in C++)."""
        first, last = start // 4, (start + n + 3) // 4
        blocks = (np.arange(first, last, dtype=object) % 2**62).astype(np.uint64)
        ctr = np.stack([blocks & MASK32, blocks >> np.uint64(32),
                        np.full_like(blocks, self.stream & 0xFFFFFFFF),
                        np.full_like(blocks, self.stream >> 32)], axis=-1).astype(np.uint32)
        words = philox4x32(ctr, self.key).reshape(-1)
        off = start - first * 4
        return words[off:off + n]

    def u32(self, n):
        w = self.words_at(self.position, n)
        self.position = (self.position + n) % 2**64
        return w

    def u64(self, n):
        w = self.u32(2 * n).astype(np.uint64).reshape(n, 2)
        return w[:, 0] | (w[:, 1] << np.uint64(32))

    def uniform_float(self, n):
        return uniform_float(self.u32(n))

    def uniform_double(self, n):
        return uniform_double(self.u64(n))

    def normal_double(self, n):
        out = []
        if self._spare is not None and n > 0:
            out.append(self._spare)
            self._spare = None
        pairs = (n - len(out) + 1) // 2
        z = normal_pair(self.u32(4 * pairs).reshape(pairs, 4)).reshape(-1)
        need = n - len(out)
        if need < len(z):
            self._spare = z[need]
        return np.concatenate([np.array(out, dtype=np.float64), z[:need]])

    def normal_float(self, n):
        return self.normal_double(n).astype(np.float32)


# ---- fixtures -------------------------------------------------------------------------------

# (seed, stream, first word): every case crosses block and 32-bit boundaries somewhere.
FIXTURE_CASES = [(0, 0, 0), (42, 0, 0), (0xDEADBEEFCAFEF00D, 7, 0), (2026, 1 << 40, 1 << 33),
                 (1, 0xFFFFFFFFFFFFFFFF, (1 << 62) - 8), (3, 9, (1 << 64) - 6)]
FIXTURE_COUNT = 256


def fixture_lines():
    """The text fixture: '# case seed stream start' then kind and hex bit pattern per line."""
    lines = []
    for seed, stream, start in FIXTURE_CASES:
        lines.append(f"case {seed} {stream} {start} {FIXTURE_COUNT}")
        for kind in ("u32", "uniform_float", "uniform_double", "normal_double", "normal_float"):
            rng = PhiloxStream(seed, stream)
            rng.seek(start)
            values = getattr(rng, kind)(FIXTURE_COUNT)
            lines.append(kind + " " + " ".join(bits_hex(values)))
    return lines


def bits_hex(values):
    values = np.asarray(values)
    if values.dtype == np.float64:
        values = values.view(np.uint64)
    elif values.dtype == np.float32:
        values = values.view(np.uint32)
    width = values.dtype.itemsize * 2
    return [format(int(v), f"0{width}x") for v in values]


def check_kat(path):
    n = 0
    for line in open(path):
        f = line.split()
        if not f or f[0].startswith("#") or f[0] != "philox4x32":
            continue
        rounds = int(f[1])
        ctr = np.array([int(x, 16) for x in f[2:6]], dtype=np.uint32)
        key = np.array([int(x, 16) for x in f[6:8]], dtype=np.uint32)
        want = [int(x, 16) for x in f[8:12]]
        got = [int(v) for v in philox4x32(ctr[None, :], key, rounds)[0]]
        if got != want:
            print(f"kat mismatch: {line.strip()} -> {[hex(g) for g in got]}", file=sys.stderr)
            return 1
        n += 1
    if n == 0:
        print(f"no philox4x32 lines in {path}", file=sys.stderr)
        return 1
    print(f"{n} Philox4x32 known-answer vectors match")
    return 0


def check_binary(program):
    """Runs `program --hex` (examples/random.cpp) for every fixture case and kind, and compares."""
    compared = 0
    for seed, stream, start in FIXTURE_CASES:
        for kind in ("u32", "u64", "uniform_float", "uniform_double", "normal_double", "normal_float"):
            cmd = [program, "--seed", str(seed), "--stream", str(stream), "--start", str(start),
                   "--count", str(FIXTURE_COUNT), "--kind", kind, "--hex"]
            theirs = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout.split()
            rng = PhiloxStream(seed, stream)
            rng.seek(start)
            mine = bits_hex(getattr(rng, kind)(FIXTURE_COUNT))
            if theirs != mine:
                j = next((k for k, (x, y) in enumerate(zip(theirs, mine)) if x != y), min(len(theirs), len(mine)))
                print(f"{' '.join(cmd)}: value {j} differs: C++ {theirs[j] if j < len(theirs) else '-'} "
                      f"mirror {mine[j] if j < len(mine) else '-'}", file=sys.stderr)
                return 1
            compared += len(mine)
    print(f"{compared} values printed by the C++ example match the numpy mirror bit for bit")
    return 0


def main(argv):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    sub.add_parser("kat").add_argument("file")
    sub.add_parser("generate").add_argument("out")
    sub.add_parser("check-binary").add_argument("program")
    args = ap.parse_args(argv)
    if args.cmd == "kat":
        return check_kat(args.file)
    if args.cmd == "generate":
        with open(args.out, "w") as f:
            f.write("\n".join(fixture_lines()) + "\n")
        return 0
    return check_binary(args.program)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
