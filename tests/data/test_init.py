import math

import numpy as np
import pytest
import torch

from kgs4d.data import PointCloud, init_gaussians, nearest_neighbor_distances, random_points
from kgs4d.gaussians import activate, sh0_to_rgb


def _knn_reference(points: np.ndarray, k: int) -> np.ndarray:
    """Brute force in float64: all pairwise distances, self excluded, k smallest."""
    d = np.sqrt(((points[:, None, :] - points[None, :, :]) ** 2).sum(-1))
    np.fill_diagonal(d, np.inf)
    return np.sort(d, axis=1)[:, :k]


def test_knn_matches_brute_force():
    rng = np.random.default_rng(0)
    points = rng.normal(size=(200, 3))
    got = nearest_neighbor_distances(torch.tensor(points), 3)
    np.testing.assert_allclose(got.numpy(), _knn_reference(points, 3), rtol=1e-12, atol=1e-12)


def test_knn_is_accurate_far_from_the_origin_in_float32():
    # A tight cluster far away: |a|^2 + |b|^2 - 2ab alone would lose the small distances to cancellation.
    rng = np.random.default_rng(1)
    points = 1e3 + 1e-2 * rng.normal(size=(100, 3))
    got = nearest_neighbor_distances(torch.tensor(points, dtype=torch.float32), 3)
    ref = _knn_reference(points.astype(np.float32).astype(np.float64), 3)
    np.testing.assert_allclose(got.numpy(), ref, rtol=1e-2)


@pytest.mark.parametrize("chunk_size", [1, 7, 64])
def test_knn_chunking_gives_the_one_chunk_result(chunk_size):
    points = torch.randn(50, 3, generator=torch.Generator().manual_seed(2))
    torch.testing.assert_close(
        nearest_neighbor_distances(points, 3, chunk_size=chunk_size),
        nearest_neighbor_distances(points, 3, chunk_size=50),
        rtol=0,
        atol=0,
    )


def test_knn_rejects_bad_k():
    with pytest.raises(ValueError, match="k must lie"):
        nearest_neighbor_distances(torch.zeros(3, 3), 3)


def test_random_points_in_bounds_and_reproducible():
    bounds = (torch.tensor([-1.0, 0.0, 2.0]), torch.tensor([1.0, 0.5, 3.0]))
    a = random_points(bounds, 1000, torch.Generator().manual_seed(3))
    b = random_points(bounds, 1000, torch.Generator().manual_seed(3))
    torch.testing.assert_close(a.points, b.points)
    assert a.points.shape == (1000, 3) and a.colors.shape == (1000, 3)
    assert ((a.points >= bounds[0]) & (a.points <= bounds[1])).all()
    assert (a.colors >= 0).all() and (a.colors <= 1).all()
    assert (a.points.min(0).values - bounds[0]).abs().max() < 0.01  # the box is filled, not a corner of it
    assert (a.points.max(0).values - bounds[1]).abs().max() < 0.01
    assert a.colors.std() > 0.25  # uniform in [0, 1] (std 0.29), unlike 4D-GS's grey random start


def test_init_gaussians_layout_and_values():
    rng = np.random.default_rng(4)
    xyz, rgb = rng.uniform(-1, 1, size=(30, 3)), rng.uniform(0, 1, size=(30, 3))
    cloud = PointCloud(points=torch.tensor(xyz), colors=torch.tensor(rgb))
    params = init_gaussians(cloud, sh_degree=2, opacity=0.1)
    assert {k: tuple(v.shape) for k, v in params.items()} == {
        "means": (30, 3),
        "quats": (30, 4),
        "scales": (30, 3),
        "opacities": (30,),
        "sh0": (30, 1, 3),
        "shN": (30, 8, 3),
    }
    assert all(v.dtype == torch.float64 for v in params.values())
    expected_scale = np.log(np.sqrt((_knn_reference(xyz, 3) ** 2).mean(1)))
    np.testing.assert_allclose(params["scales"].numpy(), np.repeat(expected_scale[:, None], 3, 1), rtol=1e-10)
    g = activate(params["means"], params["quats"], params["scales"], params["opacities"], params["sh0"], params["shN"])
    torch.testing.assert_close(g.means, cloud.points)
    torch.testing.assert_close(g.quats, torch.tensor([[1.0, 0.0, 0.0, 0.0]], dtype=torch.float64).expand(30, 4))
    torch.testing.assert_close(g.opacities, torch.full((30,), 0.1, dtype=torch.float64))
    torch.testing.assert_close(sh0_to_rgb(params["sh0"][:, 0]), cloud.colors)
    assert (params["shN"] == 0).all()
    params["means"] += 1.0
    assert (cloud.points < 1.0 + 1e-12).all()  # the parameters do not alias the cloud


def test_init_gaussians_duplicates_are_clamped_not_infinite():
    cloud = PointCloud(points=torch.zeros(5, 3), colors=torch.full((5, 3), 0.5))
    scales = init_gaussians(cloud)["scales"]
    torch.testing.assert_close(scales, torch.full((5, 3), 0.5 * math.log(1e-7)))


def test_init_gaussians_needs_two_points():
    with pytest.raises(ValueError, match="at least 2 points"):
        init_gaussians(PointCloud(points=torch.zeros(1, 3), colors=torch.zeros(1, 3)))
    two = init_gaussians(PointCloud(points=torch.tensor([[0.0, 0, 0], [3.0, 4.0, 0.0]]), colors=torch.zeros(2, 3)))
    torch.testing.assert_close(two["scales"], torch.full((2, 3), math.log(5.0)))
