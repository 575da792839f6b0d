"""The Deformable 3D Gaussians (D3DGS) field: an 8 x 256 MLP with a skip on positional encodings of x and t."""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import nn

from kgs4d.features._checks import check_deform_inputs, positive_problems, raise_config_problems
from kgs4d.features.base import DeformationField, DeformedGaussians
from kgs4d.features.encoding import PositionalEncoding
from kgs4d.features.mlp import make_mlp

__all__ = ["D3DGSConfig", "D3DGSField"]


@dataclass(frozen=True)
class D3DGSConfig:
    """D3DGS's ``DeformNetwork`` (defaults: its D-NeRF ``is_blender`` setting).

    Attributes:
        depth: linear layers of the trunk (8).
        width: their width (256).
        skip: the trunk layer after whose ReLU the input encodings are concatenated again (``D // 2`` = 4).
        pos_freqs: octaves of the encoding of x (10).
        time_freqs: octaves of the encoding of t (6 for D-NeRF, 10 otherwise).
        pe_scale: base angular frequency of the encodings (1, as in the released code; NeRF uses pi).
        time_net_width: hidden width of the time MLP applied to PE(t) (256); 0 feeds PE(t) straight in.
        time_out: output width of the time MLP (30).

    Raises:
        ValueError: an option out of its range, when the config is made (the message names each one).
    """

    depth: int = 8
    width: int = 256
    skip: int = 4
    pos_freqs: int = 10
    time_freqs: int = 6
    pe_scale: float = 1.0
    time_net_width: int = 256
    time_out: int = 30

    def __post_init__(self) -> None:
        problems = positive_problems(self, ("depth", "width", "time_out"))
        problems += positive_problems(self, ("pos_freqs", "time_freqs", "time_net_width"), minimum=0)
        if not 0 <= self.skip < max(self.depth, 1):
            problems.append(f"skip must lie in [0, depth={self.depth}), got {self.skip}")
        if not 0.0 < self.pe_scale < math.inf:
            problems.append(f"pe_scale must be finite and > 0, got {self.pe_scale}")
        raise_config_problems(self, problems)


class D3DGSField(DeformationField):
    """D3DGS: ``h = MLP([PE(x); time_net(PE(t))])``, heads for dx (3), dq (4, added to q) and ds (3, added to log s).

    Positions enter unnormalised and detached, as in D3DGS (``deform.step(gaussians.get_xyz.detach(), t)``): the
    means get their gradient through ``x + dx`` only. The heads are zero-initialised, so the field starts as the
    identity.

    Args:
        config: the architecture.
    """

    def __init__(self, config: D3DGSConfig = D3DGSConfig()) -> None:
        super().__init__()
        self.config = config
        self.encode_x = PositionalEncoding(3, config.pos_freqs, scale=config.pe_scale)
        self.encode_t = PositionalEncoding(1, config.time_freqs, scale=config.pe_scale)
        if config.time_net_width > 0:
            self.time_net: nn.Module = make_mlp(self.encode_t.out_dim, [config.time_net_width], config.time_out)
            t_dim = config.time_out
        else:
            self.time_net, t_dim = nn.Identity(), self.encode_t.out_dim
        in_dim = self.encode_x.out_dim + t_dim
        widths = [in_dim] + [config.width + (in_dim if i - 1 == config.skip else 0) for i in range(1, config.depth)]
        self.trunk = nn.ModuleList(nn.Linear(w, config.width) for w in widths)
        self.head_translation = nn.Linear(config.width, 3)
        self.head_rotation = nn.Linear(config.width, 4)
        self.head_scale = nn.Linear(config.width, 3)
        for head in (self.head_translation, self.head_rotation, self.head_scale):
            nn.init.zeros_(head.weight)
            nn.init.zeros_(head.bias)

    def deform(
        self, means: torch.Tensor, quats: torch.Tensor, scales: torch.Tensor, t: torch.Tensor
    ) -> DeformedGaussians:
        check_deform_inputs(self, means, quats, scales, t)
        x = torch.cat([self.encode_x(means.detach()), self.time_net(self.encode_t(t))], dim=-1)  # D3DGS detaches x
        h = x
        for i, layer in enumerate(self.trunk):
            h = torch.relu(layer(h))
            if i == self.config.skip and i < len(self.trunk) - 1:
                h = torch.cat([x, h], dim=-1)
        return DeformedGaussians(
            means=means + self.head_translation(h),
            quats=quats + self.head_rotation(h),
            scales=scales + self.head_scale(h),
        )
