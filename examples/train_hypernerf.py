"""Train on a HyperNeRF scene (real monocular video, no alpha) with the library API.

python examples/train_hypernerf.py --data path/to/broom --out runs/broom --downscale 2
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

from kgs4d.data import load_hypernerf
from kgs4d.eval import evaluate, write_report
from kgs4d.train import Trainer, preset


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--data", type=Path, required=True)
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--method", default="hybrid")
    parser.add_argument("--downscale", type=int, default=2)
    parser.add_argument("--iterations", type=int, default=None)
    parser.add_argument("--device", default="cpu")
    args = parser.parse_args()

    scene = load_hypernerf(args.data, downscale=args.downscale)
    config = dataclasses.replace(preset("hypernerf"), method=args.method, device=args.device)
    if args.iterations is not None:
        config = dataclasses.replace(
            config, iterations=args.iterations, coarse_iterations=min(config.coarse_iterations, args.iterations // 4)
        )
    trainer = Trainer(scene, config, args.out, stream=sys.stderr)
    summary = trainer.train()
    split = "test" if len(scene.test) else "val"
    result = evaluate(trainer.model, scene, trainer.rasterize_fn, split=split, background=config.background)
    write_report({"method": args.method, **summary, **result}, args.out)


if __name__ == "__main__":
    main()
