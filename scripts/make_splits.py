#!/usr/bin/env python3
"""Writes data/real-splits.toml: the role of every scenario of the shared
recorded traffic (../shared/data/real/, from its MANIFEST.tsv), by a rule that
looks at nothing but the scenario's path, so no result can steer it.

A scenario is a file (WOMD JSON, ScenarioNet pickle, CommonRoad XML) or a
directory (an Argoverse 2 sensor log or forecasting scenario). Per source
(womd, nuscenes, av2, commonroad) the scenarios are ordered by the SHA-256 of
their path; the first 15 % (at least one) are `report`, the next 15 % (at
least one when there are three or more) `calibration`, the next 10 % (at
least one when there are four or more) `decision`, the rest `train`.
Windows of one scenario are never split: the unit is the scenario.

    python3 scripts/make_splits.py [MANIFEST.tsv] > data/real-splits.toml
"""
import hashlib
import sys

manifest = sys.argv[1] if len(sys.argv) > 1 else "../shared/data/real/MANIFEST.tsv"
scenarios = set()
for line in open(manifest, encoding="utf-8").read().splitlines()[1:]:
    path = line.split("\t")[0]
    parts = path.split("/")
    if parts[0] == "av2":
        scenarios.add("/".join(parts[:3]))  # the log or scenario directory
    elif path.endswith((".json.gz", ".json", ".pkl", ".xml")):
        scenarios.add(path)


def source(path):
    if path.startswith("av2/"):
        return "av2"
    if path.startswith("commonroad"):
        return "commonroad"
    if "nuscenes" in path:
        return "nuscenes"
    return "womd"


print("# The role of every shared recorded scenario: written by scripts/make_splits.py")
print("# (the rule is in its docstring; it reads paths only). Read by")
print("# `eomap import --splits data/real-splits.toml --role ROLE [--source SOURCE]`.")
print("# Roles: train, calibration (operating points), decision (choices between")
print("# models and settings), report (the published tables only).")
for src in ["womd", "nuscenes", "av2", "commonroad"]:
    paths = sorted((p for p in scenarios if source(p) == src), key=lambda p: hashlib.sha256(p.encode()).hexdigest())
    n = len(paths)
    n_report = max(1, round(0.15 * n))
    n_calib = max(1 if n >= 3 else 0, round(0.15 * n))
    n_decision = max(1 if n >= 4 else 0, round(0.10 * n))
    roles = ["report"] * n_report + ["calibration"] * n_calib + ["decision"] * n_decision
    roles += ["train"] * (n - len(roles))
    for path, role in sorted(zip(paths, roles)):
        print()
        print("[[scenario]]")
        print(f'path = "{path}"')
        print(f'source = "{src}"')
        print(f'role = "{role}"')
