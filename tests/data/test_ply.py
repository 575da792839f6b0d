import numpy as np
import pytest
import torch

from kgs4d.data import DatasetError, read_ply
from tests.data.dataset_writers import write_ply

POINTS = np.array([[0.0, 1.5, -2.0], [0.25, -0.5, 3.0], [1e3, 2.0, 0.125]])
BYTES = np.array([[255, 0, 0], [0, 51, 255], [128, 128, 128]])


@pytest.mark.parametrize("binary", [False, True])
@pytest.mark.parametrize("float_colors", [False, True])
def test_read_ply_formats(tmp_path, binary, float_colors):
    colors = BYTES / 255.0 if float_colors else BYTES
    path = write_ply(tmp_path / "p.ply", POINTS, colors, binary=binary, float_colors=float_colors)
    cloud = read_ply(path)
    torch.testing.assert_close(cloud.points, torch.tensor(POINTS, dtype=torch.float32))
    torch.testing.assert_close(cloud.colors, torch.tensor(BYTES / 255.0, dtype=torch.float32))


def test_read_ply_errors_name_the_file(tmp_path):
    empty = write_ply(tmp_path / "empty.ply", np.zeros((0, 3)), np.zeros((0, 3)), binary=True, float_colors=False)
    with pytest.raises(DatasetError, match=r"empty.ply: point cloud is empty"):
        read_ply(empty)
    path = write_ply(tmp_path / "cut.ply", POINTS, BYTES, binary=True, float_colors=False)
    path.write_bytes(path.read_bytes()[:-5])
    with pytest.raises(DatasetError, match=r"cut.ply: truncated or malformed"):
        read_ply(path)
    (tmp_path / "junk.ply").write_text("hello\n")
    with pytest.raises(DatasetError, match=r"junk.ply: not a PLY file"):
        read_ply(tmp_path / "junk.ply")
    (tmp_path / "noxyz.ply").write_text("ply\nformat ascii 1.0\nelement vertex 1\nproperty float a\nend_header\n1\n")
    with pytest.raises(DatasetError, match=r"noxyz.ply: PLY vertex element lacks properties \['x', 'y', 'z'\]"):
        read_ply(tmp_path / "noxyz.ply")
    (tmp_path / "be.ply").write_text("ply\nformat binary_big_endian 1.0\nelement vertex 0\nend_header\n")
    with pytest.raises(DatasetError, match="binary_big_endian"):
        read_ply(tmp_path / "be.ply")
    with pytest.raises(FileNotFoundError, match="missing"):
        read_ply(tmp_path / "absent.ply")


def _ply_with_colour_types(path, types, rows, binary):
    # One vertex per row ``(x, y, z, red, green, blue)``, the colours of the given PLY types.
    header = "ply\nformat {} 1.0\nelement vertex {}\nproperty float x\nproperty float y\nproperty float z\n"
    header = header.format("binary_little_endian" if binary else "ascii", len(rows))
    header += "".join(f"property {kind} {c}\n" for c, kind in zip(("red", "green", "blue"), types, strict=True))
    header += "end_header\n"
    if binary:
        numpy_types = {"uchar": "u1", "ushort": "u2", "uint16": "u2", "int": "i4", "uint": "u4", "int32": "i4"}
        dtype = [(c, "<f4") for c in "xyz"] + [(c, "<" + numpy_types[k]) for c, k in zip("rgb", types, strict=True)]
        body = np.array([tuple(row) for row in rows], dtype=dtype).tobytes()
    else:
        body = "".join(" ".join(str(v) for v in row) + "\n" for row in rows).encode("ascii")
    path.write_bytes(header.encode("ascii") + body)
    return path


@pytest.mark.parametrize("binary", [False, True])
@pytest.mark.parametrize(
    ("types", "full"),
    [
        (("uchar",) * 3, (255, 255, 255)),
        (("ushort",) * 3, (65535, 65535, 65535)),
        (("int",) * 3, (255, 255, 255)),
        (("uint",) * 3, (255, 255, 255)),
        (("int32",) * 3, (255, 255, 255)),
        (("uchar", "uint16", "int"), (255, 65535, 255)),  # each channel scaled by its own type
    ],
)
def test_read_ply_integer_colour_types(tmp_path, binary, types, full):
    # 8-bit colours are divided by 255, 16-bit ones by 65535, wider ones hold 0..255 (not 0..2**31 - 1).
    half = tuple(128 if f == 255 else 128 * 257 for f in full)
    rows = [(1, 2, 3, *full), (4, 5, 6, 0, 0, 0), (7, 8, 9, *half)]
    cloud = read_ply(_ply_with_colour_types(tmp_path / "c.ply", types, rows, binary))
    expected = torch.tensor([[1.0] * 3, [0.0] * 3, [128 / 255] * 3])
    torch.testing.assert_close(cloud.colors, expected)


def test_read_ply_wide_integer_colours_outside_0_255_are_an_error(tmp_path):
    path = _ply_with_colour_types(tmp_path / "wide.ply", ("int",) * 3, [(1, 2, 3, 0, 65535, 0)], binary=False)
    with pytest.raises(DatasetError, match=r"wide.ply: PLY colour property 'green' of type int32 .* outside 0\.\.255"):
        read_ply(path)
