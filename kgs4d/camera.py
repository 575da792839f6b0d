"""Camera conventions of kgs4d, settled once: OpenCV world-to-camera viewmats, gsplat/COLMAP pixel centres.

kgs4d describes a camera by a world-to-camera ``viewmat`` [4, 4] in OpenCV axes (x right, y down, z forward) and
intrinsics ``K`` [3, 3] in the gsplat / COLMAP pixel convention: pixel ``i`` spans ``[i, i + 1)`` and its centre is
``i + 0.5``. Kornia's pixel grids (:func:`kornia.geometry.create_meshgrid`) put pixel centres at integers; the
half-pixel shift between the two happens in :func:`pixel_centers` and nowhere else.
"""

from __future__ import annotations

import torch
from kornia.core.check import KORNIA_CHECK, KORNIA_CHECK_SHAPE
from kornia.geometry import create_meshgrid
from kornia.geometry.camera import PinholeCamera

__all__ = [
    "OPENGL_TO_OPENCV",
    "from_pinhole_camera",
    "opengl_c2w_to_viewmat",
    "pixel_centers",
    "to_pinhole_camera",
]

OPENGL_TO_OPENCV = (1.0, -1.0, -1.0)
"""Per-axis signs that turn camera axes of OpenGL / Blender (y up, looking along -z) into OpenCV axes."""


def pixel_centers(
    height: int, width: int, device: torch.device | None = None, dtype: torch.dtype = torch.float32
) -> torch.Tensor:
    """Return the continuous image coordinates of every pixel centre in kgs4d's convention.

    This is the one place where Kornia's integer-centred grid meets the half-pixel convention of the splatter.

    Args:
        height: image height H in pixels.
        width: image width W in pixels.
        device: device of the result.
        dtype: floating dtype of the result.

    Returns:
        Coordinates ``(x, y)`` of the pixel centres, ``x = column + 0.5``, ``y = row + 0.5``, [H, W, 2].
    """
    grid = create_meshgrid(height, width, normalized_coordinates=False, device=device, dtype=dtype)
    return grid[0] + 0.5


def opengl_c2w_to_viewmat(c2w: torch.Tensor) -> torch.Tensor:
    """Convert camera-to-world matrices in OpenGL / Blender axes into world-to-camera viewmats in OpenCV axes.

    Args:
        c2w: camera-to-world transforms with y up and the camera looking along -z, [..., 4, 4].

    Returns:
        World-to-camera transforms with y down and the camera looking along +z, [..., 4, 4].
    """
    KORNIA_CHECK_SHAPE(c2w, ["*", "4", "4"])
    flip = c2w.new_tensor((*OPENGL_TO_OPENCV, 1.0))
    return torch.linalg.inv(c2w * flip)


def to_pinhole_camera(viewmats: torch.Tensor, Ks: torch.Tensor, width: int, height: int) -> PinholeCamera:
    """Wrap kgs4d cameras in a Kornia :class:`~kornia.geometry.camera.PinholeCamera`.

    The intrinsics pass unchanged: projection through the returned camera gives continuous coordinates in the
    half-pixel convention of :func:`pixel_centers`.

    Args:
        viewmats: world-to-camera transforms in OpenCV axes, [C, 4, 4].
        Ks: intrinsics, [C, 3, 3].
        width: image width W.
        height: image height H.

    Returns:
        A batch of C pinhole cameras.
    """
    KORNIA_CHECK_SHAPE(viewmats, ["C", "4", "4"])
    KORNIA_CHECK_SHAPE(Ks, ["C", "3", "3"])
    n = viewmats.shape[0]
    intrinsics = torch.eye(4, device=Ks.device, dtype=Ks.dtype).repeat(n, 1, 1)
    intrinsics[:, :3, :3] = Ks
    size = torch.ones(n, device=Ks.device, dtype=Ks.dtype)
    return PinholeCamera(intrinsics, viewmats, size * height, size * width)


def from_pinhole_camera(camera: PinholeCamera) -> tuple[torch.Tensor, torch.Tensor, int, int]:
    """Read kgs4d cameras back from a Kornia :class:`~kornia.geometry.camera.PinholeCamera`.

    Args:
        camera: a batch of C pinhole cameras, all of one image size.

    Returns:
        ``(viewmats [C, 4, 4], Ks [C, 3, 3], width, height)``.

    Raises:
        BaseError: the cameras have different image sizes.
    """
    widths = [int(w) for w in camera.width.reshape(-1).tolist()]
    heights = [int(h) for h in camera.height.reshape(-1).tolist()]
    sizes = sorted(set(zip(widths, heights, strict=True)))
    KORNIA_CHECK(len(sizes) == 1, f"the cameras must share one image size, got (width, height) {sizes}")
    return camera.extrinsics, camera.intrinsics[:, :3, :3], widths[0], heights[0]
