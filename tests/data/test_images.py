import numpy as np
import pytest
import torch
from PIL import Image

from kgs4d.data import DatasetError, MissingFileError, image_size, read_image, read_mask


def _edge_image(path):
    # Left half opaque white, right half transparent black (D-NeRF's background), edge between columns 4 and 5.
    pixels = np.zeros((8, 10, 4), dtype=np.uint8)
    pixels[:, :5] = 255
    Image.fromarray(pixels).save(path)
    return pixels


def test_downscale_premultiplies_alpha(tmp_path):
    # Averaging straight RGBA would give a grey, half-transparent edge that darkens on white; premultiplied
    # resampling keeps the colour white wherever any alpha is left.
    _edge_image(tmp_path / "edge.png")
    small = read_image(tmp_path / "edge.png", 5, 4, downscale=2).astype(np.float64) / 255.0
    assert small.shape == (4, 5, 4)
    assert 0.2 < small[0, 2, 3] < 0.8  # the edge pixel is partly transparent
    on_white = small[..., :3] * small[..., 3:] + (1.0 - small[..., 3:])
    assert on_white.min() > 0.99
    straight = np.asarray(Image.open(tmp_path / "edge.png"), dtype=np.float64).reshape(4, 2, 5, 2, 4).mean((1, 3))
    straight /= 255.0
    assert (straight[..., :3] * straight[..., 3:] + 1.0 - straight[..., 3:]).min() < 0.8  # what it avoids


def test_downscale_of_constant_image_is_constant_and_sizes_floor(tmp_path):
    Image.fromarray(np.full((9, 11, 3), 77, dtype=np.uint8)).save(tmp_path / "c.png")
    small = read_image(tmp_path / "c.png", downscale=2)
    assert small.shape == (4, 5, 3) and (small == 77).all()
    assert image_size(tmp_path / "c.png") == (11, 9)


def test_read_image_checks_size_and_existence(tmp_path):
    _edge_image(tmp_path / "edge.png")
    with pytest.raises(DatasetError, match=r"edge.png: image is 10x8, expected 8x8"):
        read_image(tmp_path / "edge.png", 8, 8)
    with pytest.raises(FileNotFoundError, match="missing"):
        read_image(tmp_path / "nope.png")
    with pytest.raises(MissingFileError):
        image_size(tmp_path / "nope.png")
    (tmp_path / "junk.png").write_bytes(b"not an image at all")
    with pytest.raises(DatasetError, match=r"junk.png: cannot decode image"):
        read_image(tmp_path / "junk.png")


def test_read_mask_nonzero_is_foreground_and_downscales(tmp_path):
    mask = np.zeros((6, 8), dtype=np.uint8)
    mask[:, :3] = 1
    mask[0, 7] = 1  # an isolated pixel disappears when averaged with three background pixels
    Image.fromarray(mask).save(tmp_path / "m.png")
    full = read_mask(tmp_path / "m.png", 8, 6)
    np.testing.assert_array_equal(full, mask > 0)
    small = read_mask(tmp_path / "m.png", 4, 3, downscale=2)
    expected = mask.reshape(3, 2, 4, 2).mean((1, 3)) >= 0.5
    np.testing.assert_array_equal(small, expected)
    assert small.dtype == bool
    torch.testing.assert_close(torch.from_numpy(small).sum(), torch.tensor(6))
