from __future__ import annotations

import json

import pytest
import torch

import kgs4d.export.model_file as model_file
import kgs4d.train as train_pkg
import kgs4d.train.trainer as trainer_mod
from kgs4d.cli import main
from kgs4d.data import BuiltinSceneConfig, make_builtin_scene
from tests.train.fake_raster import fake_rasterization
from tests.train.fakes import fake_field_factory


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("builtin")
    cfg = BuiltinSceneConfig(resolution=16, n_train=4, n_val=1, n_test=2, supersample=1)
    return make_builtin_scene(root, cfg)


@pytest.fixture
def fakes(monkeypatch):
    """Route the command's default rasterizer and field registry to the test doubles."""
    monkeypatch.setattr(trainer_mod, "default_rasterize_fn", lambda: fake_rasterization)
    monkeypatch.setattr(train_pkg, "default_rasterize_fn", lambda: fake_rasterization)
    monkeypatch.setattr(trainer_mod, "default_field_factory", fake_field_factory)
    monkeypatch.setattr(model_file, "default_field_factory", fake_field_factory)


def test_train_eval_render_export_end_to_end(tmp_path, dataset, fakes, capsys):
    run = tmp_path / "run"
    args = ["train", "--data", str(dataset), "--out", str(run), "--preset", "cpu-small", "--method", "tiny",
            "--iterations", "6", "--init-points", "60", "--log-every", "3",
            "--prune-deformed-scale3d", "1e-4"]  # fmt: skip
    assert main(args) == 0
    assert json.loads((run / "config.json").read_text())["strategy"]["prune_deformed_scale3d"] == 1e-4
    metrics = json.loads((run / "metrics.json").read_text())
    assert metrics["method"] == "tiny" and metrics["psnr"] > 0 and metrics["step"] == 6
    assert (run / "model.kgs4d").is_file() and (run / "metrics.md").is_file()
    assert main(["train", "--data", str(dataset), "--out", str(run), "--resume", "--iterations", "8"]) == 0
    assert json.loads((run / "metrics.json").read_text())["step"] == 8
    assert main(["eval", "--model", str(run / "model.kgs4d"), "--data", str(dataset)]) == 0
    assert json.loads((run / "eval_test.json").read_text())["n_views"] == 2
    out = tmp_path / "render"
    assert main(["render", "--model", str(run / "model.kgs4d"), "--data", str(dataset), "--out", str(out),
                 "--frames", "3"]) == 0  # fmt: skip
    assert len(list(out.glob("orbit_*.png"))) == 3 and (out / "orbit.gif").is_file()
    assert main(["render", "--model", str(run / "model.kgs4d"), "--data", str(dataset), "--out", str(out),
                 "--path", "test", "--time", "0.5", "--mp4"]) == 0  # fmt: skip
    assert len(list(out.glob("test_*.png"))) == 2
    assert (out / "test.mp4").read_bytes()[4:8] == b"ftyp"  # imageio-ffmpeg comes with the dev extra
    ply = tmp_path / "g.ply"
    assert main(["export", "--model", str(run / "model.kgs4d"), "--out", str(ply), "--time", "0.3"]) == 0
    assert ply.read_bytes().startswith(b"ply\n")


def test_train_takes_field_and_strategy_options_as_json(tmp_path):
    from kgs4d.cli import _train_config, build_parser

    argv = ["train", "--data", str(tmp_path), "--out", str(tmp_path / "r"), "--method", "hybrid",
            "--field", '{"pos_freqs": 4}', "--strategy", '{"refine_every": 30, "max_gaussians": 9}',
            "--max-gaussians", "500"]  # fmt: skip
    config = _train_config(build_parser().parse_args(argv))
    assert config.field_overrides["pos_freqs"] == 4 and "hexplane" in config.field_overrides  # merged over SMALL_GRID
    assert config.strategy.refine_every == 30 and config.strategy.max_gaussians == 500  # the named option wins


def test_threads_option_sets_torch_threads_on_every_command(tmp_path, capsys):
    from kgs4d.cli import _COMMANDS, build_parser

    data, model, out = ("--data", str(tmp_path)), ("--model", "m.kgs4d"), ("--out", str(tmp_path / "o"))
    required = {"train": data + out, "eval": model + data, "render": model + data + out, "export": model + out}
    for name in _COMMANDS:
        assert build_parser().parse_args([name, "--threads", "3", *required.get(name, ())]).threads == 3
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        missing = str(tmp_path / "missing.kgs4d")
        assert main(["export", "--threads", "1", "--model", missing, "--out", str(tmp_path / "x.ply")]) == 2
        assert torch.get_num_threads() == 1
        assert main(["demo", "--threads", "0", "--out", str(tmp_path / "d")]) == 2
        assert "--threads must be >= 1, got 0" in capsys.readouterr().err
        assert not (tmp_path / "d").exists()
    finally:
        torch.set_num_threads(before)


def test_bad_input_gives_clear_errors(tmp_path, dataset, fakes, capsys):
    assert main(["train", "--data", str(tmp_path), "--out", str(tmp_path / "r")]) == 2
    assert "not a dataset" in capsys.readouterr().err
    assert main(["train", "--data", str(tmp_path / "missing"), "--out", str(tmp_path / "r")]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert main(["train", "--data", str(dataset), "--out", str(tmp_path / "r"), "--batch-size", "0"]) == 2
    assert "batch_size" in capsys.readouterr().err
    assert main(["train", "--data", str(dataset), "--out", str(tmp_path / "r"), "--field-precision", "float16"]) == 2
    assert "field_precision must be one of" in capsys.readouterr().err
    assert main(["train", "--data", str(dataset), "--out", str(tmp_path / "r"), "--prune-deformed-scale3d", "-1"]) == 2
    assert "prune_deformed_scale3d must be >= 0" in capsys.readouterr().err
    assert main(["train", "--data", str(dataset), "--out", str(tmp_path / "r"), "--method", "nope"]) == 2
    assert "unknown method 'nope'" in capsys.readouterr().err
    assert main(["train", "--data", str(dataset), "--out", str(tmp_path / "r2"), "--resume"]) == 2
    assert "no such checkpoint" in capsys.readouterr().err
    bad = tmp_path / "bad.kgs4d"
    bad.write_bytes(b"garbage")
    assert main(["export", "--model", str(bad), "--out", str(tmp_path / "x.ply")]) == 2
    assert "corrupt" in capsys.readouterr().err
    assert main(["export", "--model", str(bad), "--out", str(tmp_path / "x.ply"), "--time", "2"]) == 2
    assert "--time" in capsys.readouterr().err
    assert main(["train", "--data", str(dataset), "--out", str(tmp_path / "r"), "--method", "hybrid",
                 "--field", '{"pos_freqs": "4"}']) == 2  # fmt: skip
    assert "'pos_freqs' must be of type int" in capsys.readouterr().err
    no_data = str(tmp_path / "not-read")  # a range error is found before the data is looked for
    assert main(["train", "--data", no_data, "--out", str(tmp_path / "r"), "--field", '{"time_freqs": -3}']) == 2
    assert "time_freqs must be >= 0, got -3" in capsys.readouterr().err
    assert main(["train", "--data", str(dataset), "--out", str(tmp_path / "r"), "--strategy", '{"nope": 1}']) == 2
    assert "strategy: unknown option(s) ['nope']" in capsys.readouterr().err
    for option, text in (("--field", "[4]"), ("--strategy", "{refine_every: 5}")):
        with pytest.raises(SystemExit):
            main(["train", "--data", str(dataset), "--out", str(tmp_path / "r"), option, text])
        assert f"argument {option}:" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["train", "--data", str(dataset), "--out", str(tmp_path), "--preset", "nope"])
