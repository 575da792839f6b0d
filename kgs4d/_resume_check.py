"""The check of ``kgs4d train --resume``: options that would change the checkpoint's config are refused by name."""

from __future__ import annotations

import argparse
import json
from collections.abc import Mapping
from typing import Any

from kgs4d.cli import STRATEGY_OPTIONS

__all__ = ["check_resume_options"]


def _plain(value: Any) -> Any:
    """A value as JSON would give it back (tuples as lists), for comparing configs."""
    return json.loads(json.dumps(value, default=str))


class _Unset:
    """A key that one of two compared mappings lacks."""

    def __repr__(self) -> str:
        return "no value"


_UNSET = _Unset()


def _differences(given: Any, recorded: Any, path: str = "") -> list[tuple[str, Any, Any]]:
    """``(dotted key, given value, recorded value)`` of every entry in which two nested mappings differ."""
    if isinstance(given, Mapping) and isinstance(recorded, Mapping):
        out = []
        for k in sorted(set(given) | set(recorded), key=str):
            out += _differences(given.get(k, _UNSET), recorded.get(k, _UNSET), f"{path}.{k}" if path else k)
        return out
    if given is _UNSET or recorded is _UNSET:
        return [] if given is recorded else [(path, given, recorded)]
    return [] if _plain(given) == _plain(recorded) else [(path, given, recorded)]


def _flag_of(args: argparse.Namespace, path: str) -> str:
    """The option that set a config entry (``--preset`` for entries that no option given sets)."""
    top, _, rest = path.partition(".")
    key = rest.split(".")[0]
    if top == "strategy" and key in STRATEGY_OPTIONS and getattr(args, key) is not None:
        return "--" + key.replace("_", "-")
    given = {"strategy": args.strategy, "field_overrides": args.field}
    if top in given:
        if key in (given[top] or {}):
            return "--strategy" if top == "strategy" else "--field"
    elif getattr(args, top, None) is not None:
        return "--" + top.replace("_", "-")
    return f"--preset {args.preset}"


def check_resume_options(args: argparse.Namespace, claimed: Any, saved: Any) -> None:
    """Refuse options given with ``kgs4d train --resume`` that would change the checkpoint's config.

    Only :data:`~kgs4d.train.state.RESUME_CHANGES` may change. The coarse stage is compared only when
    ``--coarse-iterations`` is given (a fresh run sizes it from ``--iterations``, which may change).

    Args:
        args: the parsed options of ``kgs4d train``.
        claimed: the :class:`~kgs4d.train.TrainConfig` the options give over the preset or the checkpoint's.
        saved: the checkpoint's config.

    Raises:
        ValueError: naming each option that differs, with its value and the checkpoint's.
    """
    from kgs4d.train import config_to_dict
    from kgs4d.train.state import RESUME_CHANGES
    from kgs4d.train.trainer import with_embedding_count

    if "num_gaussians" in saved.field_overrides:  # added by the trainer for per-Gaussian embeddings
        claimed = with_embedding_count(claimed, saved.field_overrides["num_gaussians"])
    skip = {*RESUME_CHANGES, *(("coarse_iterations",) if args.coarse_iterations is None else ())}
    differ = [d for d in _differences(config_to_dict(claimed), config_to_dict(saved)) if d[0].split(".")[0] not in skip]
    if differ:
        said = "; ".join(f"{_flag_of(args, k)} sets {k}={a!r}, the checkpoint has {b!r}" for k, a, b in differ)
        may = ", ".join("--" + k.replace("_", "-") for k in RESUME_CHANGES)
        raise ValueError(f"--resume continues the checkpoint's config, but {said} (only {may} may change; "
                         "start a new run in another --out to change the others)")  # fmt: skip
