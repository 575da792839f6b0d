"""Benchmark of the pure-torch splatter: forward and forward+backward, per-stage times, pairs, peak memory.

Usage:
    python benchmarks/rasterize.py                      # all sizes
    python benchmarks/rasterize.py --sizes 10k@256 100k@800 --runs 5

Each configuration runs in its own subprocess so that the peak RSS (``resource.getrusage``) delta is its own.
Results (JSON, with the machine description) are printed and written to ``benchmarks/results/``.
Baselines: a peer is a function ``(scene) -> image`` in ``BASELINES``; each configuration reports the ratio of
its time to every baseline run in the same process (here: our own splatter with one large chunk, at small sizes).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import resource
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from kgs4d.rasterize import (  # noqa: E402
    fully_fused_projection,
    isect_offset_encode,
    isect_tiles,
    quat_scale_to_covar_preci,
    rasterization,
    rasterize_to_pixels,
)
from kgs4d.train.resources import machine_info  # noqa: E402

SIZES = ["10k@256", "10k@800", "100k@256", "100k@800", "1M@256", "1M@800"]
TILE = [8]  # tile size of this process (set from --tile-size)


def make_scene(n: int, size: int, seed: int = 0) -> dict:
    """Gaussians spread in a box in front of one camera; about 15-25 contributing Gaussians per pixel."""
    g = torch.Generator().manual_seed(seed)
    depth = 4.0 + 2.0 * torch.rand(n, 1, generator=g)
    xy = (torch.rand(n, 2, generator=g) - 0.5) * 2.2 * depth / 4.0
    means = torch.cat([xy, depth], -1)
    # Pixel area of a Gaussian ~ 20 * pixels / n at 800x800: sigma in world units from that area.
    sigma_px = math.sqrt(20.0 * 800 * 800 / n / (2.0 * math.pi * 2.5))
    sigma = sigma_px * 4.0 / 800.0
    scales = sigma * torch.exp(0.3 * torch.randn(n, 3, generator=g))
    f = 0.9 * size
    return dict(
        means=means,
        quats=torch.randn(n, 4, generator=g),
        scales=scales,
        opacities=0.05 + 0.5 * torch.rand(n, generator=g),
        colors=torch.rand(n, 3, generator=g),
        viewmats=torch.eye(4)[None],
        Ks=torch.tensor([[[f, 0.0, size / 2], [0.0, f, size / 2], [0.0, 0.0, 1.0]]]),
        width=size,
        height=size,
        tile_size=TILE[0],
    )


def _ours(scene: dict) -> torch.Tensor:
    return rasterization(**scene)[0]


def _ours_one_chunk(scene: dict) -> torch.Tensor:
    return rasterization(**scene, chunk_pairs=1 << 40)[0]


BASELINES: dict[str, Callable[[dict], torch.Tensor]] = {"ours_one_chunk": _ours_one_chunk}
"""Peers: ``name -> (scene) -> image``; add splax / gswarp here."""


def _timed(fn: Callable[[], object], runs: int) -> dict:
    fn()  # warm-up
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return {"median_s": statistics.median(times), "min_s": min(times), "max_s": max(times), "runs": runs}


def _stage_times(scene: dict) -> dict:
    """Wall time of each forward stage, run one after another on detached inputs."""
    s = {k: (v.detach() if isinstance(v, torch.Tensor) else v) for k, v in scene.items()}
    w, h, ts = s["width"], s["height"], s["tile_size"]
    t = {}
    t0 = time.perf_counter()
    cov, _ = quat_scale_to_covar_preci(s["quats"], s["scales"])
    t["covariance"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    radii, m2d, depths, conics, _ = fully_fused_projection(s["means"], cov, s["viewmats"], s["Ks"], w, h)
    t["projection"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    tw, th = math.ceil(w / ts), math.ceil(h / ts)
    _, isect_ids, flatten_ids = isect_tiles(m2d, radii, depths, ts, tw, th)
    offsets = isect_offset_encode(isect_ids, 1, tw, th)
    t["tiling"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    rasterize_to_pixels(
        m2d, conics, s["colors"][None], s["opacities"][None], w, h, ts, offsets, flatten_ids, radii=radii
    )
    t["compositing"] = time.perf_counter() - t0
    return t


def run_config(size: str, runs: int) -> dict:
    n_text, px = size.split("@")
    n = int(float(n_text.lower().replace("k", "e3").replace("m", "e6")))
    scene = make_scene(n, int(px))
    leaves = {
        k: v.requires_grad_(True) for k, v in scene.items() if k in ("means", "quats", "scales", "opacities", "colors")
    }
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    _, _, meta = rasterization(**scene)

    def fwd() -> None:
        with torch.no_grad():
            rasterization(**scene)

    def fwd_bwd() -> None:
        img, alpha, _ = rasterization(**scene)
        torch.autograd.grad(img.sum() + alpha.sum(), list(leaves.values()))

    result = {
        "config": size,
        "n": n,
        "pixels": int(px) ** 2,
        "forward": _timed(fwd, runs),
        "forward_backward": _timed(fwd_bwd, runs),
        "stages_forward_s": _stage_times(scene),
        "peak_rss_delta_mib": (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - rss0) / 1024.0,
        "n_intersections": meta["n_intersections"],
        "pairs_evaluated": meta["pairs_evaluated"],
        "pairs_composited": meta["pairs_composited"],
        "composited_per_pixel": meta["pairs_composited"] / int(px) ** 2,
        "n_chunks": meta["n_chunks"],
    }
    if n <= 100_000 and int(px) <= 256:
        result["baselines"] = {}
        for name, fn in BASELINES.items():
            with torch.no_grad():
                timing = _timed(lambda fn=fn: fn(scene), runs)
            result["baselines"][name] = {
                **timing,
                "ratio_ours_over_baseline": result["forward"]["median_s"] / timing["median_s"],
            }
    return result


def machine() -> dict:
    return {**machine_info(), "tile_size": TILE[0]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sizes", nargs="+", default=SIZES, help=f"subset of {SIZES} (N@pixels)")
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--threads", type=int, default=torch.get_num_threads(), help="torch intra-op threads")
    parser.add_argument("--tile-size", type=int, default=8)
    parser.add_argument("--one", help=argparse.SUPPRESS)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    if args.one:
        TILE[0] = args.tile_size
        print(json.dumps(run_config(args.one, args.runs)))
        return
    results = []
    for size in args.sizes:
        cmd = [sys.executable, __file__, "--one", size, "--runs", str(args.runs), "--threads", str(args.threads)]
        proc = subprocess.run([*cmd, "--tile-size", str(args.tile_size)], capture_output=True, text=True)
        if proc.returncode != 0:
            results.append({"config": size, "error": proc.stderr[-2000:]})
        else:
            results.append(json.loads(proc.stdout.strip().splitlines()[-1]))
        print(json.dumps(results[-1]), flush=True)
    TILE[0] = args.tile_size
    report = {"machine": machine(), "command": " ".join(sys.argv), "load_average": os.getloadavg(), "results": results}
    out_dir = ROOT / "benchmarks" / "results"
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / f"rasterize-{time.strftime('%Y%m%d-%H%M%S')}.json"
    path.write_text(json.dumps(report, indent=2))
    print(json.dumps(report["machine"]))
    print(f"written {path}")


if __name__ == "__main__":
    main()
