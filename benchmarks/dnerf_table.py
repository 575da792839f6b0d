"""Collect the ``metrics.json`` of ``train_dnerf.py`` runs into one markdown table and a quality-time chart.

    python benchmarks/dnerf_table.py --runs runs/bench --chart docs/results_dnerf.png

One row per scene and method, then the mean of each method over the scenes that every method finished, and the
hybrid / baseline ratios of PSNR gain and training time per scene.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from collections import defaultdict
from pathlib import Path

COLUMNS = (
    ("PSNR", "psnr", "{:.2f}"),
    ("SSIM (3D-GS)", "ssim", "{:.4f}"),
    ("MS-SSIM", "ms_ssim", "{:.4f}"),
    ("train time (s)", "train_time_s", "{:.0f}"),
    ("FPS", "fps", "{:.1f}"),
    ("Gaussians", "num_gaussians", "{:d}"),
    ("storage (MB)", "storage_mb", "{:.1f}"),
    ("peak RSS (MB)", "peak_rss_mb", "{:.0f}"),
)


def load_runs(root: Path) -> dict[str, dict[str, dict]]:
    """``scene -> method -> metrics`` of every ``*/metrics.json`` under ``root``."""
    runs: dict[str, dict[str, dict]] = defaultdict(dict)
    for path in sorted(root.glob("*/metrics.json")):
        record = json.loads(path.read_text())
        runs[record["scene"]][record["method"]] = record
    return dict(runs)


def table(runs: dict[str, dict[str, dict]], methods: list[str]) -> str:
    """The markdown table of the runs, rows ordered by scene then ``methods``."""
    lines = [
        "| scene | method | " + " | ".join(c[0] for c in COLUMNS) + " |",
        "|---|---|" + "---|" * len(COLUMNS),
    ]
    for scene in sorted(runs):
        for method in methods:
            if method in runs[scene]:
                r = runs[scene][method]
                cells = [fmt.format(r[key]) for _, key, fmt in COLUMNS]
                lines.append(f"| {scene} | {method} | " + " | ".join(cells) + " |")
    complete = [s for s in sorted(runs) if all(m in runs[s] for m in methods)]
    for method in methods:
        if complete:
            cells = []
            for _, key, fmt in COLUMNS:
                mean = statistics.fmean(runs[s][method][key] for s in complete)
                cells.append(fmt.format(round(mean)) if fmt == "{:d}" else fmt.format(mean))
            lines.append(f"| mean of {len(complete)} | {method} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def comparison(runs: dict[str, dict[str, dict]], method: str, baseline: str) -> str:
    """Per scene: PSNR of ``method`` minus ``baseline`` and the ratio of their training times."""
    lines = [f"| scene | PSNR {method} - {baseline} (dB) | train time {method} / {baseline} |", "|---|---|---|"]
    for scene in sorted(runs):
        if method in runs[scene] and baseline in runs[scene]:
            a, b = runs[scene][method], runs[scene][baseline]
            lines.append(f"| {scene} | {a['psnr'] - b['psnr']:+.2f} | {a['train_time_s'] / b['train_time_s']:.2f} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--runs", type=Path, default=Path("runs/bench"), help="the --out folder of train_dnerf.py")
    parser.add_argument("--methods", nargs="+", default=["hybrid", "hexplane"])
    parser.add_argument("--chart", type=Path, default=None, help="write PSNR against training time to this PNG")
    args = parser.parse_args(argv)
    runs = load_runs(args.runs)
    if not runs:
        print(f"{args.runs}: no */metrics.json found", file=sys.stderr)
        return 1
    print(table(runs, args.methods))
    if len(args.methods) >= 2:
        print(comparison(runs, args.methods[0], args.methods[1]))
    if args.chart is not None:
        from kgs4d.eval.chart import quality_time_chart

        series = {
            m: sorted((r[m]["train_time_s"], r[m]["psnr"]) for r in runs.values() if m in r) for m in args.methods
        }
        quality_time_chart(series, args.chart, title="D-NeRF test PSNR vs training time (one point per scene)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
