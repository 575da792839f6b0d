from __future__ import annotations

import torch

from kgs4d.train.carve import carve_points
from kgs4d.train.setup import initial_points
from tests.train.fakes import _truth_splats, make_scene


def test_carved_points_lie_on_the_foreground(tmp_path):
    scene = make_scene(tmp_path, size=24, n_train=8, n_test=1)
    scene.points = None
    g = torch.Generator().manual_seed(0)
    carved = carve_points(scene.train, scene.bounds, 200, g)
    assert carved is not None and 2 <= carved.points.shape[0] <= 200
    truth = _truth_splats()["means"]
    shifted = torch.cat([truth, truth + torch.tensor([0.3, 0.0, 0.0])])  # the blobs move along x

    def near(points):
        return (torch.cdist(points, shifted).min(dim=1).values < 0.5).float().mean().item()

    rand = initial_points(scene, 200, 0, torch.Generator().manual_seed(0), mode="random")
    assert near(carved.points) > 0.75 and near(carved.points) > near(rand.points) + 0.3
    assert torch.all((carved.colors >= 0) & (carved.colors <= 1))
    via_mode = initial_points(scene, 200, 0, torch.Generator().manual_seed(0), mode="carve")
    assert via_mode.points.shape[0] == carved.points.shape[0]
