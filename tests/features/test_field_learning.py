"""Small learning tests without a renderer: fit a known motion of 256 points (rotation about z plus a travelling
wave, :func:`features_testutil.motion`) from the deformed means alone, 300 Adam steps on CPU."""

import functools

import pytest
import torch
from features_testutil import motion, small_field

N_POINTS, N_TIMES, STEPS = 256, 16, 300


@pytest.fixture(autouse=True)
def _one_thread():
    # These problems are far too small for intra-op threads; on a shared machine threads make them ~10x slower.
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def _fit(name, **extra):
    return _fit_cached(name, tuple(sorted(extra.items())))


@functools.lru_cache
def _fit_cached(name, extra):
    field = small_field(name, **dict(extra))
    g = torch.Generator().manual_seed(5)
    means = torch.rand(N_POINTS, 3, generator=g) * 2 - 1
    quats = torch.zeros(N_POINTS, 4)
    quats[:, 0] = 1
    scales = torch.full((N_POINTS, 3), -3.0)
    times = torch.linspace(0, 1, N_TIMES)
    targets = torch.stack([motion(means, torch.full((N_POINTS, 1), float(t))) for t in times])
    amplitude = (targets - means).square().sum(-1).mean().sqrt().item()
    params = list(field.parameters())
    if params:
        opt = torch.optim.Adam(params, lr=1e-2)
        for _ in range(STEPS):
            idx = torch.randint(0, N_TIMES, (4,), generator=g)
            out = field.forward_times(means, quats, scales, times[idx])
            loss = (out.means - targets[idx]).square().sum(-1).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
    with torch.no_grad():
        err = (field.forward_times(means, quats, scales, times).means - targets).square().sum(-1).mean().sqrt()
    return amplitude, err.item()


# RMSE of the fitted means over all points and times, as a fraction of the motion's RMS amplitude (about 0.31).
# This is a capacity test (every time is a training time), so the hybrid variants use 6 time octaves; the
# default of 2 (a smoother time code, docs/features.md) is tested on its own.
# Measured (torch 2.13 CPU): mlp 0.07, hexplane 0.04, hybrid 0.04 (0.11 with 2 octaves), no-spatial 0.24,
# no-adapter 0.12, no-multiscale 0.07, pe_mlp 0.08, embedding 0.13.
T6 = {"time_freqs": 6}
CASES = [
    ("mlp", {}, 0.35),
    ("hexplane", {}, 0.1),
    ("hybrid", {}, 0.2),
    ("hybrid", T6, 0.1),
    ("hybrid-no-spatial", T6, 0.35),
    ("hybrid-no-adapter", T6, 0.35),
    ("hybrid-no-multiscale", T6, 0.35),
    ("hybrid", {"f_init": "pe_mlp", **T6}, 0.35),
    ("hybrid", {"f_init": "embedding", "num_gaussians": N_POINTS, **T6}, 0.35),
]


IDS = [c[0] + "".join("-" + str(v) for v in c[1].values()) for c in CASES]


@pytest.mark.parametrize(("name", "extra", "max_rel_error"), CASES, ids=IDS)
def test_field_fits_known_motion(name, extra, max_rel_error):
    amplitude, err = _fit(name, **extra)
    assert err < max_rel_error * amplitude, f"{name}: rmse {err:.4f} vs amplitude {amplitude:.4f}"


def test_static_cannot_fit_and_hybrid_hexplane_can():
    amplitude, static_err = _fit("static")
    assert static_err == pytest.approx(amplitude, rel=1e-6)  # no parameters: the error is the motion itself
    for name, extra in (("hybrid", T6), ("hexplane", {})):
        _, err = _fit(name, **extra)
        assert static_err / err > 10, f"{name}: static rmse / {name} rmse = {static_err / err:.1f}"
