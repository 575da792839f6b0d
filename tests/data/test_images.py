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


def _png16_rgb(path, pixels):
    # Pillow cannot write 16-bit RGB PNGs: a minimal one by hand (colour type 2, bit depth 16, no filtering).
    import struct
    import zlib

    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    h, w = pixels.shape[:2]
    raw = b"".join(b"\0" + row.astype(">u2").tobytes() for row in pixels)
    ihdr = struct.pack(">IIBBBBB", w, h, 16, 2, 0, 0, 0)
    path.write_bytes(
        b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(raw)) + chunk(b"IEND", b"")
    )
    return path


def test_read_image_16bit_grayscale_keeps_the_high_byte(tmp_path):
    # Pillow opens these as mode "I;16"; converting that to RGB directly clips every value above 255.
    gray = np.linspace(0, 65535, 64).reshape(8, 8).astype(np.uint16)
    Image.fromarray(gray).save(tmp_path / "g16.png")
    assert Image.open(tmp_path / "g16.png").mode == "I;16"
    pixels = read_image(tmp_path / "g16.png")
    assert pixels.shape == (8, 8, 3) and pixels.dtype == np.uint8
    np.testing.assert_array_equal(pixels, np.repeat((gray >> 8).astype(np.uint8)[..., None], 3, axis=-1))
    assert read_image(tmp_path / "g16.png", 4, 4, downscale=2).shape == (4, 4, 3)


def test_read_image_16bit_rgb_keeps_the_high_byte(tmp_path):
    rgb = np.array([[[0, 255, 256], [128 * 257, 65535, 511]]], dtype=np.uint16)
    pixels = read_image(_png16_rgb(tmp_path / "rgb16.png", rgb))
    np.testing.assert_array_equal(pixels, (rgb >> 8).astype(np.uint8))


@pytest.mark.parametrize(("dtype", "mode"), [(np.int32, "I"), (np.float32, "F")])
def test_read_image_rejects_32bit_integer_and_float_images(tmp_path, dtype, mode):
    Image.fromarray(np.full((4, 4), 1000, dtype=dtype)).save(tmp_path / "deep.tif")
    assert Image.open(tmp_path / "deep.tif").mode == mode
    with pytest.raises(DatasetError, match=rf"deep.tif: image mode '{mode}' .* not supported"):
        read_image(tmp_path / "deep.tif")


def test_decompression_bomb_is_a_dataset_error(tmp_path, monkeypatch):
    Image.fromarray(np.zeros((100, 100, 3), dtype=np.uint8)).save(tmp_path / "big.png")
    monkeypatch.setattr(Image, "MAX_IMAGE_PIXELS", 4000)  # over twice the limit: Pillow raises
    for read in (image_size, read_image):
        with pytest.raises(DatasetError, match=r"big.png: image too large .* PIL.Image.MAX_IMAGE_PIXELS"):
            read(tmp_path / "big.png")
