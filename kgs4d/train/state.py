"""What a checkpoint holds, and putting it back: parameters, optimisers, strategy state and every RNG."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch
from torch import nn

from kgs4d import __version__
from kgs4d.train.checkpoint import CHECKPOINT_FORMAT, CheckpointError, load_checked
from kgs4d.train.config import TrainConfig, config_from_dict, config_to_dict
from kgs4d.train.model import SPLAT_KEYS

if TYPE_CHECKING:
    from kgs4d.data import Scene
    from kgs4d.train.trainer import Trainer

__all__ = [
    "RESUME_CHANGES",
    "check_data",
    "checkpoint_payload",
    "data_fingerprint",
    "load_checkpoint_payload",
    "restore_state",
]

RESUME_CHANGES = ("iterations", "device", "log_every", "checkpoint_every")
"""Config fields a resumed run may change: its length, its device, how often it logs and checkpoints."""


def data_fingerprint(scene: Scene, options: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """What a run trained on: how the data was loaded, its numbers of frames per split and its image sizes.

    Args:
        scene: the scene.
        options: ``format`` and ``downscale`` the scene was loaded with (missing ones are recorded as ``None``).

    Returns:
        ``{"format", "downscale", "n_train", "n_val", "n_test", "sizes"}``, ``sizes`` the distinct ``[width,
        height]`` of all frames.
    """
    options = options or {}
    splits = {"train": scene.train, "val": scene.val, "test": scene.test}
    sizes = sorted({(f.width, f.height) for frames in splits.values() for f in frames})
    return {
        "format": options.get("format"),
        "downscale": options.get("downscale"),
        **{f"n_{name}": len(frames) for name, frames in splits.items()},
        "sizes": [list(s) for s in sizes],
    }


def check_data(recorded: Mapping[str, Any] | None, current: Mapping[str, Any], path: Path) -> None:
    """Refuse data whose fingerprint (:func:`data_fingerprint`) differs from a checkpoint's.

    Entries that either side does not know (``None``) are not compared; a checkpoint written before fingerprints
    were recorded (``recorded`` is ``None``) passes.

    Raises:
        CheckpointError: naming the file and each entry that differs.
    """
    if recorded is None:
        return
    differ = [
        f"{key} {recorded[key]!r} in the checkpoint, {current.get(key)!r} now"
        for key in recorded
        if recorded[key] is not None and current.get(key) is not None and recorded[key] != current[key]
    ]
    if differ:
        raise CheckpointError(f"{path}: the checkpoint was trained on other data: " + "; ".join(differ))


def checkpoint_payload(trainer: Trainer) -> dict[str, Any]:
    """Everything needed to continue ``trainer`` bit for bit."""
    model = trainer.model
    rng: dict[str, Any] = {"torch": torch.get_rng_state(), "trainer": trainer.generator.get_state()}
    if trainer.device.type == "cuda" and torch.cuda.is_available():
        rng["cuda"] = torch.cuda.get_rng_state(trainer.device)
    return {
        "kind": "checkpoint",
        "format": CHECKPOINT_FORMAT,
        "kgs4d_version": __version__,
        "config": config_to_dict(trainer.config),
        "step": trainer.step,
        "elapsed_s": trainer.elapsed_s,
        "skipped_steps": trainer.skipped_steps,
        "splats": {k: v.detach().cpu() for k, v in model.splats.items()},
        "field": None if model.field is None else {k: v.cpu() for k, v in model.field.state_dict().items()},
        "optimizers": {k: o.state_dict() for k, o in trainer.optimizers.items()},
        "field_optimizer": None if trainer.field_optimizer is None else trainer.field_optimizer.state_dict(),
        "strategy_state": {
            k: (v.cpu() if isinstance(v, torch.Tensor) else v) for k, v in trainer.strategy_state.items()
        },
        "sampler": trainer.sampler.state_dict(),
        "rng": rng,
        "data": trainer.data,
    }


def load_checkpoint_payload(path: Path, changes: Mapping[str, Any] | None = None) -> tuple[dict[str, Any], TrainConfig]:
    """Read and check a checkpoint; returns the payload and the run's config.

    Args:
        path: the checkpoint.
        changes: new values of fields of :data:`RESUME_CHANGES`, applied to the config before it is checked (so
            that a run can move off a device that this machine lacks).

    Raises:
        CheckpointError: a bad file, or a config that is invalid (with the changes).
        ValueError: a change of a field outside :data:`RESUME_CHANGES`.
    """
    changes = dict(changes or {})
    fixed = sorted(set(changes) - set(RESUME_CHANGES))
    if fixed:
        raise ValueError(f"a resumed run cannot change {fixed}; only {list(RESUME_CHANGES)}")
    payload = load_checked(Path(path), "checkpoint", strict_version=True)
    try:
        config = config_from_dict({**payload["config"], **changes})
    except (KeyError, TypeError, ValueError) as err:
        what = f"config with {changes}" if changes else "config"
        raise CheckpointError(f"{path}: the checkpoint's {what} is invalid ({err})") from err
    return payload, config


def restore_state(trainer: Trainer, payload: dict[str, Any]) -> None:
    """Put a checkpoint's state into a freshly built trainer of the same config."""
    dev = trainer.device
    model = trainer.model
    for key in SPLAT_KEYS:
        model.splats[key] = nn.Parameter(payload["splats"][key].to(dev))
    if model.field is not None:
        if payload["field"] is None:
            raise CheckpointError("the checkpoint has no field weights but the method has a field")
        remap = getattr(model.field, "remap", None)
        if callable(remap):  # per-Gaussian field state: resize to the checkpoint's N before loading
            remap(torch.zeros(payload["splats"]["means"].shape[0], dtype=torch.long, device=dev))
        model.field.load_state_dict(payload["field"])
    trainer._build_optimizers()
    for key, opt in trainer.optimizers.items():
        opt.load_state_dict(payload["optimizers"][key])
    if trainer.field_optimizer is not None and payload["field_optimizer"] is not None:
        trainer.field_optimizer.load_state_dict(payload["field_optimizer"])
    trainer.strategy_state = {
        k: (v.to(dev) if isinstance(v, torch.Tensor) else v) for k, v in payload["strategy_state"].items()
    }
    trainer.sampler.load_state_dict(payload["sampler"])
    trainer.generator.set_state(payload["rng"]["trainer"])
    torch.set_rng_state(payload["rng"]["torch"])
    if "cuda" in payload["rng"] and dev.type == "cuda":
        torch.cuda.set_rng_state(payload["rng"]["cuda"], dev)
    trainer.step = int(payload["step"])
    trainer.elapsed_s = float(payload["elapsed_s"])
    trainer.skipped_steps = int(payload["skipped_steps"])
