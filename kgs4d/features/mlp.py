"""A small MLP builder (linear layers with ReLU between them, optionally a zero-initialised last layer) and inits."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

__all__ = ["LINEAR_INITS", "init_linear_layers", "make_mlp", "zero_init_last"]

LINEAR_INITS = ("kaiming", "torch", "xavier")
"""Accepted names of :func:`init_linear_layers`."""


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


def zero_init_last(mlp: nn.Module) -> None:
    """Zero the weight and bias of the last linear layer inside ``mlp`` (in module order) in place."""
    last = [m for m in mlp.modules() if isinstance(m, nn.Linear)][-1]
    with torch.no_grad():
        last.weight.zero_()
        last.bias.zero_()


def init_linear_layers(module: nn.Module, init: str) -> None:
    """Re-initialise every ``nn.Linear`` inside ``module`` in place.

    ``"torch"`` keeps PyTorch's default (uniform with variance ``1 / (3 fan_in)``): a ReLU layer then shrinks the
    signal's standard deviation by about 0.4, so a stack of eight leaves the output nearly blind to its input.
    ``"kaiming"`` draws He-uniform weights for ReLU (variance ``2 / fan_in``) and zero biases, which keeps the
    signal's scale through the stack. ``"xavier"`` draws Xavier-uniform weights (gain 1, variance
    ``2 / (fan_in + fan_out)``) and keeps PyTorch's default biases, as 4D-GS's ``initialize_weights`` does. Zero
    the heads' last layers afterwards (:func:`zero_init_last`).

    Args:
        module: the module whose linear layers are set.
        init: one of :data:`LINEAR_INITS`.

    Raises:
        ValueError: an unknown ``init``.
    """
    if init not in LINEAR_INITS:
        raise ValueError(f"init must be one of {LINEAR_INITS}, got {init!r}")
    if init == "torch":
        return
    for layer in module.modules():
        if isinstance(layer, nn.Linear) and init == "xavier":
            nn.init.xavier_uniform_(layer.weight, gain=1.0)
        elif isinstance(layer, nn.Linear):
            nn.init.kaiming_uniform_(layer.weight, nonlinearity="relu")
            nn.init.zeros_(layer.bias)
