#!/usr/bin/env python3
"""Per-layer times of two or more builds of the inference bench, run in turn.

Usage: python3 scripts/layer_ab.py BENCH_A BENCH_B [BENCH_C ...] [--runs N]

Each BENCH is a copy of `target/release/deps/inference-*` (built by
`cargo bench -p eomap --bench inference --no-run`, copied away before the
next build). Every run calls each binary once with a filter no benchmark
matches, so it prints only its layer table (the median of 50 inferences
per layer); the binaries alternate, run after run, because this machine's
speed moves from minute to minute. Printed: each layer's median over the
runs per binary, the last binary's ratio to the first, and the medians of
the paired ratios of the whole map.
"""

import argparse
import re
import statistics
import subprocess

ROW = re.compile(r"\s*\d*\s*(\w+)\s+([\d.]+)\s+\d+")


def layer_times(binary):
    out = subprocess.run([binary, "--bench", "zzz-no-such-benchmark"], capture_output=True, text=True, check=True)
    times = {}
    for line in out.stdout.splitlines():
        m = ROW.match(line)
        if m:
            times[m.group(1)] = float(m.group(2))
    return times


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("benches", nargs="+")
    parser.add_argument("--runs", type=int, default=25)
    args = parser.parse_args()
    runs = {b: [] for b in args.benches}
    for _ in range(args.runs):
        for b in args.benches:
            runs[b].append(layer_times(b))
    first, last = args.benches[0], args.benches[-1]
    layers = list(runs[first][0])
    names = [b.rsplit("/", 1)[-1] for b in args.benches]
    print("| layer | " + " | ".join(f"{n} µs" for n in names) + " | last ÷ first |")
    print("| --- |" + " --- |" * (len(names) + 1))
    for layer in layers:
        medians = [statistics.median(r[layer] for r in runs[b]) for b in args.benches]
        ratio = f"{medians[-1] / medians[0]:.3f}" if medians[0] >= 0.5 else "—"
        print(f"| {layer} | " + " | ".join(f"{m:.1f}" for m in medians) + f" | {ratio} |")
    paired = sorted(b["all"] / a["all"] for a, b in zip(runs[first], runs[last]))
    quartile = len(paired) // 4
    print(
        f"\nthe whole map, {args.runs} runs, last ÷ first paired run by run: median {statistics.median(paired):.3f} "
        f"(quartiles {paired[quartile]:.3f}, {paired[-1 - quartile]:.3f})"
    )


if __name__ == "__main__":
    main()
