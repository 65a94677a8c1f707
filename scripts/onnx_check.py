"""Runs an eomap ONNX export with onnxruntime: the test side of `eomap export-onnx`.

    python3 scripts/onnx_check.py MODEL.onnx INPUT.f32 N OUTPUT.f32

INPUT.f32 holds N rasters / 127 as little-endian float32 [N, 8, 64, 64];
OUTPUT.f32 receives the graph's `eom_steps`, float32 [N, 64, 64].
"""
import sys

import numpy as np
import onnxruntime as ort


def main() -> None:
    model, inputs, n, outputs = sys.argv[1], sys.argv[2], int(sys.argv[3]), sys.argv[4]
    x = np.fromfile(inputs, dtype="<f4").reshape(n, 8, 64, 64)
    session = ort.InferenceSession(model, providers=["CPUExecutionProvider"])
    (y,) = session.run(["eom_steps"], {"raster": x})
    y.astype("<f4").tofile(outputs)
    print(f"onnxruntime {ort.__version__}: {n} maps, output {y.shape}")


if __name__ == "__main__":
    main()
