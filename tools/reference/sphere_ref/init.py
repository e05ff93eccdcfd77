"""Deterministic initialisation with non-trivial activations and realistic BN statistics.

1. Every parameter is drawn from a torch.Generator seeded with `seed`, in state-dict order:
   conv weights He-normal (std sqrt(2 / fan_in)), linear weights and all biases
   uniform(+-1/sqrt(fan_in)) (PyTorch's default), BN gamma U(0.6, 1.4), beta U(-0.2, 0.4),
   LayerNorm gamma U(0.8, 1.2), beta U(-0.1, 0.1); ssh.expand.weight is scaled by
   `ssh_gain` so that V_gauss visibly moves the labels.
2. BN calibration: one forward pass in train mode with momentum 1 sets every BN's
   running mean/var to the batch statistics of its input on the calibration frame; then
   they are perturbed (mean += 0.05 std N(0,1), var *= exp(0.1 N(0,1))) so that the
   folded BN is not an exact whitening. Eval mode afterwards.
"""
from __future__ import annotations

import math

import torch
import torch.nn as nn

from .model import BN


def init_parameters(model: nn.Module, seed: int, ssh_gain: float = 3.0):
    g = torch.Generator().manual_seed(seed)
    mods = dict(model.named_modules())
    with torch.no_grad():
        for name, t in model.state_dict(keep_vars=True).items():
            mod_name, _, leaf = name.rpartition(".")
            mod = mods[mod_name]
            if isinstance(mod, BN):
                if leaf == "weight":
                    t.copy_(torch.rand(t.shape, generator=g) * 0.8 + 0.6)
                elif leaf == "bias":
                    t.copy_(torch.rand(t.shape, generator=g) * 0.6 - 0.2)
                elif leaf == "running_mean":
                    t.zero_()
                elif leaf == "running_var":
                    t.fill_(1.0)
            elif isinstance(mod, nn.LayerNorm):
                if leaf == "weight":
                    t.copy_(torch.rand(t.shape, generator=g) * 0.4 + 0.8)
                else:
                    t.copy_(torch.rand(t.shape, generator=g) * 0.2 - 0.1)
            elif isinstance(mod, (nn.Conv2d, nn.Conv3d)):
                w = mod.weight
                fan_in = w.shape[1] * math.prod(w.shape[2:])
                if leaf == "weight":
                    t.copy_(torch.randn(t.shape, generator=g) * math.sqrt(2.0 / fan_in))
                else:
                    b = 1.0 / math.sqrt(fan_in)
                    t.copy_((torch.rand(t.shape, generator=g) * 2 - 1) * b)
            elif isinstance(mod, nn.Linear):
                b = 1.0 / math.sqrt(mod.weight.shape[1])
                t.copy_((torch.rand(t.shape, generator=g) * 2 - 1) * b)
                if mod_name == "ssh.expand" and leaf == "weight":
                    t.mul_(ssh_gain)
            else:
                raise RuntimeError(f"no init rule for {name}")
    return g


def calibrate_bn(model: nn.Module, g: torch.Generator, run_forward):
    """run_forward(model) performs one forward pass on the calibration input."""
    model.train()
    with torch.no_grad():
        run_forward(model)
        for name, m in model.named_modules():
            if isinstance(m, BN):
                std = torch.sqrt(m.running_var)
                m.running_mean.add_(0.05 * std * torch.randn(m.running_mean.shape, generator=g))
                m.running_var.mul_(torch.exp(0.1 * torch.randn(m.running_var.shape, generator=g)))
    model.eval()


def build(cfg, seed: int, run_forward=None, ssh_gain: float = 3.0):
    from .model import SPHERE
    model = SPHERE(cfg)
    g = init_parameters(model, seed, ssh_gain)
    if run_forward is not None:
        calibrate_bn(model, g, run_forward)
    model.eval()
    return model
