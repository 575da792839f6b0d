"""Typed, frozen configuration of a training run: learning rates, strategy, stages, logging."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

import torch

from kgs4d.strategy import DefaultStrategy

__all__ = [
    "FIELD_PRECISIONS",
    "LrSchedule",
    "OptimConfig",
    "StrategyConfig",
    "TrainConfig",
    "check_device",
    "config_from_dict",
    "config_to_dict",
    "with_overrides",
]

FIELD_PRECISIONS = {"float32": torch.float32, "bfloat16": torch.bfloat16}
"""Accepted :attr:`TrainConfig.field_precision` names and the dtype the field's linear layers compute in."""

StrategyConfig = DefaultStrategy
"""The strategy's hyperparameters are its own frozen dataclass (gsplat's design)."""


@dataclass(frozen=True)
class LrSchedule:
    """An exponentially decaying learning rate: ``init`` at the start of its span, ``final`` at the end.

    Attributes:
        init: learning rate at the first step.
        final: learning rate at the last step (equal to ``init`` for a constant rate).
    """

    init: float
    final: float | None = None

    def at(self, fraction: float) -> float:
        """The rate at ``fraction`` in [0, 1] of the span (log-linear interpolation, as in 3D-GS)."""
        final = self.init if self.final is None else self.final
        s = min(max(fraction, 0.0), 1.0)
        return math.exp(math.log(self.init) * (1.0 - s) + math.log(final) * s)

    def with_init(self, init: float) -> LrSchedule:
        """The same decay from another initial rate: the final rate is scaled by the same factor.

        Raises:
            ValueError: ``init`` is not a positive number.
        """
        if not init > 0:
            raise ValueError(f"LrSchedule.with_init: the learning rate must be > 0, got {init}")
        return LrSchedule(init, None if self.final is None else self.final * init / self.init)


@dataclass(frozen=True)
class OptimConfig:
    """Adam settings: one optimiser (one group) per Gaussian attribute, one for the deformation field.

    Attributes:
        means: rate of the centres (times the scene scale when ``scale_means_lr`` is set).
        quats: rate of the quaternions.
        scales: rate of the log-scales.
        opacities: rate of the logit opacities.
        sh0: rate of the DC colour coefficients.
        shN: rate of the higher SH coefficients.
        field: rate of the field's networks and feature modules (the ``deformation`` group).
        grid: rate of the field's planes (the parameters of its ``HexPlaneEncoder`` modules); ``None`` uses
            ``field``.
        scale_means_lr: multiply the means' rate by the scene scale (3D-GS).
        scale_field_lr: multiply the field's rates (``field`` and ``grid``) by the scene scale (4D-GS's
            ``deformation_lr_init * spatial_lr_scale``).
        eps: Adam epsilon.
        field_grad_clip: largest gradient norm of the field's parameters (0 disables clipping).
    """

    means: LrSchedule = LrSchedule(1e-3, 1e-5)
    quats: LrSchedule = LrSchedule(1e-3, 1e-4)
    scales: LrSchedule = LrSchedule(1e-3, 1e-4)
    opacities: LrSchedule = LrSchedule(1e-3, 1e-4)
    sh0: LrSchedule = LrSchedule(1e-3, 1e-4)
    shN: LrSchedule = LrSchedule(1e-3 / 20, 1e-4 / 20)
    field: LrSchedule = LrSchedule(5e-4, 5e-6)
    grid: LrSchedule | None = None
    scale_means_lr: bool = False
    scale_field_lr: bool = False
    eps: float = 1e-15
    field_grad_clip: float = 1.0

    @property
    def grid_schedule(self) -> LrSchedule:
        """The schedule of the field's planes: ``grid``, or ``field`` when ``grid`` is None."""
        return self.grid or self.field


@dataclass(frozen=True)
class TrainConfig:
    """Everything that decides a training run (with the scene, the seed makes it deterministic).

    Attributes:
        method: deformation-field name of :func:`kgs4d.features.make_field` (``static``, ``mlp``, ``hybrid``, ...).
        field_overrides: keyword arguments passed to the field's constructor.
        iterations: total steps, coarse stage included.
        coarse_iterations: first steps with static Gaussians and no field (4D-GS's coarse stage).
        batch_size: views per step.
        seed: seed of initialisation, view sampling and splitting.
        sh_degree: largest SH degree, 0 to 3.
        sh_degree_interval: steps between raises of the active SH degree.
        ssim_lambda: weight of D-SSIM in the loss.
        ssim_variant: SSIM of the loss, ``"3dgs"`` (zero padding) or ``"kornia"`` (reflection).
        background: background of training renders and targets.
        init_opacity: opacity of the initial Gaussians.
        init_points: random initial points when the scene has no point cloud.
        init_mode: ``"auto"`` (scene points, else random), ``"random"``, or ``"carve"`` (scene points, else random
            points on the training masks' foreground; see :func:`kgs4d.train.setup.initial_points`).
        optim: learning rates.
        strategy: densification hyperparameters (its ``max_gaussians`` is the hard budget).
        log_every: steps between progress lines and JSONL records.
        checkpoint_every: steps between checkpoints (0: only at the end and on interruption).
        device: device to train on (``"cpu"``, ``"cuda"``, ...).
        field_precision: ``"float32"``, or ``"bfloat16"`` to run the field's linear layers under
            ``torch.autocast`` (faster where the hardware has bf16 matrix units: CPUs with AMX, recent GPUs; slower
            on other CPUs, where the trainer warns). The Gaussians, the renderer and the loss stay float32
            (docs/training.md gives the measured cost in PSNR and time).
    """

    method: str = "hybrid"
    field_overrides: Mapping[str, Any] = field(default_factory=dict)
    iterations: int = 30_000
    coarse_iterations: int = 3000
    batch_size: int = 1
    seed: int = 0
    sh_degree: int = 3
    sh_degree_interval: int = 1000
    ssim_lambda: float = 0.2
    ssim_variant: Literal["3dgs", "kornia"] = "3dgs"
    background: Literal["white", "black", "random"] = "white"
    init_opacity: float = 0.1
    init_points: int = 2000
    init_mode: Literal["auto", "random", "carve"] = "auto"
    optim: OptimConfig = OptimConfig()
    strategy: DefaultStrategy = DefaultStrategy()
    log_every: int = 100
    checkpoint_every: int = 1000
    device: str = "cpu"
    field_precision: Literal["float32", "bfloat16"] = "float32"

    def __post_init__(self) -> None:
        _check_config(self)


def _check_config(c: TrainConfig) -> None:
    problems = []
    if c.iterations < 1:
        problems.append(f"iterations must be >= 1, got {c.iterations}")
    if not 0 <= c.coarse_iterations <= c.iterations:
        problems.append(f"coarse_iterations must lie in [0, iterations={c.iterations}], got {c.coarse_iterations}")
    if c.batch_size < 1:
        problems.append(f"batch_size must be >= 1, got {c.batch_size}")
    if not 0 <= c.sh_degree <= 3:  # the degrees the renderer has (kgs4d.rasterize.spherical_harmonics)
        problems.append(f"sh_degree must lie in [0, 3], got {c.sh_degree}")
    if c.sh_degree_interval < 1:
        problems.append(f"sh_degree_interval must be >= 1, got {c.sh_degree_interval}")
    if not 0.0 <= c.ssim_lambda <= 1.0:
        problems.append(f"ssim_lambda must lie in [0, 1], got {c.ssim_lambda}")
    if c.ssim_variant not in ("3dgs", "kornia"):
        problems.append(f"ssim_variant must be '3dgs' or 'kornia', got {c.ssim_variant!r}")
    if c.background not in ("white", "black", "random"):
        problems.append(f"background must be 'white', 'black' or 'random', got {c.background!r}")
    if not 0.0 < c.init_opacity < 1.0:
        problems.append(f"init_opacity must lie in (0, 1), got {c.init_opacity}")
    if c.init_mode not in ("auto", "random", "carve"):
        problems.append(f"init_mode must be 'auto', 'random' or 'carve', got {c.init_mode!r}")
    if c.field_precision not in FIELD_PRECISIONS:
        problems.append(f"field_precision must be one of {sorted(FIELD_PRECISIONS)}, got {c.field_precision!r}")
    if c.log_every < 1 or c.checkpoint_every < 0:
        problems.append("log_every must be >= 1 and checkpoint_every >= 0")
    for name in ("means", "quats", "scales", "opacities", "sh0", "shN", "field", "grid"):
        lr = getattr(c.optim, name)
        if lr is not None and (lr.init <= 0 or (lr.final is not None and lr.final <= 0)):
            problems.append(f"optim.{name} learning rates must be > 0, got {lr}")
    try:
        torch.device(c.device)
    except (RuntimeError, TypeError):
        problems.append(f"device {c.device!r} is not a torch device (e.g. 'cpu', 'cuda', 'cuda:1')")
    if problems:
        raise ValueError("invalid TrainConfig: " + "; ".join(problems))


def check_device(device: str) -> None:
    """ValueError unless this machine has ``device`` (a config may name one it lacks: a model trained elsewhere).

    Raises:
        ValueError: ``"cuda"`` (or ``"cuda:k"``) without a usable CUDA device, or ``k`` beyond the device count.
    """
    kind = torch.device(device)
    if kind.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"device {device!r}, but this torch has no usable CUDA device; train with device 'cpu'")
    if kind.type == "cuda" and kind.index is not None and kind.index >= torch.cuda.device_count():
        raise ValueError(f"device {device!r}, but this machine has {torch.cuda.device_count()} CUDA device(s)")


def config_to_dict(config: TrainConfig) -> dict[str, Any]:
    """A plain, JSON-friendly dictionary of a config (for logs, checkpoints and model files)."""
    out = dataclasses.asdict(config)
    out["field_overrides"] = dict(config.field_overrides)
    return out


def with_overrides(
    config: TrainConfig,
    field_options: Mapping[str, Any] | None = None,
    strategy_options: Mapping[str, Any] | None = None,
) -> TrainConfig:
    """The config with field options merged over its ``field_overrides`` and strategy fields replaced, checked now.

    A nested option merges with the config's own (``{"hexplane": {"feature_dim": 8}}`` keeps the preset's
    HexPlane resolution). ``field_options`` must all be options of the method's field (unlike a preset's, which
    may size the sub-configs of other methods too). The device is checked too (:func:`check_device`).

    Args:
        config: the config (e.g. a preset).
        field_options: options of the method's field config (``{"pos_freqs": 4}`` for ``hybrid``).
        strategy_options: fields of :class:`~kgs4d.strategy.DefaultStrategy` (``{"refine_every": 50}``).

    Returns:
        The new config.

    Raises:
        ValueError: a device this machine lacks, an unknown method (with field options), an option the field or
            the strategy does not have, or a bad value; the message names it.
    """
    from kgs4d.train.setup import check_field_options

    check_device(config.device)
    for what, options in (("field", field_options), ("strategy", strategy_options)):
        if options is not None and not isinstance(options, Mapping):
            raise ValueError(f"{what} options must be a mapping of option to value, got {options!r}")
    if field_options:  # without, a method outside the registry (with its own field factory) is fine here
        config = dataclasses.replace(config, field_overrides=_merged(config.field_overrides, field_options))
        check_field_options(config.method, config.field_overrides, given=field_options)
    if strategy_options:
        current = {f.name: getattr(config.strategy, f.name) for f in dataclasses.fields(config.strategy)}
        strategy = _build(DefaultStrategy, {**current, **strategy_options}, "strategy")
        config = dataclasses.replace(config, strategy=strategy)
    return config


def _merged(base: Mapping[str, Any], new: Mapping[str, Any]) -> dict[str, Any]:
    """``{**base, **new}``, except that a mapping in both is merged the same way, one level down."""
    out = dict(base)
    for key, value in new.items():
        both = isinstance(value, Mapping) and isinstance(out.get(key), Mapping)
        out[key] = {**out[key], **value} if both else value
    return out


def config_from_dict(data: Mapping[str, Any]) -> TrainConfig:
    """Rebuild a :class:`TrainConfig` from :func:`config_to_dict`'s output, rejecting unknown keys.

    Args:
        data: the dictionary.

    Returns:
        The config.
    """
    return _build(TrainConfig, data, "TrainConfig")


def _build(cls: Any, data: Mapping[str, Any], where: str) -> Any:
    if not isinstance(data, Mapping):
        raise ValueError(f"{where}: expected a mapping, got {type(data).__name__}")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ValueError(f"{where}: unknown option(s) {unknown}; known: {sorted(fields)}")
    kwargs: dict[str, Any] = {}
    for name, value in data.items():
        kind = {"optim": OptimConfig, "strategy": DefaultStrategy}.get(name) if cls is TrainConfig else None
        if cls is OptimConfig and value is not None:
            kwargs[name] = LrSchedule(**value) if isinstance(value, Mapping) else value
        elif kind is not None and isinstance(value, Mapping):
            kwargs[name] = _build(kind, value, f"{where}.{name}")
        else:
            kwargs[name] = value
    return cls(**kwargs)
