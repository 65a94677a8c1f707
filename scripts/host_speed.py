"""The host's one-map speed: the int8 kernel and candle's float model
(`host-tools/examples/one_map.rs`) against onnxruntime on the exported float
graph, in alternating rounds: the host side of `bash scripts/host_speed.sh`.

    python3 scripts/host_speed.py MODEL.onnx ONE_MAP_BINARY [--rounds R] [--runs N]

One thread everywhere (onnxruntime: `intra_op_num_threads=1`,
`inter_op_num_threads=1`, sequential execution, every graph optimisation on,
as a user picking onnxruntime would run it), one map a run. Each round times
onnxruntime (the median of N runs, one session kept warm across rounds) and
then runs the example (the kernel's median of N runs, candle's of N / 4), so
the two sides of each ratio are read seconds apart: this machine's speed
moves by up to 2x from minute to minute, and a ratio of two figures taken
minutes apart moves with it. Prints each round and the medians over the
rounds, the ratios' medians first.
"""
import argparse
import json
import statistics
import subprocess
import time

import numpy as np
import onnxruntime as ort


def onnxruntime_session(model: str):
    options = ort.SessionOptions()
    options.intra_op_num_threads = 1
    options.inter_op_num_threads = 1
    options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    session = ort.InferenceSession(model, options, providers=["CPUExecutionProvider"])
    # The float graph does the same work on any input: a fixed random raster.
    rng = np.random.default_rng(2027)
    raster = (rng.integers(0, 128, size=(1, 8, 64, 64)) / 127.0).astype(np.float32)
    feed = {"raster": raster}
    for _ in range(20):
        session.run(["eom_steps"], feed)
    return session, feed


def onnxruntime_median_ms(session, feed, runs: int) -> float:
    times = []
    for _ in range(runs):
        start = time.perf_counter()
        session.run(["eom_steps"], feed)
        times.append(time.perf_counter() - start)
    return statistics.median(times) * 1e3


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("model")
    parser.add_argument("one_map")
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--runs", type=int, default=200)
    args = parser.parse_args()
    session, feed = onnxruntime_session(args.model)
    rows = []
    print("| round | int8 kernel ms | onnxruntime float ms | candle float ms | ÷ onnxruntime | ÷ candle |")
    print("| --- | --- | --- | --- | --- | --- |")
    for r in range(args.rounds):
        onnx = onnxruntime_median_ms(session, feed, args.runs)
        ours = json.loads(subprocess.run([args.one_map, str(args.runs)], check=True, capture_output=True, text=True).stdout)
        row = (ours["int8_ms"], onnx, ours["candle_ms"])
        rows.append(row)
        print(f"| {r + 1} | {row[0]:.3f} | {row[1]:.3f} | {row[2]:.3f} | {row[1] / row[0]:.2f}× | {row[2] / row[0]:.2f}× |")
    kernel, onnx, candle = (statistics.median(row[i] for row in rows) for i in range(3))
    to_onnx = statistics.median(row[1] / row[0] for row in rows)
    to_candle = statistics.median(row[2] / row[0] for row in rows)
    print(f"| median | {kernel:.3f} | {onnx:.3f} | {candle:.3f} | {to_onnx:.2f}× | {to_candle:.2f}× |")
    print(
        f"\nonnxruntime {ort.__version__}, {args.rounds} rounds of {args.runs} runs: the int8 kernel is "
        f"{to_onnx:.2f}× onnxruntime's float and {to_candle:.2f}× candle's (medians of the rounds' ratios)"
    )


if __name__ == "__main__":
    main()
