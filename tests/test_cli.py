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


def _with_frames(dataset, root, split, keep):
    """A copy of the dataset whose ``split`` keeps its first ``keep`` frames."""
    import shutil

    shutil.copytree(dataset, root)
    transforms = root / f"transforms_{split}.json"
    meta = json.loads(transforms.read_text())
    transforms.write_text(json.dumps({**meta, "frames": meta["frames"][:keep]}))
    return root


def _train(dataset, run, *extra):
    return main(["train", "--data", str(dataset), "--out", str(run), "--preset", "cpu-small", "--method", "tiny",
                 "--iterations", "2", "--init-points", "30", "--no-eval", *extra])  # fmt: skip


def test_resume_refuses_options_that_differ_from_the_checkpoint(tmp_path, dataset, fakes, capsys):
    run = tmp_path / "run"
    assert _train(dataset, run) == 0
    resume = ["train", "--data", str(dataset), "--out", str(run), "--resume"]
    for extra, says in (
        (["--method", "static", "--batch-size", "2"], ["--method sets method='static', the checkpoint has 'tiny'",
                                                       "--batch-size sets batch_size=2"]),
        (["--max-gaussians", "7"], ["--max-gaussians sets strategy.max_gaussians=7"]),
        (["--strategy", '{"refine_every": 3}'], ["--strategy sets strategy.refine_every=3"]),
        (["--preset", "builtin"], ["--preset builtin sets method='hybrid', the checkpoint has 'tiny'"]),
    ):  # fmt: skip
        capsys.readouterr()
        assert main(resume + extra) == 2, extra
        err = capsys.readouterr().err
        assert all(s in err for s in says), err
        assert "only --iterations, --device, --log-every, --checkpoint-every may change" in err
    assert main(resume + ["--downscale", "2"]) == 2
    assert "--downscale 2: the checkpoint was trained with 1" in capsys.readouterr().err
    from kgs4d.train import atomic_save

    payload = torch.load(run / "checkpoint.pt", weights_only=True)  # as if trained on a GPU this machine lacks
    atomic_save({**payload, "config": {**payload["config"], "device": "cuda:7"}}, run / "checkpoint.pt")
    # the command of the run again, with --resume and the options that may change
    again = ["--preset", "cpu-small", "--method", "tiny", "--init-points", "30", "--iterations", "4", "--device", "cpu"]
    assert main(resume + again + ["--log-every", "1"]) == 0
    config = json.loads((run / "config.json").read_text())
    assert (config["iterations"], config["log_every"], config["coarse_iterations"]) == (4, 1, 0)


def test_resume_refuses_other_data(tmp_path, dataset, fakes, capsys):
    run = tmp_path / "run"
    assert _train(dataset, run) == 0
    fewer = _with_frames(dataset, tmp_path / "fewer", "train", 3)
    assert main(["train", "--data", str(fewer), "--out", str(run), "--resume", "--iterations", "3"]) == 2
    assert "trained on other data: n_train 4 in the checkpoint, 3 now" in capsys.readouterr().err


def test_a_random_background_run_is_scored_on_white(tmp_path, dataset, fakes, capsys):
    run = tmp_path / "run"
    assert main(["train", "--data", str(dataset), "--out", str(run), "--preset", "cpu-small", "--method", "tiny",
                 "--iterations", "2", "--init-points", "30", "--background", "random"]) == 0  # fmt: skip
    trained = json.loads((run / "metrics.json").read_text())["psnr"]
    scores = []
    for _ in range(2):
        assert main(["eval", "--model", str(run / "model.kgs4d"), "--data", str(dataset)]) == 0
        scores.append(json.loads((run / "eval_test.json").read_text())["psnr"])
    assert scores == [trained, trained]


def test_eval_and_render_read_the_data_as_the_model_was_trained(tmp_path, dataset, fakes, capsys):
    from PIL import Image

    run = tmp_path / "run"
    assert _train(dataset, run, "--downscale", "2") == 0
    model = str(run / "model.kgs4d")
    assert main(["eval", "--model", model, "--data", str(dataset), "--out", str(tmp_path / "e")]) == 0
    assert Image.open(tmp_path / "e" / "renders" / "test_000.png").size == (8, 8)
    assert main(["render", "--model", model, "--data", str(dataset), "--out", str(tmp_path / "r"),
                 "--path", "test"]) == 0  # fmt: skip
    assert Image.open(tmp_path / "r" / "test_000.png").size == (8, 8)
    capsys.readouterr()
    assert main(["eval", "--model", model, "--data", str(dataset), "--out", str(tmp_path / "e1"),
                 "--downscale", "1"]) == 0  # fmt: skip
    assert "note: --downscale 1, the model was trained with 2" in capsys.readouterr().err
    assert Image.open(tmp_path / "e1" / "renders" / "test_000.png").size == (16, 16)


def test_bad_output_paths_are_one_line_errors(tmp_path, dataset, fakes, capsys, monkeypatch):
    import kgs4d.cli as cli

    a_file, a_folder = tmp_path / "file.kgs4d", tmp_path / "folder"
    a_file.write_bytes(b"x")
    a_folder.mkdir()
    model, data = ["--model", str(a_file)], ["--data", str(dataset)]
    for argv in (["train", *data, "--out", str(a_file)], ["render", *model, *data, "--out", str(a_file)],
                 ["eval", *model, *data, "--out", str(a_file)], ["demo", "--out", str(a_file)]):  # fmt: skip
        assert main(argv) == 2, argv
        assert f"error: --out {a_file} is a file" in capsys.readouterr().err
    assert main(["export", *model, "--out", str(a_folder)]) == 2
    assert f"export: error: --out {a_folder} is a folder" in capsys.readouterr().err

    def cannot_write(args):
        raise PermissionError(13, "Permission denied", str(args.out))

    monkeypatch.setitem(cli._COMMANDS, "export", cannot_write)
    assert main(["export", *model, "--out", str(tmp_path / "x.ply")]) == 2
    assert "kgs4d export: error: [Errno 13] Permission denied" in capsys.readouterr().err


def test_a_fresh_run_into_a_run_folder_needs_overwrite(tmp_path, dataset, fakes, capsys):
    run = tmp_path / "run"
    assert _train(dataset, run) == 0
    capsys.readouterr()
    assert _train(dataset, run) == 2
    assert f"{run} holds a run (checkpoint.pt, train_log.jsonl); pass --resume" in capsys.readouterr().err
    assert _train(dataset, run, "--overwrite", "--log-every", "1") == 0
    log = [json.loads(line) for line in (run / "train_log.jsonl").read_text().splitlines()]
    assert [r.get("step") for r in log if "loss" in r] == [1, 2] and [r.get("event") for r in log][-1] == "done"
    with pytest.raises(SystemExit):
        _train(dataset, run, "--overwrite", "--resume")
    assert "not allowed with argument" in capsys.readouterr().err


def test_counts_below_one_and_empty_splits_name_the_option(tmp_path, dataset, fakes, capsys):
    for argv in (
        ["train", "--data", str(dataset), "--out", str(tmp_path / "r"), "--init-points", "-3"],
        ["render", "--model", "m", "--data", str(dataset), "--out", str(tmp_path / "o"), "--frames", "0"],
    ):
        with pytest.raises(SystemExit):
            main(argv)
        assert "must be >= 1, got" in capsys.readouterr().err
    run = tmp_path / "run"
    assert _train(dataset, run) == 0
    no_test = _with_frames(dataset, tmp_path / "no_test", "test", 0)
    assert main(["render", "--model", str(run / "model.kgs4d"), "--data", str(no_test), "--out",
                 str(tmp_path / "o"), "--path", "test"]) == 2  # fmt: skip
    assert f"--path test: {no_test} has no test views; use --path orbit" in capsys.readouterr().err


def test_demo_checks_every_method_before_it_starts(tmp_path, capsys):
    for methods, says in (("static,foo", "unknown method(s) ['foo']"), (" , ", "names no method")):
        assert main(["demo", "--out", str(tmp_path / "d"), "--methods", methods]) == 2
        assert says in capsys.readouterr().err
        assert not (tmp_path / "d").exists()  # no scene generated


def test_threads_go_before_or_after_the_command(tmp_path):
    from kgs4d.cli import build_parser

    required = ["--model", "m.kgs4d", "--out", str(tmp_path / "x.ply")]
    assert build_parser().parse_args(["--threads", "2", "export", *required]).threads == 2
    assert build_parser().parse_args(["export", "--threads", "3", *required]).threads == 3
    assert build_parser().parse_args(["export", *required]).threads is None
    before = torch.get_num_threads()
    try:
        assert main(["--threads", "1", "export", *required]) == 2  # no such model, after the threads are set
        assert torch.get_num_threads() == 1
    finally:
        torch.set_num_threads(before)
