import pytest
import torch
from kornia.geometry.conversions import quaternion_to_rotation_matrix

from kgs4d.features import compose_rotation, quaternion_multiply


def _unit(n, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.nn.functional.normalize(torch.randn(n, 4, generator=g, dtype=torch.float64), dim=-1)


def test_product_matches_rotation_matrix_product():
    q1, q2 = _unit(32, 0), _unit(32, 1)
    r = quaternion_to_rotation_matrix(quaternion_multiply(q1, q2))
    torch.testing.assert_close(r, quaternion_to_rotation_matrix(q1) @ quaternion_to_rotation_matrix(q2))
    torch.testing.assert_close(quaternion_multiply(q1, q2).norm(dim=-1), torch.ones(32, dtype=torch.float64))


def test_product_of_axis_rotations_wxyz():
    # 90 degrees about z, then 90 degrees about x (x applied first): known Hamilton product.
    h = 0.5**0.5
    qz = torch.tensor([[h, 0.0, 0.0, h]], dtype=torch.float64)
    qx = torch.tensor([[h, h, 0.0, 0.0]], dtype=torch.float64)
    torch.testing.assert_close(quaternion_multiply(qz, qx), torch.tensor([[0.5, 0.5, 0.5, 0.5]], dtype=torch.float64))


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_compose_rotation_is_left_update_and_keeps_norm(dtype):
    q = _unit(16, 2).to(dtype) * 3.0  # unnormalised canonical quaternions
    delta = torch.randn(16, 4, dtype=dtype)
    out = compose_rotation(q, delta, 0.05)
    torch.testing.assert_close(out.norm(dim=-1), q.norm(dim=-1))
    dq = torch.nn.functional.normalize(torch.tensor([1.0, 0, 0, 0], dtype=dtype) + 0.05 * delta, dim=-1)
    torch.testing.assert_close(
        quaternion_to_rotation_matrix(out), quaternion_to_rotation_matrix(dq) @ quaternion_to_rotation_matrix(q)
    )
    assert torch.equal(compose_rotation(q, torch.zeros_like(q), 0.05), q)
    unit = compose_rotation(_unit(16, 3).to(dtype), delta, 0.05)
    torch.testing.assert_close(unit.norm(dim=-1), torch.ones(16, dtype=dtype))
    assert compose_rotation(q[:0], delta[:0], 0.05).shape == (0, 4)
