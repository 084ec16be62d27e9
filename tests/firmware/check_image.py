"""Checks examples/firmware's Cortex-M7 image (vdt_firmware_m7.elf): it links no allocator, no stdio, no
exceptions, no RTTI and no std::to_chars, and its weights are read-only data in flash with no RAM copy.
Prints the sizes (arm-none-eabi-size's text, data, bss and the use of each memory region) and writes
them as JSON for BENCHMARKS.md.

  python3 check_image.py IMAGE.elf IMAGE.map OUT.json
"""
import json
import re
import subprocess
import sys

# Symbols whose presence means a hosted facility was linked (newlib / libstdc++ names, ILP32 mangling).
FORBIDDEN = {
    "heap": ["malloc", "free", "calloc", "realloc", "_malloc_r", "_free_r", "_calloc_r", "_realloc_r",
             "memalign", "_memalign_r", "_sbrk", "_sbrk_r"],
    "operator new/delete": ["_Znwj", "_Znaj", "_ZnwjRKSt9nothrow_t", "_ZnajRKSt9nothrow_t", "_ZnwjSt11align_val_t",
                            "_ZdlPv", "_ZdaPv", "_ZdlPvj", "_ZdaPvj", "_ZdlPvSt11align_val_t"],
    "stdio": ["fopen", "fclose", "fread", "fwrite", "printf", "fprintf", "sprintf", "snprintf", "vfprintf",
              "_printf_r", "_vfprintf_r", "_svfprintf_r", "_fopen_r", "puts", "fputs"],
    "exceptions": ["__cxa_throw", "__cxa_allocate_exception", "__gxx_personality_v0", "_Unwind_RaiseException"],
    "abort's signal machinery": ["raise", "_raise_r", "signal", "_signal_r"],
}
FORBIDDEN_PATTERNS = {
    "RTTI": re.compile(r"^_ZTI"),
    "std::to_chars (floating)": re.compile(r"^_ZSt8to_chars.*[fde]"),
    "iostreams": re.compile(r"^_ZSt4cout|^_ZNSo|basic_ostream"),
}


def run(*cmd):
    return subprocess.run(cmd, check=True, capture_output=True, text=True).stdout


def sections_of(elf):
    """{name: (size, address)} from arm-none-eabi-size -A."""
    sections = {}
    for line in run("arm-none-eabi-size", "-A", elf).splitlines():
        parts = line.split()
        if len(parts) == 3 and parts[1].isdigit():
            sections[parts[0]] = (int(parts[1]), int(parts[2]))
    return sections


def main(elf, map_path, out_path):
    failures = []
    symbols = {}
    for line in run("arm-none-eabi-nm", "-S", "--defined-only", elf).splitlines():
        parts = line.split()
        if len(parts) == 4:
            addr, size, kind, name = parts
            symbols[name] = (int(addr, 16), int(size, 16), kind)
        elif len(parts) == 3:
            addr, kind, name = parts
            symbols[name] = (int(addr, 16), 0, kind)
    undefined = [l.split()[-1] for l in run("arm-none-eabi-nm", "-u", elf).splitlines() if l.strip()]
    if undefined:
        failures.append(f"undefined symbols: {undefined}")
    for what, names in FORBIDDEN.items():
        found = [n for n in names if n in symbols]
        if found:
            failures.append(f"{what} linked: {found}")
    for what, pattern in FORBIDDEN_PATTERNS.items():
        found = [n for n in symbols if pattern.search(n)]
        if found:
            failures.append(f"{what} linked: {found[:5]}")

    # The weights: every data_<i> array of the generated header, read-only, in FLASH.
    weights = {n: v for n, v in symbols.items() if "sim_planner_weights" in n and re.search(r"data_\d+E$", n)}
    if len(weights) != 78:
        failures.append(f"expected the 78 weight arrays of models/sim_planner_weights.hpp, found {len(weights)}")
    flash = (0x08000000, 0x08000000 + 2048 * 1024)
    # nm marks inline variables V (weak object) whatever their section: the section decides.
    rodata = sections_of(elf).get(".rodata")
    outside = [n for n, (a, s, k) in weights.items()
               if rodata is None or not (rodata[1] <= a and a + s <= rodata[1] + rodata[0] <= flash[1])]
    if outside:
        failures.append(f"weight arrays outside .rodata in flash: {outside[:3]}")
    weight_bytes = sum(s for _, s, _ in weights.values())

    sections = sections_of(elf)
    berkeley = run("arm-none-eabi-size", "-B", elf).splitlines()[1].split()
    text, data, bss = (int(x) for x in berkeley[:3])
    data_section = sections.get(".data", (0, 0))[0]
    # No RAM copy: .data (copied from flash at reset) is far smaller than one weight tensor.
    if data_section > 4096:
        failures.append(f".data is {data_section} bytes: something large is copied to RAM at reset")

    regions = {}
    text_map = open(map_path).read()
    for name, origin, length in re.findall(r"^(\w+)\s+0x([0-9a-f]+)\s+0x([0-9a-f]+)\s+\w+", text_map, re.M):
        if name in ("FLASH", "DTCM", "AXISRAM", "SRAM123"):
            regions[name] = {"origin": int(origin, 16), "length": int(length, 16), "used": 0}
    for sec, (size, addr) in sections.items():
        for r in regions.values():
            if r["origin"] <= addr < r["origin"] + r["length"] and size > 0:
                r["used"] += size
    load_data = data_section  # .data's load image also sits in flash
    regions.get("FLASH", {"used": 0})["used"] += load_data

    report = {"text": text, "data": data, "bss": bss, "weights_bytes": weight_bytes,
              "weights_in_flash": len(weights) - len(outside), "sections": {k: v[0] for k, v in sections.items()},
              "regions": regions}
    json.dump(report, open(out_path, "w"), indent=1)
    print(f"vdt_firmware_m7.elf: text {text} B, data {data} B, bss {bss} B (arm-none-eabi-size)")
    print(f"  weights: {len(weights)} arrays, {weight_bytes} B, read-only in FLASH")
    for name, r in regions.items():
        print(f"  {name:8s} {r['used']:9d} of {r['length']:8d} B ({100.0 * r['used'] / r['length']:.1f} %)")
    if failures:
        for f in failures:
            print("FAIL:", f)
        return 1
    print("ok: no allocator, stdio, exceptions, RTTI or floating to_chars; weights in flash, no RAM copy")
    return 0


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:]))
