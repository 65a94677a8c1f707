#!/usr/bin/env python3
"""Where the Cortex-M7 firmware's instructions go, from QEMU's own trace.

Runs the firmware ELF twice under QEMU (`-icount shift=0`, chaining off so
every executed translation block is logged): once with `-d in_asm` (what
instructions each block holds), once with `-d exec` (every block executed).
Their product is an exact count per instruction address, summed by function
(`arm-none-eabi-nm`) and, inside the convolution's fast path, by source line
and inline chain (`addr2line -i`).

Usage: python3 scripts/m7_profile.py ELF [FUNCTION]
  ELF       target/firmware/thumbv7em-none-eabihf/release/eomap-firmware-m7
            (built by `eomap firmware --scenes 1`)
  FUNCTION  the function to break down by line (default eomap::ops::conv::run_fast)
Needs qemu-system-arm, arm-none-eabi-nm and addr2line; the exec log of one
scene is about 1 GB in a temporary folder, deleted after.
"""
import bisect
import collections
import os
import re
import subprocess
import sys
import tempfile

QEMU = ["qemu-system-arm", "-machine", "mps2-an500", "-cpu", "cortex-m7", "-nographic",
        "-semihosting-config", "enable=on,target=native", "-icount", "shift=0"]


def trace(elf, what, log):
    subprocess.run(QEMU + ["-d", what + ",nochain", "-D", log, "-kernel", elf],
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, check=True, timeout=1200)


def blocks(log):
    """Block start address -> the addresses of its instructions."""
    tb, cur = {}, None
    for line in open(log):
        if line.startswith("IN:"):
            cur = []
            continue
        m = re.match(r"0x([0-9a-f]+):", line)
        if m and cur is not None:
            if not cur:
                tb[int(m.group(1), 16)] = cur
            cur.append(int(m.group(1), 16))
        elif line.startswith("---"):
            cur = None
    return tb


def executed(log, tb):
    counts = collections.Counter()
    pat = re.compile(r"\[[0-9a-f]+/([0-9a-f]+)/")
    with open(log) as f:
        for line in f:
            m = pat.search(line)
            if m:
                counts[int(m.group(1), 16)] += 1
    per = collections.Counter()
    for pc, n in counts.items():
        for a in tb.get(pc, [pc]):
            per[a] += n
    return per


def symbols(elf):
    out = subprocess.run(["arm-none-eabi-nm", "-C", "-S", elf], capture_output=True, text=True).stdout
    syms = []
    for line in out.splitlines():
        parts = line.split(" ", 3)
        if len(parts) == 4 and parts[2] in "tTwW":
            syms.append((int(parts[0], 16) & ~1, int(parts[1], 16), parts[3]))
    return sorted(syms)


def main():
    elf = sys.argv[1]
    focus = sys.argv[2] if len(sys.argv) > 2 else "eomap::ops::conv::run_fast"
    with tempfile.TemporaryDirectory() as tmp:
        inasm, exe = os.path.join(tmp, "in_asm.log"), os.path.join(tmp, "exec.log")
        trace(elf, "in_asm", inasm)
        trace(elf, "exec", exe)
        per = executed(exe, blocks(inasm))
    syms = symbols(elf)
    starts = [s[0] for s in syms]
    byfn = collections.Counter()
    for a, n in per.items():
        i = bisect.bisect_right(starts, a) - 1
        inside = i >= 0 and a < syms[i][0] + syms[i][1]
        byfn[syms[i][2] if inside else "?"] += n
    print(f"{sum(per.values()):,} instructions executed (boot, checks, signature and every scene)")
    for name, n in byfn.most_common(20):
        print(f"{n:>12,}  {name[:110]}")
    span = [(s, e) for s, sz, name in syms if name == focus for e in [s + sz]]
    if not span:
        return
    lo, hi = span[0]
    addrs = sorted(a for a in per if lo <= a < hi)
    res = subprocess.run(["addr2line", "-e", elf, "-f", "-i", "-C", "-a"], input="\n".join(map(hex, addrs)),
                         capture_output=True, text=True).stdout.splitlines()
    frames, cur, i = {}, None, 0
    while i < len(res):
        if res[i].startswith("0x"):
            cur = int(res[i], 16)
            frames[cur] = []
            i += 1
            continue
        frames[cur].append(res[i].split("::")[-1][:30])
        i += 2
    chains = collections.Counter()
    for a in addrs:
        chains[" < ".join(frames.get(a, ["?"])[:4])] += per[a]
    total = sum(per[a] for a in addrs)
    print(f"\n{focus}: {total:,} instructions, by inline chain (innermost first)")
    for key, n in chains.most_common(25):
        print(f"{n:>12,} {100 * n / total:5.1f}%  {key}")


if __name__ == "__main__":
    main()
