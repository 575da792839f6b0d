"""A plain-text progress bar (no dependency) and a JSONL log."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, TextIO

__all__ = ["JsonlLog", "ProgressBar"]


class ProgressBar:
    """One self-overwriting line: ``[#####.....] step/total loss psnr gaussians it/s``.

    Args:
        total: number of steps.
        stream: where to write (``None`` disables output).
        width: characters of the bar.
    """

    def __init__(self, total: int, stream: TextIO | None, width: int = 24) -> None:
        self.total = total
        self.stream = stream
        self.width = width

    def update(self, step: int, **values: float) -> str:
        """Redraw the line for ``step`` with the given values; returns the line."""
        filled = int(self.width * step / max(self.total, 1))
        parts = [f"[{'#' * filled}{'.' * (self.width - filled)}] {step}/{self.total}"]
        for key, value in values.items():
            parts.append(f"{key} {_fmt(value)}")
        line = " ".join(parts)
        if self.stream is not None:
            self.stream.write("\r" + line)
            self.stream.flush()
        return line

    def close(self) -> None:
        """End the line."""
        if self.stream is not None:
            self.stream.write("\n")
            self.stream.flush()


def _fmt(value: float) -> str:
    if isinstance(value, int):
        return str(value)
    if not math.isfinite(value):
        return str(value)
    return f"{value:.4g}"


class JsonlLog:
    """Appends one JSON object per line to a file (created with its folder).

    Args:
        path: the log file.
    """

    def __init__(self, path: Path) -> None:
        self.path = path
        path.parent.mkdir(parents=True, exist_ok=True)

    def write(self, record: dict[str, Any]) -> None:
        """Append a record (non-finite floats become ``null``)."""
        clean = {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in record.items()}
        with self.path.open("a", encoding="utf-8") as f:
            f.write(json.dumps(clean) + "\n")

    def read(self) -> list[dict[str, Any]]:
        """All records so far."""
        if not self.path.is_file():
            return []
        return [json.loads(line) for line in self.path.read_text(encoding="utf-8").splitlines() if line.strip()]
