"""gswarp (PyTorch + NVIDIA Warp, a drop-in for Inria's ``diff_gaussian_rasterization``) as a CPU peer.

gswarp 1.1.0 conventions (read from its source, ``gswarp/_internal/backends/warp/preprocess_kernels.py``,
``render_kernels.py``, ``math_kernels.py``), which are Inria 3DGS's:

- quaternions wxyz, *not* normalised by the kernel (the scene's are unit);
- ``viewmatrix`` is the world-to-camera matrix *transposed* (Inria's ``world_view_transform``), ``projmatrix`` is
  ``(P @ viewmat)^T`` with Inria's OpenGL-style ``P`` built from ``tanfovx = W / (2 fx)``, ``tanfovy = H / (2 fy)``
  (only its x, y and w rows are read, so the near/far values of ``P`` do not matter);
- pixel ``j`` is sampled at the integer ``j`` with the centre at ``ndc2Pix(x) = ((x + 1) W - 1) / 2``; shifted by
  half a pixel this is kgs4d's ``i + 0.5`` convention with the principal point at ``(W / 2, H / 2)`` exactly, so a
  centred ``K`` converts without error (an off-centre one is not supported by gswarp: we refuse it);
- activated scales, opacities ``[N, 1]``, RGB through ``colors_precomp`` ``[N, 3]`` (or SH), background colour;
  the image comes back channels-first ``[3, H, W]``;
- eps2d 0.3, Jacobian clamp 1.3 x tan(half FOV), alpha clamp 0.99, alpha >= 1/255, transmittance stop
  ``T * (1 - alpha) < 1e-4``: the same as kgs4d;
- near plane 0.2 (kgs4d 0.01): every centre in the scene is at depth > 2;
- tile assignment: a circle of ``ceil(3 sqrt(lambda_max))`` pixels, then tiles where alpha < 1/255 everywhere are
  dropped; kgs4d uses per-axis 3 sigma boxes, so gswarp keeps some fringe pixels kgs4d drops (alpha < 0.011 *
  opacity there): the residual disagreement.

CPU workaround: ``gswarp.rasterize_gaussians`` starts with ``validate_rasterizer_inputs``, which raises "means3D
must be a CUDA tensor". We call the function it calls next, the autograd entry point
``gswarp._internal.frontend.standard_autograd.rasterize_gaussians(plan, ...)`` with the plan of gswarp's baseline
3DGS method, and adapt its outputs with ``common.adapt_outputs``: the same code path minus the device check. No
gswarp code is patched. ``warp.config.enable_cpu_blocks = True`` is set before the first launch (gswarp's render
kernel uses 256-thread tiles; without the flag the CPU image is silently wrong), and ``auto_tune`` is off (it
times CUDA block sizes).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from benchmarks.peers.scene import Scene

__all__ = ["prepare", "setup"]

_ARGS = ("means", "quats", "scales", "opacities", "colors")


def setup() -> dict[str, Any]:
    """Set the Warp CPU flag and import gswarp; returns the settings to report."""
    import warp as wp

    wp.config.enable_cpu_blocks = True
    import gswarp
    import torch

    return {
        "gswarp": gswarp.__version__,
        "warp": wp.__version__,
        "torch": torch.__version__,
        "torch_threads": torch.get_num_threads(),
        "patches": ["warp.config.enable_cpu_blocks = True"],
        "entry_points": "gswarp._internal.frontend.standard_autograd.rasterize_gaussians (skips the CUDA check)",
        "backward_mode": gswarp.get_backward_mode(),
        "binning_sort_mode": gswarp.get_binning_sort_mode(),
        "tile_coverage_mode": gswarp.get_tile_coverage_mode(),
    }


def _settings(scene: Scene) -> Any:
    """Inria-style raster settings of the scene's camera (viewmatrix and projmatrix transposed)."""
    import gswarp
    import torch

    w, h = scene.width, scene.height
    fx, fy, cx, cy = (float(scene.K[0, 0]), float(scene.K[1, 1]), float(scene.K[0, 2]), float(scene.K[1, 2]))
    if abs(cx - w / 2) > 1e-6 or abs(cy - h / 2) > 1e-6:
        raise ValueError("benchmarks/peers/gswarp_peer.py: gswarp needs the principal point at (W / 2, H / 2)")
    tanfovx, tanfovy = w / (2 * fx), h / (2 * fy)
    znear, zfar = 0.01, 100.0
    proj = np.zeros((4, 4))
    proj[0, 0], proj[1, 1] = 1 / tanfovx, 1 / tanfovy
    proj[2, 2], proj[2, 3] = zfar / (zfar - znear), -zfar * znear / (zfar - znear)
    proj[3, 2] = 1.0
    view = scene.viewmat.astype(np.float64)
    campos = np.linalg.inv(view)[:3, 3]
    as_t = lambda a: torch.tensor(np.ascontiguousarray(a), dtype=torch.float32)  # noqa: E731
    return gswarp.GaussianRasterizationSettings(
        image_height=h,
        image_width=w,
        tanfovx=tanfovx,
        tanfovy=tanfovy,
        bg=torch.zeros(3),
        scale_modifier=1.0,
        viewmatrix=as_t(view.T),
        projmatrix=as_t((proj @ view).T),
        sh_degree=0,
        campos=as_t(campos),
        prefiltered=False,
        debug=False,
        antialiasing=False,
        auto_tune=False,
        auto_tune_verbose=False,
    )


def prepare(scene: Scene) -> tuple[Any, Any]:
    """Build forward and forward+backward closures of gswarp on the scene.

    Args:
        scene: the benchmark scene (kgs4d conventions).

    Returns:
        ``(forward, forward_backward)``: ``forward()`` returns the image [H, W, 3] as numpy (under ``no_grad``);
        ``forward_backward()`` returns the gradients of ``sum(image * cotangent)`` for means, quats, scales,
        opacities, colors as numpy.
    """
    import torch
    from gswarp._internal.frontend import common, standard_autograd
    from gswarp.methods.baseline_3dgs import METHOD
    from gswarp.rasterizer import RasterizerMeta

    plan = common.plan_for(METHOD)
    settings = _settings(scene)
    empty = torch.empty(0)
    cot = torch.from_numpy(scene.cotangent).permute(2, 0, 1).contiguous()
    base = {k: torch.from_numpy(getattr(scene, k)) for k in _ARGS}
    base["opacities"] = base["opacities"][:, None].contiguous()
    n = scene.n

    def _render(p: dict[str, torch.Tensor], means2d: torch.Tensor) -> torch.Tensor:
        outputs = standard_autograd.rasterize_gaussians(
            plan, p["means"], means2d, empty, p["colors"], p["opacities"], p["scales"], p["quats"], empty, settings
        )
        color, _radii, _meta = common.adapt_outputs(plan, outputs, RasterizerMeta)
        return color

    def forward() -> np.ndarray:
        with torch.no_grad():
            return _render(base, torch.zeros(n, 3)).permute(1, 2, 0).numpy()

    def forward_backward() -> dict[str, np.ndarray]:
        params = {k: v.clone().requires_grad_(True) for k, v in base.items()}
        means2d = torch.zeros(n, 3, requires_grad=True)
        (_render(params, means2d) * cot).sum().backward()
        grads = {k: v.grad.numpy() for k, v in params.items() if v.grad is not None}
        grads["opacities"] = grads["opacities"][:, 0]
        return grads

    return forward, forward_backward
