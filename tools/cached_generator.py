#!/usr/bin/python3
"""Run a reference generator, or reuse its output from an identical earlier run (CI only).

    cached_generator.py CACHE_DIR GENERATED_DIR OUTPUT -- SCRIPT ARGS...

.ci/run builds the same tests in several workflows (dev, asan, noexcept), and each regenerates
the same reference data with the same Python: the generators do not depend on how the C++ is
built. With VDT_GENERATOR_CACHE set (tests/CMakeLists.txt, vdt_add_python_test's OUTPUT), ctest
runs a generator through this script. The key is a SHA-256 of everything the output can depend
on: the script's arguments (GENERATED_DIR, which differs between build trees, replaced by a
placeholder), every file under tools/ (the scripts and the vdt_torch package they import), every
argument that names an existing file outside GENERATED_DIR, the interpreter's version and the
name and version of every installed Python distribution (the generators import numpy, scipy,
torch, skimage, shapely and cv2; all of them are covered, and so is anything they import). A hit copies CACHE_DIR/<key> to OUTPUT; a miss runs the
generator (so its own --check runs) and stores OUTPUT under the key once it succeeded. Without
VDT_GENERATOR_CACHE in the environment when CMake configures nothing goes through here: a plain
`cmake --workflow --preset dev` regenerates everything (the variable is read from the environment
at each configure and not stored in CMakeCache.txt, unless given as -DVDT_GENERATOR_CACHE=...).
"""
import hashlib
import os
import shutil
import subprocess
import sys

TOOLS = os.path.dirname(os.path.abspath(__file__))


def tree_files(root):
    """Every file under root (sorted, relative), without Python's byte-code caches."""
    out = []
    for d, dirs, files in os.walk(root):
        dirs[:] = sorted(x for x in dirs if x != "__pycache__")
        out += [os.path.relpath(os.path.join(d, f), root) for f in sorted(files) if not f.endswith(".pyc")]
    return out


def package_versions():
    """Every installed distribution as "name version", sorted (not only the ones named in imports)."""
    try:
        from importlib import metadata
    except ImportError:  # Python < 3.8
        return "no importlib.metadata"
    found = sorted({(str(d.metadata["Name"]), str(d.version)) for d in metadata.distributions()})
    return "\n".join(f"{name} {version}" for name, version in found)


def cache_key(generated, command):
    h = hashlib.sha256()

    def add(label, data):
        h.update(f"{label} {len(data)}\n".encode())
        h.update(data)

    add("python", sys.version.encode())
    add("packages", package_versions().encode())
    for a in command:
        add("arg", a.replace(generated, "<generated>").encode())
        if not a.startswith(generated) and os.path.isfile(a):
            with open(a, "rb") as f:
                add("input " + a, f.read())
    for rel in tree_files(TOOLS):
        with open(os.path.join(TOOLS, rel), "rb") as f:
            add("tools/" + rel, f.read())
    return h.hexdigest()


def remove(path):
    if os.path.isdir(path) and not os.path.islink(path):
        shutil.rmtree(path)
    elif os.path.lexists(path):
        os.remove(path)


def copy(src, dst):
    if os.path.isdir(src):
        shutil.copytree(src, dst)
    else:
        shutil.copy2(src, dst)


def main(argv):
    if len(argv) < 6 or argv[3] != "--":
        print("usage: cached_generator.py CACHE_DIR GENERATED_DIR OUTPUT -- SCRIPT ARGS...", file=sys.stderr)
        return 2
    cache, generated, output, command = argv[0], os.path.normpath(argv[1]), argv[2], argv[4:]
    if os.path.normpath(output) == generated or not os.path.normpath(output).startswith(generated + os.sep):
        print(f"cached_generator: the output {output} must be a path inside {generated}", file=sys.stderr)
        return 2
    key = cache_key(generated, command)
    entry = os.path.join(cache, key)
    if os.path.exists(os.path.join(entry, "complete")):
        remove(output)
        os.makedirs(os.path.dirname(output), exist_ok=True)
        copy(os.path.join(entry, "output"), output)
        print(f"cached_generator: reused {' '.join(command)} -> {output} (key {key[:16]}, same scripts and inputs)")
        return 0
    rc = subprocess.call([sys.executable] + command)
    if rc != 0:
        return rc
    if not os.path.exists(output):
        print(f"cached_generator: {' '.join(command)} succeeded without writing {output}", file=sys.stderr)
        return 1
    # Stored under a temporary name, then renamed: a reader never sees half an entry.
    os.makedirs(cache, exist_ok=True)
    tmp = f"{entry}.tmp{os.getpid()}"
    remove(tmp)
    os.makedirs(tmp)
    copy(output, os.path.join(tmp, "output"))
    open(os.path.join(tmp, "complete"), "w").close()
    try:
        os.rename(tmp, entry)
    except OSError:  # stored meanwhile by an identical run
        shutil.rmtree(tmp, ignore_errors=True)
    print(f"cached_generator: stored {output} (key {key[:16]})")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
