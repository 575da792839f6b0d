"""What a checkpoint holds, and putting it back: parameters, optimisers, strategy state and every RNG."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch
from torch import nn

from kgs4d import __version__
from kgs4d.train.checkpoint import CHECKPOINT_FORMAT, CheckpointError, load_checked
from kgs4d.train.config import TrainConfig, config_from_dict, config_to_dict
from kgs4d.train.model import SPLAT_KEYS

if TYPE_CHECKING:
    from kgs4d.train.trainer import Trainer

__all__ = ["checkpoint_payload", "load_checkpoint_payload", "restore_state"]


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
    }


def load_checkpoint_payload(path: Path) -> tuple[dict[str, Any], TrainConfig]:
    """Read and check a checkpoint; returns the payload and the run's config."""
    payload = load_checked(Path(path), "checkpoint", strict_version=True)
    try:
        config = config_from_dict(payload["config"])
    except (KeyError, TypeError, ValueError) as err:
        raise CheckpointError(f"{path}: the checkpoint's config is invalid ({err})") from err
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
