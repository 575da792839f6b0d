import json

import numpy as np
import pytest
import torch
from PIL import Image

from kgs4d.data import DatasetError, frame_mask, frame_pixels, load_panoptic
from tests.data.dataset_writers import write_panoptic


def test_frames_times_cameras_pass_through(tmp_path):
    root = write_panoptic(tmp_path / "seq", steps=3)
    scene = load_panoptic(root)
    meta = json.loads((root / "train_meta.json").read_text())
    assert len(scene.train) == 6 and len(scene.test) == 3 and len(scene.val) == 0
    assert [f.time for f in scene.train] == [0.0, 0.0, 0.5, 0.5, 1.0, 1.0]
    assert [f.camera_id for f in scene.train] == [0, 1] * 3 and {f.camera_id for f in scene.test} == {2}
    assert scene.background == "black"
    for i, frame in enumerate(scene.train):
        t, c = divmod(i, 2)
        torch.testing.assert_close(frame.viewmat, torch.tensor(meta["w2c"][t][c], dtype=torch.float32))
        torch.testing.assert_close(frame.K, torch.tensor(meta["k"][t][c], dtype=torch.float32))
        assert frame.image_path == root / "ims" / meta["fn"][t][c]
        np.testing.assert_array_equal(frame.image, np.asarray(Image.open(frame.image_path).convert("RGB")))


def test_masks_cached_and_lazy(tmp_path):
    root = write_panoptic(tmp_path / "seq", steps=2)
    cached, lazy = load_panoptic(root), load_panoptic(root, cache=False)
    expected = np.zeros((8, 10), dtype=bool)
    expected[4:, :5] = True
    np.testing.assert_array_equal(cached.train[0].mask, expected)
    assert lazy.train[0].mask is None and lazy.train[0].image is None
    np.testing.assert_array_equal(frame_mask(lazy.train[0]), expected)
    np.testing.assert_array_equal(frame_pixels(lazy.train[1]), cached.train[1].image)
    assert load_panoptic(root, masks=False).train[0].mask is None


def test_point_cloud_bounds_and_downscale(tmp_path):
    root = write_panoptic(tmp_path / "seq", steps=2)
    scene = load_panoptic(root, downscale=2)
    assert scene.points is not None
    torch.testing.assert_close(scene.points.points, torch.tensor([[0.0, 0.0, 0.0], [1.0, 2.0, -1.0]]))
    torch.testing.assert_close(scene.points.colors, torch.tensor([[0.1, 0.2, 0.3], [1.0, 0.5, 0.0]]))
    assert (scene.bounds[0] < torch.tensor([0.0, 0.0, -1.0])).all()
    assert (scene.bounds[1] > torch.tensor([1.0, 2.0, 0.0])).all()
    full = load_panoptic(root)
    frame = scene.train[0]
    assert (frame.width, frame.height) == (5, 4) and frame.image.shape == (4, 5, 3) and frame.mask.shape == (4, 5)
    torch.testing.assert_close(frame.K[:2], full.train[0].K[:2] / 2)


def test_single_time_step_has_time_zero(tmp_path):
    scene = load_panoptic(write_panoptic(tmp_path / "seq", steps=1, seg=False), load_points=False)
    assert [f.time for f in scene.train] == [0.0, 0.0] and scene.points is None and scene.train[0].mask is None


@pytest.mark.parametrize(
    "K",
    [
        [[0.0, 0.0, 5.0], [0.0, 21.0, 4.0], [0.0, 0.0, 1.0]],  # fx = 0
        [[20.0, 0.0, 5.0], [0.0, -21.0, 4.0], [0.0, 0.0, 1.0]],  # fy < 0
        [[20.0, 0.0, 5.0], [0.5, 21.0, 4.0], [0.0, 0.0, 1.0]],  # k[1][0] != 0
        [[20.0, 0.0, 5.0], [0.0, 21.0, 4.0], [0.0, 0.0, 0.0]],  # last row not [0, 0, 1]
    ],
)
def test_bad_intrinsics_are_a_dataset_error(tmp_path, K):
    root = write_panoptic(tmp_path / "seq", steps=2, seg=False)
    meta = json.loads((root / "train_meta.json").read_text())
    meta["k"][1][0] = K
    (root / "train_meta.json").write_text(json.dumps(meta))
    with pytest.raises(DatasetError, match=r"train_meta.json: k\[1\]\[0\] = .* is not an intrinsics matrix"):
        load_panoptic(root)


def _keep_steps(path, steps):
    meta = json.loads(path.read_text())
    path.write_text(
        json.dumps({key: value[:steps] if isinstance(value, list) else value for key, value in meta.items()})
    )


def test_test_times_use_the_train_number_of_steps(tmp_path):
    root = write_panoptic(tmp_path / "seq", steps=3, seg=False)
    _keep_steps(root / "test_meta.json", 2)
    scene = load_panoptic(root)
    assert [f.time for f in scene.train] == [0.0, 0.0, 0.5, 0.5, 1.0, 1.0]
    assert [f.time for f in scene.test] == [0.0, 0.5]  # step 1 is one instant in both files
    root = write_panoptic(tmp_path / "seq2", steps=3, seg=False)
    _keep_steps(root / "train_meta.json", 2)
    with pytest.raises(DatasetError, match="test_meta.json: 3 time steps, more than the 2 of train_meta.json"):
        load_panoptic(root)


@pytest.mark.parametrize(("key", "value"), [("w", 10.5), ("h", 0)])
def test_image_size_must_be_whole_pixels(tmp_path, key, value):
    root = write_panoptic(tmp_path / "seq", steps=2, seg=False)
    meta = json.loads((root / "train_meta.json").read_text())
    meta[key] = value
    (root / "train_meta.json").write_text(json.dumps(meta))
    with pytest.raises(DatasetError, match=rf"train_meta.json: {key} must be a whole number of pixels >= 1"):
        load_panoptic(root)


def test_masks_of_another_size_are_refused_when_read_lazily_too(tmp_path):
    root = write_panoptic(tmp_path / "seq", steps=2)
    meta = json.loads((root / "train_meta.json").read_text())
    masks = sorted((root / "seg").rglob("*.png"))
    Image.fromarray(np.zeros((4, 5), dtype=np.uint8)).save((root / "seg" / meta["fn"][1][0]).with_suffix(".png"))
    with pytest.raises(DatasetError, match=r"seg/0/000001\.png: image is 5x4, but .* is 10x8"):
        load_panoptic(root, cache=False)
    for mask in masks:
        Image.fromarray(np.zeros((4, 5), dtype=np.uint8)).save(mask)
    with pytest.raises(DatasetError, match=r"train_meta.json: masks in seg/ are 5x4, but the images are 10x8"):
        load_panoptic(root, cache=False)
    assert load_panoptic(root, cache=False, masks=False).train[0].mask_path is None
