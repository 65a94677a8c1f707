#!/usr/bin/env python3
"""Golden vectors for the kernel's int8 ops, computed by LiteRT (the TFLite
runtime), not by this project.

Each case is a one-op (or concat + conv) TFLite model built here as a
flatbuffer with exactly the quantization parameters we choose (per-channel
weight scales, zero points, dilation, fused ReLU), run by LiteRT's reference
kernels (`OpResolverType.BUILTIN_REF`, no delegate, so no XNNPack rounding).
The inputs, parameters and LiteRT's outputs go to `tests/golden/litert.json`;
`tests/litert.rs` runs the kernel's ops on them and requires every output
byte to be equal.

Regenerate (the file is committed; CI does not need LiteRT):

    pip install ai-edge-litert tflite numpy
    python3 scripts/litert_golden.py tests/golden/litert.json
"""
import json
import sys

import flatbuffers
import numpy as np
import tflite
from ai_edge_litert import interpreter as litert

INT8, INT32 = tflite.TensorType.INT8, tflite.TensorType.INT32
OP = tflite.BuiltinOperator
OPTIONS = tflite.BuiltinOptions


class Graph:
    """A single-subgraph TFLite model under construction."""

    def __init__(self):
        self.buffers = [None]  # buffer 0 is the empty sentinel
        self.tensors = []
        self.ops = []
        self.opcodes = []

    def tensor(self, name, shape, dtype, scale=None, zero_point=None, axis=0, data=None):
        buffer = 0
        if data is not None:
            self.buffers.append(np.ascontiguousarray(data).tobytes())
            buffer = len(self.buffers) - 1
        self.tensors.append(dict(name=name, shape=shape, dtype=dtype, scale=scale, zp=zero_point, axis=axis, buffer=buffer))
        return len(self.tensors) - 1

    def op(self, code, version, inputs, outputs, options_type, options):
        if (code, version) not in self.opcodes:
            self.opcodes.append((code, version))
        self.ops.append((self.opcodes.index((code, version)), inputs, outputs, options_type, options))

    def build(self, inputs, outputs):
        b = flatbuffers.Builder(1024)
        buffers = []
        for data in self.buffers:
            vec = b.CreateByteVector(data) if data else None
            tflite.BufferStart(b)
            if vec is not None:
                tflite.BufferAddData(b, vec)
            buffers.append(tflite.BufferEnd(b))
        tensors = []
        for t in self.tensors:
            name = b.CreateString(t["name"])
            shape = b.CreateNumpyVector(np.array(t["shape"], dtype=np.int32))
            quant = None
            if t["scale"] is not None:
                scale = b.CreateNumpyVector(np.array(t["scale"], dtype=np.float32))
                zp = b.CreateNumpyVector(np.array(t["zp"], dtype=np.int64))
                tflite.QuantizationParametersStart(b)
                tflite.QuantizationParametersAddScale(b, scale)
                tflite.QuantizationParametersAddZeroPoint(b, zp)
                tflite.QuantizationParametersAddQuantizedDimension(b, t["axis"])
                quant = tflite.QuantizationParametersEnd(b)
            tflite.TensorStart(b)
            tflite.TensorAddShape(b, shape)
            tflite.TensorAddType(b, t["dtype"])
            tflite.TensorAddBuffer(b, t["buffer"])
            tflite.TensorAddName(b, name)
            if quant is not None:
                tflite.TensorAddQuantization(b, quant)
            tensors.append(tflite.TensorEnd(b))
        ops = []
        for opcode, ins, outs, options_type, options in self.ops:
            opts = options(b)
            ins_v = b.CreateNumpyVector(np.array(ins, dtype=np.int32))
            outs_v = b.CreateNumpyVector(np.array(outs, dtype=np.int32))
            tflite.OperatorStart(b)
            tflite.OperatorAddOpcodeIndex(b, opcode)
            tflite.OperatorAddInputs(b, ins_v)
            tflite.OperatorAddOutputs(b, outs_v)
            tflite.OperatorAddBuiltinOptionsType(b, options_type)
            tflite.OperatorAddBuiltinOptions(b, opts)
            ops.append(tflite.OperatorEnd(b))

        def vector(start, items):
            start(b, len(items))
            for item in reversed(items):
                b.PrependUOffsetTRelative(item)
            return b.EndVector()

        tensors_v = vector(tflite.SubGraphStartTensorsVector, tensors)
        ops_v = vector(tflite.SubGraphStartOperatorsVector, ops)
        sg_in = b.CreateNumpyVector(np.array(inputs, dtype=np.int32))
        sg_out = b.CreateNumpyVector(np.array(outputs, dtype=np.int32))
        tflite.SubGraphStart(b)
        tflite.SubGraphAddTensors(b, tensors_v)
        tflite.SubGraphAddInputs(b, sg_in)
        tflite.SubGraphAddOutputs(b, sg_out)
        tflite.SubGraphAddOperators(b, ops_v)
        subgraph = tflite.SubGraphEnd(b)
        codes = []
        for code, version in self.opcodes:
            tflite.OperatorCodeStart(b)
            tflite.OperatorCodeAddDeprecatedBuiltinCode(b, code)
            tflite.OperatorCodeAddBuiltinCode(b, code)
            tflite.OperatorCodeAddVersion(b, version)
            codes.append(tflite.OperatorCodeEnd(b))
        codes_v = vector(tflite.ModelStartOperatorCodesVector, codes)
        subgraphs_v = vector(tflite.ModelStartSubgraphsVector, [subgraph])
        buffers_v = vector(tflite.ModelStartBuffersVector, buffers)
        description = b.CreateString("eomap golden vectors")
        tflite.ModelStart(b)
        tflite.ModelAddVersion(b, 3)
        tflite.ModelAddOperatorCodes(b, codes_v)
        tflite.ModelAddSubgraphs(b, subgraphs_v)
        tflite.ModelAddDescription(b, description)
        tflite.ModelAddBuffers(b, buffers_v)
        b.Finish(tflite.ModelEnd(b), file_identifier=b"TFL3")
        return bytes(b.Output())


def run(model, feeds):
    interp = litert.Interpreter(
        model_content=model, experimental_op_resolver_type=litert.OpResolverType.BUILTIN_REF
    )
    interp.allocate_tensors()
    for detail, value in zip(interp.get_input_details(), feeds):
        interp.set_tensor(detail["index"], value)
    interp.invoke()
    return interp.get_tensor(interp.get_output_details()[0]["index"])


def activation(scale, rng):
    return dict(scale=float(np.float32(scale)), zero_point=int(rng.integers(-128, 128)))


def conv_case(rng, name, size, parts, out_c, kernel, dilation, relu):
    """Conv2D (SAME, stride 1) over the concatenation of `parts` input tensors (channel counts)."""
    in_c = sum(parts)
    inp = activation(rng.uniform(0.01, 0.1), rng)
    w_scales = rng.uniform(0.002, 0.03, size=out_c).astype(np.float32)
    # An output scale that puts the accumulator's spread (about 74 · 73 · sqrt(depth)
    # codes for uniform int8 data) at some 40 output codes: few outputs saturate.
    depth = in_c * kernel * kernel
    spread = 74 * 73 * np.sqrt(depth) * inp["scale"] * float(np.mean(w_scales))
    out = activation(spread / 40 * rng.uniform(0.8, 1.25), rng)
    if relu:
        out["zero_point"] = int(rng.integers(-128, -100))
    weights = rng.integers(-127, 128, size=(out_c, kernel, kernel, in_c), dtype=np.int8)
    bias = rng.integers(-3000, 3000, size=out_c, dtype=np.int32)
    xs = [rng.integers(-128, 128, size=(1, size, size, c), dtype=np.int8) for c in parts]
    g = Graph()
    feeds = [g.tensor(f"x{i}", [1, size, size, c], INT8, [inp["scale"]], [inp["zero_point"]]) for i, c in enumerate(parts)]
    w = g.tensor("w", [out_c, kernel, kernel, in_c], INT8, list(map(float, w_scales)), [0] * out_c, 0, weights)
    bias_scales = [float(np.float32(inp["scale"]) * s) for s in w_scales]
    bt = g.tensor("b", [out_c], INT32, bias_scales, [0] * out_c, 0, bias)
    y = g.tensor("y", [1, size, size, out_c], INT8, [out["scale"]], [out["zero_point"]])
    conv_in = feeds[0]
    if len(parts) > 1:
        conv_in = g.tensor("cat", [1, size, size, in_c], INT8, [inp["scale"]], [inp["zero_point"]])

        def concat_options(b):
            tflite.ConcatenationOptionsStart(b)
            tflite.ConcatenationOptionsAddAxis(b, 3)
            return tflite.ConcatenationOptionsEnd(b)

        g.op(OP.CONCATENATION, 2, feeds, [conv_in], OPTIONS.ConcatenationOptions, concat_options)

    def conv_options(b):
        tflite.Conv2DOptionsStart(b)
        tflite.Conv2DOptionsAddPadding(b, tflite.Padding.SAME)
        tflite.Conv2DOptionsAddStrideW(b, 1)
        tflite.Conv2DOptionsAddStrideH(b, 1)
        tflite.Conv2DOptionsAddDilationWFactor(b, dilation)
        tflite.Conv2DOptionsAddDilationHFactor(b, dilation)
        act = tflite.ActivationFunctionType.RELU if relu else tflite.ActivationFunctionType.NONE
        tflite.Conv2DOptionsAddFusedActivationFunction(b, act)
        return tflite.Conv2DOptionsEnd(b)

    g.op(OP.CONV_2D, 3, [conv_in, w, bt], [y], OPTIONS.Conv2DOptions, conv_options)
    result = run(g.build(feeds, [y]), xs)
    return dict(
        name=name,
        op="conv",
        size=size,
        parts=parts,
        out_channels=out_c,
        kernel=kernel,
        dilation=dilation,
        relu=relu,
        input=inp,
        output=out,
        weight_scales=list(map(float, w_scales)),
        weights_ohwi=weights.flatten().tolist(),
        bias=bias.tolist(),
        inputs=[x.flatten().tolist() for x in xs],
        expected=result.flatten().tolist(),
    )


def add_case(rng, name, size, channels, far=False):
    a, b_ = activation(rng.uniform(0.01, 0.2), rng), activation(rng.uniform(0.01, 0.2), rng)
    if far:
        b_["scale"] = float(np.float32(a["scale"] * 37.0))
    out = activation(74 * np.hypot(a["scale"], b_["scale"]) / 50, rng)
    xa = rng.integers(-128, 128, size=(1, size, size, channels), dtype=np.int8)
    xb = rng.integers(-128, 128, size=(1, size, size, channels), dtype=np.int8)
    g = Graph()
    ta = g.tensor("a", [1, size, size, channels], INT8, [a["scale"]], [a["zero_point"]])
    tb = g.tensor("b", [1, size, size, channels], INT8, [b_["scale"]], [b_["zero_point"]])
    ty = g.tensor("y", [1, size, size, channels], INT8, [out["scale"]], [out["zero_point"]])

    def options(b):
        tflite.AddOptionsStart(b)
        tflite.AddOptionsAddFusedActivationFunction(b, tflite.ActivationFunctionType.NONE)
        return tflite.AddOptionsEnd(b)

    g.op(OP.ADD, 2, [ta, tb], [ty], OPTIONS.AddOptions, options)
    result = run(g.build([ta, tb], [ty]), [xa, xb])
    return dict(
        name=name,
        op="add",
        size=size,
        channels=channels,
        a=a,
        b=b_,
        output=out,
        inputs=[xa.flatten().tolist(), xb.flatten().tolist()],
        expected=result.flatten().tolist(),
    )


def pool_case(rng, name, size, channels):
    q = activation(0.05, rng)
    x = rng.integers(-128, 128, size=(1, size, size, channels), dtype=np.int8)
    g = Graph()
    tx = g.tensor("x", [1, size, size, channels], INT8, [q["scale"]], [q["zero_point"]])
    ty = g.tensor("y", [1, size // 2, size // 2, channels], INT8, [q["scale"]], [q["zero_point"]])

    def options(b):
        tflite.Pool2DOptionsStart(b)
        tflite.Pool2DOptionsAddPadding(b, tflite.Padding.VALID)
        tflite.Pool2DOptionsAddStrideW(b, 2)
        tflite.Pool2DOptionsAddStrideH(b, 2)
        tflite.Pool2DOptionsAddFilterWidth(b, 2)
        tflite.Pool2DOptionsAddFilterHeight(b, 2)
        tflite.Pool2DOptionsAddFusedActivationFunction(b, tflite.ActivationFunctionType.NONE)
        return tflite.Pool2DOptionsEnd(b)

    g.op(OP.MAX_POOL_2D, 2, [tx], [ty], OPTIONS.Pool2DOptions, options)
    result = run(g.build([tx], [ty]), [x])
    return dict(name=name, op="max_pool", size=size, channels=channels, inputs=[x.flatten().tolist()], expected=result.flatten().tolist())


def resize_case(rng, name, size, channels):
    q = activation(0.05, rng)
    x = rng.integers(-128, 128, size=(1, size, size, channels), dtype=np.int8)
    g = Graph()
    tx = g.tensor("x", [1, size, size, channels], INT8, [q["scale"]], [q["zero_point"]])
    ts = g.tensor("size", [2], INT32, data=np.array([2 * size, 2 * size], dtype=np.int32))
    ty = g.tensor("y", [1, 2 * size, 2 * size, channels], INT8, [q["scale"]], [q["zero_point"]])

    def options(b):
        tflite.ResizeNearestNeighborOptionsStart(b)
        tflite.ResizeNearestNeighborOptionsAddAlignCorners(b, False)
        tflite.ResizeNearestNeighborOptionsAddHalfPixelCenters(b, False)
        return tflite.ResizeNearestNeighborOptionsEnd(b)

    g.op(OP.RESIZE_NEAREST_NEIGHBOR, 2, [tx, ts], [ty], OPTIONS.ResizeNearestNeighborOptions, options)
    result = run(g.build([tx], [ty]), [x])
    return dict(name=name, op="resize_nearest_2x", size=size, channels=channels, inputs=[x.flatten().tolist()], expected=result.flatten().tolist())


def main():
    out_path = sys.argv[1] if len(sys.argv) > 1 else "tests/golden/litert.json"
    rng = np.random.default_rng(2026)
    cases = [
        conv_case(rng, "conv 3x3, ReLU, per-channel scales", 9, [8], 6, 3, 1, True),
        conv_case(rng, "conv 3x3, dilation 2", 11, [5], 4, 3, 2, False),
        conv_case(rng, "conv 3x3, dilation 3, ReLU", 12, [16], 8, 3, 3, True),
        conv_case(rng, "conv 1x1", 8, [12], 10, 1, 1, False),
        conv_case(rng, "concatenation, then conv 3x3", 10, [3, 5], 7, 3, 1, True),
        add_case(rng, "add, different scales", 9, 6),
        add_case(rng, "add, one scale far larger", 6, 5, far=True),
        pool_case(rng, "max-pool 2x2", 10, 7),
        resize_case(rng, "nearest resize 2x", 5, 6),
    ]
    versions = dict(ai_edge_litert=litert.__name__, numpy=np.__version__)
    try:
        import importlib.metadata as md

        versions["ai_edge_litert"] = md.version("ai-edge-litert")
        versions["tflite"] = md.version("tflite")
    except Exception:
        pass
    with open(out_path, "w") as f:
        json.dump(dict(generator="scripts/litert_golden.py", versions=versions, seed=2026, cases=cases), f, separators=(",", ":"))
        f.write("\n")
    print(f"{len(cases)} cases written to {out_path} ({versions})")


if __name__ == "__main__":
    main()
