"""Evaluation: image metrics on channels-last renders, optional LPIPS, and the test-split runner."""

from __future__ import annotations

from kgs4d.eval.lpips_metric import LpipsScorer, LpipsUnavailableError, lpips_status
from kgs4d.eval.metrics import (
    MS_SSIM_WEIGHTS,
    ms_ssim,
    psnr,
    quantize_8bit,
    ssim_3dgs,
    ssim_3dgs_map,
    ssim_kornia,
    to_bchw,
)
from kgs4d.eval.runner import (
    METRIC_KEYS,
    eval_background,
    evaluate,
    markdown_table,
    render_frames,
    strict_json,
    write_report,
)

__all__ = [
    "METRIC_KEYS",
    "MS_SSIM_WEIGHTS",
    "LpipsScorer",
    "LpipsUnavailableError",
    "eval_background",
    "evaluate",
    "lpips_status",
    "markdown_table",
    "ms_ssim",
    "psnr",
    "quantize_8bit",
    "render_frames",
    "ssim_3dgs",
    "ssim_3dgs_map",
    "ssim_kornia",
    "strict_json",
    "to_bchw",
    "write_report",
]
