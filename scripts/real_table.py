#!/usr/bin/env python3
"""The README's real-data table from the frontiers `scripts/real_benchmark.sh` wrote.

Usage: python3 scripts/real_table.py OUT   (OUT: the benchmark's output folder)

Per source: the samples of its calibration and report splits, then each
method's best case on the report split (`best_case_at_aggressiveness` of
`frontier.json`: the lowest MR % within each aggressiveness budget on the
set's own curve), the best physics baseline (CV/CA/CM/CY, each with its
shift and dilation) taken budget by budget, and the kernel's and the
oracle's ratio to it. Markdown on stdout.
"""
import json
import sys
from pathlib import Path

SOURCES = ["womd", "nuscenes", "av2", "commonroad"]
PHYSICS = ["cv", "ca", "cm", "cy"]
SHOWN = [("ci", "ci"), ("float", "float"), ("int8", "int8"), ("float+cm", "float+cm"),
         ("int8+cm", "**int8+cm** (the kernel, floored)"), ("oracle", "seen-future oracle")]


def cell(v):
    return "—" if v is None else f"{v:.2f}"


def main(out):
    budgets = None
    lines = []
    for source in SOURCES:
        path = Path(out) / f"{source}-frontier" / "frontier.json"
        if not path.exists():
            print(f"{path} is missing: run scripts/real_benchmark.sh {out} first", file=sys.stderr)
            return 2
        j = json.loads(path.read_text())
        budgets = j["budgets"]
        best = {c["method"]: [b["mr"] if b else None for b in c["best_case_at_aggressiveness"]] for c in j["curves"]}
        physics = []
        for i in range(len(budgets)):
            values = [best[m][i] for m in PHYSICS if m in best and best[m][i] is not None]
            physics.append(min(values) if values else None)
        head = f"{source} ({j['calib']['samples']} / {j['val']['samples']} samples)"
        lines.append(f"| {head}: best physics | " + " | ".join(cell(v) for v in physics) + " |")
        for method, label in SHOWN:
            if method not in best:
                continue
            lines.append(f"| {label} | " + " | ".join(cell(v) for v in best[method]) + " |")
            if method in ("int8+cm", "oracle"):
                ratio = [None if v is None or p in (None, 0) else v / p for v, p in zip(best[method], physics)]
                lines.append(f"| {label} ÷ best physics | " + " | ".join(
                    "—" if r is None else f"{r:.2f}×" for r in ratio) + " |")
    print("| source: method (calibration / report samples) | " + " | ".join(f"≤ {b:g}" for b in budgets) + " |")
    print("| --- |" + " --- |" * len(budgets))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1] if len(sys.argv) > 1 else "eomap-real-benchmark"))
