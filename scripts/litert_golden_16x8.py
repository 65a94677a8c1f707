#!/usr/bin/env python3
"""Golden vectors for the kernel's wide (13-bit) path, computed by LiteRT's
16x8 reference kernels (int16 activations, int8 weights), not by this project.

LiteRT's 16x8 convolution takes symmetric int16 activations and int64
biases; the kernel's wide path holds 13-bit activations in `i16` with
32-bit biases. So every case keeps its inputs within 13 bits, its zero
points at 0, its biases within `i32`, and its output scale such that no
output leaves 13 bits: inside that range the two compute the same integer
sums. They round differently by design: LiteRT's 16x8 convolution
requantizes its 64-bit accumulator with one rounding
(`MultiplyByQuantizedMultiplier(int64_t, ...)`), the kernel with gemmlowp's
two (`SaturatingRoundingDoublingHighMul`, then `RoundingDivideByPOT`), as
TFLite's int8 kernels do; `tests/litert.rs` holds the kernel within one
code of LiteRT there and counts the cells that differ. The int16 addition
has the same rounding on both sides (TFLite's general path, left shift 15)
and must be equal.

Regenerate (the file is committed; CI does not need LiteRT):

    pip install ai-edge-litert tflite numpy flatbuffers
    python3 scripts/litert_golden_16x8.py tests/golden/litert-16x8.json
"""
import json
import os
import sys

import numpy as np
import tflite

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from litert_golden import Graph, run, OP, OPTIONS  # noqa: E402

INT16, INT8, INT64 = tflite.TensorType.INT16, tflite.TensorType.INT8, tflite.TensorType.INT64
LIMIT = 4095  # 13 bits: [-4096, 4095]


def conv16_case(rng, name, size, in_c, out_c, kernel, dilation):
    in_scale = float(np.float32(rng.uniform(1e-3, 1e-2)))
    w_scales = rng.uniform(0.002, 0.03, size=out_c).astype(np.float32)
    weights = rng.integers(-127, 128, size=(out_c, kernel, kernel, in_c), dtype=np.int8)
    x = rng.integers(-LIMIT - 1, LIMIT + 1, size=(1, size, size, in_c), dtype=np.int16)
    bias = rng.integers(-200_000, 200_000, size=out_c).astype(np.int64)
    # An output scale that keeps every output inside 13 bits (the accumulators computed here).
    acc = np.zeros((size, size, out_c), dtype=np.int64)
    pad = dilation * (kernel - 1) // 2
    xp = np.pad(x[0].astype(np.int64), ((pad, pad), (pad, pad), (0, 0)))
    for ky in range(kernel):
        for kx in range(kernel):
            patch = xp[ky * dilation : ky * dilation + size, kx * dilation : kx * dilation + size, :]
            acc += np.einsum("hwc,oc->hwo", patch, weights[:, ky, kx, :].astype(np.int64))
    acc += bias
    real = acc * (in_scale * w_scales.astype(np.float64))
    out_scale = float(np.float32(np.abs(real).max() / (LIMIT * 0.9)))
    g = Graph()
    tx = g.tensor("x", [1, size, size, in_c], INT16, [in_scale], [0])
    tw = g.tensor("w", [out_c, kernel, kernel, in_c], INT8, list(map(float, w_scales)), [0] * out_c, 0, weights)
    tb = g.tensor("b", [out_c], INT64, [float(np.float32(in_scale) * s) for s in w_scales], [0] * out_c, 0, bias)
    ty = g.tensor("y", [1, size, size, out_c], INT16, [out_scale], [0])

    def options(b):
        tflite.Conv2DOptionsStart(b)
        tflite.Conv2DOptionsAddPadding(b, tflite.Padding.SAME)
        tflite.Conv2DOptionsAddStrideW(b, 1)
        tflite.Conv2DOptionsAddStrideH(b, 1)
        tflite.Conv2DOptionsAddDilationWFactor(b, dilation)
        tflite.Conv2DOptionsAddDilationHFactor(b, dilation)
        tflite.Conv2DOptionsAddFusedActivationFunction(b, tflite.ActivationFunctionType.NONE)
        return tflite.Conv2DOptionsEnd(b)

    g.op(OP.CONV_2D, 4, [tx, tw, tb], [ty], OPTIONS.Conv2DOptions, options)
    y = run(g.build([tx], [ty]), [x])
    assert np.abs(y).max() <= LIMIT, f"{name}: an output past 13 bits"
    return dict(
        name=name,
        op="conv",
        size=size,
        in_channels=in_c,
        out_channels=out_c,
        kernel=kernel,
        dilation=dilation,
        input_scale=in_scale,
        output_scale=out_scale,
        weight_scales=list(map(float, w_scales)),
        weights_ohwi=weights.flatten().tolist(),
        bias=bias.tolist(),
        input=x.flatten().tolist(),
        expected=y.flatten().tolist(),
    )


def add16_case(rng, name, size, channels):
    a, b_ = float(np.float32(rng.uniform(1e-3, 1e-2))), float(np.float32(rng.uniform(1e-3, 1e-2)))
    out = float(np.float32((a + b_) * 1.1))
    xa = rng.integers(-LIMIT - 1, LIMIT + 1, size=(1, size, size, channels), dtype=np.int16)
    xb = rng.integers(-LIMIT - 1, LIMIT + 1, size=(1, size, size, channels), dtype=np.int16)
    g = Graph()
    ta = g.tensor("a", [1, size, size, channels], INT16, [a], [0])
    tb = g.tensor("b", [1, size, size, channels], INT16, [b_], [0])
    ty = g.tensor("y", [1, size, size, channels], INT16, [out], [0])

    def options(b):
        tflite.AddOptionsStart(b)
        tflite.AddOptionsAddFusedActivationFunction(b, tflite.ActivationFunctionType.NONE)
        tflite.AddOptionsAddPotScaleInt16(b, False)
        return tflite.AddOptionsEnd(b)

    g.op(OP.ADD, 3, [ta, tb], [ty], OPTIONS.AddOptions, options)
    y = run(g.build([ta, tb], [ty]), [xa, xb])
    assert np.abs(y).max() <= LIMIT, f"{name}: an output past 13 bits"
    return dict(
        name=name,
        op="add",
        size=size,
        channels=channels,
        a_scale=a,
        b_scale=b_,
        output_scale=out,
        inputs=[xa.flatten().tolist(), xb.flatten().tolist()],
        expected=y.flatten().tolist(),
    )


def main():
    out_path = sys.argv[1] if len(sys.argv) > 1 else "tests/golden/litert-16x8.json"
    rng = np.random.default_rng(2027)
    cases = [
        conv16_case(rng, "16x8 conv 3x3", 9, 8, 6, 3, 1),
        conv16_case(rng, "16x8 conv 3x3, dilation 2", 11, 5, 4, 3, 2),
        conv16_case(rng, "16x8 conv 3x3, dilation 4", 12, 16, 8, 3, 4),
        conv16_case(rng, "16x8 conv 1x1", 8, 12, 10, 1, 1),
        add16_case(rng, "16-bit add", 9, 6),
        add16_case(rng, "16-bit add, 8 channels", 8, 8),
    ]
    import importlib.metadata as md

    versions = dict(ai_edge_litert=md.version("ai-edge-litert"), tflite=md.version("tflite"), numpy=np.__version__)
    with open(out_path, "w") as f:
        json.dump(dict(generator="scripts/litert_golden_16x8.py", versions=versions, seed=2027, cases=cases), f, separators=(",", ":"))
        f.write("\n")
    print(f"{len(cases)} cases written to {out_path} ({versions})")


if __name__ == "__main__":
    main()
