"""Dataset formats by name, and :func:`load_scene`, which picks the format from the files present."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from kgs4d.data.colmap import is_colmap, load_colmap
from kgs4d.data.dnerf import is_dnerf, load_dnerf
from kgs4d.data.frame import Scene
from kgs4d.data.hypernerf import is_hypernerf, load_hypernerf
from kgs4d.data.panoptic import is_panoptic, load_panoptic
from kgs4d.data.validate import DatasetError

__all__ = ["FORMATS", "detect_format", "load_scene"]

FORMATS: dict[str, tuple[Callable[[Path], bool], Callable[..., Scene]]] = {
    "dnerf": (is_dnerf, load_dnerf),
    "hypernerf": (is_hypernerf, load_hypernerf),
    "panoptic": (is_panoptic, load_panoptic),
    "colmap": (is_colmap, load_colmap),
}
"""Format name -> (detector, loader). A detector takes the dataset folder and says whether the format's files are
there; its docstring names them (for the error message). The first match in this order wins."""


def _expects(detector: Callable[[Path], bool]) -> str:
    doc = (detector.__doc__ or "").strip().splitlines()
    return doc[0].rstrip(".") if doc else "its files"


def detect_format(root: Path | str) -> str:
    """The name of the format of a dataset folder, from the files it holds.

    Args:
        root: the dataset folder.

    Returns:
        A key of :data:`FORMATS`.
    """
    root = Path(root)
    if not root.is_dir():
        raise DatasetError(f"{root}: dataset folder does not exist")
    for name, (detect, _) in FORMATS.items():
        if detect(root):
            return name
    expected = "; ".join(f"{name}: {_expects(detect)}" for name, (detect, _) in FORMATS.items())
    raise DatasetError(f"{root}: not a dataset of a known format (expected one of {expected})")


def load_scene(root: Path | str, *, format: str | None = None, **options: Any) -> Scene:
    """Load a dataset of any known format.

    Args:
        root: the dataset folder.
        format: a key of :data:`FORMATS`, or ``None`` to detect it from the files present.
        **options: passed to the format's loader (``downscale``, ``background``, ``cache``, ...).

    Returns:
        The scene.
    """
    name = detect_format(root) if format is None else format
    if name not in FORMATS:
        raise ValueError(f"unknown dataset format {name!r}; known: {sorted(FORMATS)}")
    return FORMATS[name][1](root, **options)
