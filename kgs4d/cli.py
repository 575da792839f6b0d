"""The ``kgs4d`` command: ``train``, ``eval``, ``render``, ``export`` and ``demo``.

Command-line parsing lives here only; every option maps onto a field of the typed configs of :mod:`kgs4d.train`.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

__all__ = ["build_parser", "main"]


def _at_least_one(text: str) -> int:
    """An integer option that must be >= 1 (a usage error otherwise)."""
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


_TRAIN_OPTIONS: dict[str, Callable[[str], Any]] = {
    "method": str, "iterations": int, "coarse_iterations": int, "batch_size": int, "seed": int,
    "sh_degree": int, "ssim_lambda": float, "background": str, "init_points": _at_least_one, "log_every": int,
    "checkpoint_every": int, "device": str, "field_precision": str,
}  # fmt: skip
"""Options of ``train`` that set a :class:`~kgs4d.train.TrainConfig` field of the same name (default: unset)."""

STRATEGY_OPTIONS = ("max_gaussians", "prune_deformed_scale3d")
"""Options of ``train`` that set a :class:`~kgs4d.train.TrainConfig` ``strategy`` field of the same name."""

_RUN_FILES = ("checkpoint.pt", "train_log.jsonl")
"""The files of a run folder that a fresh ``train`` would replace or append to."""


def _add_data_options(p: argparse.ArgumentParser, required: bool, recorded: str) -> None:
    p.add_argument("--data", type=Path, required=required, help="dataset folder (D-NeRF, HyperNeRF, COLMAP, ...)")
    p.add_argument("--format", default=None, help=f"dataset format (default: {recorded}, else detected)")
    p.add_argument(
        "--downscale", type=int, default=None, help=f"integer image downscale factor (default: {recorded}, else 1)"
    )


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of the ``kgs4d`` command."""
    from kgs4d.train.presets import OPTIM_PRESETS, PRESETS

    parser = argparse.ArgumentParser(prog="kgs4d", description="4D Gaussian splatting for dynamic scenes.")
    threads = "CPU threads of torch (default: one per core); on a machine busy with other jobs, the free cores"
    parser.add_argument("--threads", type=int, default=None, help=threads)
    common = argparse.ArgumentParser(add_help=False)  # --threads after the command too; SUPPRESS keeps one before
    common.add_argument("--threads", type=int, default=argparse.SUPPRESS, help=threads)
    sub = parser.add_subparsers(dest="command", required=True)

    def command(name: str, summary: str) -> argparse.ArgumentParser:
        return sub.add_parser(name, help=summary, parents=[common])

    train = command("train", "train a method on a dataset")
    _add_data_options(train, required=True, recorded="with --resume, the checkpoint's")
    train.add_argument("--out", type=Path, required=True, help="run folder (log, checkpoint, model, metrics)")
    train.add_argument("--preset", default=None, choices=sorted(PRESETS), help="training preset (default: builtin)")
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
    again = train.add_mutually_exclusive_group()
    again.add_argument(
        "--resume", action="store_true",
        help="continue the run in --out from its checkpoint (other options must agree with it, except "
        "--iterations, --device, --log-every and --checkpoint-every)",
    )  # fmt: skip
    again.add_argument("--overwrite", action="store_true", help="start over in a --out that holds a run")
    train.add_argument("--no-eval", action="store_true", help="skip the test-split evaluation at the end")
    for name, kind in _TRAIN_OPTIONS.items():
        train.add_argument("--" + name.replace("_", "-"), type=kind, default=None)
    ev = command("eval", "evaluate a trained model on a split")
    ev.add_argument("--model", type=Path, required=True, help="model file (model.kgs4d)")
    _add_data_options(ev, required=True, recorded="the model's")
    ev.add_argument("--split", default="test", choices=("test", "val", "train"))
    ev.add_argument("--out", type=Path, default=None, help="folder for metrics and renders (default: the model's)")
    rd = command("render", "render test views, a circular path, a time or a time sweep")
    rd.add_argument("--model", type=Path, required=True)
    _add_data_options(rd, required=True, recorded="the model's")
    rd.add_argument("--out", type=Path, required=True)
    rd.add_argument("--path", default="orbit", choices=("test", "orbit"), help="test views or a circular path")
    rd.add_argument("--time", type=float, default=None, help="fixed time in [0, 1] (default: sweep 0 to 1)")
    rd.add_argument("--frames", type=_at_least_one, default=36, help="frames of the circular path")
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


def _train_config(args: argparse.Namespace, base: Any = None) -> Any:
    """The config the options give: over ``base`` (a checkpoint's config) or over the preset."""
    from kgs4d.train import optim_preset, preset, with_overrides

    overrides = {k: getattr(args, k) for k in _TRAIN_OPTIONS if getattr(args, k) is not None}
    if args.optim is not None:
        overrides["optim"] = optim_preset(args.optim)
    if base is None:
        name = args.preset or "builtin"
        if "iterations" in overrides and "coarse_iterations" not in overrides:
            overrides["coarse_iterations"] = min(preset(name).coarse_iterations, overrides["iterations"] // 4)
        config = preset(name, **overrides)
    else:
        config = dataclasses.replace(base, **overrides)
    strategy = dict(args.strategy or {})
    strategy.update({k: getattr(args, k) for k in STRATEGY_OPTIONS if getattr(args, k) is not None})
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


def _data_options(args: argparse.Namespace, recorded: Mapping[str, Any] | None, resume: bool = False) -> dict[str, Any]:
    """``format`` and ``downscale`` of the data: the options, else those recorded with the run, else detected / 1.

    An option that differs from the recorded value is an error on ``--resume`` and a note otherwise.
    """
    from kgs4d.data import detect_format

    recorded = recorded or {}
    options = {}
    for name in ("format", "downscale"):
        given, saved = getattr(args, name), recorded.get(name)
        if given is not None and saved is not None and given != saved:
            if resume:
                raise ValueError(f"--{name} {given!r}: the checkpoint was trained with {saved!r} (--resume keeps it)")
            print(f"kgs4d {args.command}: note: --{name} {given!r}, the model was trained with {saved!r}",
                  file=sys.stderr)  # fmt: skip
        options[name] = given if given is not None else saved
    if options["downscale"] is None:
        options["downscale"] = 1
    if options["format"] is None:
        options["format"] = detect_format(args.data)
    return options


def _load_data(args: argparse.Namespace, options: Mapping[str, Any], background: str) -> Any:
    from kgs4d.data import load_scene

    return load_scene(args.data, format=options["format"], downscale=options["downscale"], background=background)


def _check_folder(path: Path) -> None:
    """Refuse an ``--out`` that is a file where a folder is written."""
    if path.exists() and not path.is_dir():
        raise ValueError(f"--out {path} is a file; it must be a folder (it is created if missing)")


def _old_run_files(out: Path, overwrite: bool) -> list[Path]:
    """The checkpoint and log of a run in ``out``, which a fresh run may replace only with ``overwrite``."""
    found = [out / name for name in _RUN_FILES if (out / name).exists()]
    if found and not overwrite:
        names = ", ".join(p.name for p in found)
        raise ValueError(f"{out} holds a run ({names}); pass --resume to continue it, --overwrite to start it over, "
                         "or another --out")  # fmt: skip
    return found


def _cmd_train(args: argparse.Namespace) -> int:
    from kgs4d.eval import eval_background, evaluate, strict_json, write_report
    from kgs4d.export import save_model
    from kgs4d.train import Trainer, config_to_dict

    _check_folder(args.out)
    ckpt = args.out / "checkpoint.pt"
    if args.resume:
        from kgs4d._resume_check import check_resume_options
        from kgs4d.train.state import RESUME_CHANGES, load_checkpoint_payload

        changes = {k: getattr(args, k) for k in RESUME_CHANGES if getattr(args, k) is not None}
        payload, saved = load_checkpoint_payload(ckpt, changes)
        check_resume_options(args, _train_config(args, base=None if args.preset is not None else saved), saved)
        data = _data_options(args, payload.get("data"), resume=True)
        scene = _load_data(args, data, saved.background)
        trainer = Trainer.resume(ckpt, scene, args.out, changes=changes, data_options=data, stream=sys.stderr)
    else:
        config = _train_config(args)
        old = _old_run_files(args.out, args.overwrite)
        data = _data_options(args, None)
        scene = _load_data(args, data, config.background)
        for path in old:  # --overwrite: the new run starts its own log and checkpoint
            path.unlink()
        trainer = Trainer(scene, config, args.out, stream=sys.stderr, data_options=data)
    (args.out / "config.json").write_text(json.dumps(config_to_dict(trainer.config), indent=2, default=str))
    try:
        summary = trainer.train()
    except KeyboardInterrupt:
        at = trainer.checkpoint_step
        where = f"checkpoint {ckpt} at step {at}; continue with --resume" if at is not None else "no checkpoint"
        print(f"\ninterrupted at step {trainer.step}; {where}", file=sys.stderr)
        return 130
    model_path = save_model(trainer.model, trainer.config, scene.bounds, args.out / "model.kgs4d", trainer.data)
    result: dict[str, Any] = {"method": trainer.config.method, **summary}
    if not args.no_eval and len(scene.test):
        background = eval_background(trainer.config.background)
        result.update(evaluate(trainer.model, scene, trainer.rasterize_fn, background=background))
    write_report(result, args.out)
    print(strict_json({k: v for k, v in result.items() if k != "per_view"}))
    print(f"model: {model_path}", file=sys.stderr)
    return 0


def _cmd_eval(args: argparse.Namespace) -> int:
    from kgs4d.eval import eval_background, evaluate, strict_json, write_report
    from kgs4d.export import read_model
    from kgs4d.train import default_rasterize_fn

    out = args.out or args.model.parent
    _check_folder(out)
    loaded = read_model(args.model)
    background = eval_background(loaded.config.background)
    scene = _load_data(args, _data_options(args, loaded.data), background)
    result = evaluate(loaded.model, scene, default_rasterize_fn(), split=args.split, background=background,
                      out_dir=out / "renders")  # fmt: skip
    write_report({"method": loaded.config.method, **result}, out, name=f"eval_{args.split}")
    print(strict_json({k: v for k, v in result.items() if k != "per_view"}))
    return 0


def _cmd_render(args: argparse.Namespace) -> int:
    import torch

    from kgs4d.data import background_color
    from kgs4d.eval import eval_background, render_frames
    from kgs4d.export import read_model
    from kgs4d.export.video import mp4_available, orbit_frames, write_gif, write_mp4, write_pngs
    from kgs4d.train import default_rasterize_fn

    if args.time is not None and not 0.0 <= args.time <= 1.0:
        raise ValueError(f"--time must lie in [0, 1], got {args.time}")
    _check_folder(args.out)
    loaded = read_model(args.model)
    model, background = loaded.model, eval_background(loaded.config.background)
    scene = _load_data(args, _data_options(args, loaded.data), background)
    if args.path == "test":
        if not scene.test:
            raise ValueError(f"--path test: {args.data} has no test views; use --path orbit")
        frames = list(scene.test)
        if args.time is not None:
            frames = [dataclasses.replace(f, time=args.time, image=None, image_path=None) for f in frames]
    else:
        frames = orbit_frames(scene, args.frames, time=args.time)
    bg = background_color(background)  # type: ignore[arg-type]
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
    if args.out.is_dir():
        raise ValueError(f"--out {args.out} is a folder; it must be the PLY file to write")
    model, _, _ = load_model(args.model)
    path = write_gaussian_ply(gaussians_at(model, args.time), args.out)
    print(f"wrote {model.num_gaussians} Gaussians to {path}")
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    from kgs4d.train.demo import DemoConfig, demo_methods, run_demo

    _check_folder(args.out)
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
    except (ValueError, CheckpointError, OSError) as err:  # bad input; OSError: a path that cannot be written
        print(f"kgs4d {args.command}: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
