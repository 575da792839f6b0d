import dataclasses

import pytest
import torch

from kgs4d.train import preset, with_overrides
from kgs4d.train.presets import SMALL_GRID


def test_field_options_merge_over_the_preset_and_strategy_fields_replace():
    base = preset("builtin", method="hybrid")
    cfg = with_overrides(base, {"pos_freqs": 4, "init_hidden": [32]}, {"refine_every": 7, "grow_grad2d": 1e-4})
    assert cfg.field_overrides == {**SMALL_GRID, "pos_freqs": 4, "init_hidden": [32]}
    assert cfg.strategy == dataclasses.replace(base.strategy, refine_every=7, grow_grad2d=1e-4)
    assert with_overrides(base) == base and with_overrides(base, {}, {}) == base


@pytest.mark.parametrize(
    ("field", "strategy", "message"),
    [
        ({"width": 3}, None, "has no option \\['width'\\]"),
        ({"pos_freqs": "4"}, None, "'pos_freqs' must be of type int, got '4'"),
        ({"use_spatial": 1}, None, "'use_spatial' must be of type bool"),
        ({"pos_freqs": {"a": 1}}, None, "'pos_freqs' must be of type int, got \\{'a': 1\\}"),
        ({"hexplane": {"channels": 3}}, None, "channels"),
        ({"hexplane": {"feature_dim": "4"}}, None, "'hexplane.feature_dim' must be of type int, got '4'"),
        ({"time_freqs": -3}, None, "HybridConfig: time_freqs must be >= 0, got -3"),
        ({"pos_freqs": -1, "feature_dim": 0}, None, "feature_dim must be >= 1, got 0; pos_freqs must be >= 0"),
        ({"branch_depths": [2, 0]}, None, "branch_depths must be >= 1 each, got \\(2, 0\\)"),
        ({"scale_bound": float("nan")}, None, "scale_bound must be >= 0 and finite"),
        ({"hexplane": {"multires": [1, 0]}}, None, "HexPlaneConfig: multires must be >= 1 each"),
        ({"hexplane": {"time_l1_weight": -1.0}}, None, "time_l1_weight must be finite and >= 0"),
        ([4], None, "field options must be a mapping"),
        (None, {"prune_tiny": 1}, "unknown option\\(s\\) \\['prune_tiny'\\]"),
        (None, {"refine_every": 0}, "refine_every must be >= 1"),
        (None, "often", "strategy options must be a mapping"),
    ],
)
def test_bad_options_are_value_errors_that_name_them(field, strategy, message):
    with pytest.raises(ValueError, match=message):
        with_overrides(preset("builtin", method="hybrid"), field, strategy)


def test_field_options_are_checked_against_the_method():
    with pytest.raises(ValueError, match="unknown method 'nope'"):
        with_overrides(preset("builtin", method="nope"), {"pos_freqs": 4})
    with pytest.raises(ValueError, match="'hexplane' \\(HexPlaneFieldConfig\\) has no option \\['pos_freqs'\\]"):
        with_overrides(preset("builtin", method="hexplane"), {"pos_freqs": 4})
    with pytest.raises(ValueError, match="HexPlaneFieldConfig: net_width must be >= 1, got 0"):
        with_overrides(preset("builtin", method="hexplane"), {"net_width": 0})
    with pytest.raises(ValueError, match="D3DGSConfig: skip must lie in \\[0, depth=4\\), got 4"):
        with_overrides(preset("builtin", method="mlp"), {"depth": 4, "skip": 4})


def test_a_nested_option_merges_with_the_presets():
    base = preset("builtin", method="hybrid")
    merged = with_overrides(base, {"hexplane": {"feature_dim": 8}}).field_overrides["hexplane"]
    assert merged == {**base.field_overrides["hexplane"], "feature_dim": 8}  # the preset's small grid is kept


def test_a_given_sub_config_must_be_the_methods():
    """A preset's ``hexplane`` is left out for ``mlp``; the same given by the user, or a misspelt one, is an error."""
    mlp = preset("builtin", method="mlp")
    assert "hexplane" in mlp.field_overrides and with_overrides(mlp, {"depth": 4, "skip": 2}).field_overrides["depth"]
    with pytest.raises(ValueError, match="'mlp' \\(D3DGSConfig\\) has no option \\['hexplane'\\]"):
        with_overrides(mlp, {"hexplane": {"feature_dim": 4}})
    with pytest.raises(ValueError, match="has no option \\['hexplan'\\]"):
        with_overrides(preset("builtin", method="hybrid"), {"hexplan": {"feature_dim": 4}})


def test_the_device_is_checked():
    with pytest.raises(ValueError, match="device 'gpu0' is not a torch device"):
        dataclasses.replace(preset("builtin"), device="gpu0")
    cuda = dataclasses.replace(preset("builtin"), device="cuda:7")  # a model trained elsewhere still loads
    if torch.cuda.device_count() < 8:
        with pytest.raises(ValueError, match="device 'cuda:7', but this"):
            with_overrides(cuda)
