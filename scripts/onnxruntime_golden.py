#!/usr/bin/env python3
"""Golden vectors for the wide path's ops that have no LiteRT counterpart:
the attention's gate and the distributional head's probabilities, computed
by onnxruntime's QDQ operators (int16 `DequantizeLinear` / `QuantizeLinear`,
opset 21) around its float `Mul`, `Conv` and `Sigmoid`, not by this project.

onnxruntime computes between the DQ and Q nodes in float; the kernel in
integers (a Q31 requantization, a table of `Q16` sigmoids indexed by 14 bits
of the logit). They differ by design, and `host-tools/tests/onnxruntime_wide.rs`
states and bounds the difference: the gate within one code, each bin's
probability within what the table's index step allows.

Regenerate (the file is committed; CI does not need onnx):

    pip install onnx onnxruntime numpy
    python3 scripts/onnxruntime_golden.py tests/golden/onnxruntime-wide.json
"""
import json
import sys

import numpy as np
import onnx
import onnxruntime
from onnx import TensorProto, helper, numpy_helper

LIMIT = 4095  # 13 bits
BINS = 30


def run(graph, feeds):
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 21)])
    model.ir_version = 10
    onnx.checker.check_model(model)
    options = onnxruntime.SessionOptions()
    options.intra_op_num_threads = 1
    # No graph rewrites: run the QDQ nodes as written.
    options.graph_optimization_level = onnxruntime.GraphOptimizationLevel.ORT_DISABLE_ALL
    session = onnxruntime.InferenceSession(model.SerializeToString(), options, providers=["CPUExecutionProvider"])
    return session.run(None, feeds)[0]


def scalar(name, value, dtype):
    return numpy_helper.from_array(np.array(value, dtype=dtype), name)


def gate_case(rng, name, positions, channels):
    """F' = F · (1 + W): F int16 (13-bit values) [positions, channels], W uint16 in Q15 per position."""
    f_scale = float(np.float32(rng.uniform(1e-3, 1e-2)))
    f_zp = int(rng.integers(-300, 300))
    out_scale = float(np.float32(f_scale * rng.uniform(1.6, 2.4)))
    out_zp = int(rng.integers(-300, 300))
    f = rng.integers(-LIMIT - 1, LIMIT + 1, size=(positions, channels)).astype(np.int16)
    w = rng.integers(0, 1 << 15, size=(positions, 1)).astype(np.uint16)
    nodes = [
        helper.make_node("DequantizeLinear", ["f", "f_scale", "f_zp"], ["f_real"]),
        helper.make_node("DequantizeLinear", ["w", "w_scale", "w_zp"], ["w_real"]),
        helper.make_node("Add", ["w_real", "one"], ["gain"]),
        helper.make_node("Mul", ["f_real", "gain"], ["y_real"]),
        helper.make_node("QuantizeLinear", ["y_real", "y_scale", "y_zp"], ["y"]),
    ]
    inits = [
        scalar("f_scale", f_scale, np.float32),
        scalar("f_zp", f_zp, np.int16),
        scalar("w_scale", 2.0**-15, np.float32),
        scalar("w_zp", 0, np.uint16),
        scalar("one", 1.0, np.float32),
        scalar("y_scale", out_scale, np.float32),
        scalar("y_zp", out_zp, np.int16),
    ]
    graph = helper.make_graph(
        nodes,
        name,
        [
            helper.make_tensor_value_info("f", TensorProto.INT16, [positions, channels]),
            helper.make_tensor_value_info("w", TensorProto.UINT16, [positions, 1]),
        ],
        [helper.make_tensor_value_info("y", TensorProto.INT16, [positions, channels])],
        inits,
    )
    y = run(graph, {"f": f, "w": w})
    return dict(
        name=name,
        op="gate",
        channels=channels,
        f_scale=f_scale,
        f_zero_point=f_zp,
        out_scale=out_scale,
        out_zero_point=out_zp,
        features=f.flatten().tolist(),
        weights=w.flatten().tolist(),
        expected=y.flatten().tolist(),
    )


def cdf_head_case(rng, name, cells, in_c, index_bits):
    """Each bin's probability sigmoid(w · x + b) of a 1x1 convolution to 30 bins."""
    x_scale = float(np.float32(rng.uniform(1e-3, 4e-3)))
    x_zp = int(rng.integers(-200, 200))
    w_scales = rng.uniform(0.001, 0.004, size=BINS).astype(np.float32)
    weights = rng.integers(-127, 128, size=(BINS, in_c)).astype(np.int8)
    bias = rng.integers(-4000, 4000, size=BINS).astype(np.int32)
    x = rng.integers(-LIMIT - 1, LIMIT + 1, size=(1, in_c, 1, cells)).astype(np.int16)
    nodes = [
        helper.make_node("DequantizeLinear", ["x", "x_scale", "x_zp"], ["x_real"]),
        helper.make_node("DequantizeLinear", ["w", "w_scale", "w_zp"], ["w_real"], axis=0),
        helper.make_node("DequantizeLinear", ["b", "b_scale", "b_zp"], ["b_real"], axis=0),
        helper.make_node("Conv", ["x_real", "w_real", "b_real"], ["logit"], kernel_shape=[1, 1]),
        helper.make_node("Sigmoid", ["logit"], ["p"]),
    ]
    inits = [
        scalar("x_scale", x_scale, np.float32),
        scalar("x_zp", x_zp, np.int16),
        numpy_helper.from_array(weights.reshape(BINS, in_c, 1, 1), "w"),
        numpy_helper.from_array(w_scales, "w_scale"),
        numpy_helper.from_array(np.zeros(BINS, dtype=np.int8), "w_zp"),
        numpy_helper.from_array(bias, "b"),
        numpy_helper.from_array((np.float32(x_scale) * w_scales).astype(np.float32), "b_scale"),
        numpy_helper.from_array(np.zeros(BINS, dtype=np.int32), "b_zp"),
    ]
    graph = helper.make_graph(
        nodes,
        name,
        [helper.make_tensor_value_info("x", TensorProto.INT16, [1, in_c, 1, cells])],
        [helper.make_tensor_value_info("p", TensorProto.FLOAT, [1, BINS, 1, cells])],
        inits,
    )
    p = run(graph, {"x": x})
    # The logit grid of the kernel's table: 2^index_bits entries over ±16.
    entries = 1 << index_bits
    return dict(
        name=name,
        op="cdf_head",
        cells=cells,
        in_channels=in_c,
        x_scale=x_scale,
        x_zero_point=x_zp,
        weight_scales=list(map(float, w_scales)),
        weights=weights.flatten().tolist(),
        bias=bias.tolist(),
        index_entries=entries,
        index_scale=32.0 / entries,
        index_zero_point=entries // 2,
        # Cells last, as the kernel reads a cell's channels together.
        input=x[0, :, 0, :].T.flatten().tolist(),
        probabilities=p[0, :, 0, :].T.flatten().tolist(),
    )


def main():
    out_path = sys.argv[1] if len(sys.argv) > 1 else "tests/golden/onnxruntime-wide.json"
    rng = np.random.default_rng(2028)
    cases = [
        gate_case(rng, "gate, 8 channels", 256, 8),
        gate_case(rng, "gate, 3 channels", 64, 3),
        cdf_head_case(rng, "distributional head, 14-bit index", 200, 8, 14),
        cdf_head_case(rng, "distributional head, 12-bit index", 120, 8, 12),
    ]
    import importlib.metadata as md

    versions = dict(onnx=md.version("onnx"), onnxruntime=md.version("onnxruntime"), numpy=np.__version__)
    with open(out_path, "w") as f:
        json.dump(dict(generator="scripts/onnxruntime_golden.py", versions=versions, seed=2028, cases=cases), f, separators=(",", ":"))
        f.write("\n")
    print(f"{len(cases)} cases written to {out_path} ({versions})")


if __name__ == "__main__":
    main()
