"""Sinusoidal positional encoding, NeRF style: ``[x, sin(2^k s x), cos(2^k s x)]`` for ``k < L``."""

from __future__ import annotations

import math

import torch
from torch import nn

__all__ = ["PositionalEncoding", "encoding_dim", "positional_encoding"]


def encoding_dim(in_dim: int, num_freqs: int, include_input: bool = True) -> int:
    """Return the width of :func:`positional_encoding` for ``in_dim`` inputs."""
    return in_dim * (2 * num_freqs + int(include_input))


def positional_encoding(
    x: torch.Tensor, num_freqs: int, include_input: bool = True, scale: float = math.pi
) -> torch.Tensor:
    """Encode coordinates with sines and cosines of octave frequencies.

    Output layout: ``[x, sin(f_0 x), ..., sin(f_{L-1} x), cos(f_0 x), ..., cos(f_{L-1} x)]`` with
    ``f_k = scale * 2^k``; each block has the width of ``x``. NeRF uses ``scale = pi``; the released D3DGS code uses
    ``scale = 1``.

    Args:
        x: coordinates, [..., C].
        num_freqs: the number of octaves L (0 gives ``x`` alone, or an empty tensor without ``include_input``).
        include_input: whether ``x`` itself leads the encoding.
        scale: the base angular frequency.

    Returns:
        The encoding, [..., C * (2 L + include_input)].
    """
    freqs = scale * (2.0 ** torch.arange(num_freqs, dtype=x.dtype, device=x.device))
    angles = (x[..., None, :] * freqs[:, None]).flatten(-2)  # [..., L * C]
    parts = [x] if include_input else []
    parts += [torch.sin(angles), torch.cos(angles)]
    return torch.cat(parts, dim=-1)


class PositionalEncoding(nn.Module):
    """Module form of :func:`positional_encoding`, with its output width ``out_dim``.

    Args:
        in_dim: the width C of the coordinates.
        num_freqs: the number of octaves L.
        include_input: whether ``x`` itself leads the encoding.
        scale: the base angular frequency.
    """

    def __init__(self, in_dim: int, num_freqs: int, include_input: bool = True, scale: float = math.pi) -> None:
        super().__init__()
        self.in_dim, self.num_freqs, self.include_input, self.scale = in_dim, num_freqs, include_input, scale
        self.out_dim = encoding_dim(in_dim, num_freqs, include_input)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Encode ``x`` [..., C] to [..., out_dim]."""
        return positional_encoding(x, self.num_freqs, self.include_input, self.scale)
