#!/usr/bin/env python3
"""A stand-in of Depth Anything V2 Small for timing (`make bench-depth-speed`): the real files
cannot be downloaded on the machines this project is built on, so this builds an ONNX graph of the
same architecture and size with random weights, and its dynamically quantised int8 twin. Its output
is meaningless; its cost is the real model's (the same operators on the same tensor shapes).

Architecture (Depth Anything V2, Yang et al. 2024, the `vits` configuration; DPT, Ranftl et al.
2021): DINOv2 ViT-S/14 — patch embedding 14 × 14 → 384, a class token, position embeddings for a
37 × 37 grid resized bicubically to the input's grid, 12 pre-norm blocks (6 heads, MLP 1536,
LayerScale) — and the DPT head on the outputs of blocks 3, 6, 9 and 12: per level a 1 × 1
projection to 48, 96, 192, 384 channels resampled ×4, ×2, ×1, ×½ (transposed and strided
convolutions), 3 × 3 convolutions to 64 features, four fusion blocks (residual conv units, ×2
bilinear upsampling, 1 × 1 out conv), then the head (3 × 3 conv to 32, upsampling to the input's
size, 3 × 3 conv, ReLU, 1 × 1 conv to 1, ReLU). Input `pixel_values` [1, 3, H, W] (H, W multiples of
14, dynamic), output `predicted_depth` [1, H, W]: the contract of the onnx-community export
(docs/MODELS.md). About 24.8 M parameters, as the real Small model.

The int8 file is `onnxruntime.quantization.quantize_dynamic` of the fp32 one (int8 weights of the
MatMuls, activations quantised at run time), how int8 exports of this kind are usually made; the
real `model_int8.onnx`'s exact recipe is not known here.

Usage: python tools/build_depth_standin.py OUT_DIR   (writes da2-small-standin.onnx and
       da2-small-standin-int8.onnx; needs the onnx and onnxruntime Python packages:
       SYNCHMR_STANDIN=1 tools/setup.sh)
"""
import os
import sys

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

DIM, DEPTH, HEADS, MLP, PATCH, GRID = 384, 12, 6, 1536, 14, 37
LEVELS = [2, 5, 8, 11]
OUT_CH = [48, 96, 192, 384]
FEATURES = 64


class Graph:
    def __init__(self, seed=0):
        self.nodes, self.inits, self.n = [], [], 0
        self.rng = np.random.default_rng(seed)

    def name(self, p):
        self.n += 1
        return f"{p}_{self.n}"

    def weight(self, shape, scale=0.02):
        n = self.name("w")
        self.inits.append(numpy_helper.from_array((self.rng.standard_normal(shape) * scale).astype(np.float32), n))
        return n

    def const(self, values, dtype=np.int64):
        n = self.name("c")
        self.inits.append(numpy_helper.from_array(np.array(values, dtype=dtype), n))
        return n

    def op(self, kind, inputs, **attrs):
        out = self.name(kind.lower())
        self.nodes.append(helper.make_node(kind, inputs, [out], **attrs))
        return out

    def conv(self, x, cin, cout, k, stride=1, pad=None, bias=True):
        pad = k // 2 if pad is None else pad
        ins = [x, self.weight((cout, cin, k, k), (2.0 / (cin * k * k)) ** 0.5)]
        if bias:
            ins.append(self.weight((cout,), 0.0))
        return self.op("Conv", ins, kernel_shape=[k, k], strides=[stride, stride], pads=[pad] * 4)

    def deconv(self, x, cin, cout, k):
        return self.op("ConvTranspose", [x, self.weight((cin, cout, k, k)), self.weight((cout,), 0.0)],
                       kernel_shape=[k, k], strides=[k, k])

    def linear(self, x, cin, cout):
        return self.op("Add", [self.op("MatMul", [x, self.weight((cin, cout))]), self.weight((cout,), 0.0)])

    def layer_norm(self, x):
        return self.op("LayerNormalization", [x, self.weight((DIM,), 0.0), self.weight((DIM,), 0.0)],
                       axis=-1, epsilon=1e-6)

    def resize(self, x, sizes, mode, align=False):
        return self.op("Resize", [x, "", "", sizes], mode=mode,
                       coordinate_transformation_mode="align_corners" if align else "half_pixel")


def block(g, x):
    """One pre-norm ViT block with LayerScale."""
    h = g.layer_norm(x)
    qkv = g.linear(h, DIM, 3 * DIM)
    qkv = g.op("Reshape", [qkv, g.const([0, -1, 3, HEADS, DIM // HEADS])])
    qkv = g.op("Transpose", [qkv], perm=[2, 0, 3, 1, 4])
    q, k, v = (g.op("Gather", [qkv, g.const(i)], axis=0) for i in range(3))
    att = g.op("MatMul", [q, g.op("Transpose", [k], perm=[0, 1, 3, 2])])
    att = g.op("Softmax", [g.op("Mul", [att, g.const((DIM // HEADS) ** -0.5, np.float32)])], axis=-1)
    o = g.op("Transpose", [g.op("MatMul", [att, v])], perm=[0, 2, 1, 3])
    o = g.linear(g.op("Reshape", [o, g.const([0, -1, DIM])]), DIM, DIM)
    x = g.op("Add", [x, g.op("Mul", [o, g.weight((DIM,), 0.1)])])
    h = g.linear(g.layer_norm(x), DIM, MLP)
    h = g.linear(g.op("Gelu", [h]), MLP, DIM)
    return g.op("Add", [x, g.op("Mul", [h, g.weight((DIM,), 0.1)])])


def residual_unit(g, x):
    h = g.conv(g.op("Relu", [x]), FEATURES, FEATURES, 3)
    h = g.conv(g.op("Relu", [h]), FEATURES, FEATURES, 3)
    return g.op("Add", [x, h])


def build():
    g = Graph()
    x = "pixel_values"
    shape = g.op("Shape", [x])
    hw = g.op("Slice", [shape, g.const([2]), g.const([4])])
    grid = g.op("Div", [hw, g.const([PATCH, PATCH])])  # (h/14, w/14)
    tokens = g.conv(x, 3, DIM, PATCH, stride=PATCH, pad=0)  # [1, 384, h, w]
    tokens = g.op("Transpose", [g.op("Reshape", [tokens, g.const([1, DIM, -1])])], perm=[0, 2, 1])
    # The position embeddings of the 37 × 37 grid, resized bicubically to the input's grid.
    pos = g.weight((1, DIM, GRID, GRID))
    pos = g.resize(pos, g.op("Concat", [g.const([1, DIM]), grid], axis=0), "cubic")
    pos = g.op("Reshape", [g.op("Transpose", [pos], perm=[0, 2, 3, 1]), g.const([1, -1, DIM])])
    x = g.op("Concat", [g.weight((1, 1, DIM)), g.op("Add", [tokens, pos])], axis=1)
    feats = []
    for i in range(DEPTH):
        x = block(g, x)
        if i in LEVELS:
            feats.append(x)
    # DPT head: reassemble each level's patch tokens into a feature map.
    rn = []
    for lvl, (f, ch) in enumerate(zip(feats, OUT_CH)):
        f = g.layer_norm(f)
        f = g.op("Slice", [f, g.const([1]), g.const([2 ** 62]), g.const([1])])
        f = g.op("Reshape", [g.op("Transpose", [f], perm=[0, 2, 1]),
                             g.op("Concat", [g.const([1, DIM]), grid], axis=0)])
        f = g.conv(f, DIM, ch, 1)
        f = [lambda y: g.deconv(y, ch, ch, 4), lambda y: g.deconv(y, ch, ch, 2), lambda y: y,
             lambda y: g.conv(y, ch, ch, 3, stride=2)][lvl](f)
        rn.append(g.conv(f, ch, FEATURES, 3, bias=False))
    # Fusion from the coarsest level: each output resized to the next finer level's size, the
    # finest one's doubled.
    path = None
    for lvl in reversed(range(len(rn))):
        f = rn[lvl]
        if path is not None:
            f = g.op("Add", [path, residual_unit(g, f)])
        f = residual_unit(g, f)
        if lvl > 0:
            size = g.op("Shape", [rn[lvl - 1]])
        else:
            size = g.op("Mul", [g.op("Shape", [f]), g.const([1, 1, 2, 2])])
        f = g.resize(f, size, "linear", align=True)
        path = g.conv(f, FEATURES, FEATURES, 1)
    h = g.conv(path, FEATURES, FEATURES // 2, 3)
    h = g.resize(h, g.op("Concat", [g.const([1, FEATURES // 2]), hw], axis=0), "linear", align=True)
    h = g.op("Relu", [g.conv(h, FEATURES // 2, 32, 3)])
    h = g.op("Relu", [g.conv(h, 32, 1, 1)])
    out = g.op("Squeeze", [h, g.const([1])])
    g.nodes.append(helper.make_node("Identity", [out], ["predicted_depth"]))
    graph = helper.make_graph(
        g.nodes, "depth_anything_v2_small_standin",
        [helper.make_tensor_value_info("pixel_values", TensorProto.FLOAT, [1, 3, "height", "width"])],
        [helper.make_tensor_value_info("predicted_depth", TensorProto.FLOAT, [1, "height", "width"])],
        g.inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 20)])
    model.ir_version = 9
    params = sum(int(np.prod(i.dims)) for i in g.inits)
    return model, params


def main():
    if len(sys.argv) != 2:
        sys.exit(__doc__)
    out = sys.argv[1]
    os.makedirs(out, exist_ok=True)
    model, params = build()
    onnx.checker.check_model(model)
    fp32 = os.path.join(out, "da2-small-standin.onnx")
    onnx.save(model, fp32)
    from onnxruntime.quantization import QuantType, quantize_dynamic
    int8 = os.path.join(out, "da2-small-standin-int8.onnx")
    quantize_dynamic(fp32, int8, weight_type=QuantType.QInt8)
    for p in (fp32, int8):
        print(f"{p}: {os.path.getsize(p) / 1e6:.1f} MB")
    print(f"parameters: {params / 1e6:.2f} M")


if __name__ == "__main__":
    main()
