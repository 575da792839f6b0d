import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

from kgs4d.camera import opengl_c2w_to_viewmat
from kgs4d.data import _builtin_motion as motion
from kgs4d.data.builtin import (
    BuiltinSceneConfig,
    _load_textures,
    _objects_at,
    builtin_scene_path,
    config_hash,
    make_builtin_scene,
    render_builtin_view,
)

TINY = BuiltinSceneConfig(resolution=32, n_train=4, n_val=1, n_test=2)


def _read_split(root: Path, split: str) -> tuple[float, list[dict]]:
    """A minimal D-NeRF reader, independent of the library's loader."""
    meta = json.loads((root / f"transforms_{split}.json").read_text())
    return meta["camera_angle_x"], meta["frames"]


def _pixels(root: Path, frame: dict) -> np.ndarray:
    return np.asarray(Image.open(root / (frame["file_path"] + ".png")))


def _intrinsics(camera_angle_x: float, width: int) -> torch.Tensor:
    focal = 0.5 * width / math.tan(0.5 * camera_angle_x)
    return torch.tensor([[focal, 0, width / 2], [0, focal, width / 2], [0, 0, 1]], dtype=torch.float64)


def _project(point: np.ndarray, frame: dict, K: torch.Tensor) -> np.ndarray:
    viewmat = opengl_c2w_to_viewmat(torch.tensor(frame["transform_matrix"], dtype=torch.float64))
    cam = viewmat[:3, :3] @ torch.tensor(point, dtype=torch.float64) + viewmat[:3, 3]
    assert cam[2] > 0  # in front of the camera
    uv = K @ (cam / cam[2])
    return uv[:2].numpy()


@pytest.fixture(scope="module")
def tiny_scene(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_builtin_scene(tmp_path_factory.mktemp("tiny"), TINY)


def test_files_parse_as_dnerf(tiny_scene: Path) -> None:
    for split, n in (("train", 4), ("val", 1), ("test", 2)):
        angle, frames = _read_split(tiny_scene, split)
        assert angle == pytest.approx(TINY.camera_angle_x)
        assert len(frames) == n
        for i, frame in enumerate(frames):
            assert frame["file_path"] == f"./{split}/r_{i:03d}"
            pixels = _pixels(tiny_scene, frame)
            assert pixels.shape == (32, 32, 4) and pixels.dtype == np.uint8
            c2w = np.array(frame["transform_matrix"])
            assert c2w.shape == (4, 4)
            np.testing.assert_allclose(c2w[:3, :3] @ c2w[:3, :3].T, np.eye(3), atol=1e-12)
            np.testing.assert_allclose(np.linalg.det(c2w[:3, :3]), 1.0, atol=1e-12)
            position = c2w[:3, 3]
            assert np.linalg.norm(position) == pytest.approx(TINY.camera_radius)
            # OpenGL: the camera looks along its -z axis, here at the origin.
            np.testing.assert_allclose(-c2w[:3, 2], -position / np.linalg.norm(position), atol=1e-12)
    times = [f["time"] for f in _read_split(tiny_scene, "train")[1]]
    assert times == pytest.approx([0.0, 1 / 3, 2 / 3, 1.0])
    test_times = {f["time"] for f in _read_split(tiny_scene, "test")[1]}
    assert {f["time"] for f in _read_split(tiny_scene, "val")[1]} <= test_times


def test_deterministic_by_seed(tiny_scene: Path, tmp_path: Path) -> None:
    again = make_builtin_scene(tmp_path / "again", TINY)
    other = make_builtin_scene(
        tmp_path / "other", BuiltinSceneConfig(resolution=32, n_train=4, n_val=1, n_test=2, seed=1)
    )
    files = sorted(p.relative_to(tiny_scene) for p in tiny_scene.rglob("*") if p.is_file())
    assert len(files) == 3 + 4 + 1 + 2 + 1
    for name in files:
        assert (again / name).read_bytes() == (tiny_scene / name).read_bytes(), name
    pngs = [name for name in files if name.suffix == ".png"]
    assert all((other / name).read_bytes() != (tiny_scene / name).read_bytes() for name in pngs)


def test_alpha_is_exact(tiny_scene: Path) -> None:
    angle, frames = _read_split(tiny_scene, "train")
    params = motion.draw_motion(TINY.seed, TINY.motion_speed)
    textures = _load_textures()
    K = _intrinsics(angle, TINY.resolution)
    footprint = 2 * math.tan(0.5 * angle) / TINY.resolution  # pixel size per unit depth
    partial = 0
    for frame in frames:
        pixels = _pixels(tiny_scene, frame)
        alpha = pixels[..., 3]
        c2w = np.array(frame["transform_matrix"])
        ys, xs = np.mgrid[0 : TINY.resolution, 0 : TINY.resolution] + 0.5
        dirs = np.stack(
            ((xs - K[0, 2].item()) / K[0, 0].item(), -(ys - K[1, 2].item()) / K[1, 1].item(), -np.ones_like(xs)), -1
        )
        dirs = dirs @ c2w[:3, :3].T
        dirs /= np.linalg.norm(dirs, axis=-1, keepdims=True)
        clear = np.ones(alpha.shape, bool)
        for obj in _objects_at(TINY, params, textures, frame["time"]):
            center, radius = obj.bounding_sphere()
            rel = center.numpy() - c2w[:3, 3]
            along = rel @ dirs.reshape(-1, 3).T
            miss = np.linalg.norm(rel) ** 2 - along**2  # squared distance of the centre from the ray
            margin = radius + 1.5 * footprint * (np.linalg.norm(rel) + radius)
            clear &= miss.reshape(alpha.shape) > margin**2
        assert clear.sum() > 100
        assert (alpha[clear] == 0).all() and (pixels[clear, :3] == 0).all()
        assert (pixels[alpha == 0, :3] == 0).all()
        x, y = _project(motion.sphere_center(params, frame["time"]), frame, K)
        assert alpha[int(y), int(x)] == 255
        partial += int(((alpha > 0) & (alpha < 255)).sum())
    assert partial > 0  # antialiased edges


def test_sphere_centre_projects_to_silhouette_centroid(tmp_path: Path) -> None:
    config = BuiltinSceneConfig(resolution=64, n_train=3, n_val=1, n_test=1, objects=("sphere",))
    root = make_builtin_scene(tmp_path, config)
    angle, frames = _read_split(root, "train")
    K = _intrinsics(angle, config.resolution)
    params = motion.draw_motion(config.seed, config.motion_speed)
    for frame in frames:
        alpha = _pixels(root, frame)[..., 3].astype(np.float64) / 255
        ys, xs = np.mgrid[0 : config.resolution, 0 : config.resolution] + 0.5
        centroid = np.array([(alpha * xs).sum(), (alpha * ys).sum()]) / alpha.sum()
        projected = _project(motion.sphere_center(params, frame["time"]), frame, K)
        assert np.linalg.norm(centroid - projected) < 0.25


def test_motion_speed_zero_is_static() -> None:
    c2w = _fixed_camera()
    textures = _load_textures()
    for objects in (("sphere",), ("box",), ("blob",)):
        still = BuiltinSceneConfig(resolution=32, motion_speed=0.0, objects=objects)
        moving = BuiltinSceneConfig(resolution=32, motion_speed=1.0, objects=objects)
        frames = [render_builtin_view(still, c2w, t, textures=textures) for t in (0.0, 0.37, 1.0)]
        assert frames[0][..., 3].sum() > 0
        assert all(np.array_equal(frames[0], f) for f in frames[1:]), objects
        assert np.array_equal(frames[0], render_builtin_view(moving, c2w, 0.0, textures=textures)), objects
        assert not np.array_equal(frames[0], render_builtin_view(moving, c2w, 0.37, textures=textures)), objects


def _fixed_camera() -> np.ndarray:
    from kgs4d.data.builtin import _look_at_c2w

    return _look_at_c2w(np.array([2.0, -3.0, 1.5]))


@pytest.mark.parametrize("speed", [0.0, 0.5, 1.0, 3.0, 10.0])
def test_objects_stay_inside_scene_radius(speed: float) -> None:
    config = BuiltinSceneConfig(motion_speed=speed)
    params = motion.draw_motion(config.seed, speed)
    textures = _load_textures()
    for t in np.linspace(0, 1, 41):
        for obj in _objects_at(config, params, textures, float(t)):
            center, radius = obj.bounding_sphere()
            assert float(center.norm()) + radius <= motion.SCENE_RADIUS + 1e-9
        assert motion.sphere_center(params, float(t))[2] >= -0.6 - 1e-12  # never below the floor


def test_faster_motion_moves_further() -> None:
    def path_length(speed: float) -> float:
        params = motion.draw_motion(0, speed)
        points = np.array([motion.sphere_center(params, float(t)) for t in np.linspace(0, 1, 2001)])
        return float(np.linalg.norm(np.diff(points, axis=0), axis=1).sum())

    lengths = [path_length(s) for s in (0.0, 1.0, 3.0)]
    assert lengths[0] == 0.0
    assert lengths[0] < lengths[1] < lengths[2]


def test_bad_config_is_rejected() -> None:
    with pytest.raises(ValueError, match="resolution"):
        BuiltinSceneConfig(resolution=4)
    with pytest.raises(ValueError, match="motion_speed"):
        BuiltinSceneConfig(motion_speed=-1.0)
    with pytest.raises(ValueError, match="objects"):
        BuiltinSceneConfig(objects=("teapot",))
    with pytest.raises(ValueError, match="camera_radius"):
        BuiltinSceneConfig(camera_radius=1.0)
    with pytest.raises(ValueError, match="split"):
        BuiltinSceneConfig(n_test=0)


def test_scene_path_keeps_the_scene_another_process_finished_first(tmp_path: Path, monkeypatch) -> None:
    from kgs4d.data import builtin

    make = builtin.make_builtin_scene
    finished_first: list[int] = []

    def make_while_another_process_finishes(root: Path, config: BuiltinSceneConfig) -> None:
        make(root, config)
        if not finished_first:  # the other process renames its complete scene in before this one does
            monkeypatch.setattr(builtin, "make_builtin_scene", make)
            other = builtin_scene_path(tmp_path, config)
            finished_first.append((other / "train" / "r_000.png").stat().st_ino)

    monkeypatch.setattr(builtin, "make_builtin_scene", make_while_another_process_finishes)
    path = builtin_scene_path(tmp_path, TINY)
    assert (path / "train" / "r_000.png").stat().st_ino == finished_first[0]  # not replaced under its reader
    assert [p.name for p in tmp_path.iterdir()] == [path.name]  # no staging folder left


def test_scene_path_replaces_an_incomplete_scene(tmp_path: Path) -> None:
    broken = tmp_path / f"builtin-{config_hash(TINY)}"
    (broken / "train").mkdir(parents=True)
    (broken / "train" / "r_000.png").write_bytes(b"half")
    path = builtin_scene_path(tmp_path, TINY)
    assert path == broken and _pixels(path, {"file_path": "./train/r_000"}).shape == (32, 32, 4)
    assert [p.name for p in tmp_path.iterdir()] == [path.name]


def test_scene_path_is_cached(tmp_path: Path) -> None:
    first = builtin_scene_path(tmp_path, TINY)
    stamp = (first / "train" / "r_000.png").stat().st_mtime_ns
    assert builtin_scene_path(tmp_path, TINY) == first
    assert (first / "train" / "r_000.png").stat().st_mtime_ns == stamp
    assert first.name == f"builtin-{config_hash(TINY)}"
    other = BuiltinSceneConfig(resolution=32, n_train=2, n_val=1, n_test=1, seed=5)
    assert builtin_scene_path(tmp_path, other) != first
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([first.name, f"builtin-{config_hash(other)}"])
