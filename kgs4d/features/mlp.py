"""A small MLP builder: linear layers with ReLU between them, optionally a zero-initialised last layer."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

__all__ = ["make_mlp", "zero_init_last"]


def make_mlp(
    in_dim: int,
    hidden: Sequence[int],
    out_dim: int,
    *,
    zero_last: bool = False,
    out_activation: bool = False,
) -> nn.Sequential:
    """Build ``Linear -> ReLU -> ... -> Linear`` with ``len(hidden) + 1`` linear layers.

    Args:
        in_dim: input width.
        hidden: widths of the hidden layers (empty for a single linear layer).
        out_dim: output width.
        zero_last: zero the weight and bias of the last layer, so the MLP outputs zeros at initialisation.
        out_activation: append a ReLU after the last layer.

    Returns:
        The MLP mapping [..., in_dim] to [..., out_dim]; layers use PyTorch's default initialisation.
    """
    widths = [in_dim, *hidden, out_dim]
    layers: list[nn.Module] = []
    for i in range(len(widths) - 1):
        layers.append(nn.Linear(widths[i], widths[i + 1]))
        if i < len(widths) - 2 or out_activation:
            layers.append(nn.ReLU())
    mlp = nn.Sequential(*layers)
    if zero_last:
        zero_init_last(mlp)
    return mlp


def zero_init_last(mlp: nn.Sequential) -> None:
    """Zero the weight and bias of the last linear layer of ``mlp`` in place."""
    last = [m for m in mlp if isinstance(m, nn.Linear)][-1]
    with torch.no_grad():
        last.weight.zero_()
        last.bias.zero_()
