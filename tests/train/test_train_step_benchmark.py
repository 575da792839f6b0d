"""``benchmarks/train_step.py``: the stages of a training step, timed with hooks that leave the step unchanged."""

from __future__ import annotations

import dataclasses
import time

import pytest
import torch

from kgs4d.features.base import DeformedGaussians
from kgs4d.train import Trainer
from tests.benchmark_module import load_benchmark
from tests.train.fakes import TinyField, fake_field_factory

FIELD_FORWARD_S = 0.03
FIELD_BACKWARD_S = 0.06


class _SlowBackward(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x):
        return x.clone()

    @staticmethod
    def backward(ctx, grad):
        time.sleep(FIELD_BACKWARD_S)
        return grad


class SlowField(TinyField):
    """TinyField that sleeps a known time in its forward and, on the translation's path, in its backward."""

    def deform(self, means, quats, scales, t):
        time.sleep(FIELD_FORWARD_S)
        out = super().deform(means, quats, scales, t)
        moved = means + _SlowBackward.apply(out.means - means)
        return DeformedGaussians(moved, out.quats, out.scales)


def _slow_factory(name, bounds, overrides):
    return SlowField(bounds) if name == "slow" else fake_field_factory(name, bounds, overrides)


def _trainer(bench, scene, config, injected, method, field_factory=None):
    config = bench.steady_config(dataclasses.replace(config, method=method), None)
    kwargs = dict(injected, field_factory=field_factory or injected["field_factory"])
    trainer = Trainer(scene, config, None, **kwargs)
    trainer.step = config.coarse_iterations
    return trainer


def test_instrumented_steps_train_exactly_like_plain_ones(tiny_scene, tiny_config, injected):
    bench = load_benchmark("train_step")
    plain, timed = (_trainer(bench, tiny_scene, tiny_config, injected, "tiny") for _ in range(2))
    bench.instrument(timed, bench.StepClock())
    for _ in range(4):
        plain.train_step()
        timed.train_step()
    for a, b in zip(plain.model.parameters(), timed.model.parameters(), strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0)


def test_stages_partition_the_step_and_attribute_a_slow_field(tiny_scene, tiny_config, injected):
    bench = load_benchmark("train_step")
    trainer = _trainer(bench, tiny_scene, tiny_config, injected, "slow", _slow_factory)
    clock = bench.StepClock()
    bench.instrument(trainer, clock)
    for _ in range(2):
        clock.reset()
        start = time.perf_counter()
        trainer.train_step()
        end = time.perf_counter()
        stages = clock.stages(start, end)
        assert set(stages) == set(bench.STAGES)
        assert min(stages.values()) >= 0
        assert sum(stages.values()) == pytest.approx(end - start, abs=1e-9)
        assert stages["field_forward"] >= FIELD_FORWARD_S
        assert stages["field_backward"] >= FIELD_BACKWARD_S
        assert stages["render_backward"] < FIELD_BACKWARD_S / 2
        assert stages["other_forward"] < FIELD_FORWARD_S / 2


def test_profile_of_a_static_and_a_field_method(tiny_scene, tiny_config, injected):
    bench = load_benchmark("train_step")
    trainers = {
        "static": _trainer(bench, tiny_scene, tiny_config, injected, "static"),
        "slow": _trainer(bench, tiny_scene, tiny_config, injected, "slow", _slow_factory),
    }
    counts = {m: t.model.num_gaussians for m, t in trainers.items()}
    result = bench.profile(trainers, warmup=1, reps=3)
    assert list(result) == ["static", "slow"]
    assert result["static"]["step_ratio_to_baseline"] == 1.0
    assert result["slow"]["step_ratio_to_baseline"] > 1.0
    assert result["static"]["stages_ms"]["field_forward"] == 0.0
    assert result["static"]["stages_ms"]["field_backward"] == 0.0
    assert result["slow"]["stages_ms"]["field_backward"] >= 1000 * FIELD_BACKWARD_S
    assert {m: r["num_gaussians"] for m, r in result.items()} == counts  # densification is off
    assert all(t.step == tiny_config.coarse_iterations + 4 for t in trainers.values())


def test_checkpoint_options_are_method_path_pairs():
    bench = load_benchmark("train_step")
    assert bench.parse_checkpoints(["hybrid=runs/a/checkpoint.pt"]) == {"hybrid": bench.Path("runs/a/checkpoint.pt")}
    with pytest.raises(SystemExit, match="METHOD=PATH"):
        bench.parse_checkpoints(["runs/a/checkpoint.pt"])
