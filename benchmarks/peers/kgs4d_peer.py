"""kgs4d's own splatter on the benchmark scene, with the same closure interface as the peers.

The scene is already in kgs4d's conventions, so nothing is converted: ``kgs4d.rasterize.rasterization`` with its
defaults (eps2d 0.3, near 0.01, 3 sigma radii, classic mode, black background) except 8x8 tiles, the setting the
trainer renders with on CPU (the image does not depend on the tile size).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from benchmarks.peers.scene import Scene

__all__ = ["prepare", "setup"]

_ARGS = ("means", "quats", "scales", "opacities", "colors")


def setup() -> dict[str, Any]:
    """Import kgs4d's splatter; returns the settings to report."""
    import torch

    import kgs4d.rasterize  # noqa: F401

    return {
        "torch": torch.__version__,
        "torch_threads": torch.get_num_threads(),
        "torch_interop_threads": torch.get_num_interop_threads(),
        "entry_points": "kgs4d.rasterize.rasterization (defaults, tile_size=8)",
    }


def prepare(scene: Scene) -> tuple[Any, Any]:
    """Build forward and forward+backward closures of kgs4d on the scene.

    Args:
        scene: the benchmark scene.

    Returns:
        ``(forward, forward_backward)``: ``forward()`` returns the image [H, W, 3] as numpy (under ``no_grad``);
        ``forward_backward()`` returns the gradients of ``sum(image * cotangent)`` for means, quats, scales,
        opacities, colors as numpy.
    """
    import torch

    from kgs4d.rasterize import rasterization

    base = {k: torch.from_numpy(getattr(scene, k)) for k in _ARGS}
    viewmats = torch.from_numpy(scene.viewmat)[None]
    Ks = torch.from_numpy(scene.K)[None]
    cot = torch.from_numpy(scene.cotangent)

    def _render(p: dict[str, torch.Tensor]) -> torch.Tensor:
        colors, _, _ = rasterization(
            p["means"],
            p["quats"],
            p["scales"],
            p["opacities"],
            p["colors"],
            viewmats,
            Ks,
            scene.width,
            scene.height,
            tile_size=8,
        )
        return colors[0]

    def forward() -> np.ndarray:
        with torch.no_grad():
            return _render(base).numpy()

    def forward_backward() -> dict[str, np.ndarray]:
        params = {k: v.clone().requires_grad_(True) for k, v in base.items()}
        (_render(params) * cot).sum().backward()
        return {k: v.grad.numpy() for k, v in params.items() if v.grad is not None}

    return forward, forward_backward
