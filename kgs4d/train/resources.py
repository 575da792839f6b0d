"""Resource accounting of a run: peak memory of the process and of the accelerator."""

from __future__ import annotations

import resource
import sys

import torch

__all__ = ["peak_memory"]


def peak_memory(device: torch.device) -> dict[str, float | None]:
    """Peak resident memory of this process, and peak allocated memory of a CUDA device, in MB.

    Args:
        device: the training device.

    Returns:
        ``{"peak_rss_mb": ..., "cuda_max_allocated_mb": ... or None}``.
    """
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    rss_mb = rss / (1024.0 * 1024.0) if sys.platform == "darwin" else rss / 1024.0
    cuda = None
    if device.type == "cuda" and torch.cuda.is_available():
        cuda = torch.cuda.max_memory_allocated(device) / (1024.0 * 1024.0)
    return {"peak_rss_mb": rss_mb, "cuda_max_allocated_mb": cuda}
