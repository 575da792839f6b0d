"""Quaternion composition for rotation updates, on Kornia's ``Quaternion`` (wxyz, Hamilton product)."""

from __future__ import annotations

import torch
from kornia.geometry.quaternion import Quaternion

__all__ = ["compose_rotation", "quaternion_multiply"]


def quaternion_multiply(q1: torch.Tensor, q2: torch.Tensor) -> torch.Tensor:
    """Hamilton product ``q1 * q2`` of wxyz quaternions through :class:`kornia.geometry.quaternion.Quaternion`.

    As rotation matrices, ``R(q1 * q2) = R(q1) @ R(q2)``: ``q2`` is applied first, then ``q1``.

    Args:
        q1: left factors, [..., 4].
        q2: right factors, [..., 4] (same shape as ``q1``).

    Returns:
        The products, [..., 4]; unit when both factors are unit.
    """
    return (Quaternion(q1) * Quaternion(q2)).data


def compose_rotation(quats: torch.Tensor, delta: torch.Tensor, scale: float) -> torch.Tensor:
    """Apply a predicted rotation update on the world side: ``normalize((1, 0, 0, 0) + scale * delta) * quats``.

    The update is left-multiplied, so it rotates in world axes after the canonical rotation. Its normalisation
    keeps the norm of ``quats``: unit canonical quaternions stay unit, and ``delta = 0`` is exactly the identity.

    Args:
        quats: canonical wxyz quaternions (any norm), [N, 4].
        delta: raw head outputs, [N, 4].
        scale: the factor on the head output (0.05 in the paper).

    Returns:
        The rotated quaternions, [N, 4].
    """
    delta = delta.to(quats.dtype)  # a bfloat16 head output under autocast
    identity = torch.zeros_like(delta)
    identity[..., 0] = 1.0
    dq = torch.nn.functional.normalize(identity + scale * delta, dim=-1)
    return quaternion_multiply(dq, quats)
