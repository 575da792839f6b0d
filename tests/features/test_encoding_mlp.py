import math

import pytest
import torch
from features_testutil import manual_pe

from kgs4d.features import PositionalEncoding, encoding_dim, make_mlp, positional_encoding
from kgs4d.features.mlp import init_linear_layers, zero_init_last


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_positional_encoding_matches_formula(dtype):
    x = torch.rand(5, 3, dtype=dtype) * 2 - 1
    out = positional_encoding(x, 4)
    assert out.shape == (5, encoding_dim(3, 4)) == (5, 27)
    assert out.dtype == dtype
    ref = manual_pe(x, 4)
    # Same set of columns; the layout interleaves the C dims inside each frequency block.
    torch.testing.assert_close(out[:, :3], x)
    for k in range(4):
        torch.testing.assert_close(out[:, 3 + 3 * k : 6 + 3 * k], torch.sin(math.pi * 2**k * x))
        torch.testing.assert_close(out[:, 15 + 3 * k : 18 + 3 * k], torch.cos(math.pi * 2**k * x))
    torch.testing.assert_close(out, ref)


def test_positional_encoding_options_and_module():
    x = torch.rand(2, 1)
    assert positional_encoding(x, 3, include_input=False).shape == (2, 6)
    torch.testing.assert_close(positional_encoding(x, 2, scale=1.0)[:, 1:2], torch.sin(x))
    module = PositionalEncoding(1, 3, include_input=False, scale=2.0)
    assert module.out_dim == 6
    torch.testing.assert_close(module(x), positional_encoding(x, 3, include_input=False, scale=2.0))
    assert positional_encoding(torch.zeros(0, 3), 2).shape == (0, 15)


def test_make_mlp_layers_and_zero_init():
    mlp = make_mlp(4, [8, 8], 2)
    linears = [m for m in mlp if isinstance(m, torch.nn.Linear)]
    assert [(m.in_features, m.out_features) for m in linears] == [(4, 8), (8, 8), (8, 2)]
    assert isinstance(mlp[-1], torch.nn.Linear)
    assert isinstance(make_mlp(4, [], 2, out_activation=True)[-1], torch.nn.ReLU)
    zero = make_mlp(4, [8], 2, zero_last=True)
    assert torch.count_nonzero(zero(torch.randn(3, 4))) == 0
    assert torch.count_nonzero(zero[0].weight) > 0


def test_init_linear_layers():
    torch.manual_seed(0)
    mlp = torch.nn.Sequential(torch.nn.ReLU(), make_mlp(400, [400], 3))
    before = [p.clone() for p in mlp.parameters()]
    init_linear_layers(mlp, "torch")
    assert all(torch.equal(a, b) for a, b in zip(before, mlp.parameters(), strict=True))
    init_linear_layers(mlp, "kaiming")
    first = mlp[1][0]
    assert first.weight.var().item() == pytest.approx(2 / 400, rel=0.05)
    assert torch.count_nonzero(first.bias) == 0
    zero_init_last(mlp)  # finds the last linear layer inside nested containers
    assert torch.count_nonzero(mlp[1][-1].weight) == 0 and torch.count_nonzero(first.weight) > 0
    with pytest.raises(ValueError, match="init must be one of"):
        init_linear_layers(mlp, "he")


def test_xavier_init_is_4dgs_initialize_weights():
    """4D-GS: ``init.xavier_uniform_(m.weight, gain=1)`` on every Linear; biases keep PyTorch's default."""
    torch.manual_seed(0)
    mlp = make_mlp(400, [200], 3)
    bias = mlp[0].bias.detach().clone()
    init_linear_layers(mlp, "xavier")
    assert mlp[0].weight.var().item() == pytest.approx(2 / (400 + 200), rel=0.05)
    assert torch.equal(mlp[0].bias, bias)
    from kgs4d.features import make_field
    from kgs4d.features.hexplane_field import HexPlaneFieldConfig

    assert HexPlaneFieldConfig().init == "xavier"  # the 4D-GS baseline is initialised as 4D-GS
    layer = make_field("hexplane").feature_out[0]
    assert layer.weight.var().item() == pytest.approx(2 / (layer.in_features + layer.out_features), rel=0.1)
