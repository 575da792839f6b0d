"""Camera paths for novel views (a circle around the scene, a time sweep) and writing PNG frames, GIF and MP4."""

from __future__ import annotations

import importlib.util
import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from kgs4d.data import Frame, Scene

__all__ = ["look_at", "mp4_available", "orbit_frames", "write_gif", "write_mp4", "write_pngs"]


def look_at(eye: torch.Tensor, target: torch.Tensor, up: torch.Tensor) -> torch.Tensor:
    """World-to-camera viewmat in OpenCV axes of a camera at ``eye`` looking at ``target``, ``up`` up in the image.

    Args:
        eye: camera centre, [3].
        target: point seen at the image centre, [3].
        up: world direction that appears upwards, [3].

    Returns:
        The viewmat, [4, 4].
    """
    fwd = torch.nn.functional.normalize(target - eye, dim=0)
    right = torch.nn.functional.normalize(torch.linalg.cross(fwd, up), dim=0)
    down = torch.linalg.cross(fwd, right)
    rot = torch.stack([right, down, fwd])
    vm = torch.eye(4, dtype=eye.dtype)
    vm[:3, :3] = rot
    vm[:3, 3] = -rot @ eye
    return vm


def orbit_frames(
    scene: Scene, n: int, time: float | None = None, like: Frame | None = None, elevation_deg: float | None = None
) -> list[Frame]:
    """Frames (without images) on a circle around the scene, at the training cameras' mean distance.

    The circle's axis is the mean "up" direction of the training cameras, its centre the middle of the scene
    bounds. With ``time=None`` the time sweeps from 0 to 1 along the path; otherwise it stays at ``time``.

    Args:
        scene: the scene.
        n: number of frames.
        time: fixed time in [0, 1], or ``None`` to sweep.
        like: frame whose intrinsics and size are used (default: the first test frame, else the first train one).
        elevation_deg: elevation above the circle's plane (default: the training cameras' mean).

    Returns:
        The frames.
    """
    ref = like or (scene.test[0] if len(scene.test) else scene.train[0])
    vms = torch.stack([f.viewmat.double() for f in scene.train])
    rot = vms[:, :3, :3]
    centers = -(rot.transpose(-1, -2) @ vms[:, :3, 3:]).squeeze(-1)
    target = (scene.bounds[0].double() + scene.bounds[1].double()) / 2.0
    up = torch.nn.functional.normalize(-rot[:, 1, :].mean(0), dim=0)
    offsets = centers - target
    radius = float(offsets.norm(dim=-1).mean())
    heights = offsets @ up
    if elevation_deg is None:
        el = float(torch.asin((heights / offsets.norm(dim=-1)).clamp(-1, 1)).mean())
    else:
        el = math.radians(elevation_deg)
    e1 = offsets[0] - heights[0] * up
    e1 = torch.nn.functional.normalize(e1 if e1.norm() > 1e-9 else torch.linalg.cross(up, up.roll(1)), dim=0)
    e2 = torch.linalg.cross(up, e1)
    frames = []
    for i in range(n):
        a = 2.0 * math.pi * i / n
        eye = target + radius * (math.cos(el) * (math.cos(a) * e1 + math.sin(a) * e2) + math.sin(el) * up)
        t = (i / max(n - 1, 1)) if time is None else float(time)
        vm = look_at(eye, target, up).float()
        frames.append(Frame(viewmat=vm, K=ref.K.clone(), width=ref.width, height=ref.height, time=t))
    return frames


def _to_uint8(image: torch.Tensor) -> np.ndarray:
    return (image.detach().clamp(0, 1).cpu().numpy() * 255.0).round().astype(np.uint8)


def write_pngs(images: Sequence[torch.Tensor], folder: Path, prefix: str) -> list[Path]:
    """Write images [H, W, 3] in [0, 1] as ``folder/{prefix}_{i:03d}.png``."""
    from PIL import Image

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for i, img in enumerate(images):
        path = folder / f"{prefix}_{i:03d}.png"
        Image.fromarray(_to_uint8(img)).save(path)
        paths.append(path)
    return paths


def write_gif(images: Sequence[torch.Tensor], path: Path, fps: float = 12.0) -> Path:
    """Write images [H, W, 3] in [0, 1] as a looping animated GIF (Pillow)."""
    from PIL import Image

    if not images:
        raise ValueError("write_gif needs at least one image")
    frames = [Image.fromarray(_to_uint8(img)) for img in images]
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    frames[0].save(path, save_all=True, append_images=frames[1:], duration=int(1000 / fps), loop=0)
    return path


def mp4_available() -> bool:
    """Whether MP4 can be written (``imageio`` with ``imageio-ffmpeg``)."""
    return importlib.util.find_spec("imageio_ffmpeg") is not None and importlib.util.find_spec("imageio") is not None


def write_mp4(images: Sequence[torch.Tensor], path: Path, fps: float = 24.0) -> Path:
    """Write images as an MP4 (needs ``imageio-ffmpeg``; see :func:`mp4_available`)."""
    if not mp4_available():
        raise RuntimeError("MP4 output needs the optional package imageio-ffmpeg; write a GIF instead")
    import imageio.v2 as imageio

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not images:
        raise ValueError("write_mp4 needs at least one image")
    # H.264 in yuv420p needs even sizes; a block of 2 (not imageio's 16) keeps 200x200 frames unscaled.
    frames = [_to_uint8(img) for img in images]
    imageio.mimwrite(path, frames, fps=fps, macro_block_size=2)  # type: ignore[arg-type]
    return path
