"""A line chart of quality against training time, drawn with Pillow (no plotting dependency)."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path

__all__ = ["quality_time_chart"]

_COLORS = (
    (31, 119, 180), (214, 39, 40), (44, 160, 44), (148, 103, 189), (255, 127, 14),
    (140, 86, 75), (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207),
)  # fmt: skip


def _ticks(lo: float, hi: float, n: int = 5) -> list[float]:
    return [lo + (hi - lo) * i / (n - 1) for i in range(n)]


def quality_time_chart(
    series: Mapping[str, Sequence[tuple[float, float]]],
    path: Path,
    title: str = "test PSNR vs training time",
    xlabel: str = "training time (s)",
    ylabel: str = "PSNR (dB)",
    size: tuple[int, int] = (640, 420),
) -> Path:
    """Draw one polyline per method of ``(time, value)`` points and save a PNG.

    Points with a non-finite time or value (the PSNR of a bit-exact or NaN render) are left out.

    Args:
        series: points of each method, in time order.
        path: the PNG to write.
        title: chart title.
        xlabel: x-axis label.
        ylabel: y-axis label.
        size: image width and height in pixels.

    Returns:
        ``path``.
    """
    from PIL import Image, ImageDraw

    if not any(series.values()):
        raise ValueError("quality_time_chart needs at least one point")
    series = {name: [(t, v) for t, v in pts if math.isfinite(t) and math.isfinite(v)] for name, pts in series.items()}
    points = [p for pts in series.values() for p in pts] or [(0.0, 0.0)]
    w, h = size
    left, right, top, bottom = 70, 20, 40, 60
    x0, x1 = 0.0, max(p[0] for p in points) or 1.0
    y0, y1 = min(p[1] for p in points), max(p[1] for p in points)
    if y1 - y0 < 1e-6:
        y0, y1 = y0 - 1.0, y1 + 1.0
    pad = 0.05 * (y1 - y0)
    y0, y1 = y0 - pad, y1 + pad

    def xy(t: float, v: float) -> tuple[float, float]:
        return left + (t - x0) / (x1 - x0) * (w - left - right), h - bottom - (v - y0) / (y1 - y0) * (h - top - bottom)

    img = Image.new("RGB", size, "white")
    d = ImageDraw.Draw(img)
    d.rectangle([left, top, w - right, h - bottom], outline=(0, 0, 0))
    for tx in _ticks(x0, x1):
        px, _ = xy(tx, y0)
        d.line([px, h - bottom, px, h - bottom + 5], fill=(0, 0, 0))
        d.text((px - 12, h - bottom + 8), f"{tx:.0f}", fill=(0, 0, 0))
    for ty in _ticks(y0, y1):
        _, py = xy(x0, ty)
        d.line([left - 5, py, left, py], fill=(0, 0, 0))
        d.line([left, py, w - right, py], fill=(230, 230, 230))
        d.text((8, py - 6), f"{ty:.1f}", fill=(0, 0, 0))
    d.text((w // 2 - 80, 12), title, fill=(0, 0, 0))
    d.text((w // 2 - 50, h - 24), xlabel, fill=(0, 0, 0))
    d.text((8, top - 20), ylabel, fill=(0, 0, 0))
    for i, (name, pts) in enumerate(series.items()):
        color = _COLORS[i % len(_COLORS)]
        line = [xy(t, v) for t, v in pts]
        if len(line) > 1:
            d.line(line, fill=color, width=2)
        for px, py in line:
            d.ellipse([px - 3, py - 3, px + 3, py + 3], fill=color)
        d.rectangle([w - right - 150, top + 10 + 18 * i, w - right - 138, top + 22 + 18 * i], fill=color)
        d.text((w - right - 132, top + 10 + 18 * i), name, fill=(0, 0, 0))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    img.save(path)
    return path
