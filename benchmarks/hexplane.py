"""Benchmark of the HexPlane encoder: forward + backward of ``hexplane_features``, one batch against several.

Usage:
    python benchmarks/hexplane.py --sizes 20000 --threads 2
    python benchmarks/hexplane.py --sizes 5000,20000 --batches 1,2,4 --threads 4

``grid_sample``'s CPU backward runs in parallel over the batch only, so the encoder splits its points into one
batch per torch thread by default. Every configuration is timed in the same process, in alternating rounds, and
reported as a median with its ratio to the one-batch baseline (``batches=1``, the plain ``grid_sample`` call).
The planes are 4D-GS's D-NeRF HexPlane (32 channels, 64^3 x 25, multires 1 and 2) unless ``--multires`` says
otherwise.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from kgs4d.features import HexPlaneConfig, HexPlaneEncoder, hexplane_features  # noqa: E402


def _ints(text: str) -> list[int]:
    values = [int(v) for v in text.split(",") if v]
    if not values or min(values) < 1:
        raise argparse.ArgumentTypeError(f"expected positive integers separated by commas, got {text!r}")
    return values


def step_ms(encoder: HexPlaneEncoder, points: torch.Tensor, batches: int, reps: int, warmup: int) -> list[float]:
    """Times (ms) of ``reps`` forward+backward passes through the encoder's planes, after ``warmup`` passes."""
    planes = encoder.planes()
    times = []
    for rep in range(warmup + reps):
        points.grad = None
        encoder.zero_grad(set_to_none=True)
        start = time.perf_counter()
        hexplane_features(points, planes, batches=batches).sum().backward()
        if points.is_cuda:
            torch.cuda.synchronize()
        if rep >= warmup:
            times.append((time.perf_counter() - start) * 1e3)
    return times


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=_ints, default=[20_000], help="comma-separated point counts")
    parser.add_argument("--batches", type=_ints, default=None, help="comma-separated (default: 1 and the threads)")
    parser.add_argument("--multires", type=_ints, default=[1, 2], help="resolution multipliers, one level each")
    parser.add_argument("--threads", type=int, default=0, help="torch threads on CPU (0: torch's default)")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--reps", type=int, default=11)
    parser.add_argument("--warmup", type=int, default=2)
    parser.add_argument("--rounds", type=int, default=2, help="alternating rounds over the configurations")
    args = parser.parse_args(argv)
    if args.threads < 0 or args.reps < 1 or args.warmup < 0 or args.rounds < 1:
        parser.error("--threads must be >= 0, --reps and --rounds >= 1, --warmup >= 0")
    if args.threads:
        torch.set_num_threads(args.threads)
    batches = args.batches or sorted({1, torch.get_num_threads()})
    if 1 not in batches:
        batches = [1, *batches]
    torch.manual_seed(0)
    encoder = HexPlaneEncoder(HexPlaneConfig(multires=tuple(args.multires))).to(args.device)
    rows = []
    for n in args.sizes:
        points = (torch.rand(n, 4, device=args.device) * 2 - 1).requires_grad_()
        samples: dict[int, list[float]] = {b: [] for b in batches}
        for _ in range(args.rounds):
            for b in batches:
                samples[b] += step_ms(encoder, points, b, args.reps, args.warmup)
        base = statistics.median(samples[1])
        for b in batches:
            median = statistics.median(samples[b])
            ratio = round(median / base, 3)
            rows.append({"points": n, "batches": b, "median_ms": round(median, 3), "ratio_to_1": ratio})
    result = {"threads": torch.get_num_threads(), "device": args.device, "multires": args.multires, "rows": rows}
    print(json.dumps(result, indent=2))
    return result


if __name__ == "__main__":
    main()
