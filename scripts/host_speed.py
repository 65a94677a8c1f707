"""Times onnxruntime on the exported float graph and prints it beside the
times criterion prints for `cargo bench -p eomap-tools --bench int8_vs_float`:
the host side of `bash scripts/host_speed.sh`, which runs both.

    python3 scripts/host_speed.py MODEL.onnx CRITERION_DIR [--runs N]

One thread (`intra_op_num_threads=1`, `inter_op_num_threads=1`, sequential
execution), one map a run, the graph optimised at onnxruntime's highest
level, as a user picking onnxruntime would run it. The input is a fixed
random raster: the float graph does the same work on any input. The figure is
the median over N timed runs after 20 warm-up runs, beside the time
criterion prints for the same one-map work.
"""
import argparse
import json
import statistics
import time
from pathlib import Path

import numpy as np
import onnxruntime as ort

# criterion's names for the benches of `host-tools/benches/int8_vs_float.rs`.
KERNEL = "int8 kernel"
CANDLE = "candle float"


def onnxruntime_median_ms(model: str, runs: int) -> float:
    options = ort.SessionOptions()
    options.intra_op_num_threads = 1
    options.inter_op_num_threads = 1
    options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    session = ort.InferenceSession(model, options, providers=["CPUExecutionProvider"])
    rng = np.random.default_rng(2027)
    raster = (rng.integers(0, 128, size=(1, 8, 64, 64)) / 127.0).astype(np.float32)
    feed = {"raster": raster}
    for _ in range(20):
        session.run(["eom_steps"], feed)
    times = []
    for _ in range(runs):
        start = time.perf_counter()
        session.run(["eom_steps"], feed)
        times.append(time.perf_counter() - start)
    return statistics.median(times) * 1e3


def criterion_ms(criterion: Path, bench: str) -> float:
    """The time criterion prints for the newest run of `bench`, in ms: its
    slope estimate (time per iteration fitted over the samples' iteration
    counts), or the mean where it has none."""
    found = sorted(criterion.glob(f"*/{bench}/new/estimates.json"))
    if len(found) != 1:
        raise SystemExit(f"{len(found)} criterion results for {bench!r} under {criterion}: run the bench first")
    estimates = json.loads(found[0].read_text())
    best = estimates.get("slope") or estimates["mean"]
    return best["point_estimate"] / 1e6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("model")
    parser.add_argument("criterion", type=Path)
    parser.add_argument("--runs", type=int, default=300)
    args = parser.parse_args()
    kernel = criterion_ms(args.criterion, KERNEL)
    candle = criterion_ms(args.criterion, CANDLE)
    onnx = onnxruntime_median_ms(args.model, args.runs)
    print("| one map, one thread | ms | ÷ int8 kernel (the kernel's speed-up) |")
    print("| --- | --- | --- |")
    print(f"| int8 kernel (criterion) | {kernel:.3f} | |")
    print(f"| onnxruntime {ort.__version__} float ({args.runs} runs) | {onnx:.3f} | {onnx / kernel:.2f}× |")
    print(f"| candle float (criterion) | {candle:.3f} | {candle / kernel:.2f}× |")


if __name__ == "__main__":
    main()
