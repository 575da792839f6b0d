from __future__ import annotations

import math

import kornia
import pytest
import torch
import torch.nn.functional as F

from kgs4d.eval import (
    LpipsScorer,
    LpipsUnavailableError,
    lpips_status,
    ms_ssim,
    psnr,
    quantize_8bit,
    ssim_3dgs,
    ssim_kornia,
    to_bchw,
)


def _ref_window(size: int = 11, sigma: float = 1.5) -> torch.Tensor:
    g = torch.tensor([math.exp(-((x - size // 2) ** 2) / (2 * sigma**2)) for x in range(size)], dtype=torch.float64)
    g = g / g.sum()
    return torch.outer(g, g)


def _ref_ssim_map(img1: torch.Tensor, img2: torch.Tensor) -> torch.Tensor:
    """3D-GS's utils/loss_utils.py::_ssim, written out with conv2d (inputs [B, C, H, W])."""
    c = img1.shape[1]
    w = _ref_window().to(img1).expand(c, 1, 11, 11)
    mu1 = F.conv2d(img1, w, padding=5, groups=c)
    mu2 = F.conv2d(img2, w, padding=5, groups=c)
    s1 = F.conv2d(img1 * img1, w, padding=5, groups=c) - mu1**2
    s2 = F.conv2d(img2 * img2, w, padding=5, groups=c) - mu2**2
    s12 = F.conv2d(img1 * img2, w, padding=5, groups=c) - mu1 * mu2
    c1, c2 = 0.01**2, 0.03**2
    return ((2 * mu1 * mu2 + c1) * (2 * s12 + c2)) / ((mu1**2 + mu2**2 + c1) * (s1 + s2 + c2))


def _pair(shape=(2, 20, 24, 3), seed=0):
    g = torch.Generator().manual_seed(seed)
    a = torch.rand(shape, generator=g, dtype=torch.float64)
    b = (a + 0.1 * torch.randn(shape, generator=g, dtype=torch.float64)).clamp(0, 1)
    return a, b


def test_to_bchw_layout():
    x = torch.arange(2 * 3 * 4 * 5, dtype=torch.float32).reshape(2, 3, 4, 5)
    y = to_bchw(x)
    assert y.shape == (2, 5, 3, 4)
    assert torch.equal(y[1, 2, 0, 3], x[1, 0, 3, 2])
    assert to_bchw(x[0]).shape == (1, 5, 3, 4)


def test_ssim_3dgs_matches_conv2d_reference_outputs_and_grads():
    a, b = _pair()
    a.requires_grad_(True)
    ours = ssim_3dgs(a, b)
    ref = _ref_ssim_map(a.permute(0, 3, 1, 2), b.permute(0, 3, 1, 2)).mean(dim=(1, 2, 3))
    torch.testing.assert_close(ours, ref, rtol=1e-10, atol=1e-12)
    (g_ours,) = torch.autograd.grad(ours.sum(), a)
    (g_ref,) = torch.autograd.grad(ref.sum(), a)
    torch.testing.assert_close(g_ours, g_ref, rtol=1e-9, atol=1e-12)


def test_ssim_variants_differ_at_borders_and_agree_on_identity():
    a, b = _pair((1, 16, 16, 3))
    assert ssim_3dgs(a, a).item() == pytest.approx(1.0, abs=1e-9)
    assert ssim_kornia(a, a).item() == pytest.approx(1.0, abs=1e-9)
    k = kornia.metrics.ssim(a.permute(0, 3, 1, 2), b.permute(0, 3, 1, 2), 11).mean()
    torch.testing.assert_close(ssim_kornia(a, b)[0], k)
    assert abs(ssim_3dgs(a, b).item() - ssim_kornia(a, b).item()) > 1e-4


def test_ssim_variants_agree_when_both_images_are_equal_near_the_borders():
    """Equal within twice the window's radius of every border: the padded windows see equal images."""
    a, b = _pair((1, 32, 32, 3))
    border = torch.ones(1, 32, 32, 1, dtype=torch.bool)
    border[:, 10:-10, 10:-10] = False
    a, b = a.masked_fill(border, 1.0), b.masked_fill(border, 1.0)
    torch.testing.assert_close(ssim_3dgs(a, b), ssim_kornia(a, b), rtol=1e-6, atol=1e-7)


def test_psnr_per_image():
    a, b = _pair((3, 8, 8, 3))
    mse = ((a - b) ** 2).mean(dim=(1, 2, 3))
    torch.testing.assert_close(psnr(a, b), -10 * torch.log10(mse))
    assert psnr(a, b).shape == (3,)


def test_quantize_8bit():
    x = torch.tensor([-0.2, 0.0, 0.5, 0.501, 1.0, 1.3])
    q = quantize_8bit(x)
    assert torch.all(q >= 0) and torch.all(q <= 1)
    torch.testing.assert_close(q * 255, torch.round(q * 255))
    assert q[2].item() == pytest.approx(128 / 255)


def _ref_ms_ssim(a: torch.Tensor, b: torch.Tensor, levels: int) -> torch.Tensor:
    w = torch.tensor([0.0448, 0.2856, 0.3001, 0.2363, 0.1333][:levels], dtype=torch.float64)
    w = w / w.sum()
    x, y = a.permute(0, 3, 1, 2), b.permute(0, 3, 1, 2)
    c = x.shape[1]
    win = _ref_window().to(x).expand(c, 1, 11, 11)
    out = torch.ones(x.shape[0], dtype=torch.float64)
    for i in range(levels):
        mu1, mu2 = F.conv2d(x, win, padding=5, groups=c), F.conv2d(y, win, padding=5, groups=c)
        s1 = F.conv2d(x * x, win, padding=5, groups=c) - mu1**2
        s2 = F.conv2d(y * y, win, padding=5, groups=c) - mu2**2
        s12 = F.conv2d(x * y, win, padding=5, groups=c) - mu1 * mu2
        cs = (2 * s12 + 0.03**2) / (s1 + s2 + 0.03**2)
        if i == levels - 1:
            term = (_ref_ssim_map(x, y)).mean(dim=(1, 2, 3))
        else:
            term = cs.mean(dim=(1, 2, 3))
        out = out * term.clamp_min(0) ** w[i]
        x, y = F.avg_pool2d(x, 2), F.avg_pool2d(y, 2)
    return out


def test_ms_ssim_matches_reference_and_orders_quality():
    a, b = _pair((2, 48, 48, 3))
    torch.testing.assert_close(ms_ssim(a, b), _ref_ms_ssim(a, b, levels=3))
    assert ms_ssim(a, a)[0].item() == pytest.approx(1.0, abs=1e-9)
    worse = (a + 0.3 * torch.randn_like(a)).clamp(0, 1)
    assert torch.all(ms_ssim(a, worse) < ms_ssim(a, b))


def test_shape_mismatch_is_a_clear_error():
    with pytest.raises(Exception, match="same shape"):
        psnr(torch.rand(1, 8, 8, 3), torch.rand(1, 8, 9, 3))


def test_lpips_never_downloads():
    ok, reason = lpips_status("vgg")
    if ok:
        scorer = LpipsScorer("vgg")
        a, _ = _pair((1, 32, 32, 3))
        assert scorer(a.float(), a.float()).item() == pytest.approx(0.0, abs=1e-5)
    else:
        assert reason
        with pytest.raises(LpipsUnavailableError, match="lpips|LPIPS"):
            LpipsScorer("vgg")
    bad_ok, bad_reason = lpips_status("resnet")
    assert not bad_ok and "unknown" in bad_reason
