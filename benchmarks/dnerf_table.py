"""Collect the ``metrics.json`` of ``train_dnerf.py`` runs into one markdown table and a quality-time chart.

    python benchmarks/dnerf_table.py --runs runs/bench --chart docs/results_dnerf.png

One row per scene and method, then the mean of each method over the scenes that every method finished, and per
scene the first method against the second: PSNR at equal steps, PSNR at equal training time (the shorter run's,
read off the curves that ``train_dnerf.py`` records), and the ratio of training times.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from collections import defaultdict
from pathlib import Path

KEYS = ("psnr", "ssim", "ms_ssim", "train_time_s", "fps", "num_gaussians", "storage_mb", "peak_rss_mb")
"""Result columns of the table (LPIPS and Kornia's SSIM are left out: not measured / nearly equal to 3D-GS's)."""


def load_runs(root: Path) -> dict[str, dict[str, dict]]:
    """``scene -> method -> metrics`` of every ``*/metrics.json`` under ``root`` that ``train_dnerf.py`` wrote.

    Other ``metrics.json`` (no ``scene``: a ``kgs4d train`` run, the demo) are skipped with a warning.

    Raises:
        ValueError: two runs of one scene and method (seeds, variants): which one a row shows would be arbitrary.
    """
    runs: dict[str, dict[str, dict]] = defaultdict(dict)
    folders: dict[tuple[str, str], Path] = {}
    for path in sorted(root.glob("*/metrics.json")):
        record = json.loads(path.read_text())
        if not {"scene", "method"} <= set(record):
            print(f"{path}: skipped, not a train_dnerf.py run (no scene or method)", file=sys.stderr)
            continue
        key = (record["scene"], record["method"])
        if key in folders:
            raise ValueError(
                f"{folders[key]} and {path.parent} are both {key[1]} on {key[0]}; put runs to compare in their "
                "own --runs folder"
            )
        folders[key] = path.parent
        runs[key[0]][key[1]] = record
    return dict(runs)


def table(runs: dict[str, dict[str, dict]], methods: list[str]) -> str:
    """The markdown table of the runs, rows ordered by scene then ``methods``, then each method's mean."""
    from kgs4d.eval.runner import RESULT_COLUMNS, markdown_table

    columns = [("scene", "scene", "{}"), ("method", "method", "{}")]
    columns += [c for c in RESULT_COLUMNS if c[0] in KEYS]
    rows = [runs[s][m] for s in sorted(runs) for m in methods if m in runs[s]]
    complete = [s for s in sorted(runs) if all(m in runs[s] for m in methods)]
    for method in methods if complete else []:
        mean = {k: statistics.fmean(runs[s][method][k] for s in complete) for k in KEYS}
        mean["num_gaussians"] = round(mean["num_gaussians"])
        rows.append({"scene": f"mean of {len(complete)}", "method": method, **mean})
    return markdown_table(rows, columns)


def psnr_at(curve: list[list[float]], t: float) -> float | None:
    """Test PSNR at training time ``t``, linear between the recorded ``(time, PSNR)`` points (None before the first)."""
    points = sorted((float(a), float(b)) for a, b in curve)
    if not points or t < points[0][0] - 1e-9:
        return None
    for (t0, p0), (t1, p1) in zip(points, points[1:], strict=False):
        if t <= t1:
            return p0 + (p1 - p0) * (t - t0) / max(t1 - t0, 1e-12)
    return points[-1][1]


def comparison(runs: dict[str, dict[str, dict]], method: str, baseline: str) -> str:
    """Per scene: PSNR difference at equal steps and at equal training time (the shorter run's), time ratio.

    The equal-time numbers need the ``curve`` that ``train_dnerf.py --curve-points`` records; without it, "n/a".
    """
    lines = [
        f"| scene | PSNR {method} - {baseline}, equal steps (dB) | equal time: seconds, {method} vs {baseline} PSNR "
        f"| train time {method} / {baseline} |",
        "|---|---|---|---|",
    ]
    for scene in sorted(runs):
        if method in runs[scene] and baseline in runs[scene]:
            a, b = runs[scene][method], runs[scene][baseline]
            equal_time = "n/a"
            if a.get("curve") and b.get("curve"):
                t = min(a["train_time_s"], b["train_time_s"])
                pa, pb = psnr_at(a["curve"], t), psnr_at(b["curve"], t)
                if pa is not None and pb is not None:
                    equal_time = f"{t:.0f} s: {pa:.2f} vs {pb:.2f}"
            ratio = a["train_time_s"] / b["train_time_s"]
            lines.append(f"| {scene} | {a['psnr'] - b['psnr']:+.2f} | {equal_time} | {ratio:.2f} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--runs", type=Path, default=Path("runs/bench"), help="the --out folder of train_dnerf.py")
    parser.add_argument("--methods", nargs="+", default=["hybrid", "hexplane"])
    parser.add_argument("--chart", type=Path, default=None, help="write PSNR against training time to this PNG")
    args = parser.parse_args(argv)
    try:
        runs = load_runs(args.runs)
    except ValueError as err:
        print(f"{args.runs}: {err}", file=sys.stderr)
        return 1
    if not runs:
        print(f"{args.runs}: no */metrics.json found", file=sys.stderr)
        return 1
    print(table(runs, args.methods))
    if len(args.methods) >= 2:
        print(comparison(runs, args.methods[0], args.methods[1]))
    if args.chart is not None:
        from kgs4d.eval.chart import quality_time_chart

        series = {
            f"{m} {scene}": [tuple(p) for p in r[m]["curve"]]
            for scene, r in sorted(runs.items())
            for m in args.methods
            if m in r and r[m].get("curve")
        }
        if not series:
            print(f"no curves of {args.methods} to chart; {args.chart} not written", file=sys.stderr)
            return 1
        quality_time_chart(series, args.chart, title="D-NeRF test PSNR vs training time, per scene and method")
    return 0


if __name__ == "__main__":
    sys.exit(main())
