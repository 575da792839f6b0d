"""The ``kgs4d`` command: ``train``, ``eval``, ``render``, ``export`` and ``demo``.

Command-line parsing lives here only; every option maps onto a field of the typed configs of :mod:`kgs4d.train`.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

__all__ = ["build_parser", "main"]

_TRAIN_OPTIONS = {
    "method": str, "iterations": int, "coarse_iterations": int, "batch_size": int, "seed": int,
    "sh_degree": int, "ssim_lambda": float, "background": str, "init_points": int, "log_every": int,
    "checkpoint_every": int, "device": str, "field_precision": str,
}  # fmt: skip


def _add_data_options(p: argparse.ArgumentParser, required: bool) -> None:
    p.add_argument("--data", type=Path, required=required, help="dataset folder (D-NeRF, HyperNeRF, COLMAP, ...)")
    p.add_argument("--format", default=None, help="dataset format (default: detected from the files)")
    p.add_argument("--downscale", type=int, default=1, help="integer image downscale factor")


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of the ``kgs4d`` command."""
    from kgs4d.train.presets import OPTIM_PRESETS, PRESETS

    parser = argparse.ArgumentParser(prog="kgs4d", description="4D Gaussian splatting for dynamic scenes.")
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument(
        "--threads", type=int, default=None,
        help="CPU threads of torch (default: one per core); on a machine busy with other jobs, the free cores",
    )  # fmt: skip
    sub = parser.add_subparsers(dest="command", required=True)

    def command(name: str, summary: str) -> argparse.ArgumentParser:
        return sub.add_parser(name, help=summary, parents=[common])

    train = command("train", "train a method on a dataset")
    _add_data_options(train, required=True)
    train.add_argument("--out", type=Path, required=True, help="run folder (log, checkpoint, model, metrics)")
    train.add_argument("--preset", default="builtin", choices=sorted(PRESETS), help="training preset")
    train.add_argument("--optim", default=None, choices=sorted(OPTIM_PRESETS), help="learning-rate preset")
    train.add_argument("--max-gaussians", type=int, default=None, help="hard budget on the number of Gaussians")
    train.add_argument(
        "--prune-deformed-scale3d", type=float, default=None,
        help="prune Gaussians whose rendered largest scale stays below this times the scene scale (0: off)",
    )  # fmt: skip
    train.add_argument(
        "--field", type=_json_object, default=None, metavar="JSON",
        help="options of the method's field, merged over the preset's: '{\"time_freqs\": 6}'",
    )  # fmt: skip
    train.add_argument(
        "--strategy", type=_json_object, default=None, metavar="JSON",
        help="densification options (DefaultStrategy fields): '{\"refine_every\": 50}'",
    )  # fmt: skip
    train.add_argument("--resume", action="store_true", help="continue the run in --out from its checkpoint")
    train.add_argument("--no-eval", action="store_true", help="skip the test-split evaluation at the end")
    for name, kind in _TRAIN_OPTIONS.items():
        train.add_argument("--" + name.replace("_", "-"), type=kind, default=None)
    ev = command("eval", "evaluate a trained model on a split")
    ev.add_argument("--model", type=Path, required=True, help="model file (model.kgs4d)")
    _add_data_options(ev, required=True)
    ev.add_argument("--split", default="test", choices=("test", "val", "train"))
    ev.add_argument("--out", type=Path, default=None, help="folder for metrics and renders (default: the model's)")
    rd = command("render", "render test views, a circular path, a time or a time sweep")
    rd.add_argument("--model", type=Path, required=True)
    _add_data_options(rd, required=True)
    rd.add_argument("--out", type=Path, required=True)
    rd.add_argument("--path", default="orbit", choices=("test", "orbit"), help="test views or a circular path")
    rd.add_argument("--time", type=float, default=None, help="fixed time in [0, 1] (default: sweep 0 to 1)")
    rd.add_argument("--frames", type=int, default=36, help="frames of the circular path")
    rd.add_argument("--mp4", action="store_true", help="also write an MP4 (needs imageio-ffmpeg)")
    ex = command("export", "export Gaussians to a 3D-GS PLY")
    ex.add_argument("--model", type=Path, required=True)
    ex.add_argument("--out", type=Path, required=True, help="PLY file")
    ex.add_argument("--time", type=float, default=None, help="time in [0, 1] (default: canonical Gaussians)")
    demo = command("demo", "built-in scene: train hybrid and a baseline, evaluate, render, chart")
    demo.add_argument("--out", type=Path, default=Path("runs/demo"))
    demo.add_argument("--methods", default="hybrid,hexplane", help="comma-separated methods")
    demo.add_argument("--iterations", type=int, default=None)
    demo.add_argument("--resolution", type=int, default=None)
    return parser


def _train_config(args: argparse.Namespace) -> Any:
    from kgs4d.train import optim_preset, preset, with_overrides

    overrides = {k: getattr(args, k) for k in _TRAIN_OPTIONS if getattr(args, k) is not None}
    if args.optim is not None:
        overrides["optim"] = optim_preset(args.optim)
    if "iterations" in overrides and "coarse_iterations" not in overrides:
        base = preset(args.preset).coarse_iterations
        overrides["coarse_iterations"] = min(base, overrides["iterations"] // 4)
    config = preset(args.preset, **overrides)
    strategy = dict(args.strategy or {})
    strategy.update(
        {k: getattr(args, k) for k in ("max_gaussians", "prune_deformed_scale3d") if getattr(args, k) is not None}
    )
    return with_overrides(config, args.field, strategy)


def _json_object(text: str) -> dict[str, Any]:
    """A JSON object given on the command line; anything else is a usage error that quotes it."""
    try:
        value = json.loads(text)
    except json.JSONDecodeError as err:
        raise argparse.ArgumentTypeError(f"not valid JSON ({err}): {text!r}") from err
    if not isinstance(value, dict):
        raise argparse.ArgumentTypeError(f"expected a JSON object such as '{{\"key\": 1}}', got {text!r}")
    return value


def _load_data(args: argparse.Namespace, background: str = "white") -> Any:
    from kgs4d.data import load_scene

    return load_scene(args.data, format=args.format, downscale=args.downscale, background=background)


def _cmd_train(args: argparse.Namespace) -> int:
    from kgs4d.eval import evaluate, write_report
    from kgs4d.export import save_model
    from kgs4d.train import Trainer, config_to_dict

    ckpt = args.out / "checkpoint.pt"
    if args.resume:
        from kgs4d.train.state import load_checkpoint_payload

        _, saved = load_checkpoint_payload(ckpt)
        scene = _load_data(args, saved.background)
        trainer = Trainer.resume(ckpt, scene, args.out, iterations=args.iterations, stream=sys.stderr)
    else:
        config = _train_config(args)
        scene = _load_data(args, config.background)
        trainer = Trainer(scene, config, args.out, stream=sys.stderr)
        (args.out / "config.json").write_text(json.dumps(config_to_dict(config), indent=2, default=str))
    try:
        summary = trainer.train()
    except KeyboardInterrupt:
        at = trainer.checkpoint_step
        where = f"checkpoint {ckpt} at step {at}; continue with --resume" if at is not None else "no checkpoint"
        print(f"\ninterrupted at step {trainer.step}; {where}", file=sys.stderr)
        return 130
    model_path = save_model(trainer.model, trainer.config, scene.bounds, args.out / "model.kgs4d")
    result: dict[str, Any] = {"method": trainer.config.method, **summary}
    if not args.no_eval and len(scene.test):
        result.update(evaluate(trainer.model, scene, trainer.rasterize_fn, background=trainer.config.background))
    write_report(result, args.out)
    print(json.dumps({k: v for k, v in result.items() if k != "per_view"}, indent=2))
    print(f"model: {model_path}", file=sys.stderr)
    return 0


def _cmd_eval(args: argparse.Namespace) -> int:
    from kgs4d.eval import evaluate, write_report
    from kgs4d.export import load_model
    from kgs4d.train import default_rasterize_fn

    model, config, _ = load_model(args.model)
    scene = _load_data(args, config.background)
    out = args.out or args.model.parent
    result = evaluate(model, scene, default_rasterize_fn(), split=args.split, background=config.background,
                      out_dir=out / "renders")  # fmt: skip
    write_report({"method": config.method, **result}, out, name=f"eval_{args.split}")
    print(json.dumps({k: v for k, v in result.items() if k != "per_view"}, indent=2))
    return 0


def _cmd_render(args: argparse.Namespace) -> int:
    import torch

    from kgs4d.data import background_color
    from kgs4d.eval import render_frames
    from kgs4d.export import load_model
    from kgs4d.export.video import mp4_available, orbit_frames, write_gif, write_mp4, write_pngs
    from kgs4d.train import default_rasterize_fn

    if args.time is not None and not 0.0 <= args.time <= 1.0:
        raise ValueError(f"--time must lie in [0, 1], got {args.time}")
    model, config, _ = load_model(args.model)
    scene = _load_data(args, config.background)
    if args.path == "test":
        frames = list(scene.test)
        if args.time is not None:
            frames = [dataclasses.replace(f, time=args.time, image=None, image_path=None) for f in frames]
    else:
        frames = orbit_frames(scene, args.frames, time=args.time)
    bg = background_color(config.background if config.background != "random" else "white")
    with torch.no_grad():
        images = [rgb for rgb, _ in render_frames(model, frames, default_rasterize_fn(), bg)]
    write_pngs(images, args.out, args.path)
    print(f"wrote {len(images)} PNGs and {write_gif(images, args.out / f'{args.path}.gif')}")
    if args.mp4:
        if not mp4_available():
            raise ValueError("--mp4 needs the optional package imageio-ffmpeg (the GIF was written)")
        print(f"wrote {write_mp4(images, args.out / f'{args.path}.mp4')}")
    return 0


def _cmd_export(args: argparse.Namespace) -> int:
    from kgs4d.export import gaussians_at, load_model, write_gaussian_ply

    if args.time is not None and not 0.0 <= args.time <= 1.0:
        raise ValueError(f"--time must lie in [0, 1], got {args.time}")
    model, _, _ = load_model(args.model)
    path = write_gaussian_ply(gaussians_at(model, args.time), args.out)
    print(f"wrote {model.num_gaussians} Gaussians to {path}")
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    from kgs4d.train.demo import DemoConfig, demo_methods, run_demo

    overrides: dict[str, Any] = {"methods": demo_methods(args.methods)}
    if args.iterations is not None:
        overrides["iterations"] = args.iterations
    if args.resolution is not None:
        overrides["resolution"] = args.resolution
    run_demo(args.out, DemoConfig(**overrides), stream=sys.stderr)
    return 0


def _set_threads(threads: int) -> None:
    import torch

    if threads < 1:
        raise ValueError(f"--threads must be >= 1, got {threads}")
    torch.set_num_threads(threads)


_COMMANDS = {"train": _cmd_train, "eval": _cmd_eval, "render": _cmd_render, "export": _cmd_export, "demo": _cmd_demo}


def main(argv: Sequence[str] | None = None) -> int:
    """Run the ``kgs4d`` command; returns the exit status (2 for bad input, with a one-line message)."""
    from kgs4d.train.checkpoint import CheckpointError

    args = build_parser().parse_args(argv)
    try:
        if args.threads is not None:
            _set_threads(args.threads)
        return _COMMANDS[args.command](args)
    except (ValueError, CheckpointError, FileNotFoundError, NotADirectoryError) as err:
        print(f"kgs4d {args.command}: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
