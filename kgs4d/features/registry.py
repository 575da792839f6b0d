"""Deformation fields by method name, so that training, benchmarks and charts address them uniformly."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from typing import Any

import torch
from kornia.core.exceptions import ValueCheckError

from kgs4d._options import fits_default
from kgs4d.features.base import DeformationField
from kgs4d.features.d3dgs import D3DGSConfig, D3DGSField
from kgs4d.features.hexplane_field import HexPlaneField, HexPlaneFieldConfig
from kgs4d.features.hybrid import HybridConfig, HybridField
from kgs4d.features.static import StaticConfig, StaticField

__all__ = ["FIELDS", "build_field", "field_config", "make_field"]

_Bounds = tuple[torch.Tensor, torch.Tensor] | None
_Entry = tuple[type, dict[str, Any], Callable[[Any, _Bounds], DeformationField]]

# name -> (config class, fixed settings of the name, builder from (config, bounds))
_REGISTRY: dict[str, _Entry] = {
    "static": (StaticConfig, {}, lambda c, b: StaticField(c)),
    "mlp": (D3DGSConfig, {}, lambda c, b: D3DGSField(c)),
    "hexplane": (HexPlaneFieldConfig, {}, lambda c, b: HexPlaneField(c, b)),
    "hybrid": (HybridConfig, {}, lambda c, b: HybridField(c, b)),
    "hybrid-no-spatial": (HybridConfig, {"use_spatial": False}, lambda c, b: HybridField(c, b)),
    "hybrid-no-adapter": (HybridConfig, {"use_adapter": False}, lambda c, b: HybridField(c, b)),
    "hybrid-no-multiscale": (HybridConfig, {"use_multiscale": False}, lambda c, b: HybridField(c, b)),
}

FIELDS: tuple[str, ...] = tuple(_REGISTRY)
"""The registered method names: ``static`` (3D-GS), ``mlp`` (D3DGS), ``hexplane`` (4D-GS), ``hybrid`` (the paper)
and its three ablations of table 3."""


def field_config(name: str, **overrides: Any) -> Any:
    """The configuration that :func:`make_field` builds ``name`` with.

    Args:
        name: a name in :data:`FIELDS`.
        **overrides: fields of the name's config class to change (e.g. ``feature_dim=16`` for ``hybrid``); a nested
            config also takes a mapping of its own options (``hexplane={"feature_dim": 16}``).

    Returns:
        A frozen config dataclass.

    Raises:
        ValueCheckError: unknown name (a ValueError; the message lists the known ones).
        TypeError: an override that the config class does not have (the message lists those it has), one of the
            wrong type, or one that contradicts the name (``use_spatial=True`` for ``hybrid-no-spatial``).
        ValueError: an override out of its range (``pos_freqs=-1``; the config class checks itself).
    """
    config_cls, fixed, _ = _registered(name)
    _check_options(repr(name), config_cls, overrides)
    clash = sorted(k for k in set(overrides) & set(fixed) if overrides[k] != fixed[k])
    if clash:
        raise TypeError(f"kgs4d.features.registry: {name!r} fixes {clash} to {[fixed[k] for k in clash]}")
    default = config_cls()
    values = {k: _checked_value(name, k, v, getattr(default, k)) for k, v in overrides.items()}
    return config_cls(**{**values, **fixed})


def _registered(name: str) -> _Entry:
    if name not in _REGISTRY:
        raise ValueCheckError(f"kgs4d.features.registry: unknown field {name!r}; known fields: {', '.join(FIELDS)}")
    return _REGISTRY[name]


def _check_options(what: str, config_cls: type, options: Mapping[str, Any]) -> None:
    """TypeError if ``options`` names a field that ``config_cls`` does not have (the message lists those it has)."""
    known = [f.name for f in dataclasses.fields(config_cls)]
    unknown = sorted(set(options) - set(known))
    if unknown:
        raise TypeError(
            f"kgs4d.features.registry: {what} ({config_cls.__name__}) has no option {unknown}; "
            f"its options: {', '.join(known) or 'none'}"
        )


def _checked_value(name: str, key: str, value: Any, default: Any) -> Any:
    """``value`` in the type of the option's default (a list becomes a tuple, an int a float); TypeError if not.

    A nested config (e.g. ``hexplane``) takes an instance of its class or a mapping of its options, each checked
    against the default's and replacing it there.
    """
    if dataclasses.is_dataclass(default) and not isinstance(default, type) and not isinstance(value, type(default)):
        if not isinstance(value, Mapping):
            raise TypeError(
                f"kgs4d.features.registry: {name!r} option {key!r} must be a {type(default).__name__} "
                f"or a mapping of its options, got {value!r}"
            )
        _check_options(f"{name!r} option {key!r}", type(default), value)
        return dataclasses.replace(
            default, **{k: _checked_value(name, f"{key}.{k}", v, getattr(default, k)) for k, v in value.items()}
        )
    if not fits_default(value, default):
        raise TypeError(
            f"kgs4d.features.registry: {name!r} option {key!r} must be of type {type(default).__name__}, got {value!r}"
        )
    if isinstance(default, tuple):
        return tuple(value)
    return float(value) if isinstance(default, float) else value


def make_field(name: str, bounds: _Bounds = None, **overrides: Any) -> DeformationField:
    """Build the deformation field registered as ``name``.

    Args:
        name: a name in :data:`FIELDS`.
        bounds: scene box ``(lower [3], upper [3])`` for fields that normalise positions (``hexplane``, ``hybrid*``);
            None keeps their default [-1.6, 1.6]^3. Fields that do not normalise ignore it.
        **overrides: options of the name's config class (see :func:`field_config`).

    Returns:
        The field, in float32 on the CPU (move it with ``.to``).

    Raises:
        ValueCheckError: unknown name (a ValueError).
        TypeError: unknown, wrongly typed or contradicting override.
        ValueError: an override out of its range.
    """
    return build_field(name, field_config(name, **overrides), bounds)


def build_field(name: str, config: Any, bounds: _Bounds = None) -> DeformationField:
    """Build the field registered as ``name`` from a config that :func:`field_config` made for it.

    Args:
        name: a name in :data:`FIELDS`.
        config: the config dataclass of ``name``, with the settings the name fixes.
        bounds: as in :func:`make_field`.

    Returns:
        The field, in float32 on the CPU.

    Raises:
        ValueCheckError: an unknown name, a config of another class, or one that contradicts the name.
    """
    config_cls, fixed, builder = _registered(name)
    if type(config) is not config_cls or any(getattr(config, k) != v for k, v in fixed.items()):
        raise ValueCheckError(f"kgs4d.features.registry: {name!r} is built from a {config_cls.__name__} with {fixed}")
    return builder(config, bounds)
