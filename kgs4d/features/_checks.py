"""Validation of the inputs of ``DeformationField.deform`` at the public boundary (shapes, dtypes, devices)."""

from __future__ import annotations

import torch
from kornia.core.check import KORNIA_CHECK_SHAPE
from kornia.core.exceptions import DeviceError, ShapeError, TypeCheckError
from torch import nn

__all__ = ["check_deform_inputs", "positive_problems", "raise_config_problems"]


def check_deform_inputs(
    module: nn.Module, means: torch.Tensor, quats: torch.Tensor, scales: torch.Tensor, t: torch.Tensor
) -> None:
    """Check N canonical Gaussians and their times against each other and against the field's parameters.

    Raises:
        ShapeError: a tensor is not [N, 3] / [N, 4] / [N, 3] / [N, 1], or the N differ.
        TypeCheckError: a tensor is not floating point, the dtypes differ, or differ from the field's parameters.
        DeviceError: the tensors, or the field's parameters, are on different devices.
    """
    name = type(module).__name__
    named = {"means": means, "quats": quats, "scales": scales, "t": t}
    for key, pattern in (("means", "3"), ("quats", "4"), ("scales", "3"), ("t", "1")):
        KORNIA_CHECK_SHAPE(named[key], ["N", pattern], msg=f"{name}.deform: {key} must be [N, {pattern}]")
    sizes = {key: int(x.shape[0]) for key, x in named.items()}
    if len(set(sizes.values())) != 1:
        raise ShapeError(f"{name}.deform: means, quats, scales and t must have the same N, got {sizes}")
    dtypes = {key: x.dtype for key, x in named.items()}
    if len(set(dtypes.values())) != 1 or not means.is_floating_point():
        raise TypeCheckError(f"{name}.deform: means, quats, scales and t must share one floating dtype, got {dtypes}")
    devices = {key: x.device for key, x in named.items()}
    if len(set(devices.values())) != 1:
        raise DeviceError(f"{name}.deform: means, quats, scales and t must be on one device, got {devices}")
    param = next(module.parameters(), None)
    if param is None:
        return
    if param.dtype != means.dtype:
        raise TypeCheckError(
            f"{name}.deform: inputs are {means.dtype} but the field's parameters are {param.dtype}; "
            f"convert the field with .to({means.dtype})",
            actual_type=means.dtype,
            expected_type=param.dtype,
        )
    if param.device != means.device:
        raise DeviceError(
            f"{name}.deform: inputs are on {means.device} but the field's parameters are on {param.device}; "
            "move the field with .to(device)",
            actual_devices=[means.device],
            expected_device=param.device,
        )


def raise_config_problems(config: object, problems: list[str]) -> None:
    """ValueError naming the config class and every problem found in it, if there is any.

    Field configs check themselves when they are made, so that a bad option fails where it is given (a
    ``--field`` override, a config file), before any data is read or any grid allocated.
    """
    if problems:
        raise ValueError(f"{type(config).__name__}: " + "; ".join(problems))


def positive_problems(config: object, names: tuple[str, ...], minimum: int = 1) -> list[str]:
    """``"<name> must be >= minimum"`` for each integer option (or each entry of a tuple option) below ``minimum``."""
    problems = []
    for name in names:
        value = getattr(config, name)
        values = value if isinstance(value, tuple) else (value,)
        if any(v < minimum for v in values):
            problems.append(f"{name} must be >= {minimum}{' each' if isinstance(value, tuple) else ''}, got {value}")
    return problems
