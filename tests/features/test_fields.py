import pytest
import torch
from features_testutil import SMALL, SMALL_HYBRID, motion, perturb_, random_gaussians, small_field
from kornia.core.exceptions import DeviceError, ShapeError, TypeCheckError

from kgs4d.features import FIELDS, HybridConfig, HybridField, make_field

VARIANTS = [(name, {}) for name in FIELDS] + [
    ("hybrid", {"f_init": "pe_mlp"}),
    ("hybrid", {"f_init": "embedding", "num_gaussians": 6}),
    ("hybrid", {"init": "torch"}),
    ("hexplane", {"init": "kaiming"}),
]
IDS = [n + "".join(f"-{e[k]}" for k in ("f_init", "init") if k in e) for n, e in VARIANTS]


@pytest.mark.parametrize(("name", "extra"), VARIANTS, ids=IDS)
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_identity_at_init(name, extra, dtype):
    field = small_field(name, dtype, **extra)
    means, quats, scales, t = random_gaussians(6, dtype)
    out = field.deform(means, quats * 1.7, scales, t)
    assert all(x.dtype == dtype for x in out)
    assert torch.equal(out.means, means) and torch.equal(out.quats, quats * 1.7) and torch.equal(out.scales, scales)


@pytest.mark.parametrize("name", FIELDS)
def test_default_configs_are_identity_at_init(name):
    means, quats, scales, _ = random_gaussians(4)
    out = make_field(name)(means, quats, scales, 0.5)
    assert torch.equal(out.means, means) and torch.equal(out.quats, quats) and torch.equal(out.scales, scales)


@pytest.mark.parametrize(("name", "extra"), VARIANTS, ids=IDS)
def test_zero_gaussians(name, extra):
    field = small_field(name, **extra)
    means, quats, scales, t = random_gaussians(0)
    out = field.deform(means, quats, scales, t)
    assert [tuple(x.shape) for x in out] == [(0, 3), (0, 4), (0, 3)]
    assert [tuple(x.shape) for x in field(means, quats, scales, 0.5)] == [(0, 3), (0, 4), (0, 3)]


def test_zero_gaussians_forward_times():
    field = small_field("hybrid")
    means, quats, scales, _ = random_gaussians(0)
    out = field.forward_times(means, quats, scales, torch.rand(3))
    assert [tuple(x.shape) for x in out] == [(3, 0, 3), (3, 0, 4), (3, 0, 3)]


@pytest.mark.parametrize(("name", "extra"), VARIANTS, ids=IDS)
def test_forward_times_matches_loop(name, extra):
    field = small_field(name, torch.float64, **extra)
    perturb_(field, 0.2)
    means, quats, scales, _ = random_gaussians(6, torch.float64)
    times = torch.tensor([0.0, 0.3, 1.0], dtype=torch.float64)
    batched = field.forward_times(means, quats, scales, times)
    for k, time in enumerate(times.tolist()):
        single = field(means, quats, scales, time)
        for a, b in zip(batched, single, strict=True):
            torch.testing.assert_close(a[k], b)
    if name != "static":
        assert (batched.means[0] - batched.means[2]).abs().max() > 1e-4  # time matters


@pytest.mark.parametrize(("name", "extra"), [v for v in VARIANTS if v[0] != "static"], ids=IDS[1:])
def test_gradients_reach_every_parameter(name, extra):
    # Zero-initialised last layers block the gradient of everything before them at step 0, so: check that the heads'
    # last layers get a gradient at step 0, take one Adam step, then check that every parameter gets a non-zero
    # gradient from the data term alone (no regulariser, which would touch every plane on its own).
    field = small_field(name, **extra)
    means, quats, scales, t = random_gaussians(6)
    target = motion(means, t)

    def loss_and_grads():
        field.zero_grad()
        out = field.deform(means, quats, scales, t)
        loss = (out.means - target).square().mean() + (out.scales - scales - 0.1).square().mean()
        loss = loss + (out.quats - torch.roll(quats, 1, dims=-1)).square().mean()
        loss.backward()
        return {n: p.grad for n, p in field.named_parameters()}

    grads = loss_and_grads()
    heads = [m for n, m in field.named_children() if n.startswith("head_")]
    last = [[x for x in head.modules() if isinstance(x, torch.nn.Linear)][-1] for head in heads]
    assert len(last) == 3 and all(layer.weight.grad.abs().sum() > 0 for layer in last)
    torch.optim.Adam(field.parameters(), lr=1e-2).step()
    grads = loss_and_grads()
    dead = [n for n, g in grads.items() if g is None or not g.abs().sum() > 0]
    assert not dead, f"parameters without gradient: {dead}"


def test_regularization_values():
    for name in FIELDS:
        field = small_field(name)
        reg = field.regularization()
        assert reg.shape == ()
        if name == "static" or name == "mlp":
            assert reg == 0
        else:
            assert reg > 0  # spatial planes start random: TV > 0
            reg.backward()
    assert small_field("hybrid", f_init="pe_mlp").regularization() == 0


def test_bounds_normalise_positions():
    torch.manual_seed(0)
    lower, upper = torch.tensor([-4.0, 0.0, 1.0]), torch.tensor([4.0, 2.0, 5.0])
    field = make_field("hexplane", bounds=(lower, upper), **SMALL["hexplane"])
    torch.testing.assert_close(field.bounds(torch.stack([lower, upper])), torch.tensor([[-1.0] * 3, [1.0] * 3]))
    field.set_bounds(torch.zeros(3), torch.ones(3))
    torch.testing.assert_close(field.bounds(torch.full((1, 3), 0.75)), torch.full((1, 3), 0.5))
    hybrid = make_field("hybrid", bounds=(lower, upper), **SMALL_HYBRID)
    torch.testing.assert_close(hybrid.bounds.upper, upper)
    with pytest.raises(ValueError, match="must exceed"):
        hybrid.set_bounds(upper, lower)
    with pytest.raises(ShapeError, match="lower must be"):
        hybrid.set_bounds(torch.zeros(2), torch.ones(2))


def test_bad_inputs_raise_clear_errors():
    field = small_field("hybrid")
    means, quats, scales, t = random_gaussians(4)
    with pytest.raises(ShapeError, match="quats must be"):
        field.deform(means, quats[:, :3], scales, t)
    with pytest.raises(ShapeError, match="same N"):
        field.deform(means, quats[:3], scales, t)
    with pytest.raises(ShapeError, match="t must be"):
        field.deform(means, quats, scales, t[:, 0])
    with pytest.raises(TypeCheckError, match="share one floating dtype"):
        field.deform(means, quats.double(), scales, t)
    with pytest.raises(TypeCheckError, match=r"convert the field"):
        field.deform(means.double(), quats.double(), scales.double(), t.double())
    with pytest.raises(DeviceError, match="one device"):
        field.deform(means, quats.to("meta"), scales, t)
    with pytest.raises(ValueError, match="f_init"):
        HybridField(HybridConfig(f_init="grid"))


def test_embedding_follows_densification():
    field = small_field("hybrid", torch.float64, f_init="embedding", num_gaussians=4)
    perturb_(field, 0.2)
    means, quats, scales, t = random_gaussians(4, torch.float64)
    before = field.deform(means, quats, scales, t)
    parents = torch.tensor([0, 2, 3, 2, 2])  # prune 1, clone 2 twice
    field.remap(parents)
    assert field.f_init.weight.shape == (5, 16)
    after = field.deform(means[parents], quats[parents], scales[parents], t[parents])
    for a, b in zip(after, before, strict=True):
        torch.testing.assert_close(a, b[parents])
    with pytest.raises(ValueError, match="remap"):
        field.deform(means, quats, scales, t)
    with pytest.raises(ValueError, match="1D integer"):
        field.remap(torch.zeros(3))
    small_field("hybrid", f_init="pe_mlp").remap(parents)  # no per-Gaussian state: a no-op


def test_kaiming_init_keeps_the_signal_through_the_hybrid_stack():
    """PyTorch's default init leaves h nearly constant over points; He weights keep it varying (docs/features.md)."""
    points, t = torch.rand(500, 3) * 3.2 - 1.6, torch.rand(500, 1)
    spread = {}
    for init in ("torch", "kaiming"):
        torch.manual_seed(0)
        spread[init] = make_field("hybrid", init=init).features(points, t)["h"].std(dim=0).mean()
    assert spread["kaiming"] > 10 * spread["torch"]
    with pytest.raises(ValueError, match="init must be one of"):
        make_field("hexplane", init="glorot")


def test_d3dgs_means_get_their_gradient_through_the_translation_only():
    """D3DGS calls ``deform.step(gaussians.get_xyz.detach(), t)``: no gradient flows into x through the network."""
    field = small_field("mlp", torch.float64)
    perturb_(field, 0.5)
    means, quats, scales, t = random_gaussians(6, torch.float64)
    means.requires_grad_(True)
    moved = field.deform(means, quats, scales, t).means
    assert (moved - means).abs().max() > 1e-3  # the field moves them
    (grad,) = torch.autograd.grad(moved.sum(), means)
    torch.testing.assert_close(grad, torch.ones_like(means))
