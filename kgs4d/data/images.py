"""Reading images with clear errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image, UnidentifiedImageError

__all__ = ["read_image"]


def read_image(path: Path, width: int | None = None, height: int | None = None) -> np.ndarray:
    """Read an 8-bit RGB or RGBA image, checking that it exists, decodes and has the expected size.

    Args:
        path: image file.
        width: expected width, or ``None``.
        height: expected height, or ``None``.

    Returns:
        Pixels, [H, W, 3 or 4], uint8.
    """
    if not path.is_file():
        raise FileNotFoundError(f"{path}: image file is missing")
    try:
        with Image.open(path) as im:
            im = im.convert("RGBA" if im.mode in ("RGBA", "LA", "P") else "RGB")
            pixels = np.asarray(im, dtype=np.uint8)
    except (UnidentifiedImageError, OSError) as err:
        raise ValueError(f"{path}: cannot decode image ({err})") from err
    if width is not None and height is not None and pixels.shape[:2] != (height, width):
        raise ValueError(f"{path}: image is {pixels.shape[1]}x{pixels.shape[0]}, expected {width}x{height}")
    return pixels
