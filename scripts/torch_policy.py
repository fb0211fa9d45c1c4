#!/usr/bin/env python3
"""A CDE-rs checkpoint's deterministic policy as a PyTorch module, rebuilt from model.safetensors.

Usage:
  python scripts/torch_policy.py RUN/checkpoints/step_N/agent [FRAMES.npy]

    from torch_policy import load_policy
    policy = load_policy("RUN/checkpoints/step_N/agent")      # a torch.nn.Module, eval mode
    action = policy(frames)                                     # uint8 [N, 3K, H, W] -> [N, A]

With FRAMES.npy (uint8 [N, 3K, H, W], oldest frame first) it prints {"action": [...]}, flattened,
as JSON. The module computes what `cde_agents::Policy::act` computes (the ops are listed in
scripts/export_onnx.py): the encoder (x / 255 - 0.5, four 3x3 convs with ReLU), for the CDE
variants the concept head, the mask decoder's predicted gate p = 1[#(logit > logit(threshold)) >=
eps] and c = p c+ + (1 - p) c-, then the actor's tanh mean. Burn stores a Linear weight as
[in, out], so it is transposed into torch's [out, in]; LayerNorm's gamma/beta are torch's
weight/bias. RGB and the CDE variants with the predicted gate (the default at evaluation) only.
"""
import json
import os
import sys

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F
from safetensors.torch import load_file

LAYER_NORM_EPS = 1e-5  # cde-agents init.rs
LEAKY_SLOPE = 0.01  # cde-agents cde.rs


def linear(weights, prefix):
    w = weights[f"{prefix}.weight"]
    layer = nn.Linear(w.shape[0], w.shape[1])
    layer.weight.data.copy_(w.t())
    layer.bias.data.copy_(weights[f"{prefix}.bias"])
    return layer


def trunk(weights, prefix):
    """Linear -> LayerNorm -> tanh."""
    lin = linear(weights, f"{prefix}.linear")
    norm = nn.LayerNorm(lin.out_features, eps=LAYER_NORM_EPS)
    norm.weight.data.copy_(weights[f"{prefix}.norm.gamma"])
    norm.bias.data.copy_(weights[f"{prefix}.norm.beta"])
    return nn.Sequential(lin, norm, nn.Tanh())


def mlp(weights, prefix):
    """Linear -> ReLU -> Linear -> ReLU -> Linear."""
    count = len({k.split(".")[-2] for k in weights if k.startswith(f"{prefix}.layers.")})
    layers = []
    for i in range(count):
        layers.append(linear(weights, f"{prefix}.layers.{i}"))
        if i + 1 < count:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


def has(weights, prefix):
    return any(k.startswith(prefix + ".") for k in weights)


class Policy(nn.Module):
    def __init__(self, weights, config):
        super().__init__()
        cde = config["cde"]
        k = config["frame_stack"]
        self.size, self.concepts, self.m = config["image_size"], config["num_concepts"], cde["embedding_dim"]
        self.convs = nn.ModuleList()
        for i in range(4):
            w = weights[f"encoder.convs.{i}.weight"]
            conv = nn.Conv2d(w.shape[1], w.shape[0], 3, stride=2 if i == 0 else 1)
            conv.weight.data.copy_(w)
            conv.bias.data.copy_(weights[f"encoder.convs.{i}.bias"])
            self.convs.append(conv)
        if self.convs[0].in_channels != 3 * k:
            raise SystemExit("RGBM checkpoints (masks as input channels) are not supported here; use export_onnx.py")
        self.actor_trunk = trunk(weights, "actor.trunk") if has(weights, "actor.trunk") else None
        self.policy = mlp(weights, "actor.policy")
        self.has_concepts = has(weights, "cde.head")
        if self.has_concepts:
            self.head_trunk = trunk(weights, "cde.head.trunk") if cde["head"] == "trunk" else None
            self.context = linear(weights, "cde.head.context")
            self.negative = self.context.out_features == 2 * self.concepts * self.m
            if self.negative and cde["gate_source_eval"] != "predicted":
                raise SystemExit(f"cde.gate_source_eval is {cde['gate_source_eval']}; only the predicted gate is rebuilt")
            self.fc = linear(weights, "cde.decoder.fc")
            self.s1 = (self.size - 3) // 2 + 1
            self.deconvs = nn.ModuleList()
            for i in range(4):
                w = weights[f"cde.decoder.deconvs.{i}.weight"]  # [in, out, kh, kw], as torch
                last = i == 3
                deconv = nn.ConvTranspose2d(w.shape[0], w.shape[1], 3, stride=2 if last else 1,
                                            output_padding=self.size - (2 * self.s1 + 1) if last else 0)
                deconv.weight.data.copy_(w)
                deconv.bias.data.copy_(weights[f"cde.decoder.deconvs.{i}.bias"])
                self.deconvs.append(deconv)
            t = cde["mask_threshold"]
            self.logit_threshold = float(np.log(t / (1.0 - t)))
            self.eps = cde["eps"]

    def concept(self, h):
        n = h.shape[0]
        x = self.context(self.head_trunk(h) if self.head_trunk is not None else h)
        if self.head_trunk is None:
            x = F.leaky_relu(x, LEAKY_SLOPE)
        if not self.negative:
            return x
        x = x.view(n, self.concepts, 2, self.m)
        c_plus, c_minus = x[:, :, 0], x[:, :, 1]
        d = F.relu(self.fc(c_plus.reshape(n * self.concepts, self.m)))
        side = self.s1 - 6
        d = d.view(n * self.concepts, -1, side, side)
        for i, deconv in enumerate(self.deconvs):
            d = deconv(d)
            if i < 3:
                d = F.relu(d)
        counts = (d.view(n, self.concepts, -1) > self.logit_threshold).float().sum(2)
        p = (counts >= self.eps - 0.5).float().unsqueeze(2)
        return (p * c_plus + (1 - p) * c_minus).reshape(n, self.concepts * self.m)

    @torch.no_grad()
    def forward(self, frames):
        x = frames.float() / 255.0 - 0.5
        for conv in self.convs:
            x = F.relu(conv(x))
        h = x.flatten(1)
        parts = []
        if self.actor_trunk is not None:
            parts.append(self.actor_trunk(h))
        if self.has_concepts:
            parts.append(self.concept(h))
        return torch.tanh(self.policy(torch.cat(parts, 1)))


def load_policy(checkpoint):
    with open(os.path.join(checkpoint, "agent.json")) as f:
        config = json.load(f)["config"]
    weights = load_file(os.path.join(checkpoint, "model.safetensors"))
    return Policy(weights, config).eval()


if __name__ == "__main__":
    if len(sys.argv) not in (2, 3):
        sys.exit(__doc__)
    policy = load_policy(sys.argv[1])
    if len(sys.argv) == 3:
        action = policy(torch.from_numpy(np.load(sys.argv[2])))
        print(json.dumps({"action": action.double().flatten().tolist()}))
    else:
        print(policy)
