"""LPIPS, only when the optional ``lpips`` package and its backbone weights are already on this machine.

Nothing is downloaded at run time: :func:`lpips_status` says whether LPIPS can run and why not, and
:class:`LpipsScorer` raises :class:`LpipsUnavailableError` with that reason instead of reaching the network.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import torch

from kgs4d.eval.metrics import to_bchw

__all__ = ["LPIPS_BACKBONE_FILES", "LpipsScorer", "LpipsUnavailableError", "lpips_status"]

LPIPS_BACKBONE_FILES = {
    "alex": "alexnet-owt-7be5be79.pth",
    "vgg": "vgg16-397923af.pth",
    "squeeze": "squeezenet1_1-b8a52dc0.pth",
}
"""torchvision checkpoint file each LPIPS backbone loads from the torch hub cache."""


class LpipsUnavailableError(RuntimeError):
    """LPIPS cannot run here without a download (the package or its weights are missing)."""


def lpips_status(net: str = "vgg") -> tuple[bool, str]:
    """Whether LPIPS with backbone ``net`` can run offline, and a reason when it cannot.

    Args:
        net: backbone name, ``"alex"``, ``"vgg"`` or ``"squeeze"``.

    Returns:
        ``(available, reason)``; the reason is empty when available.
    """
    if net not in LPIPS_BACKBONE_FILES:
        return False, f"unknown LPIPS backbone {net!r}, expected one of {sorted(LPIPS_BACKBONE_FILES)}"
    spec = importlib.util.find_spec("lpips")
    if spec is None or spec.origin is None:
        return False, "the optional package 'lpips' is not installed (pip install lpips)"
    lin = Path(spec.origin).parent / "weights" / "v0.1" / f"{net}.pth"
    if not lin.is_file():
        return False, f"LPIPS linear-layer weights are missing: {lin}"
    backbone = Path(torch.hub.get_dir()) / "checkpoints" / LPIPS_BACKBONE_FILES[net]
    if not backbone.is_file():
        return False, f"LPIPS backbone weights are not cached locally (no download at run time): {backbone}"
    return True, ""


class LpipsScorer:
    """LPIPS distance between channels-last images in [0, 1] (lower is better).

    Args:
        net: backbone name.
        device: device to run on.

    Raises:
        LpipsUnavailableError: when the package or its weights are not present locally.
    """

    def __init__(self, net: str = "vgg", device: torch.device | str = "cpu") -> None:
        ok, reason = lpips_status(net)
        if not ok:
            raise LpipsUnavailableError(reason)
        import lpips

        self.net = net
        self._model = lpips.LPIPS(net=net, verbose=False).to(device).eval()

    @torch.no_grad()
    def __call__(self, image: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        """Score renders against ground truth.

        Args:
            image: renders, [..., H, W, 3].
            target: ground truth, [..., H, W, 3].

        Returns:
            LPIPS of each image, [...].
        """
        x = to_bchw(image) * 2.0 - 1.0
        y = to_bchw(target) * 2.0 - 1.0
        return self._model(x, y).reshape(image.shape[:-3])
