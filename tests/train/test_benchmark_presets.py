from __future__ import annotations

import importlib.util
from pathlib import Path

import torch

from kgs4d.data import BuiltinSceneConfig, load_dnerf, make_builtin_scene
from kgs4d.train import Trainer
from tests.train.fake_raster import fake_rasterization
from tests.train.fakes import fake_field_factory

_BENCH = Path(__file__).resolve().parents[2] / "benchmarks" / "train_dnerf.py"


def _bench():
    spec = importlib.util.spec_from_file_location("train_dnerf", _BENCH)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_gpu_protocol_preset_runs_a_few_steps(tmp_path):
    """The 800x800 / 30k-step preset with its own settings, iterations cut to 3, on a tiny generated scene."""
    bench = _bench()
    assert bench.PROTOCOLS["gpu"] == ("dnerf", 1) and bench.PROTOCOLS["cpu"] == ("dnerf-cpu", 2)
    full = bench.build_config("dnerf", "tiny", None, "cpu", 0)
    assert full.iterations == 30_000 and full.coarse_iterations == 3000 and full.background == "white"
    cfg = bench.build_config("dnerf", "tiny", 3, "cpu", 0)
    assert cfg.iterations == 3 and cfg.optim == full.optim and cfg.strategy == full.strategy
    root = make_builtin_scene(tmp_path / "s", BuiltinSceneConfig(resolution=16, n_train=3, n_val=1, n_test=1,
                                                                 supersample=1))  # fmt: skip
    scene = load_dnerf(root)
    import dataclasses

    cfg = dataclasses.replace(cfg, init_points=50, field_overrides={})
    trainer = Trainer(scene, cfg, rasterize_fn=fake_rasterization, field_factory=fake_field_factory)
    summary = trainer.train()
    assert summary["step"] == 3 and trainer.active_sh_degree() == 0
    assert all(torch.isfinite(p).all() for p in trainer.model.parameters())
