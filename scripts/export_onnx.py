#!/usr/bin/env python3
"""Exports a CDE-rs checkpoint's deterministic policy to ONNX: frames in, action out.

Usage:
  python scripts/export_onnx.py RUN/checkpoints/step_N/agent policy.onnx

The graph is built from the checkpoint's `model.safetensors` and `agent.json` alone and computes
what `cde_agents::Policy::act` (and `Agent::act` with `eval_mode = true`) computes:

  inputs   frames  uint8 [N, 3K, H, W], the K stacked RGB frames, oldest first
           masks   uint8 [N, K, C, H, W], RGBM only: the given masks (nonzero = on)
  outputs  action  float32 [N, A], the actor's mean tanh(mu), in (-1, 1)
           gate    float32 [N, C], CDE variants with c- only: the visibility p the actor saw

  encoder  x = frames / 255 - 0.5 (RGBM: each frame's masks as 0/255 channels after its RGB),
           Conv 3x3 stride 2, then three Conv 3x3 stride 1, ReLU after each, flattened
           channel-major
  RGB      actor: Linear, LayerNorm (eps 1e-5), tanh, then Linear, ReLU, Linear, ReLU, Linear, tanh
  CDE      concept head (`trunk`: Linear, LayerNorm, tanh, then Linear; `cem`: Linear, LeakyReLU
           0.01) gives c+ and c- per concept; the mask decoder on c+ (Linear, ReLU, reshape,
           ConvTranspose x3 with ReLU, ConvTranspose stride 2) predicts mask logits, and the gate
           is p = 1[#(logit > logit(mask_threshold)) >= eps]; c = p c+ + (1 - p) c-, and the actor
           reads c (and its own trunk's output too with `cde.input = trunk-and-concept`)

Burn stores a Linear weight as [in, out] (torch.nn.Linear's transpose), so a Linear here is
MatMul(x, W) + b; Conv2d weights are [out, in, kh, kw] and ConvTranspose2d weights
[in, out, kh, kw], as ONNX reads them.

Why `onnx` and `onnxruntime`: the graph is written with the small `onnx` package's helpers and
checked with `onnxruntime`, two wheels of a few tens of MB, so CI can check the export against the
Rust policy (cde-agents/tests/it/policy.rs) without PyTorch, whose wheels are gigabytes; the
writer is maintained by the ONNX project itself. scripts/torch_policy.py rebuilds the same policy
as a PyTorch module for users who have torch.

Only the predicted gate (`cde.gate_source_eval = predicted`, the default) is exported for the CDE
variants with c-: a checkpoint evaluated with the `given` or `clean` gate is refused.
"""
import argparse
import json
import math
import os
import sys

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper
from safetensors.numpy import load_file

OPSET = 17  # LayerNormalization
IR_VERSION = 8  # what opset 17 needs; older runtimes read it
LAYER_NORM_EPS = 1e-5  # cde-agents init.rs: LayerNorm with PyTorch's eps
LEAKY_SLOPE = 0.01  # cde-agents cde.rs: CEM's LeakyReLU


def conv_out(size, kernel, stride):
    return (size - kernel) // stride + 1


class Graph:
    """A list of ONNX nodes and initializers with fresh names."""

    def __init__(self, weights):
        self.weights = weights
        self.nodes = []
        self.initializers = []
        self.count = 0

    def name(self, hint):
        self.count += 1
        return f"{hint}_{self.count}"

    def const(self, value, hint="const", dtype=np.float32):
        name = self.name(hint)
        self.initializers.append(numpy_helper.from_array(np.asarray(value, dtype=dtype), name))
        return name

    def weight(self, key):
        if key not in self.weights:
            sys.exit(f"model.safetensors has no tensor `{key}`; is this a cde-rs checkpoint of this version?")
        name = key
        if all(init.name != name for init in self.initializers):
            self.initializers.append(numpy_helper.from_array(self.weights[key].astype(np.float32), name))
        return name

    def op(self, op_type, inputs, hint=None, **attrs):
        out = self.name(hint or op_type.lower())
        self.nodes.append(helper.make_node(op_type, inputs, [out], **attrs))
        return out

    def reshape(self, x, shape):
        return self.op("Reshape", [x, self.const(shape, "shape", np.int64)])

    def linear(self, x, prefix):
        return self.op("Add", [self.op("MatMul", [x, self.weight(f"{prefix}.weight")]), self.weight(f"{prefix}.bias")])

    def trunk(self, x, prefix):
        """Linear -> LayerNorm -> tanh (drqv2.rs `Trunk`)."""
        h = self.linear(x, f"{prefix}.linear")
        h = self.op(
            "LayerNormalization",
            [h, self.weight(f"{prefix}.norm.gamma"), self.weight(f"{prefix}.norm.beta")],
            axis=-1,
            epsilon=LAYER_NORM_EPS,
        )
        return self.op("Tanh", [h])

    def mlp(self, x, prefix):
        """Linear -> ReLU -> Linear -> ReLU -> Linear (drqv2.rs `Mlp`)."""
        layers = sorted({int(k.split(".")[-2]) for k in self.weights if k.startswith(f"{prefix}.layers.")})
        for i in layers:
            x = self.linear(x, f"{prefix}.layers.{i}")
            if i != layers[-1]:
                x = self.op("Relu", [x])
        return x


def has(weights, prefix):
    return any(k.startswith(prefix + ".") for k in weights)


def build(weights, config):
    method = config["method"]
    cde = config["cde"]
    size, k, concepts = config["image_size"], config["frame_stack"], config["num_concepts"]
    filters = weights["encoder.convs.0.weight"].shape[0]
    in_channels = weights["encoder.convs.0.weight"].shape[1]
    mask_input = in_channels != 3 * k
    concept_head = has(weights, "cde.head")
    g = Graph(weights)

    inputs = [helper.make_tensor_value_info("frames", TensorProto.UINT8, ["N", 3 * k, size, size])]
    x = g.op("Cast", ["frames"], to=TensorProto.FLOAT)
    if mask_input:
        if in_channels != k * (3 + concepts):
            sys.exit(f"encoder input has {in_channels} channels, expected {3 * k} (RGB) or {k * (3 + concepts)} (RGBM)")
        inputs.append(helper.make_tensor_value_info("masks", TensorProto.UINT8, ["N", k, concepts, size, size]))
        # agent.rs `network_input`: per frame, its RGB then its masks as 0/255.
        on = g.op("Greater", [g.op("Cast", ["masks"], to=TensorProto.FLOAT), g.const(0.0)])
        masks = g.op("Mul", [g.op("Cast", [on], to=TensorProto.FLOAT), g.const(255.0)])
        rgb = g.reshape(x, [-1, k, 3, size, size])
        x = g.reshape(g.op("Concat", [rgb, masks], axis=2), [-1, in_channels, size, size])
    # drqv2.rs `Encoder::normalise`: x / 255 - 0.5.
    x = g.op("Sub", [g.op("Div", [x, g.const(255.0)]), g.const(0.5)])
    side = size
    for i in range(4):
        stride = 2 if i == 0 else 1
        x = g.op("Conv", [x, g.weight(f"encoder.convs.{i}.weight"), g.weight(f"encoder.convs.{i}.bias")],
                 kernel_shape=[3, 3], strides=[stride, stride])
        x = g.op("Relu", [x])
        side = conv_out(side, 3, stride)
    repr_ = g.reshape(x, [-1, filters * side * side])

    outputs = []
    concept = None
    if concept_head:
        m = cde["embedding_dim"]
        context_out = weights["cde.head.context.weight"].shape[1]
        negative = context_out == 2 * concepts * m
        if cde["head"] == "trunk":
            h = g.linear(g.trunk(repr_, "cde.head.trunk"), "cde.head.context")
        else:
            h = g.op("LeakyRelu", [g.linear(repr_, "cde.head.context")], alpha=LEAKY_SLOPE)
        if negative:
            if cde["gate_source_eval"] != "predicted":
                sys.exit(
                    f"{method}: cde.gate_source_eval is `{cde['gate_source_eval']}`; only the predicted gate is "
                    "exported (the given masks or clean counts are not graph inputs). Evaluate with "
                    "cde.gate_source_eval = \"predicted\", or act with cde_agents::Policy"
                )
            # cde.rs `ConceptHead::forward`: per concept [c+ (m), c- (m)].
            h = g.reshape(h, [-1, concepts, 2, m])
            c_plus = g.op("Gather", [h, g.const(0, "index", np.int64)], axis=2)
            c_minus = g.op("Gather", [h, g.const(1, "index", np.int64)], axis=2)
            # The mask decoder on c+ (cde.rs `MaskDecoder`), then the gate (`gate_from_logits`).
            s1 = conv_out(size, 3, 2)
            s4 = s1 - 6
            d = g.op("Relu", [g.linear(g.reshape(c_plus, [-1, m]), "cde.decoder.fc")])
            d = g.reshape(d, [-1, filters, s4, s4])
            for i in range(4):
                last = i == 3
                attrs = dict(kernel_shape=[3, 3], strides=[2, 2] if last else [1, 1])
                if last:
                    attrs["output_padding"] = [size - (2 * s1 + 1)] * 2
                d = g.op("ConvTranspose",
                         [d, g.weight(f"cde.decoder.deconvs.{i}.weight"), g.weight(f"cde.decoder.deconvs.{i}.bias")],
                         **attrs)
                if not last:
                    d = g.op("Relu", [d])
            logits = g.reshape(d, [-1, concepts, size * size])
            threshold = cde["mask_threshold"]
            on = g.op("Greater", [logits, g.const(math.log(threshold / (1.0 - threshold)))])
            counts = g.op("ReduceSum", [g.op("Cast", [on], to=TensorProto.FLOAT), g.const([2], "axes", np.int64)], keepdims=0)
            p = g.op("Cast", [g.op("GreaterOrEqual", [counts, g.const(cde["eps"] - 0.5)])], to=TensorProto.FLOAT)
            g.nodes.append(helper.make_node("Identity", [p], ["gate"]))
            outputs.append(helper.make_tensor_value_info("gate", TensorProto.FLOAT, ["N", concepts]))
            # cde.rs `mix`: c = p c+ + (1 - p) c-.
            p3 = g.op("Unsqueeze", [p, g.const([2], "axes", np.int64)])
            one_minus_p = g.op("Sub", [g.const(1.0), p3])
            c = g.op("Add", [g.op("Mul", [p3, c_plus]), g.op("Mul", [one_minus_p, c_minus])])
        else:
            c = h
        concept = g.reshape(c, [-1, concepts * m])

    # drqv2.rs `head_input`: trunk(repr), c, or both.
    parts = []
    if has(weights, "actor.trunk"):
        parts.append(g.trunk(repr_, "actor.trunk"))
    if concept is not None:
        parts.append(concept)
    head_in = parts[0] if len(parts) == 1 else g.op("Concat", parts, axis=1)
    mu = g.op("Tanh", [g.mlp(head_in, "actor.policy")])
    g.nodes.append(helper.make_node("Identity", [mu], ["action"]))
    outputs.insert(0, helper.make_tensor_value_info("action", TensorProto.FLOAT, ["N", config["action_dim"]]))

    graph = helper.make_graph(g.nodes, f"cde_rs_{method}_policy", inputs, outputs, g.initializers)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)], producer_name="cde-rs export_onnx.py")
    model.ir_version = IR_VERSION
    onnx.checker.check_model(model)
    return model


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("checkpoint", help="a checkpoint's agent directory (model.safetensors + agent.json)")
    parser.add_argument("out", help="the .onnx file to write")
    args = parser.parse_args()
    with open(os.path.join(args.checkpoint, "agent.json")) as f:
        manifest = json.load(f)
    if manifest.get("format") != 2:
        sys.exit(f"agent.json has checkpoint format {manifest.get('format')}; this script reads format 2")
    weights = load_file(os.path.join(args.checkpoint, "model.safetensors"))
    model = build(weights, manifest["config"])
    onnx.save(model, args.out)
    print(f"wrote {args.out}: {manifest['config']['method']} policy, inputs {[i.name for i in model.graph.input]}, "
          f"outputs {[o.name for o in model.graph.output]}")


if __name__ == "__main__":
    main()
