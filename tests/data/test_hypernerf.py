import json
import warnings

import numpy as np
import pytest
import torch

from kgs4d.data import DatasetError, frame_pixels, load_hypernerf
from tests.data.dataset_writers import write_hypernerf


def _nerfies_project(cam: dict, point: np.ndarray, center: np.ndarray, scale: float) -> np.ndarray:
    """The Nerfies Camera.project of a point (no distortion), after the scene normalisation of the position."""
    position = (np.asarray(cam["position"]) - center) * scale
    local = np.asarray(cam["orientation"]) @ (point - position)
    x, y = local[0] / local[2], local[1] / local[2]
    f, (cx, cy) = cam["focal_length"], cam["principal_point"]
    return np.array([f * x + cam["skew"] * y + cx, f * cam["pixel_aspect_ratio"] * y + cy])


def test_cameras_match_the_nerfies_projection(tmp_path):
    root = write_hypernerf(tmp_path / "cap")
    scene = load_hypernerf(root)
    center, scale = np.array([1.0, 2.0, 3.0]), 0.5
    point = np.array([0.2, -0.1, 0.3])  # in normalised scene units
    for frame, item in zip(scene.train, ["t0", "t1", "t2", "t3"], strict=True):
        cam = json.loads((root / "camera" / f"{item}.json").read_text())
        uv = frame.camera().project(torch.tensor(point, dtype=torch.float32)[None])[0]
        np.testing.assert_allclose(uv.numpy(), _nerfies_project(cam, point, center, scale), atol=1e-4)
        assert (frame.width, frame.height) == (12, 8)
        assert frame.distortion is None
        # the camera centre is normalised: (position - center) * scale
        centre = torch.linalg.inv(frame.viewmat.double())[:3, 3].numpy()
        np.testing.assert_allclose(centre, (np.asarray(cam["position"]) - center) * scale, atol=1e-5)


def test_splits_times_camera_ids_points_near_far(tmp_path):
    scene = load_hypernerf(write_hypernerf(tmp_path / "cap"))
    assert len(scene.train) == 4 and len(scene.val) == 2 and scene.test is scene.val
    assert [f.time for f in scene.train] == [0.0, 1 / 3, 2 / 3, 1.0]  # time_id / max(time_id)
    assert [f.time for f in scene.val] == [0.0, 1 / 3]
    assert [f.camera_id for f in scene.train] == [0, 1, 0, 1]
    assert scene.near_far == (0.1, 2.0)
    assert scene.points is not None
    expected = np.array([[0.0, 0.0, 0.0], [1.0, -1.0, 2.0], [0.5, 0.5, 0.5]])
    np.testing.assert_allclose(scene.points.points.numpy(), expected)
    assert (scene.points.colors == 0.5).all()
    assert (scene.bounds[0] < torch.tensor([0.0, -1.0, 0.0])).all()
    assert (scene.bounds[1] > torch.tensor([1.0, 0.5, 2.0])).all()
    assert scene.train[0].image is not None and scene.train[0].image.shape == (8, 12, 3)


def test_warp_id_is_the_time_when_time_id_is_absent(tmp_path):
    root = write_hypernerf(tmp_path / "cap")
    metadata = json.loads((root / "metadata.json").read_text())
    for entry in metadata.values():
        del entry["time_id"]
        entry["warp_id"] = 2 * entry["warp_id"]
    (root / "metadata.json").write_text(json.dumps(metadata))
    assert [f.time for f in load_hypernerf(root).train] == [0.0, 1 / 3, 2 / 3, 1.0]


@pytest.mark.parametrize("prescaled", [False, True])
def test_downscale_uses_prescaled_folder_or_resizes(tmp_path, prescaled):
    root = write_hypernerf(tmp_path / "cap", prescaled=prescaled)
    full, half = load_hypernerf(root), load_hypernerf(root, downscale=2, cache=False)
    folder = "2x" if prescaled else "1x"
    for a, b in zip(full.train, half.train, strict=True):
        assert b.image_path.parent.name == folder and b.downscale == (1 if prescaled else 2)
        assert (b.width, b.height) == (6, 4) and frame_pixels(b).shape == (4, 6, 3)
        torch.testing.assert_close(b.K[:2], a.K[:2] / 2)


def test_distortion_is_recorded_with_a_warning_or_refused(tmp_path):
    root = write_hypernerf(tmp_path / "cap", distortion=True)
    with pytest.warns(UserWarning, match="lens distortion"):
        scene = load_hypernerf(root)
    torch.testing.assert_close(scene.train[0].distortion, torch.tensor([0.01, 0.0, 0.0, 0.0, 0.0]))
    with pytest.raises(DatasetError, match=r"camera.t0\.json: camera has lens distortion"):
        load_hypernerf(root, allow_distortion=False)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        load_hypernerf(write_hypernerf(tmp_path / "clean"), allow_distortion=False)


def _add_id(root, item: str, time_id: int) -> None:
    """Another id, a copy of t0's camera and image with its own time."""
    for folder in ("camera", "rgb/1x"):
        suffix = ".json" if folder == "camera" else ".png"
        (root / folder / f"{item}{suffix}").write_bytes((root / folder / f"t0{suffix}").read_bytes())
    metadata = json.loads((root / "metadata.json").read_text())
    metadata[item] = {"warp_id": time_id, "appearance_id": 0, "camera_id": 0, "time_id": time_id}
    (root / "metadata.json").write_text(json.dumps(metadata))


def test_empty_val_ids_split_ids_as_4dgs_interp(tmp_path):
    # 4D-GS hyper_loader.py: i_train = every 4th of ids, i_test = (i_train + 2)[:-1]; times over all ids.
    root = write_hypernerf(tmp_path / "cap")
    _add_id(root, "t4", 6)
    dataset = json.loads((root / "dataset.json").read_text())
    dataset["ids"] = dataset["ids"] + ["t4"]  # t0 t1 t2 t3 v0 v1 t4
    dataset["train_ids"], dataset["val_ids"] = dataset["ids"], []
    (root / "dataset.json").write_text(json.dumps(dataset))
    scene = load_hypernerf(root)
    assert [f.image_path.stem for f in scene.train] == ["t0", "v0"]
    assert [f.image_path.stem for f in scene.test] == ["t2"] and scene.val is scene.test  # 6 (t4) is dropped
    assert [f.time for f in scene.train + scene.test] == [0.0, 0.0, 2 / 6]


def _frustum_corners(frame, depths):
    uv = torch.tensor([[0.0, 0.0], [frame.width, 0.0], [0.0, frame.height], [frame.width, frame.height]])
    cam = frame.camera()
    return torch.cat([cam.unproject(uv[None], torch.full((1, 4, 1), d))[0] for d in depths])


def test_bounds_without_points_are_the_camera_frusta(tmp_path):
    root = write_hypernerf(tmp_path / "cap")
    (root / "points.npy").unlink()
    scene = load_hypernerf(root)
    corners = torch.cat([_frustum_corners(f, (0.1, 2.0)) for f in scene.train + scene.val])
    torch.testing.assert_close(scene.bounds[0], corners.min(0).values - 1e-3)
    torch.testing.assert_close(scene.bounds[1], corners.max(0).values + 1e-3)
    for frame in scene.train:  # the scene in front of each camera lies inside
        ahead = torch.linalg.inv(frame.viewmat.double()).float() @ torch.tensor([0.0, 0.0, 1.0, 1.0])
        assert ((ahead[:3] > scene.bounds[0]) & (ahead[:3] < scene.bounds[1])).all()


def test_no_points_and_no_near_far_needs_bounds(tmp_path):
    root = write_hypernerf(tmp_path / "cap")
    (root / "points.npy").unlink()
    (root / "scene.json").write_text(json.dumps({"scale": 0.5, "center": [1.0, 2.0, 3.0]}))
    with pytest.raises(DatasetError, match=r"scene.json: no 'near' and 'far', and no points.npy.*bounds="):
        load_hypernerf(root)
    scene = load_hypernerf(root, bounds=((-1, -1, -1), (1, 1, 1)))
    assert scene.near_far is None and scene.bounds[1].tolist() == [1.0, 1.0, 1.0]
    (root / "scene.json").write_text(json.dumps({"scale": 0.5, "center": [1, 2, 3], "near": 2.0, "far": 1.0}))
    with pytest.raises(DatasetError, match=r"scene.json: near and far must satisfy 0 <= near < far"):
        load_hypernerf(root, bounds=((-1, -1, -1), (1, 1, 1)))


def test_points_npz_archive_is_a_dataset_error(tmp_path):
    root = write_hypernerf(tmp_path / "cap")
    with open(root / "points.npy", "wb") as f:
        np.savez(f, points=np.zeros((3, 3)))
    with pytest.raises(DatasetError, match=r"points.npy: is an .npz archive"):
        load_hypernerf(root)


def test_missing_1x_with_2x_suggests_downscale_2(tmp_path):
    root = write_hypernerf(tmp_path / "cap", prescaled=True)
    for path in (root / "rgb" / "1x").iterdir():
        path.unlink()
    with pytest.raises(DatasetError, match=r"rgb.1x.t0\.png: image file is missing; rgb/2x/ has it: pass downscale=2"):
        load_hypernerf(root)
    assert len(load_hypernerf(root, downscale=2).train) == 4


@pytest.mark.parametrize("size", [[12.5, 8], [12, 0], [12, -8]])
def test_image_size_must_be_whole_pixels(tmp_path, size):
    root = write_hypernerf(tmp_path / "cap")
    cam = json.loads((root / "camera" / "t0.json").read_text())
    cam["image_size"] = size
    (root / "camera" / "t0.json").write_text(json.dumps(cam))
    with pytest.raises(DatasetError, match=r"t0\.json: image_size must be a whole number of pixels >= 1"):
        load_hypernerf(root)
    cam["image_size"] = [12.0, 8.0]  # whole numbers written as floats are sizes
    (root / "camera" / "t0.json").write_text(json.dumps(cam))
    frame = load_hypernerf(root).train[0]
    assert (frame.width, frame.height) == (12, 8)
