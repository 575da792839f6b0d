import pytest
import torch

from kgs4d.features import HexPlaneConfig, HexPlaneEncoder, hexplane_features, hexplane_regularization
from kgs4d.features.hexplane import PLANE_AXES, SPATIAL_PLANES, TIME_PLANES


def _bilinear_loop(plane, u, v):
    """Bilinear sample of plane [1, D, H, W] at normalised (u along W, v along H), align_corners, border clamp."""
    _, d, h, w = plane.shape
    px = min(max((u + 1) / 2 * (w - 1), 0.0), w - 1.0)
    py = min(max((v + 1) / 2 * (h - 1), 0.0), h - 1.0)
    x0, y0 = int(px), int(py)
    x1, y1 = min(x0 + 1, w - 1), min(y0 + 1, h - 1)
    fx, fy = px - x0, py - y0
    out = []
    for c in range(d):
        g = plane[0, c]
        top = g[y0, x0] * (1 - fx) + g[y0, x1] * fx
        bottom = g[y1, x0] * (1 - fx) + g[y1, x1] * fx
        out.append(top * (1 - fy) + bottom * fy)
    return torch.stack(out)


def _reference(points, levels):
    rows = []
    for p in points.tolist():
        feats = []
        for planes in levels:
            prod = 1.0
            for plane, (i, j) in zip(planes, PLANE_AXES, strict=True):
                prod = prod * _bilinear_loop(plane, p[i], p[j])
            feats.append(prod)
        rows.append(torch.cat(feats))
    return torch.stack(rows)


def _small_encoder():
    torch.manual_seed(0)
    enc = HexPlaneEncoder(HexPlaneConfig(feature_dim=2, resolution=(3, 4, 5, 3), multires=(1, 2))).double()
    with torch.no_grad():
        for p in enc.parameters():
            p.uniform_(-1, 1)  # time planes too, so that no plane is a constant
    return enc


@pytest.mark.parametrize("batches", [None, 1, 2, 4, 6])
def test_sampling_matches_looped_bilinear_reference_outputs_and_gradients(batches):
    enc = _small_encoder()
    g = torch.Generator().manual_seed(3)
    points = torch.rand(6, 4, generator=g, dtype=torch.float64) * 1.8 - 0.9
    points[0] = torch.tensor([-1.0, 1.0, 0.0, 1.0], dtype=torch.float64)  # corners and edges
    points[1] = torch.tensor([1.3, -1.2, 0.2, -2.0], dtype=torch.float64)  # outside: border clamp
    out = hexplane_features(points, enc.planes(), batches=batches)  # 4 batches: 2 padded points
    ref = _reference(points, enc.planes())
    assert out.shape == (6, 4)
    torch.testing.assert_close(out, ref)
    weights = torch.randn(6, 4, generator=g, dtype=torch.float64)
    grads = torch.autograd.grad((out * weights).sum(), list(enc.parameters()))
    grads_ref = torch.autograd.grad((ref * weights).sum(), list(enc.parameters()))
    for a, b in zip(grads, grads_ref, strict=True):
        torch.testing.assert_close(a, b)


def test_batches_split_the_points_not_the_values():
    enc = _small_encoder()
    points = (torch.rand(7, 4, dtype=torch.float64) * 2.4 - 1.2).requires_grad_()
    one = hexplane_features(points, enc.planes(), batches=1)
    for batches in (3, 7, 50):  # uneven split, one point per batch, more batches than points
        split = hexplane_features(points, enc.planes(), batches=batches)
        torch.testing.assert_close(split, one, rtol=0, atol=0)
        g_split = torch.autograd.grad(split.square().sum(), [points, *enc.parameters()])
        g_one = torch.autograd.grad(one.square().sum(), [points, *enc.parameters()], retain_graph=True)
        for a, b in zip(g_split, g_one, strict=True):
            torch.testing.assert_close(a, b)
    assert hexplane_features(points[:0], enc.planes(), batches=4).shape == (0, 4)
    with pytest.raises(ValueError, match="batches must be >= 1"):
        hexplane_features(points, enc.planes(), batches=0)


def test_gradcheck_wrt_points():
    enc = _small_encoder()
    points = (torch.rand(4, 4, dtype=torch.float64) * 1.6 - 0.8).requires_grad_()
    assert torch.autograd.gradcheck(lambda p: hexplane_features(p, enc.planes()), (points,))


def test_layout_and_init():
    cfg = HexPlaneConfig(feature_dim=3, resolution=(4, 5, 6, 7), multires=(1, 2))
    enc = HexPlaneEncoder(cfg)
    assert enc.out_dim == 6
    res = [[4, 5, 6, 7], [8, 10, 12, 7]]
    for level, planes in enumerate(enc.planes()):
        for k, (plane, (i, j)) in enumerate(zip(planes, PLANE_AXES, strict=True)):
            assert plane.shape == (1, 3, res[level][j], res[level][i])
            if k in TIME_PLANES:
                assert torch.equal(plane, torch.ones_like(plane))
            else:
                assert k in SPATIAL_PLANES and 0.1 <= plane.min() and plane.max() <= 0.5
    assert enc(torch.zeros(0, 4)).shape == (0, 6)


def test_regularizers_match_loops():
    enc = _small_encoder()
    cfg = HexPlaneConfig(plane_tv_weight=2.0, time_smoothness_weight=3.0, time_l1_weight=5.0)
    tv = smooth = l1 = 0.0
    for planes in enc.planes():
        for k in SPATIAL_PLANES:
            g = planes[k][0]
            d, h, w = g.shape
            dh = sum((g[c, y + 1, x] - g[c, y, x]) ** 2 for c in range(d) for y in range(h - 1) for x in range(w))
            dw = sum((g[c, y, x + 1] - g[c, y, x]) ** 2 for c in range(d) for y in range(h) for x in range(w - 1))
            tv += 2 * (dh / (d * (h - 1) * w) + dw / (d * h * (w - 1)))
        for k in TIME_PLANES:
            g = planes[k][0]  # [D, T, X]
            d, nt, w = g.shape
            sec = [
                (g[c, y + 2, x] - 2 * g[c, y + 1, x] + g[c, y, x]) ** 2
                for c in range(d)
                for y in range(nt - 2)
                for x in range(w)
            ]
            smooth += sum(sec) / len(sec)
            l1 += (1 - g).abs().mean()
    total = hexplane_regularization(enc.planes(), cfg)
    torch.testing.assert_close(total, 2.0 * tv + 3.0 * smooth + 5.0 * l1)
    fresh = HexPlaneEncoder(HexPlaneConfig(feature_dim=2, resolution=(3, 4, 5, 3), time_l1_weight=1.0))
    # At init the time planes are exactly 1: no time smoothness or L1 term, only the spatial TV.
    spatial_only = fresh.regularization()
    cfg_tv_only = HexPlaneConfig(plane_tv_weight=1e-4, time_smoothness_weight=0.0, time_l1_weight=0.0)
    torch.testing.assert_close(spatial_only, hexplane_regularization(fresh.planes(), cfg_tv_only))


def test_second_difference_variant_and_bad_config():
    enc = _small_encoder()
    cfg = HexPlaneConfig(plane_tv="second_difference", plane_tv_weight=1.0, time_smoothness_weight=0, time_l1_weight=0)
    planes = enc.planes()
    first = [planes[0][k][..., 1:, :] - planes[0][k][..., :-1, :] for k in SPATIAL_PLANES]
    expected = sum((f[..., 1:, :] - f[..., :-1, :]).square().mean() for f in first)
    first = [planes[1][k][..., 1:, :] - planes[1][k][..., :-1, :] for k in SPATIAL_PLANES]
    expected = expected + sum((f[..., 1:, :] - f[..., :-1, :]).square().mean() for f in first)
    torch.testing.assert_close(hexplane_regularization(planes, cfg), expected)
    with pytest.raises(ValueError, match="plane_tv"):
        HexPlaneEncoder(HexPlaneConfig(plane_tv="l2"))
    with pytest.raises(ValueError, match="resolution"):
        HexPlaneEncoder(HexPlaneConfig(resolution=(1, 4, 4, 4)))
