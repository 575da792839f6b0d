"""Train and evaluate one D-NeRF scene with one method; results as JSON with the machine's description.

CPU protocol (default): 400x400 (downscale 2), preset ``dnerf-cpu`` (2k steps, about a quarter of an hour a scene).
Long CPU protocol: ``--preset cpu-long``, the same at 11k steps (``dnerf-cpu-long``, under an hour a scene, 2 threads).
GPU protocol of the paper: 800x800, 30k steps, preset ``dnerf``:

    python benchmarks/train_dnerf.py --data ../shared/data/dnerf --scene lego --method hybrid
    python benchmarks/train_dnerf.py --data ../shared/data/dnerf --scene lego --method hybrid --preset gpu --device cuda
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import torch

PROTOCOLS = {"cpu": ("dnerf-cpu", 2), "cpu-long": ("dnerf-cpu-long", 2), "gpu": ("dnerf", 1)}
"""``--preset`` -> (training preset, image downscale)."""


def build_config(
    preset_name: str,
    method: str,
    iterations: int | None,
    device: str,
    seed: int,
    field_overrides: dict | None = None,
    scale: bool = False,
    field_precision: str = "float32",
    max_gaussians: int | None = None,
    grid_lr: float | None = None,
    field_lr: float | None = None,
    strategy_overrides: dict | None = None,
):
    """The preset with the run's options; ``iterations`` alone cuts the run, with ``scale`` it scales the schedule.

    ``grid_lr`` sets the initial rate of the field's planes, and ``field_lr`` that of its networks; each scales its
    final rate by the same factor. ``strategy_overrides`` replaces fields of the preset's ``DefaultStrategy``.
    """
    from kgs4d.train import preset, scale_schedule, with_overrides

    config = dataclasses.replace(
        preset(preset_name), method=method, device=device, seed=seed, field_precision=field_precision
    )
    strategy_overrides = dict(strategy_overrides or {})
    if max_gaussians is not None:
        strategy_overrides["max_gaussians"] = max_gaussians
    config = with_overrides(config, field_overrides, strategy_overrides)
    if grid_lr is not None:
        grid = config.optim.grid_schedule.with_init(grid_lr)
        config = dataclasses.replace(config, optim=dataclasses.replace(config.optim, grid=grid))
    if field_lr is not None:
        optim = config.optim
        optim = dataclasses.replace(optim, grid=optim.grid_schedule, field=optim.field.with_init(field_lr))
        config = dataclasses.replace(config, optim=optim)
    if iterations is not None and scale:
        config = scale_schedule(config, iterations)
    elif iterations is not None:
        config = dataclasses.replace(
            config, iterations=iterations, coarse_iterations=min(config.coarse_iterations, iterations // 4)
        )
    return config


def curve_stops(iterations: int, points: int) -> list[int]:
    """Steps at which the test split is scored: ``points`` evenly spaced, the last one at ``iterations``."""
    points = max(points, 1)
    return [round(iterations * (i + 1) / points) for i in range(points)]


def run(args: argparse.Namespace) -> dict:
    from kgs4d.data import load_dnerf
    from kgs4d.eval import evaluate, write_report
    from kgs4d.export import save_model
    from kgs4d.train import Trainer, config_to_dict

    preset_name, downscale = PROTOCOLS[args.preset]
    downscale = args.downscale if args.downscale is not None else downscale
    scene = load_dnerf(args.data / args.scene, downscale=downscale, background="white")
    config = build_config(
        preset_name, args.method, args.iterations, args.device, args.seed, args.field, args.scale_schedule,
        args.field_precision, args.max_gaussians, args.grid_lr, args.field_lr, args.strategy,
    )  # fmt: skip
    out = args.out / (args.name or f"{args.scene}_{args.method}_{args.preset}")
    start = time.perf_counter()
    trainer = Trainer(scene, config, out, stream=sys.stderr)
    curve = []
    for stop in curve_stops(config.iterations, args.curve_points)[:-1]:
        trainer.train(until=stop)
        score = evaluate(trainer.model, scene, trainer.rasterize_fn, background="white", warmup=0, lpips_net=None)
        curve.append((trainer.elapsed_s, float(score["psnr"])))
    summary = trainer.train()
    result = evaluate(trainer.model, scene, trainer.rasterize_fn, background="white", out_dir=out / "renders")
    curve.append((trainer.elapsed_s, float(result["psnr"])))
    save_model(trainer.model, config, scene.bounds, out / "model.kgs4d")
    record = {
        "scene": args.scene,
        "method": args.method,
        "protocol": args.preset,
        "resolution": [scene.train[0].width, scene.train[0].height],
        "wall_time_s": time.perf_counter() - start,
        "curve": curve,
        **summary,
        **result,
        "config": config_to_dict(config),
    }
    write_report(record, out)
    return record


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", type=Path, required=True, help="folder holding the D-NeRF scenes")
    parser.add_argument("--scene", required=True)
    parser.add_argument("--method", default="hybrid")
    parser.add_argument("--preset", default="cpu", choices=sorted(PROTOCOLS))
    parser.add_argument("--iterations", type=int, default=None)
    parser.add_argument(
        "--scale-schedule", action="store_true", help="with --iterations: scale coarse stage and densification too"
    )
    parser.add_argument("--downscale", type=int, default=None, help="override the protocol's downscale")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--field", type=json.loads, default=None, help="field options as JSON: '{\"time_freqs\": 6}'")
    parser.add_argument(
        "--field-precision", default="float32", choices=("float32", "bfloat16"), help="the field's linear layers"
    )
    parser.add_argument("--max-gaussians", type=int, default=None, help="override the preset's Gaussian budget")
    parser.add_argument(
        "--strategy", type=json.loads, default=None, help="densification options as JSON: '{\"refine_every\": 50}'"
    )
    parser.add_argument(
        "--grid-lr", type=float, default=None, help="initial rate of the field's planes (final rate scaled alike)"
    )
    parser.add_argument(
        "--field-lr", type=float, default=None, help="initial rate of the field's networks (final rate scaled alike)"
    )
    parser.add_argument("--name", default=None, help="run folder under --out (default: SCENE_METHOD_PRESET)")
    parser.add_argument("--curve-points", type=int, default=5, help="test scores along training (training time, PSNR)")
    parser.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's choice)")
    parser.add_argument("--out", type=Path, default=Path("runs/bench"))
    args = parser.parse_args(argv)
    for option, rate in (("--grid-lr", args.grid_lr), ("--field-lr", args.field_lr)):
        if rate is not None and not rate > 0:
            parser.error(f"{option} must be a learning rate > 0, got {rate}")
    from kgs4d.features import FIELDS

    if args.method not in FIELDS:
        parser.error(f"unknown --method {args.method!r}; known methods: {', '.join(FIELDS)}")
    if args.downscale is not None and args.downscale < 1:
        parser.error(f"--downscale must be >= 1, got {args.downscale}")
    try:  # every option is checked before the scene is read
        build_config(
            PROTOCOLS[args.preset][0], args.method, args.iterations, args.device, args.seed, args.field,
            args.scale_schedule, args.field_precision, args.max_gaussians, args.grid_lr, args.field_lr, args.strategy,
        )  # fmt: skip
    except ValueError as err:
        parser.error(str(err))
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    record = run(args)
    print(json.dumps({k: v for k, v in record.items() if k not in ("per_view", "config", "curve")}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
