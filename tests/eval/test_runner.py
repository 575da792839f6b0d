from __future__ import annotations

import json

import torch

from kgs4d.data import frame_rgb
from kgs4d.eval import evaluate, markdown_table, psnr, quantize_8bit, write_report
from kgs4d.train import Trainer
from tests.train.fake_raster import fake_rasterization


def test_evaluate_scores_the_test_split(tmp_path, tiny_scene, tiny_config, injected):
    import dataclasses

    trainer = Trainer(tiny_scene, dataclasses.replace(tiny_config, iterations=4, coarse_iterations=2), **injected)
    trainer.train()
    result = evaluate(trainer.model, tiny_scene, fake_rasterization, out_dir=tmp_path / "renders", warmup=1)
    assert result["n_views"] == len(tiny_scene.test) == len(result["per_view"])
    # PSNR of view 0 recomputed directly from the quantised images
    f = tiny_scene.test[0]
    with torch.no_grad():
        rgb, _, _ = trainer.model.render(
            f.viewmat[None], f.K[None], torch.tensor([f.time]), f.width, f.height, fake_rasterization, torch.ones(3)
        )
    expected = psnr(quantize_8bit(rgb.clamp(0, 1)), quantize_8bit(frame_rgb(f, torch.ones(3)))[None])
    assert abs(result["per_view"][0]["psnr"] - float(expected[0])) < 1e-4
    for key in ("psnr", "ssim", "ssim_kornia", "ms_ssim", "fps", "storage_mb"):
        assert result[key] is not None and result[key] > 0
    assert 0 < result["ssim"] <= 1 and result["num_gaussians"] == trainer.model.num_gaussians
    assert (result["lpips"] is None) == bool(result["lpips_note"])
    assert len(list((tmp_path / "renders").glob("test_*.png"))) == len(tiny_scene.test)
    j, md = write_report({**result, "method": "tiny"}, tmp_path)
    assert json.loads(j.read_text())["psnr"] == result["psnr"]
    assert "| tiny |" in md.read_text() and "SSIM (3D-GS)" in md.read_text()


def test_markdown_table_handles_missing_values():
    table = markdown_table([{"method": "a", "psnr": 30.123}, {"method": "b"}])
    lines = table.strip().splitlines()
    assert len(lines) == 4 and "30.12" in lines[2] and "n/a" in lines[3]


def test_evaluate_refuses_a_random_background(tiny_scene, tiny_config, injected):
    import dataclasses

    import pytest

    from kgs4d.eval import eval_background

    trainer = Trainer(tiny_scene, dataclasses.replace(tiny_config, iterations=1, coarse_iterations=0), **injected)
    with pytest.raises(ValueError, match="background 'random'"):
        evaluate(trainer.model, tiny_scene, fake_rasterization, background="random")
    assert [eval_background(b) for b in ("random", "white", "black")] == ["white", "white", "black"]
