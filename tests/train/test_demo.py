import json

from kgs4d.train.demo import DemoConfig, run_demo


def test_demo_writes_renders_metrics_chart_and_models(tmp_path):
    config = DemoConfig(
        methods=("hybrid", "static"), resolution=16, n_train=4, n_test=2, iterations=8, init_points=50,
        max_gaussians=100, chart_points=2, gif_frames=2,
    )  # fmt: skip
    summary = run_demo(tmp_path, config)
    assert [row["method"] for row in summary["rows"]] == ["hybrid", "static"]
    for method in config.methods:
        assert (tmp_path / method / "model.kgs4d").is_file()
        assert (tmp_path / method / "orbit.gif").is_file()
        assert len(list((tmp_path / method / "renders").glob("test_*.png"))) == 2
        assert len(summary["curves"][method]) == 2
    assert (tmp_path / "quality_vs_time.png").stat().st_size > 0
    table = (tmp_path / "metrics.md").read_text()
    assert "hybrid" in table and "static" in table
    rows = json.loads((tmp_path / "metrics.json").read_text())
    assert all(0.0 < row["psnr"] < 100.0 for row in rows)


def test_demo_methods_are_checked_before_anything_runs():
    import pytest

    from kgs4d.train.demo import demo_methods

    assert demo_methods(" hybrid, static ") == ("hybrid", "static")
    with pytest.raises(ValueError, match=r"unknown method\(s\) \['foo'\]"):
        demo_methods("static,foo")
    with pytest.raises(ValueError, match="names no method"):
        demo_methods(",")
    with pytest.raises(ValueError, match="methods must name at least one method"):
        DemoConfig(methods=())
