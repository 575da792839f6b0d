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
