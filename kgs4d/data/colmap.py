"""COLMAP sparse models in, kgs4d frames and an initial point cloud out; SfM from a folder of images.

COLMAP's pixel convention is kgs4d's: the centre of the top-left pixel is at ``(0.5, 0.5)``, so a camera's
calibration matrix is used as ``K`` unchanged (tested against ``pycolmap.Camera.img_from_cam``). COLMAP's
``cam_from_world`` is a world-to-camera transform in OpenCV axes (x right, y down, z forward): it is the viewmat.

pycolmap is imported lazily inside the functions that need it: importing it before numpy, torch and PIL
corrupts the heap on the next PNG save. See ``docs/colmap.md``.
"""

from __future__ import annotations

import json
import re
import shutil
import warnings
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
from kgs4d.data.images import downscaled_size, image_size, read_image
from kgs4d.data.validate import DatasetError, check_pose

if TYPE_CHECKING:
    import pycolmap

__all__ = [
    "IMAGE_SUFFIXES",
    "ColmapError",
    "TimeMode",
    "find_sparse_model",
    "frames_from_reconstruction",
    "is_colmap",
    "list_images",
    "load_colmap",
    "read_colmap_model",
    "run_sfm",
    "split_every",
    "undistort_colmap_model",
]

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff")
"""Suffixes (lower case) of the files taken as images."""

TimeMode = Literal["order", "zero"]
"""How frames get their time: ``"order"`` gives the image at place ``i`` of the ``n`` images of the image folder
(in :func:`list_images` order) the time ``i / (n - 1)`` (a monocular video), ``"zero"`` gives every frame time 0
(a static scene)."""

_MODEL_FILES = ("cameras", "images", "points3D")
_MIN_RECORD_BYTES = (48, 73, 51)
"""Smallest record of ``cameras.bin`` (3 parameters), ``images.bin`` (an empty name, no 2D points) and
``points3D.bin`` (an empty track)."""
_UNDISTORT_STAMP = "kgs4d_undistort.json"
_PINHOLE = ("SIMPLE_PINHOLE", "PINHOLE")
_PINHOLE_FAMILY = ("SIMPLE_RADIAL", "RADIAL", "OPENCV", "FULL_OPENCV")


class ColmapError(DatasetError):
    """A COLMAP model, image folder or SfM run that kgs4d cannot use; the message names the path and the problem."""


def _natural_key(name: str) -> tuple[str, str]:
    """Sort key comparing runs of digits as numbers, so that ``frame_2`` comes before ``frame_10``."""
    return re.sub("[0-9]+", lambda digits: digits.group().rjust(20, "0"), name), name


def list_images(image_dir: Path) -> list[str]:
    """Names of the image files directly inside a folder (hidden files left out), in natural order.

    Natural order compares runs of digits as numbers: ``frame_2`` comes before ``frame_10``.

    Args:
        image_dir: the folder.

    Returns:
        File names with a suffix of :data:`IMAGE_SUFFIXES`.
    """
    if not image_dir.is_dir():
        raise ColmapError(f"{image_dir}: image folder does not exist")
    names = [
        p.name
        for p in image_dir.iterdir()
        if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES and not p.name.startswith(".")
    ]
    if not names:
        raise ColmapError(f"{image_dir}: no images ({', '.join(IMAGE_SUFFIXES)}) in the folder")
    return sorted(names, key=_natural_key)


def _has_model(folder: Path) -> bool:
    return all((folder / f"{n}.bin").is_file() or (folder / f"{n}.txt").is_file() for n in _MODEL_FILES)


def _numbered_models(root: Path) -> list[Path]:
    """The folders ``root/sparse/<k>`` (``k`` a number) that hold a model, by ``k``."""
    sparse = root / "sparse"
    if not sparse.is_dir():
        return []
    found = [p for p in sparse.iterdir() if re.fullmatch("[0-9]+", p.name) and _has_model(p)]
    return sorted(found, key=lambda p: int(p.name))


def is_colmap(root: Path) -> bool:
    """A COLMAP project: images/ and a model (cameras, images, points3D .bin or .txt) in sparse/<k> or sparse.

    Args:
        root: the dataset folder.

    Returns:
        Whether the folder holds that layout.
    """
    root = Path(root)
    return (root / "images").is_dir() and (bool(_numbered_models(root)) or _has_model(root / "sparse"))


def find_sparse_model(root: Path) -> Path:
    """The sparse model of a COLMAP project: the largest ``root/sparse/<k>``, else ``root/sparse`` or ``root``.

    COLMAP numbers the models of one run in the order it makes them, not by size: of several ``sparse/<k>``
    the one that registers the most images is taken (the lowest ``k`` of a tie), with a warning naming the sizes.

    Args:
        root: project folder.

    Returns:
        The folder of the model, which holds ``cameras``, ``images`` and ``points3D`` (``.bin`` or ``.txt``).
    """
    root = Path(root)
    numbered = _numbered_models(root)
    if len(numbered) > 1:
        sizes = {folder: _read_reconstruction(folder).num_reg_images() for folder in numbered}
        best = max(numbered, key=lambda folder: sizes[folder])
        listed = ", ".join(f"sparse/{folder.name} {n}" for folder, n in sizes.items())
        warnings.warn(
            f"{root / 'sparse'}: {len(numbered)} models, registering {listed} images; reading sparse/{best.name}, "
            "the largest (pass sparse_dir to choose another)",
            stacklevel=3,  # the caller of load_colmap
        )
        return best
    for folder in (*numbered, root / "sparse", root):
        if _has_model(folder):
            return folder
    raise ColmapError(
        f"{root}: no COLMAP sparse model (cameras, images, points3D as .bin or .txt) in sparse/<k>, sparse or the "
        "folder itself"
    )


def _check_binary_sizes(sparse_dir: Path) -> None:
    """Check the record count in the header of each binary model file against the file's size.

    pycolmap reads on past the end of a truncated file, and may then try to allocate gigabytes.
    """
    paths = [sparse_dir / f"{n}.bin" for n in _MODEL_FILES]
    if not all(path.is_file() for path in paths):
        return  # COLMAP reads the text files then
    for path, record in zip(paths, _MIN_RECORD_BYTES, strict=True):
        size = path.stat().st_size
        with path.open("rb") as f:
            header = f.read(8)
        count = int.from_bytes(header, "little") if len(header) == 8 else None
        if count is None or 8 + count * record > size:
            announced = f"the {count} records its header announces" if count is not None else "its header"
            raise ColmapError(f"{path}: the file ({size} bytes) is too short for {announced}; is it truncated?")


def _read_reconstruction(sparse_dir: Path) -> pycolmap.Reconstruction:
    import pycolmap

    if not _has_model(sparse_dir):
        missing = [n for n in _MODEL_FILES if not any((sparse_dir / f"{n}{s}").is_file() for s in (".bin", ".txt"))]
        raise ColmapError(f"{sparse_dir}: not a COLMAP sparse model, missing {', '.join(missing)} (.bin or .txt)")
    _check_binary_sizes(sparse_dir)
    try:
        return pycolmap.Reconstruction(sparse_dir)
    except Exception as err:  # pycolmap raises ValueError, IndexError, MemoryError, ... on a bad model
        raise ColmapError(f"{sparse_dir}: cannot read the COLMAP model ({type(err).__name__}: {err})") from err


def _is_pinhole(camera: pycolmap.Camera) -> bool:
    """Whether a camera projects exactly like its calibration matrix (a pinhole, or zero distortion)."""
    name = camera.model_name
    return name in _PINHOLE or (name in _PINHOLE_FAMILY and bool(camera.is_undistorted()))


def _distorted_cameras(reconstruction: pycolmap.Reconstruction) -> list[str]:
    return [f"camera {i} ({c.model_name})" for i, c in sorted(reconstruction.cameras.items()) if not _is_pinhole(c)]


def _registered_images(reconstruction: pycolmap.Reconstruction, source: str) -> list[pycolmap.Image]:
    """The registered images of a model, in natural name order."""
    images = [reconstruction.image(i) for i in reconstruction.reg_image_ids()]
    if not images:
        raise ColmapError(f"{source}: the model has no registered images")
    return sorted(images, key=lambda im: _natural_key(im.name))


def _check_images(
    reconstruction: pycolmap.Reconstruction, image_dir: Path, source: str, *, decode: bool = False
) -> list[pycolmap.Image]:
    """Check the files of the registered images: each exists, has its camera's size and, with ``decode``, decodes.

    Returns:
        The registered images, in natural name order.
    """
    images = _registered_images(reconstruction, source)
    missing = [im.name for im in images if not (image_dir / im.name).is_file()]
    if missing:
        raise ColmapError(f"{image_dir}: {len(missing)} of {len(images)} images of {source} are missing: {missing[:3]}")
    for image in images:
        camera = reconstruction.camera(image.camera_id)
        path, size = image_dir / image.name, (int(camera.width), int(camera.height))
        try:
            found = image_size(path)
            if decode and found == size:
                read_image(path)
        except DatasetError as err:
            raise ColmapError(str(err)) from None
        if found != size:
            raise ColmapError(
                f"{path}: image is {found[0]}x{found[1]}, but {source} gives its camera {size[0]}x{size[1]}"
            )
    return images


def _calibration(camera: pycolmap.Camera, source: str) -> np.ndarray:
    """A camera's calibration matrix, checked to be finite with ``fx, fy > 0``."""
    K = np.asarray(camera.calibration_matrix(), dtype=np.float64)
    if not np.isfinite(K).all() or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise ColmapError(
            f"{source}: camera {camera.camera_id} has the calibration matrix {K.tolist()}; it must be finite with "
            "fx, fy > 0"
        )
    return K


def _point_cloud(reconstruction: pycolmap.Reconstruction, source: str) -> PointCloud:
    ids = sorted(reconstruction.points3D)
    points = [reconstruction.points3D[pid] for pid in ids]
    xyz = np.array([p.xyz for p in points], dtype=np.float32).reshape(-1, 3)
    bad = np.flatnonzero(~np.isfinite(xyz).all(axis=1))
    if bad.size:
        raise ColmapError(f"{source}: {bad.size} of {len(ids)} points3D are not finite (point {ids[bad[0]]})")
    rgb = np.array([p.color for p in points], dtype=np.float32).reshape(-1, 3) / 255.0
    return PointCloud(torch.from_numpy(xyz), torch.from_numpy(rgb))


def frames_from_reconstruction(
    reconstruction: pycolmap.Reconstruction,
    image_dir: Path,
    *,
    times: TimeMode = "order",
    downscale: int = 1,
    source: str = "model",
    names: Sequence[str] | None = None,
) -> tuple[list[Frame], PointCloud]:
    """Frames of the registered images (in natural name order) and the coloured 3D points of a pinhole model.

    Args:
        reconstruction: a pycolmap reconstruction whose cameras have no distortion.
        image_dir: folder holding the images, by the names the model gives them.
        times: how frames get their time, see :data:`TimeMode`.
        downscale: integer factor to shrink images by when they are read; K follows.
        source: what to call the model in error messages (its folder).
        names: the files of the image folder (:func:`list_images`) for ``times="order"``: a frame's time is its
            image's place among them (and the registered images), so that images that did not register leave
            gaps instead of shifting the times of later frames. ``None``: the registered images alone.

    Returns:
        ``(frames, points)``: frames with ``image_path`` set (images are read on access; their headers are
        checked against the cameras' sizes now), and the point cloud (positions [P, 3], colours in [0, 1] [P, 3]).
        Poses must be finite and rigid, intrinsics finite with ``fx, fy > 0`` and points finite.
    """
    distorted = _distorted_cameras(reconstruction)
    if distorted:
        raise ColmapError(
            f"{source}: {', '.join(distorted)} has lens distortion; undistort it first (undistort_colmap_model, "
            "or load_colmap with undistort=True)"
        )
    if times not in ("order", "zero"):
        raise ColmapError(f"times must be 'order' or 'zero', got {times!r}")
    images = _check_images(reconstruction, image_dir, source)
    place = {name: i for i, name in enumerate(sorted({*(names or ()), *(im.name for im in images)}, key=_natural_key))}
    camera_index = {cid: i for i, cid in enumerate(sorted({im.camera_id for im in images}))}
    calibration = {cid: _calibration(reconstruction.camera(cid), source) for cid in camera_index}
    frames = []
    for image in images:
        camera = reconstruction.camera(image.camera_id)
        path = image_dir / image.name
        size = (int(camera.width), int(camera.height))
        small = downscaled_size(size[0], size[1], downscale, path)
        K = scale_intrinsics(calibration[image.camera_id], small[0] / size[0], small[1] / size[1])
        viewmat = np.eye(4)
        viewmat[:3] = image.cam_from_world().matrix()
        try:
            check_pose(viewmat, Path(source), f"cam_from_world of image {image.name}")
        except DatasetError as err:
            raise ColmapError(str(err)) from None
        time = place[image.name] / (len(place) - 1) if times == "order" and len(place) > 1 else 0.0
        frames.append(
            make_frame(
                viewmat, K, small, time, camera_id=camera_index[image.camera_id], image_path=path, downscale=downscale
            )
        )
    return frames, _point_cloud(reconstruction, source)


def read_colmap_model(
    sparse_dir: Path, image_dir: Path, *, times: TimeMode = "order"
) -> tuple[list[Frame], PointCloud]:
    """Read a pinhole COLMAP sparse model (binary or text) into frames and a point cloud.

    Args:
        sparse_dir: folder with ``cameras``, ``images`` and ``points3D`` (``.bin`` or ``.txt``).
        image_dir: folder holding the images; for ``times="order"`` a frame's time is its place among them.
        times: how frames get their time, see :data:`TimeMode`.

    Returns:
        ``(frames, points)``, see :func:`frames_from_reconstruction`.
    """
    sparse_dir, image_dir = Path(sparse_dir), Path(image_dir)
    reconstruction = _read_reconstruction(sparse_dir)
    return frames_from_reconstruction(
        reconstruction, image_dir, times=times, source=str(sparse_dir), names=list_images(image_dir)
    )


def _file_stamp(path: Path) -> list[int] | None:
    try:
        stat = path.stat()
    except OSError:
        return None
    return [stat.st_size, stat.st_mtime_ns]


def _undistortion_key(sparse_dir: Path, image_dir: Path, names: Sequence[str]) -> dict[str, object]:
    """What an undistortion is made from: the folders, and the size and modification time of each input file."""
    model = sorted(p for p in sparse_dir.iterdir() if p.stem in (*_MODEL_FILES, "rigs", "frames") and p.is_file())
    return {
        "sparse_dir": str(sparse_dir.resolve()),
        "image_dir": str(image_dir.resolve()),
        "model": {p.name: _file_stamp(p) for p in model},
        "images": {name: _file_stamp(image_dir / name) for name in names},
    }


def _stamp_matches(stamp: Path, key: dict[str, object]) -> bool:
    try:
        return bool(json.loads(stamp.read_text(encoding="utf-8")) == key)
    except (OSError, ValueError):
        return False


def _clear_undistortion(output_dir: Path, sparse_dir: Path, image_dir: Path) -> None:
    """Remove an earlier undistortion from ``output_dir``, refusing when that would remove its inputs."""
    (output_dir / _UNDISTORT_STAMP).unlink(missing_ok=True)
    for out, source in ((output_dir / "sparse", sparse_dir), (output_dir / "images", image_dir)):
        if source.resolve().is_relative_to(out.resolve()):
            raise ColmapError(f"{output_dir}: undistorting into it would overwrite its input {source}")
        shutil.rmtree(out, ignore_errors=True)


def undistort_colmap_model(sparse_dir: Path, image_dir: Path, output_dir: Path) -> tuple[Path, Path]:
    """Undistort a COLMAP model and its images into pinhole ones with ``pycolmap.undistort_images``.

    The images of the registered images are checked first: each must exist, have its camera's size and decode
    (COLMAP aborts the process on a size mismatch and writes black images for files it cannot decode). The
    output holds a stamp, ``kgs4d_undistort.json``, of the input folders and the sizes and modification times of
    the model files and images; an output is reused only when its stamp matches the inputs and it holds every
    image, else it is removed and made again.

    Args:
        sparse_dir: the distorted sparse model.
        image_dir: its images.
        output_dir: where COLMAP writes ``sparse/`` (PINHOLE cameras) and ``images/``.

    Returns:
        ``(undistorted sparse folder, undistorted image folder)``.
    """
    import pycolmap

    sparse_dir, image_dir, output_dir = Path(sparse_dir), Path(image_dir), Path(output_dir)
    out_sparse, out_images, stamp = output_dir / "sparse", output_dir / "images", output_dir / _UNDISTORT_STAMP
    reconstruction = _read_reconstruction(sparse_dir)  # clear errors before COLMAP's own
    if not image_dir.is_dir():
        raise ColmapError(f"{image_dir}: image folder does not exist")
    names = [im.name for im in _registered_images(reconstruction, str(sparse_dir))]
    key = _undistortion_key(sparse_dir, image_dir, names)
    if _stamp_matches(stamp, key) and _has_model(out_sparse) and all((out_images / n).is_file() for n in names):
        return out_sparse, out_images
    _check_images(reconstruction, image_dir, str(sparse_dir), decode=True)
    _clear_undistortion(output_dir, sparse_dir, image_dir)
    output_dir.mkdir(parents=True, exist_ok=True)
    try:
        pycolmap.undistort_images(output_dir, sparse_dir, image_dir)
    except Exception as err:  # pycolmap's errors, whatever their type
        raise ColmapError(f"{sparse_dir}: undistortion into {output_dir} failed ({type(err).__name__}: {err})") from err
    if not _has_model(out_sparse):
        raise ColmapError(f"{output_dir}: undistortion wrote no model")
    missing = [n for n in names if not (out_images / n).is_file()]
    if missing:
        raise ColmapError(
            f"{image_dir / missing[0]}: COLMAP's undistortion wrote no image for it into {out_images} "
            f"({len(missing)} of {len(names)} images missing; see its log)"
        )
    stamp.write_text(json.dumps(key), encoding="utf-8")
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


def _warn_unregistered(
    names: Sequence[str], reconstruction: pycolmap.Reconstruction, image_dir: Path, sparse: Path
) -> None:
    registered = {reconstruction.image(i).name for i in reconstruction.reg_image_ids()}
    left_out = [name for name in names if name not in registered]
    if left_out:
        more = ", ..." if len(left_out) > 3 else ""
        warnings.warn(
            f"{image_dir}: {len(left_out)} of {len(names)} images are not registered in {sparse} and are left out "
            f"({', '.join(left_out[:3])}{more})",
            stacklevel=3,
        )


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

    The standard layout is ``root/images/`` with ``root/sparse/<k>/`` (the largest of them, see
    :func:`find_sparse_model`) or ``root/sparse/``. A model whose cameras have distortion is undistorted into
    ``undistorted_dir`` (``root/undistorted`` by default; reused while made from the same files, see
    :func:`undistort_colmap_model`) and the undistorted model and images are read. Images of the image folder
    that the model does not register are left out, with a warning.

    Args:
        root: project folder.
        downscale: integer factor to shrink images by; K follows.
        background: ``"white"``, ``"black"`` or ``"random"`` (COLMAP images have no alpha: it only shows where
            the render is empty).
        cache: read every image once now instead of on access.
        bounds: scene box ``(min, max)``; default the box of the model's points. A model without points (known
            poses, not triangulated) needs it: the scene then has no point cloud.
        sparse_dir: the sparse model, found by :func:`find_sparse_model` when ``None``.
        image_dir: the images, ``root/images`` when ``None``.
        test_every: every ``test_every``-th registered image (in name order) goes to the test split; ``None``
            for none.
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
    names = list_images(images)
    reconstruction = _read_reconstruction(sparse)
    if bounds is None and reconstruction.num_points3D() == 0:
        raise ColmapError(
            f"{sparse}: the model has no 3D points; triangulate it (colmap point_triangulator) or pass "
            "bounds=(min, max)"
        )
    _warn_unregistered(names, reconstruction, images, sparse)
    if _distorted_cameras(reconstruction):
        if not undistort:
            raise ColmapError(
                f"{sparse}: {', '.join(_distorted_cameras(reconstruction))} has lens distortion and undistort=False"
            )
        sparse, images = undistort_colmap_model(sparse, images, Path(undistorted_dir or root / "undistorted"))
        reconstruction = _read_reconstruction(sparse)
    frames, points = frames_from_reconstruction(
        reconstruction, images, times=times, downscale=downscale, source=str(sparse), names=names
    )
    train, test = split_every(frames, test_every)
    check_train(train, sparse)
    return Scene(
        root=root,
        train=finish_split(train, cache),
        val=[],
        test=finish_split(test, cache),
        bounds=make_bounds(bounds, bounds if bounds is not None else box_of(points.points.double().numpy())),
        points=points if points.points.shape[0] else None,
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
    camera by default, and the model is undistorted to ``PINHOLE`` at the end. The arguments and the images are
    checked before anything in ``work_dir`` is replaced.

    Args:
        image_dir: folder of at least 3 images (:func:`list_images`: files with a suffix of
            :data:`IMAGE_SUFFIXES`, not hidden, not searched recursively).
        work_dir: output folder.
        camera_model: a COLMAP camera model name, ``None`` for ``PINHOLE`` with intrinsics, else
            ``SIMPLE_RADIAL``.
        intrinsics: known calibration matrix ``K`` [3, 3] in COLMAP's (= kgs4d's) pixel convention, to fix.
        single_camera: every image shares one camera (a video; the images must have one size); otherwise one
            camera per image.
        matcher: ``"exhaustive"`` (every pair; up to a few hundred images) or ``"sequential"`` (neighbours in
            COLMAP's plain string order of the names; long videos).
        min_registered: images the model must register: an int count (at most the number of images), or a float
            fraction of the images.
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
