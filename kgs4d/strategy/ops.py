"""The one place where Gaussians are added or removed: parameters, Adam state and per-Gaussian state together.

Every edit is an index map ``src`` [N_new]: new Gaussian ``i`` comes from old Gaussian ``src[i]``, and ``fresh``
[N_new] marks the new rows whose optimiser moments start at zero (the copies made by :func:`duplicate` and both
halves made by :func:`split`, as in gsplat's ``ops.py``). The same rule moves:

- each parameter of ``params`` and the rows of its optimiser's ``exp_avg`` / ``exp_avg_sq``;
- each tensor of the strategy ``state`` with N rows (``grad2d``, ``count``, ...), gathered, with fresh rows zeroed;
- the per-Gaussian state of any module in ``modules`` that has a ``remap(indices)`` method (e.g. a deformation
  field with a per-Gaussian embedding); parameters that module replaces have their Adam rows remapped too.

Parameters whose values change besides being gathered (split means and scales) are rewritten by ``overrides``.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping, MutableMapping
from typing import Any

import torch
from kornia.core.check import KORNIA_CHECK
from kornia.geometry.conversions import quaternion_to_rotation_matrix
from torch import nn

__all__ = ["Params", "duplicate", "remap_gaussians", "remove", "reset_opa", "split"]

Params = MutableMapping[str, nn.Parameter] | nn.ParameterDict
Optimizers = Mapping[str, torch.optim.Optimizer]


def _remap_rows(v: torch.Tensor, src: torch.Tensor, fresh: torch.Tensor | None) -> torch.Tensor:
    out = v[src]
    if fresh is not None:
        out[fresh] = 0
    return out


def _swap_in_optimizer(
    optimizer: torch.optim.Optimizer, old: torch.Tensor, new: nn.Parameter, src: torch.Tensor, fresh: torch.Tensor
) -> None:
    """Put ``new`` in place of ``old`` in the optimiser and remap its per-row moments."""
    for group in optimizer.param_groups:
        group["params"] = [new if p is old else p for p in group["params"]]
    state = optimizer.state.pop(old, None)
    if state is None:
        return
    for key, value in state.items():
        if key != "step" and isinstance(value, torch.Tensor) and value.dim() > 0:
            state[key] = _remap_rows(value, src, fresh)
    optimizer.state[new] = state


@torch.no_grad()
def remap_gaussians(
    params: Params,
    optimizers: Optimizers,
    state: MutableMapping[str, Any],
    src: torch.Tensor,
    fresh: torch.Tensor,
    overrides: Mapping[str, torch.Tensor] | None = None,
    modules: Iterable[nn.Module] = (),
    module_optimizers: Iterable[torch.optim.Optimizer] = (),
) -> None:
    """Apply one index map to parameters, optimiser moments, strategy state and per-Gaussian module state.

    Args:
        params: raw Gaussian parameters (``splats``), each with N rows; edited in place (entries replaced).
        optimizers: one optimiser per parameter name (a name may be absent); moments remapped in place.
        state: strategy state; tensors with N rows are remapped, fresh rows zeroed.
        src: source row of every new Gaussian, [N_new], int64.
        fresh: new rows whose moments and state start at zero, [N_new], bool.
        overrides: replacement values for some parameters after gathering, each [N_new, ...].
        modules: modules with per-Gaussian state; ``remap(src)`` is called on those that define it.
        module_optimizers: optimisers of those modules, whose moments follow replaced per-Gaussian parameters.
    """
    n_old = next(iter(params.values())).shape[0]
    overrides = overrides or {}
    _remap_modules(modules, list(module_optimizers), src, fresh, n_old)  # first: a failing remap changes nothing else
    for name in list(params.keys()):
        old = params[name]
        value = overrides[name] if name in overrides else old.data[src]
        new = nn.Parameter(value.contiguous(), requires_grad=old.requires_grad)
        params[name] = new
        if name in optimizers:
            _swap_in_optimizer(optimizers[name], old, new, src, fresh)
    for key, value in list(state.items()):
        if isinstance(value, torch.Tensor) and value.dim() > 0 and value.shape[0] == n_old:
            state[key] = _remap_rows(value, src, fresh)


def _remap_modules(
    modules: Iterable[nn.Module],
    module_optimizers: list[torch.optim.Optimizer],
    src: torch.Tensor,
    fresh: torch.Tensor,
    n_old: int,
) -> None:
    """``remap(src)`` on each module that has it; its replaced [N, ...] parameters follow in the optimisers."""
    for module in modules:
        remap: Callable[[torch.Tensor], Any] | None = getattr(module, "remap", None)
        if remap is None:
            continue
        before = dict(module.named_parameters())
        remap(src)
        for pname, new_p in module.named_parameters():
            old_p = before.get(pname)
            if old_p is None or old_p is new_p:
                continue
            KORNIA_CHECK(
                old_p.shape[:1] == (n_old,) and new_p.shape[:1] == src.shape,
                f"{type(module).__name__}.remap replaced {pname!r} ({tuple(old_p.shape)} -> {tuple(new_p.shape)}); "
                f"only parameters with one row per Gaussian ([{n_old}, ...] -> [{src.shape[0]}, ...]) can follow",
            )
            for opt in module_optimizers:
                _swap_in_optimizer(opt, old_p, new_p, src, fresh)


def duplicate(
    params: Params, optimizers: Optimizers, state: MutableMapping[str, Any], mask: torch.Tensor, **kwargs: Any
) -> None:
    """Clone the Gaussians in ``mask``: copies are appended after the N originals, with zero moments.

    Args:
        params: raw Gaussian parameters.
        optimizers: their optimisers.
        state: strategy state.
        mask: Gaussians to clone, [N], bool.
        **kwargs: ``modules`` / ``module_optimizers`` of :func:`remap_gaussians`.
    """
    n = mask.shape[0]
    sel = torch.where(mask)[0]
    src = torch.cat([torch.arange(n, device=mask.device), sel])
    fresh = torch.cat([torch.zeros(n, dtype=torch.bool, device=mask.device), torch.ones_like(sel, dtype=torch.bool)])
    remap_gaussians(params, optimizers, state, src, fresh, **kwargs)


def split(
    params: Params,
    optimizers: Optimizers,
    state: MutableMapping[str, Any],
    mask: torch.Tensor,
    generator: torch.Generator | None = None,
    **kwargs: Any,
) -> None:
    """Split each Gaussian in ``mask`` into two smaller ones, appended after the ones kept.

    The two children sit at ``mean ± R S z`` with ``z ~ N(0, I)`` (an antithetic pair: unlike gsplat's two
    independent samples, their centroid is exactly the parent's mean) and have scales divided by 1.6.

    Args:
        params: raw Gaussian parameters.
        optimizers: their optimisers.
        state: strategy state.
        mask: Gaussians to split, [N], bool.
        generator: random generator of the offsets.
        **kwargs: ``modules`` / ``module_optimizers`` of :func:`remap_gaussians`.
    """
    sel = torch.where(mask)[0]
    rest = torch.where(~mask)[0]
    means = params["means"].data
    scales = torch.exp(params["scales"].data[sel])
    rot = quaternion_to_rotation_matrix(torch.nn.functional.normalize(params["quats"].data[sel], dim=-1))
    z = torch.randn(scales.shape, generator=generator, device="cpu", dtype=scales.dtype).to(scales.device)
    offsets = torch.einsum("nij,nj->ni", rot, scales * z)
    src = torch.cat([rest, sel, sel])
    fresh = torch.cat([torch.zeros_like(rest, dtype=torch.bool), torch.ones(2 * len(sel), dtype=torch.bool)])
    fresh = fresh.to(mask.device)
    overrides = {
        "means": torch.cat([means[rest], means[sel] + offsets, means[sel] - offsets]),
        "scales": torch.cat([params["scales"].data[rest], (torch.log(scales / 1.6)).repeat(2, 1)]),
    }
    remap_gaussians(params, optimizers, state, src, fresh, overrides=overrides, **kwargs)


def remove(
    params: Params, optimizers: Optimizers, state: MutableMapping[str, Any], mask: torch.Tensor, **kwargs: Any
) -> None:
    """Remove the Gaussians in ``mask``; the others keep their order, moments and state.

    Args:
        params: raw Gaussian parameters.
        optimizers: their optimisers.
        state: strategy state.
        mask: Gaussians to remove, [N], bool.
        **kwargs: ``modules`` / ``module_optimizers`` of :func:`remap_gaussians`.
    """
    keep = torch.where(~mask)[0]
    remap_gaussians(params, optimizers, state, keep, torch.zeros_like(keep, dtype=torch.bool), **kwargs)


@torch.no_grad()
def reset_opa(params: Params, optimizers: Optimizers, value: float) -> None:
    """Clamp every opacity to at most ``value`` (stored as logits) and zero the opacities' moments.

    Args:
        params: raw Gaussian parameters.
        optimizers: their optimisers.
        value: the largest opacity after the reset, in (0, 1).
    """
    KORNIA_CHECK(0 < value < 1, f"reset_opa: the largest opacity must be in (0, 1), got {value}")
    old = params["opacities"]
    logit = torch.logit(torch.tensor(value, dtype=old.dtype, device=old.device))
    n = old.shape[0]
    src = torch.arange(n, device=old.device)
    new = nn.Parameter(old.data.clamp_max(logit), requires_grad=old.requires_grad)
    params["opacities"] = new
    if "opacities" in optimizers:
        _swap_in_optimizer(optimizers["opacities"], old, new, src, torch.ones(n, dtype=torch.bool, device=old.device))
