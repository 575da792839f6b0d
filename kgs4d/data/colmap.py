"""COLMAP sparse models in, kgs4d frames and an initial point cloud out; SfM from a folder of images.

COLMAP's pixel convention is kgs4d's: the centre of the top-left pixel is at ``(0.5, 0.5)``, so a camera's
calibration matrix is used as ``K`` unchanged (tested against ``pycolmap.Camera.img_from_cam``). COLMAP's
``cam_from_world`` is a world-to-camera transform in OpenCV axes (x right, y down, z forward): it is the viewmat.

pycolmap is imported lazily inside the functions that need it: importing it before numpy, torch and PIL
corrupts the heap on the next PNG save. See ``docs/colmap.md``.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Literal

import numpy as np
import torch

from kgs4d.data._common import (
    BoundsLike,
    background_option,
    box_of,
    check_options,
    check_train,
    finish_split,
    make_bounds,
    make_frame,
    scale_intrinsics,
)
from kgs4d.data.frame import Frame, PointCloud, Scene
from kgs4d.data.images import downscaled_size, image_size
from kgs4d.data.validate import DatasetError

if TYPE_CHECKING:
    import pycolmap

__all__ = [
    "IMAGE_SUFFIXES",
    "ColmapError",
    "TimeMode",
    "find_sparse_model",
    "frames_from_reconstruction",
    "is_colmap",
    "load_colmap",
    "read_colmap_model",
    "run_sfm",
    "split_every",
    "undistort_colmap_model",
]

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff")
"""Suffixes (lower case) of the files taken as images."""

TimeMode = Literal["order", "zero"]
"""How frames get their time: ``"order"`` gives ``i / (n - 1)`` in sorted image-name order (a monocular
video), ``"zero"`` gives every frame time 0 (a static scene)."""

_MODEL_FILES = ("cameras", "images", "points3D")
_PINHOLE = ("SIMPLE_PINHOLE", "PINHOLE")
_PINHOLE_FAMILY = ("SIMPLE_RADIAL", "RADIAL", "OPENCV", "FULL_OPENCV")


class ColmapError(DatasetError):
    """A COLMAP model, image folder or SfM run that kgs4d cannot use; the message names the path and the problem."""


def _has_model(folder: Path) -> bool:
    return all((folder / f"{n}.bin").is_file() or (folder / f"{n}.txt").is_file() for n in _MODEL_FILES)


def is_colmap(root: Path) -> bool:
    """A COLMAP project: images/ and a sparse model (cameras, images, points3D as .bin or .txt) in sparse/0 or sparse.

    Args:
        root: the dataset folder.

    Returns:
        Whether the folder holds that layout.
    """
    root = Path(root)
    return (root / "images").is_dir() and (_has_model(root / "sparse" / "0") or _has_model(root / "sparse"))


def find_sparse_model(root: Path) -> Path:
    """The sparse model of a COLMAP project: ``root/sparse/0``, ``root/sparse`` or ``root`` itself.

    Args:
        root: project folder.

    Returns:
        The first of these folders that holds ``cameras``, ``images`` and ``points3D`` (``.bin`` or ``.txt``).
    """
    root = Path(root)
    for folder in (root / "sparse" / "0", root / "sparse", root):
        if _has_model(folder):
            return folder
    raise ColmapError(
        f"{root}: no COLMAP sparse model (cameras, images, points3D as .bin or .txt) in sparse/0, sparse or the "
        "folder itself"
    )


def _read_reconstruction(sparse_dir: Path) -> pycolmap.Reconstruction:
    import pycolmap

    if not _has_model(sparse_dir):
        missing = [n for n in _MODEL_FILES if not any((sparse_dir / f"{n}{s}").is_file() for s in (".bin", ".txt"))]
        raise ColmapError(f"{sparse_dir}: not a COLMAP sparse model, missing {', '.join(missing)} (.bin or .txt)")
    try:
        return pycolmap.Reconstruction(sparse_dir)
    except (ValueError, RuntimeError) as err:
        raise ColmapError(f"{sparse_dir}: cannot read the COLMAP model ({err})") from err


def _is_pinhole(camera: pycolmap.Camera) -> bool:
    """Whether a camera projects exactly like its calibration matrix (a pinhole, or zero distortion)."""
    name = camera.model_name
    return name in _PINHOLE or (name in _PINHOLE_FAMILY and bool(camera.is_undistorted()))


def _distorted_cameras(reconstruction: pycolmap.Reconstruction) -> list[str]:
    return [f"camera {i} ({c.model_name})" for i, c in sorted(reconstruction.cameras.items()) if not _is_pinhole(c)]


def frames_from_reconstruction(
    reconstruction: pycolmap.Reconstruction,
    image_dir: Path,
    *,
    times: TimeMode = "order",
    downscale: int = 1,
    source: str = "model",
) -> tuple[list[Frame], PointCloud]:
    """Frames of the registered images (sorted by name) and the coloured 3D points of a pinhole model.

    Args:
        reconstruction: a pycolmap reconstruction whose cameras have no distortion.
        image_dir: folder holding the images, by the names the model gives them.
        times: how frames get their time, see :data:`TimeMode`.
        downscale: integer factor to shrink images by when they are read; K follows.
        source: what to call the model in error messages (its folder).

    Returns:
        ``(frames, points)``: frames with ``image_path`` set (images are read on access; their headers are
        checked against the cameras' sizes now), and the point cloud (positions [P, 3], colours in [0, 1] [P, 3]).
    """
    distorted = _distorted_cameras(reconstruction)
    if distorted:
        raise ColmapError(
            f"{source}: {', '.join(distorted)} has lens distortion; undistort it first (undistort_colmap_model, "
            "or load_colmap with undistort=True)"
        )
    if times not in ("order", "zero"):
        raise ColmapError(f"times must be 'order' or 'zero', got {times!r}")
    images = sorted((reconstruction.image(i) for i in reconstruction.reg_image_ids()), key=lambda im: im.name)
    if not images:
        raise ColmapError(f"{source}: the model has no registered images")
    missing = [im.name for im in images if not (image_dir / im.name).is_file()]
    if missing:
        raise ColmapError(f"{image_dir}: {len(missing)} of {len(images)} images of {source} are missing: {missing[:3]}")
    camera_index = {cid: i for i, cid in enumerate(sorted({im.camera_id for im in images}))}
    frames = []
    for i, image in enumerate(images):
        camera = reconstruction.camera(image.camera_id)
        path = image_dir / image.name
        size = (int(camera.width), int(camera.height))
        if image_size(path) != size:
            found = image_size(path)
            raise ColmapError(
                f"{path}: image is {found[0]}x{found[1]}, but {source} gives its camera {size[0]}x{size[1]}"
            )
        small = downscaled_size(size[0], size[1], downscale, path)
        K = scale_intrinsics(camera.calibration_matrix(), small[0] / size[0], small[1] / size[1])
        viewmat = np.eye(4)
        viewmat[:3] = image.cam_from_world().matrix()
        time = i / (len(images) - 1) if times == "order" and len(images) > 1 else 0.0
        frames.append(
            make_frame(
                viewmat, K, small, time, camera_id=camera_index[image.camera_id], image_path=path, downscale=downscale
            )
        )
    points = [reconstruction.points3D[pid] for pid in sorted(reconstruction.points3D)]
    xyz = np.array([p.xyz for p in points], dtype=np.float32).reshape(-1, 3)
    rgb = np.array([p.color for p in points], dtype=np.float32).reshape(-1, 3) / 255.0
    return frames, PointCloud(torch.from_numpy(xyz), torch.from_numpy(rgb))


def read_colmap_model(
    sparse_dir: Path, image_dir: Path, *, times: TimeMode = "order"
) -> tuple[list[Frame], PointCloud]:
    """Read a pinhole COLMAP sparse model (binary or text) into frames and a point cloud.

    Args:
        sparse_dir: folder with ``cameras``, ``images`` and ``points3D`` (``.bin`` or ``.txt``).
        image_dir: folder holding the images.
        times: how frames get their time, see :data:`TimeMode`.

    Returns:
        ``(frames, points)``, see :func:`frames_from_reconstruction`.
    """
    sparse_dir, image_dir = Path(sparse_dir), Path(image_dir)
    return frames_from_reconstruction(_read_reconstruction(sparse_dir), image_dir, times=times, source=str(sparse_dir))


def _model_mtime(folder: Path) -> float:
    return max((p.stat().st_mtime for p in folder.iterdir() if p.stem in _MODEL_FILES), default=0.0)


def undistort_colmap_model(sparse_dir: Path, image_dir: Path, output_dir: Path) -> tuple[Path, Path]:
    """Undistort a COLMAP model and its images into pinhole ones with ``pycolmap.undistort_images``.

    An existing result in ``output_dir`` newer than the input model is reused.

    Args:
        sparse_dir: the distorted sparse model.
        image_dir: its images.
        output_dir: where COLMAP writes ``sparse/`` (PINHOLE cameras) and ``images/``.

    Returns:
        ``(undistorted sparse folder, undistorted image folder)``.
    """
    import pycolmap

    sparse_dir, image_dir, output_dir = Path(sparse_dir), Path(image_dir), Path(output_dir)
    out_sparse, out_images = output_dir / "sparse", output_dir / "images"
    _read_reconstruction(sparse_dir)  # clear errors before COLMAP's own
    if not image_dir.is_dir():
        raise ColmapError(f"{image_dir}: image folder does not exist")
    if _has_model(out_sparse) and out_images.is_dir() and _model_mtime(out_sparse) >= _model_mtime(sparse_dir):
        return out_sparse, out_images
    output_dir.mkdir(parents=True, exist_ok=True)
    try:
        pycolmap.undistort_images(output_dir, sparse_dir, image_dir)
    except (ValueError, RuntimeError) as err:
        raise ColmapError(f"{sparse_dir}: undistortion into {output_dir} failed ({err})") from err
    if not _has_model(out_sparse):
        raise ColmapError(f"{output_dir}: undistortion wrote no model")
    return out_sparse, out_images


def split_every(frames: Sequence[Frame], test_every: int | None) -> tuple[list[Frame], list[Frame]]:
    """Split frames into train and test: every ``test_every``-th frame (indices 0, n, 2n, ...) is a test frame.

    This is the ``llffhold`` split of 3D Gaussian splatting (``test_every = 8``); ``None`` or 0 puts every
    frame into train.

    Args:
        frames: frames in order.
        test_every: the hold-out period.

    Returns:
        ``(train, test)``.
    """
    if not test_every:
        return list(frames), []
    if test_every < 2:
        raise ColmapError(f"test_every must be at least 2 (or None), got {test_every}")
    test = [f for i, f in enumerate(frames) if i % test_every == 0]
    train = [f for i, f in enumerate(frames) if i % test_every != 0]
    return train, test


def _default_bounds(frames: Sequence[Frame], points: PointCloud) -> np.ndarray:
    """Axis-aligned box ``[2, 3]`` of the points, or of the camera centres when there are no points."""
    if points.points.shape[0] > 0:
        return box_of(points.points.double().numpy())
    centres = [-(f.viewmat[:3, :3].T @ f.viewmat[:3, 3]).double().numpy() for f in frames]
    return box_of(np.stack(centres), pad=0.1)


def load_colmap(
    root: Path | str,
    *,
    downscale: int = 1,
    background: str = "white",
    cache: bool = True,
    bounds: BoundsLike | None = None,
    sparse_dir: Path | None = None,
    image_dir: Path | None = None,
    test_every: int | None = 8,
    times: TimeMode = "order",
    undistort: bool = True,
    undistorted_dir: Path | None = None,
) -> Scene:
    """Load a COLMAP project as a :class:`~kgs4d.data.frame.Scene`.

    The standard layout is ``root/images/`` with ``root/sparse/0/`` (or ``root/sparse/``). A model whose
    cameras have distortion is undistorted into ``undistorted_dir`` (``root/undistorted`` by default; reused
    when newer than the model) and the undistorted model and images are read.

    Args:
        root: project folder.
        downscale: integer factor to shrink images by; K follows.
        background: ``"white"``, ``"black"`` or ``"random"`` (COLMAP images have no alpha: it only shows where
            the render is empty).
        cache: read every image once now instead of on access.
        bounds: scene box ``(min, max)``; default the box of the model's points.
        sparse_dir: the sparse model, found by :func:`find_sparse_model` when ``None``.
        image_dir: the images, ``root/images`` when ``None``.
        test_every: every ``test_every``-th image (sorted by name) goes to the test split; ``None`` for none.
        times: how frames get their time, see :data:`TimeMode`.
        undistort: undistort a model with distortion; when ``False`` such a model raises :class:`ColmapError`.
        undistorted_dir: where to write the undistorted model and images.

    Returns:
        The scene: train and test frames (val empty), the model's points as initial point cloud and their box.
    """
    root = check_options(root, downscale, background)
    sparse = Path(sparse_dir) if sparse_dir is not None else find_sparse_model(root)
    images = Path(image_dir) if image_dir is not None else root / "images"
    if not images.is_dir():
        raise ColmapError(f"{images}: image folder does not exist (pass image_dir)")
    reconstruction = _read_reconstruction(sparse)
    if _distorted_cameras(reconstruction):
        if not undistort:
            raise ColmapError(
                f"{sparse}: {', '.join(_distorted_cameras(reconstruction))} has lens distortion and undistort=False"
            )
        sparse, images = undistort_colmap_model(sparse, images, Path(undistorted_dir or root / "undistorted"))
        reconstruction = _read_reconstruction(sparse)
    frames, points = frames_from_reconstruction(
        reconstruction, images, times=times, downscale=downscale, source=str(sparse)
    )
    train, test = split_every(frames, test_every)
    check_train(train, sparse)
    return Scene(
        root=root,
        train=finish_split(train, cache),
        val=[],
        test=finish_split(test, cache),
        bounds=make_bounds(bounds, _default_bounds(frames, points)),
        points=points,
        background=background_option(background),
    )


def run_sfm(
    image_dir: Path,
    work_dir: Path,
    *,
    camera_model: str | None = None,
    intrinsics: torch.Tensor | np.ndarray | None = None,
    single_camera: bool = True,
    matcher: Literal["exhaustive", "sequential"] = "exhaustive",
    min_registered: float | int = 0.8,
    max_image_size: int = 1600,
    undistort: bool = True,
    seed: int = 0,
    num_threads: int = -1,
) -> Path:
    """Structure from motion on the CPU with pycolmap: SIFT features, matching, incremental mapping, undistortion.

    The database and models go to ``work_dir`` (``database.db``, ``sparse/<k>/``; ``undistorted/`` when the
    model has distortion); earlier results there are replaced. The model with the most registered images is
    ``sparse/0``, the one :func:`load_colmap` finds in ``work_dir``. With known ``intrinsics`` the camera is a
    ``PINHOLE`` (or ``SIMPLE_PINHOLE``) held fixed by the mapper; without, COLMAP estimates a ``SIMPLE_RADIAL``
    camera by default, and the model is undistorted to ``PINHOLE`` at the end.

    Args:
        image_dir: folder of images (files with a suffix of :data:`IMAGE_SUFFIXES`, not searched recursively).
        work_dir: output folder.
        camera_model: a COLMAP camera model name, ``None`` for ``PINHOLE`` with intrinsics, else
            ``SIMPLE_RADIAL``.
        intrinsics: known calibration matrix ``K`` [3, 3] in COLMAP's (= kgs4d's) pixel convention, to fix.
        single_camera: every image shares one camera (a video); otherwise one camera per image.
        matcher: ``"exhaustive"`` (every pair; up to a few hundred images) or ``"sequential"`` (neighbours in
            name order; long videos).
        min_registered: images the model must register: an int count, or a float fraction of the images.
        max_image_size: images are downscaled to this largest side for feature extraction.
        undistort: undistort a model with distortion (the returned model is then ``PINHOLE``).
        seed: random seed of RANSAC and the mapper.
        num_threads: CPU threads, -1 for all.

    Returns:
        The folder of the sparse model (the undistorted one when undistortion ran; its images lie in the
        sibling ``images/``).
    """
    from kgs4d.data._sfm import run_sfm as _run_sfm

    return _run_sfm(
        Path(image_dir),
        Path(work_dir),
        camera_model=camera_model,
        intrinsics=intrinsics,
        single_camera=single_camera,
        matcher=matcher,
        min_registered=min_registered,
        max_image_size=max_image_size,
        undistort=undistort,
        seed=seed,
        num_threads=num_threads,
    )
