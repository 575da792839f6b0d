"""Shared helpers of the feature tests: small configurations, random Gaussians, manual MLP evaluation."""

from __future__ import annotations

import math

import torch
from torch import nn

from kgs4d.features import FIELDS, DeformationField, HexPlaneConfig, make_field

SMALL_HEXPLANE = HexPlaneConfig(feature_dim=8, resolution=(8, 8, 8, 6), multires=(1, 2))
SMALL_HYBRID = dict(
    feature_dim=16,
    hexplane=SMALL_HEXPLANE,
    init_hidden=(16,),
    module_hidden=16,
    branch_width=16,
    fusion_hidden=32,
    fusion_dim=32,
    head_hidden=16,
)
SMALL = {
    "static": {},
    "mlp": dict(depth=4, width=32, skip=2, time_net_width=16, time_out=8),
    "hexplane": dict(hexplane=SMALL_HEXPLANE, net_width=16),
    **{name: SMALL_HYBRID for name in FIELDS if name.startswith("hybrid")},
}


def small_field(name: str, dtype: torch.dtype = torch.float32, **extra) -> DeformationField:
    torch.manual_seed(0)
    return make_field(name, **{**SMALL[name], **extra}).to(dtype)


def random_gaussians(n: int, dtype: torch.dtype = torch.float32, seed: int = 1):
    g = torch.Generator().manual_seed(seed)
    means = torch.rand(n, 3, generator=g, dtype=dtype) * 2 - 1
    quats = torch.nn.functional.normalize(torch.randn(n, 4, generator=g, dtype=dtype), dim=-1)
    scales = torch.randn(n, 3, generator=g, dtype=dtype) - 3
    t = torch.rand(n, 1, generator=g, dtype=dtype)
    return means, quats, scales, t


def perturb_(module: nn.Module, std: float = 0.3, seed: int = 2) -> None:
    """Add noise to every parameter (so zero-initialised heads stop hiding mistakes)."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in module.parameters():
            p.add_(std * torch.randn(p.shape, generator=g, dtype=p.dtype))


def manual_mlp(seq: nn.Sequential, x: torch.Tensor) -> torch.Tensor:
    """Evaluate ``Linear/ReLU`` layers from their weights, written out."""
    for layer in seq:
        if isinstance(layer, nn.Linear):
            x = x @ layer.weight.T + layer.bias
        elif isinstance(layer, nn.ReLU):
            x = torch.clamp(x, min=0.0)
        else:
            raise TypeError(type(layer))
    return x


def manual_pe(x: torch.Tensor, num_freqs: int, scale: float = math.pi) -> torch.Tensor:
    sines = [torch.sin(scale * 2.0**k * x) for k in range(num_freqs)]
    cosines = [torch.cos(scale * 2.0**k * x) for k in range(num_freqs)]
    return torch.cat([x, *sines, *cosines], dim=-1)


def motion(means: torch.Tensor, t: torch.Tensor, angle: float = 0.6, amplitude: float = 0.15) -> torch.Tensor:
    """A rotation about z by ``angle * t`` plus a travelling wave along y: ``A sin(2 pi t + 3 x)``."""
    theta = angle * t[:, 0]
    c, s = torch.cos(theta), torch.sin(theta)
    x, y, z = means.unbind(-1)
    wave = amplitude * torch.sin(2 * math.pi * t[:, 0] + 3 * x)
    return torch.stack([c * x - s * y, s * x + c * y + wave, z], dim=-1)
