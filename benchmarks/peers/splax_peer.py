"""splax (JAX + NVIDIA Warp) as a CPU peer: the two patches it needs on CPU, and the scene converted to its inputs.

splax 0.2.3 conventions (read from its source, ``splax/_project/_kernels.py`` and ``splax/_rasterize/_kernels.py``):

- quaternions wxyz, normalised inside the projection kernel (rolled to Warp's xyzw internally);
- ``viewmat`` world-to-camera in OpenCV axes, one camera per call;
- the kernel-facing ``splax.project`` / ``splax.rasterize`` take activated scales, opacities ``(N,)`` and RGB
  colours; ``splax.render`` takes log-scales, logit-opacities and SH instead (we use the kernel-facing pair, so no
  activation or SH convention enters);
- pixel centres at ``j + 0.5`` and centre ``x = fx * X / Z + cx``: the same as kgs4d, so ``K`` goes in unchanged;
- eps2d 0.3, Jacobian clamp 1.3 x half-FOV, near plane ``clip_thresh = 0.01``, alpha >= 1/255, transmittance stop
  ``next_T <= 1e-4``: the same as kgs4d;
- alpha clamp 0.999 (kgs4d 0.99): never reached in the benchmark scene (opacities <= 0.95);
- tile assignment: an opacity-aware ellipse of at most 3.33 sigma (kgs4d: a 3 sigma box), so at the fringe of an
  opaque Gaussian splax keeps pixels kgs4d drops (alpha there < 0.011 * opacity): the residual disagreement;
- background: an explicit colour, black here.

CPU patches (the only changes to splax's behaviour, applied in :func:`setup`, before splax is imported):

1. ``warp.config.enable_cpu_blocks = True``: splax's kernels are launched with 256-thread blocks and
   cooperative tiles; without the flag Warp runs CPU blocks with one thread and the images are silently wrong.
2. ``warp.jax_callable`` is wrapped so that every JAX callable splax creates uses ``JaxCallableGraphMode.NONE``:
   splax's projection callables ask for ``JaxCallableGraphMode.WARP`` (Warp-captured CUDA graphs), which Warp
   refuses on CPU ("not supported for JAX CPU FFI calls").
"""

from __future__ import annotations

from typing import Any

import numpy as np

from benchmarks.peers.scene import Scene

__all__ = ["prepare", "setup"]

_ARGS = ("means", "quats", "scales", "opacities", "colors")


def setup() -> dict[str, Any]:
    """Apply the two CPU patches and import splax; returns the settings to report."""
    import jax
    import warp as wp

    wp.config.enable_cpu_blocks = True
    original = wp.jax_callable

    def _cpu_jax_callable(*args: Any, **kwargs: Any) -> Any:
        kwargs["graph_mode"] = wp.JaxCallableGraphMode.NONE
        return original(*args, **kwargs)

    wp.jax_callable = _cpu_jax_callable
    import splax

    return {
        "splax": splax.__version__,
        "jax": jax.__version__,
        "warp": wp.__version__,
        "jax_devices": [str(d) for d in jax.devices()],
        "patches": ["warp.config.enable_cpu_blocks = True", "warp.jax_callable(graph_mode=NONE) for all callables"],
        "entry_points": "splax.project + splax.rasterize (activated scales/opacities, RGB colours)",
    }


def prepare(scene: Scene) -> tuple[Any, Any]:
    """Build jitted forward and forward+backward closures of splax on the scene.

    Args:
        scene: the benchmark scene (kgs4d conventions).

    Returns:
        ``(forward, forward_backward)``: ``forward()`` returns the image [H, W, 3] as numpy; ``forward_backward()``
        returns the gradients of ``sum(image * cotangent)`` for means, quats, scales, opacities, colors as numpy.
    """
    import jax
    import jax.numpy as jnp
    import splax

    img_shape = (scene.height, scene.width)
    f = (float(scene.K[0, 0]), float(scene.K[1, 1]))
    c = (float(scene.K[0, 2]), float(scene.K[1, 2]))
    viewmat = jnp.asarray(scene.viewmat)
    background = jnp.zeros(3, jnp.float32)
    cot = jnp.asarray(scene.cotangent)
    inputs = tuple(jnp.asarray(getattr(scene, k)) for k in _ARGS)

    def _render(means: Any, quats: Any, scales: Any, opacities: Any, colors: Any) -> Any:
        xys, depths, radii, conics, _, cum = splax.project(
            means, scales, quats, viewmat, opacities=opacities, img_shape=img_shape, f=f, c=c
        )
        image, _ = splax.rasterize(colors, opacities, background, xys, depths, radii, conics, cum, img_shape=img_shape)
        return image

    def _loss(*params: Any) -> Any:
        return jnp.sum(_render(*params) * cot)

    render_jit = jax.jit(_render)
    grad_jit = jax.jit(jax.grad(_loss, argnums=tuple(range(len(_ARGS)))))

    def forward() -> np.ndarray:
        return np.asarray(render_jit(*inputs))

    def forward_backward() -> dict[str, np.ndarray]:
        grads = grad_jit(*inputs)
        return {k: np.asarray(g) for k, g in zip(_ARGS, grads, strict=True)}

    return forward, forward_backward
