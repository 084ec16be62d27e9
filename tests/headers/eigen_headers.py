#!/usr/bin/python3
"""The public headers whose self-containment check may start from a precompiled <Eigen/Core>.

    eigen_headers.py INCLUDE_ROOT                 prints them, ';'-separated (for CMake)
    eigen_headers.py INCLUDE_ROOT --expect LIST   fails unless they are still exactly LIST (','-separated)

A header qualifies when it includes Eigen unconditionally (directly or through other vdt
headers, counting only #include lines outside every #if/#ifdef/#ifndef block: the headers use
#pragma once, not include guards) and every #include line of its own comes before its first line
of code. A header whose Eigen include sits under a conditional may be compiled without Eigen, so
it keeps the plain check alone. Then compiling it after
<Eigen/Core> proves what compiling it alone proves: its code, and the code of every qualifying
header it includes, only runs after Eigen/Core was included anyway, and a use that precedes
Eigen/Core lies in a header that is checked alone without the precompiled header (a header that
does not include Eigen, or one whose includes do not all come first), where it fails on its own.
cmake/VdtHeaderCheck.cmake lists them at configure time; the `headers.eigen_set` test reruns
this with --expect, so a header edited since then fails until the build is reconfigured.
"""
import glob
import os
import re
import sys

INCLUDE = re.compile(r'^\s*#\s*include\s*[<"]([^>"]+)[>"]')
OPEN = re.compile(r'^\s*#\s*if')         # #if, #ifdef, #ifndef
CLOSE = re.compile(r'^\s*#\s*endif\b')


def read(root, rel):
    with open(os.path.join(root, rel), encoding="utf-8") as f:
        return f.read().split("\n")


def unconditional_includes(lines):
    """The targets of the #include lines outside every preprocessor conditional."""
    out, depth, in_comment = [], 0, False
    for line in lines:
        t = line.strip()
        if in_comment:
            in_comment = "*/" not in t
            continue
        if t.startswith("/*"):
            in_comment = "*/" not in t
            continue
        if OPEN.match(t):
            depth += 1
        elif CLOSE.match(t):
            depth -= 1
        elif depth == 0:
            m = INCLUDE.match(t)
            if m:
                out.append(m.group(1))
    return out


def includes_first(lines):
    """Whether every #include line comes before the first line of code."""
    in_comment = False
    code_seen = False
    for line in lines:
        t = line.strip()
        if in_comment:
            in_comment = "*/" not in t
            continue
        if t.startswith("/*"):
            in_comment = "*/" not in t
            continue
        if not t or t.startswith("//"):
            continue
        if t.startswith("#"):
            if INCLUDE.match(t) and code_seen:
                return False
            continue
        code_seen = True
    return True


def eigen_headers(root):
    headers = sorted(os.path.relpath(p, root) for p in glob.glob(os.path.join(root, "vdt", "**", "*.hpp"), recursive=True))
    includes = {h: unconditional_includes(read(root, h)) for h in headers}
    memo = {}

    def has_eigen(h):
        if h not in memo:
            memo[h] = False  # a cycle adds nothing
            memo[h] = any(i.startswith("Eigen/") or (i in includes and has_eigen(i)) for i in includes[h])
        return memo[h]

    return [h for h in headers
            if "/detail/" not in h and has_eigen(h) and includes_first(read(root, h))]


def main(argv):
    if len(argv) not in (1, 3) or (len(argv) == 3 and argv[1] != "--expect"):
        print(__doc__.strip().split("\n\n")[1], file=sys.stderr)
        return 2
    found = eigen_headers(argv[0])
    if len(argv) == 1:
        sys.stdout.write(";".join(found))
        return 0
    expected = [h for h in argv[2].split(",") if h]
    if found == expected:
        return 0
    print("headers.eigen_set: the headers that include Eigen changed since the build was configured "
          f"(now also: {sorted(set(found) - set(expected))}, no longer: {sorted(set(expected) - set(found))}); "
          "reconfigure (cmake --preset dev)", file=sys.stderr)
    return 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
