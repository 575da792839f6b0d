"""Each equation of the paper's section 3 recomputed by hand in float64 from the module's own weights."""

import math

import pytest
import torch
from features_testutil import SMALL_HYBRID, manual_mlp, manual_pe, perturb_, random_gaussians

from kgs4d.features import HybridConfig, HybridField
from kgs4d.features.hexplane import hexplane_features
from kgs4d.features.quaternion import quaternion_multiply


def _field(**extra):
    torch.manual_seed(0)
    field = HybridField(HybridConfig(**{**SMALL_HYBRID, **extra})).double()
    perturb_(field)  # heads are zero at init; make every layer count
    return field


def _by_hand(field, means, t):
    c = field.config
    lower, upper = field.bounds.lower, field.bounds.upper
    p = (means - lower) / (upper - lower) * 2 - 1
    hex_in = torch.cat([p, 2 * t - 1], dim=-1)
    f_init = manual_mlp(field.f_init.mlp, hexplane_features(hex_in, field.f_init.encoder.planes()))
    out = {"f_init": f_init}
    if c.use_adapter:
        a = field.adapter
        c_t = manual_mlp(a.mlp_time, manual_pe(t, c.time_freqs))
        s = 1 / (1 + torch.exp(-manual_mlp(a.mlp_imp, f_init)))
        g = 1 / (1 + torch.exp(-manual_mlp(a.mlp_gate, torch.cat([f_init, c_t], -1))))
        out["f_adapt"] = s * ((1 - g) * f_init + g * manual_mlp(a.mlp_trans, c_t))  # eq. (1)
    else:
        out["f_adapt"] = f_init
    parts = []
    if c.use_spatial:
        sp = field.spatial
        e_p = manual_mlp(sp.mlp_pos, manual_pe(p, c.pos_freqs))
        s_a = 1 / (1 + torch.exp(-manual_mlp(sp.mlp_attn, f_init)))
        out["f_spatial"] = f_init + s_a * e_p  # eq. (2)
        parts.append(out["f_spatial"])
    parts.append(out["f_adapt"])
    if c.use_multiscale:
        ms = field.multiscale
        hs = [manual_mlp(b, out["f_adapt"]) for b in ms.branches]
        ctx = sum(hs) / len(hs)
        logits = torch.stack([ctx @ ms.w[i] for i in range(len(hs))], -1)
        alpha = torch.exp(logits) / torch.exp(logits).sum(-1, keepdim=True)
        out["f_multi"] = sum(alpha[:, i : i + 1] * hs[i] for i in range(len(hs)))  # eq. (3)
        parts.append(out["f_multi"])
    out["h"] = manual_mlp(field.fusion, torch.cat(parts, -1))
    return out


@pytest.mark.parametrize(
    "switches",
    [{}, {"use_spatial": False}, {"use_adapter": False}, {"use_multiscale": False}],
    ids=["full", "no-spatial", "no-adapter", "no-multiscale"],
)
def test_features_match_equations(switches):
    field = _field(**switches)
    means, quats, scales, t = random_gaussians(7, torch.float64)
    got = field.features(means * 1.5, t)
    ref = _by_hand(field, means * 1.5, t)
    assert set(got) == set(ref)
    for key in ref:
        torch.testing.assert_close(got[key], ref[key], msg=key)
    fused = [m for m in field.fusion if isinstance(m, torch.nn.Linear)]
    expected_in = 16 * (1 + (switches.get("use_spatial", True)) + (switches.get("use_multiscale", True)))
    assert fused[0].in_features == expected_in and fused[-1].out_features == 32
    assert (got["h"] >= 0).all()  # ReLU after the fusion's last layer (fusion_out_activation=True)


def test_heads_and_deformation_match_by_hand():
    field = _field()
    means, quats, scales, t = random_gaussians(9, torch.float64)
    quats = quats * 2.0
    out = field.deform(means, quats, scales, t)
    h = _by_hand(field, means, t)["h"]
    dx = 0.1 * manual_mlp(field.head_translation, h)
    ds = 0.05 * manual_mlp(field.head_scale, h)
    dq = torch.tensor([1.0, 0, 0, 0], dtype=torch.float64) + 0.05 * manual_mlp(field.head_rotation, h)
    dq = dq / dq.norm(dim=-1, keepdim=True)
    w1, v1 = dq[:, :1], dq[:, 1:]
    w2, v2 = quats[:, :1], quats[:, 1:]
    q_ref = torch.cat([w1 * w2 - (v1 * v2).sum(-1, keepdim=True), w1 * v2 + w2 * v1 + torch.cross(v1, v2, dim=-1)], -1)
    torch.testing.assert_close(out.means, means + dx)
    torch.testing.assert_close(out.scales, scales + ds)
    torch.testing.assert_close(out.quats, q_ref)
    torch.testing.assert_close(out.quats, quaternion_multiply(dq, quats))
    torch.testing.assert_close(out.quats.norm(dim=-1), quats.norm(dim=-1))
    assert (out.means - means).abs().max() > 1e-3  # the check is not vacuous


def test_scale_bound_limits_the_log_scale_change():
    free, bounded = _field(), _field(scale_bound=0.01)
    means, quats, scales, t = random_gaussians(9, torch.float64)
    ds = free.deform(means, quats, scales, t).scales - scales
    out = bounded.deform(means, quats, scales, t)
    torch.testing.assert_close(out.scales - scales, 0.01 * torch.tanh(ds / 0.01))
    torch.testing.assert_close(out.means, free.deform(means, quats, scales, t).means)
    assert ds.abs().max() > 0.02 and (out.scales - scales).abs().max() <= 0.01 + 1e-12  # the bound is reached
    with pytest.raises(ValueError, match="scale_bound must be >= 0"):
        HybridField(HybridConfig(**{**SMALL_HYBRID, "scale_bound": -1.0}))


def test_time_encoding_uses_pi_octaves():
    field = _field()
    t = torch.tensor([[0.25]], dtype=torch.float64)
    enc = field.adapter.encode_time(t)
    assert enc.shape == (1, 1 + 2 * field.config.time_freqs)
    torch.testing.assert_close(enc[0, 1], torch.tensor(math.sin(math.pi * 0.25), dtype=torch.float64))


def test_multiscale_branch_depths_configurable():
    field = _field(branch_depths=(1, 2, 3, 2))
    depths = [sum(isinstance(m, torch.nn.Linear) for m in b) for b in field.multiscale.branches]
    assert depths == [1, 2, 3, 2] and field.multiscale.w.shape == (4, 16)
    means, _, _, t = random_gaussians(5, torch.float64)
    torch.testing.assert_close(field.features(means, t)["f_multi"], _by_hand(field, means, t)["f_multi"])
    with pytest.raises(ValueError, match="depths"):
        HybridField(HybridConfig(**{**SMALL_HYBRID, "branch_depths": ()}))


def test_shared_time_path_matches_equations_and_gradients():
    """One time for every Gaussian takes the adapter's broadcast path: same values and gradients as eq. (1)."""
    field = _field()
    means, _, _, _ = random_gaussians(6, torch.float64)
    t = torch.full((6, 1), 0.37, dtype=torch.float64)
    params = list(field.adapter.parameters())
    got = field.features(means, t)["h"]
    ref = _by_hand(field, means, t)["h"]
    torch.testing.assert_close(got, ref)
    weights = torch.randn_like(ref)
    grads = torch.autograd.grad((got * weights).sum(), params)
    ref_grads = torch.autograd.grad((ref * weights).sum(), params)
    for g, r in zip(grads, ref_grads, strict=True):
        torch.testing.assert_close(g, r)
    assert all(g.abs().max() > 0 for g in grads)


def test_shared_time_path_keeps_per_row_time_gradients():
    """Equal times that require grad take the per-row path (gradcheck), ones that do not still take the shared one."""
    field = _field()
    means, quats, scales, _ = random_gaussians(4, torch.float64)
    t = torch.full((4, 1), 0.5, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda t: field.deform(means, quats, scales, t).means, (t,))
    rows = []
    hook = field.adapter.mlp_time.register_forward_hook(lambda module, args, out: rows.append(out.shape[0]))
    try:
        with_grad = field.deform(means, quats, scales, t).means
        shared = field.deform(means, quats, scales, t.detach()).means
        with torch.no_grad():
            field.deform(means, quats, scales, t)
    finally:
        hook.remove()
    assert rows == [4, 1, 1]
    torch.testing.assert_close(shared, with_grad)
