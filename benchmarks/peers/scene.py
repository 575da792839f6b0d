"""The fixed-seed benchmark scene, in kgs4d's conventions, as plain numpy arrays every peer converts from.

kgs4d's conventions (``docs/conventions.md``): wxyz quaternions, world-to-camera OpenCV viewmat, activated scales
(standard deviations) and opacities in [0, 1], RGB colours, pixel centre of pixel ``i`` at ``i + 0.5`` with the
principal point ``(W / 2, H / 2)``, black background.

The scene is chosen so that the conventions in which the peers differ from kgs4d do not change the image:

- opacities lie in [0.05, 0.95] (``max_opacity``), so ``opacity * exp(-power) < 0.99`` everywhere and the alpha
  clamp (0.99 in kgs4d and gswarp, 0.999 in splax) never acts;
- every centre is at depth > 2, beyond all near planes (0.01 kgs4d and splax, 0.2 gswarp);
- quaternions are unit (gswarp, like Inria's 3DGS, does not normalise them);
- the principal point is the image centre (gswarp only supports a centred one);
- colours are RGB in [0, 1] (no SH evaluation, so no SH clamp convention enters).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

__all__ = ["Scene", "agreement", "make_scene", "parse_size"]


@dataclasses.dataclass(frozen=True)
class Scene:
    """One benchmark scene: N Gaussians in front of one pinhole camera.

    Attributes:
        means: centres, [N, 3] float32.
        quats: unit wxyz quaternions, [N, 4] float32.
        scales: standard deviations (activated), [N, 3] float32.
        opacities: opacities in [0.05, 0.95], [N] float32.
        colors: RGB colours in [0, 1], [N, 3] float32.
        viewmat: world-to-camera OpenCV transform, [4, 4] float32.
        K: intrinsics (pixel centres at ``i + 0.5``), [3, 3] float32.
        width: image width W.
        height: image height H.
        cotangent: fixed random cotangent of the image for the backward, [H, W, 3] float32.
    """

    means: np.ndarray
    quats: np.ndarray
    scales: np.ndarray
    opacities: np.ndarray
    colors: np.ndarray
    viewmat: np.ndarray
    K: np.ndarray
    width: int
    height: int
    cotangent: np.ndarray

    @property
    def n(self) -> int:
        """Number of Gaussians N."""
        return int(self.means.shape[0])


def parse_size(text: str) -> tuple[int, int]:
    """Parse ``"10k@256"`` into ``(10000, 256)`` (N Gaussians, square image side); ``k`` and ``M`` suffixes."""
    try:
        count, side = text.strip().split("@")
        mult = {"k": 1_000, "K": 1_000, "m": 1_000_000, "M": 1_000_000}.get(count[-1], 1)
        n = int(float(count[:-1] if mult > 1 else count) * mult)
        size = int(side)
    except ValueError as err:
        raise ValueError(f"benchmarks/peers/scene.py: bad size {text!r}, expected e.g. '10k@256'") from err
    if n <= 0 or size <= 0:
        raise ValueError(f"benchmarks/peers/scene.py: bad size {text!r}, N and the side must be positive")
    return n, size


def _look_at(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    """World-to-camera OpenCV viewmat looking from ``eye`` at ``target`` with world -y up."""
    z = (target - eye) / np.linalg.norm(target - eye)
    x = np.cross(z, np.array([0.0, -1.0, 0.0]))
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    rot = np.stack([x, y, z])  # rows: camera axes in world coordinates
    view = np.eye(4)
    view[:3, :3] = rot
    view[:3, 3] = -rot @ eye
    return view


def make_scene(n: int, size: int, seed: int = 0, max_opacity: float = 0.95) -> Scene:
    """The benchmark scene: N Gaussians in a cube of side 2 about the origin, seen from about 4 units away.

    The Gaussian size follows the point spacing ``2 / N^(1/3)``, so 10k and 1M Gaussians cover the image alike.

    Args:
        n: number of Gaussians N.
        size: image side (W = H = size).
        seed: numpy seed; the scene is a pure function of ``(n, size, seed, max_opacity)``.
        max_opacity: opacities are uniform in ``[0.05, max_opacity]``; at most 0.35 every pixel with alpha >= 1/255
            lies within 3 sigma, so the peers' tile rules (3.33 sigma ellipse, 3 sigma circle) and kgs4d's (3 sigma
            box) select the same pixels.

    Returns:
        The scene.
    """
    rng = np.random.default_rng(seed)
    means = rng.uniform(-1.0, 1.0, (n, 3))
    quats = rng.normal(size=(n, 4))
    quats /= np.linalg.norm(quats, axis=-1, keepdims=True)
    spacing = 2.0 / n ** (1.0 / 3.0)
    scales = 0.5 * spacing * np.exp(rng.uniform(math.log(0.3), math.log(1.5), (n, 3)))
    if not 0.05 < max_opacity < 0.99:
        raise ValueError(f"benchmarks/peers/scene.py: max_opacity {max_opacity} must lie in (0.05, 0.99)")
    opacities = rng.uniform(0.05, max_opacity, n)
    colors = rng.uniform(0.0, 1.0, (n, 3))
    viewmat = _look_at(np.array([0.6, -0.4, -4.0]), np.zeros(3))
    focal = 0.5 * size / 0.45  # tan(half fov) = 0.45, about 48 degrees
    K = np.array([[focal, 0.0, size / 2.0], [0.0, focal, size / 2.0], [0.0, 0.0, 1.0]])
    cot_rng = np.random.default_rng(seed + 1)
    cotangent = cot_rng.normal(size=(size, size, 3))
    f32 = np.float32
    return Scene(
        means=means.astype(f32),
        quats=quats.astype(f32),
        scales=scales.astype(f32),
        opacities=opacities.astype(f32),
        colors=colors.astype(f32),
        viewmat=viewmat.astype(f32),
        K=K.astype(f32),
        width=size,
        height=size,
        cotangent=cotangent.astype(f32),
    )


def agreement(image: np.ndarray, reference: np.ndarray) -> dict[str, float]:
    """PSNR (peak 1) and absolute differences between two images of the same shape [H, W, 3].

    Args:
        image: the peer's image, [H, W, 3].
        reference: kgs4d's image, [H, W, 3].

    Returns:
        ``psnr_db``, ``max_abs_diff``, ``mean_abs_diff`` and ``frac_pixels_over_1e-3`` (pixels where any
        channel differs by more than 1e-3).
    """
    if image.shape != reference.shape:
        raise ValueError(f"benchmarks/peers/scene.py: image shapes differ, {image.shape} vs {reference.shape}")
    diff = np.abs(image.astype(np.float64) - reference.astype(np.float64))
    mse = float((diff**2).mean())
    return {
        "psnr_db": float("inf") if mse == 0.0 else 10.0 * math.log10(1.0 / mse),
        "max_abs_diff": float(diff.max()),
        "mean_abs_diff": float(diff.mean()),
        "frac_pixels_over_1e-3": float((diff.max(axis=-1) > 1e-3).mean()),
    }
