import pytest

from kgs4d.features import make_field
from kgs4d.features.hexplane import HexPlaneEncoder
from kgs4d.train.config import LrSchedule, OptimConfig
from kgs4d.train.optim import field_param_groups, make_field_optimizer


@pytest.mark.parametrize("method", ["hexplane", "hybrid"])
def test_hexplane_grids_get_the_grid_learning_rate(method):
    field = make_field(method)
    encoder_params = {id(p) for m in field.modules() if isinstance(m, HexPlaneEncoder) for p in m.parameters()}
    groups = field_param_groups(field)
    assert {id(p) for p in groups["grid"]} == encoder_params and encoder_params
    assert not encoder_params & {id(p) for p in groups["deformation"]}
    opt = make_field_optimizer(field, OptimConfig(field=LrSchedule(1e-3), grid=LrSchedule(1e-2)))
    lrs = {g["name"]: g["lr"] for g in opt.param_groups}
    assert lrs == {"deformation": pytest.approx(1e-3), "grid": pytest.approx(1e-2)}


def test_mlp_field_has_no_grid_group():
    assert field_param_groups(make_field("mlp"))["grid"] == []


def test_with_init_keeps_the_decay_ratio():
    moved = LrSchedule(1e-2, 1e-3).with_init(3e-2)
    assert moved.init == pytest.approx(3e-2) and moved.final == pytest.approx(3e-3)
    assert moved.at(0.5) == pytest.approx(3 * LrSchedule(1e-2, 1e-3).at(0.5))
    assert LrSchedule(1e-3).with_init(2e-3) == LrSchedule(2e-3)
    with pytest.raises(ValueError, match="must be > 0, got 0.0"):
        LrSchedule(1e-3).with_init(0.0)


def test_grid_schedule_falls_back_to_the_field_rate():
    assert OptimConfig(field=LrSchedule(1e-3)).grid_schedule == LrSchedule(1e-3)
    assert OptimConfig(grid=LrSchedule(1e-2, 1e-3)).grid_schedule == LrSchedule(1e-2, 1e-3)
