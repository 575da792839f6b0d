"""The standard 3D-GS PLY layout (what common Gaussian-splat viewers open), written and read back.

Binary little-endian float32 vertices with the properties, in order: ``x y z nx ny nz f_dc_0..2
f_rest_0..f_rest_{3(K-1)-1} opacity scale_0..2 rot_0..3``. Values are raw, as 3D-GS stores them: logit opacity,
log scales, wxyz quaternions, and ``f_rest`` channel-major (all of red's coefficients, then green's, then blue's).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import torch

__all__ = ["gaussian_ply_properties", "read_gaussian_ply", "write_gaussian_ply"]


def gaussian_ply_properties(n_rest: int) -> list[str]:
    """Property names of a 3D-GS PLY with ``n_rest`` higher SH bases (``K - 1``)."""
    names = ["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"]
    names += [f"f_rest_{i}" for i in range(3 * n_rest)]
    names += ["opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"]
    return names


def write_gaussian_ply(splats: Mapping[str, torch.Tensor], path: Path) -> Path:
    """Write raw Gaussians (layout of :mod:`kgs4d.gaussians`) as a 3D-GS PLY.

    Args:
        splats: ``means [N, 3]``, ``quats [N, 4]``, ``scales [N, 3]``, ``opacities [N]``, ``sh0 [N, 1, 3]``,
            ``shN [N, K - 1, 3]``.
        path: the file to write (its folder is created).

    Returns:
        ``path``.
    """
    n = splats["means"].shape[0]
    shN = splats["shN"].detach().float().cpu()
    n_rest = math.prod(shN.shape[1:]) // 3  # not reshape(n, -1, 3): ambiguous for n = 0
    shN = shN.reshape(n, n_rest, 3)
    cols = [
        splats["means"].detach().float().cpu().reshape(n, 3),
        torch.zeros(n, 3),
        splats["sh0"].detach().float().cpu().reshape(n, 3),
        shN.transpose(1, 2).reshape(n, 3 * n_rest),
        splats["opacities"].detach().float().cpu().reshape(n, 1),
        splats["scales"].detach().float().cpu().reshape(n, 3),
        splats["quats"].detach().float().cpu().reshape(n, 4),
    ]
    data = torch.cat(cols, dim=1).numpy().astype("<f4")
    names = gaussian_ply_properties(n_rest)
    header = ["ply", "format binary_little_endian 1.0", f"element vertex {n}"]
    header += [f"property float {name}" for name in names] + ["end_header"]
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("wb") as f:
        f.write(("\n".join(header) + "\n").encode("ascii"))
        f.write(np.ascontiguousarray(data).tobytes())
    return path


def _read_header(raw: bytes, path: Path) -> tuple[int, list[str], int]:
    end = raw.find(b"end_header\n")
    if not raw.startswith(b"ply\n") or end < 0:
        raise ValueError(f"{path}: not a PLY file (no 'ply' magic or no end_header)")
    lines = raw[:end].decode("ascii", errors="replace").splitlines()
    if "format binary_little_endian 1.0" not in lines:
        raise ValueError(f"{path}: only binary little-endian PLY is supported")
    n, names = -1, []
    for line in lines:
        parts = line.split()
        if parts[:2] == ["element", "vertex"]:
            n = int(parts[2])
        elif parts[:1] == ["element"] and n >= 0:
            raise ValueError(f"{path}: unexpected element after the vertices: {line!r}")
        elif parts[:1] == ["property"]:
            if parts[1] != "float":
                raise ValueError(f"{path}: property {parts[-1]!r} is {parts[1]}, expected float")
            names.append(parts[2])
    if n < 0:
        raise ValueError(f"{path}: no vertex element")
    return n, names, end + len(b"end_header\n")


def read_gaussian_ply(path: Path) -> dict[str, torch.Tensor]:
    """Read a 3D-GS PLY back into raw Gaussians (the inverse of :func:`write_gaussian_ply`).

    Args:
        path: the file.

    Returns:
        Raw parameters, float32: ``means``, ``quats``, ``scales``, ``opacities``, ``sh0``, ``shN``.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such PLY file")
    raw = path.read_bytes()
    n, names, offset = _read_header(raw, path)
    n_rest3 = sum(name.startswith("f_rest_") for name in names)
    if names != gaussian_ply_properties(n_rest3 // 3) or n_rest3 % 3:
        raise ValueError(f"{path}: properties are not the 3D-GS Gaussian layout: {names}")
    k = n_rest3 // 3 + 1
    if math.isqrt(k) ** 2 != k:
        raise ValueError(f"{path}: {n_rest3} f_rest values do not make a full SH degree")
    expected = n * len(names) * 4
    if len(raw) - offset < expected:
        raise ValueError(f"{path}: truncated, {len(raw) - offset} bytes of vertex data, expected {expected}")
    data = torch.from_numpy(np.frombuffer(raw, dtype="<f4", count=n * len(names), offset=offset).copy())
    data = data.reshape(n, len(names))
    col = {name: i for i, name in enumerate(names)}
    rest = data[:, col["f_dc_2"] + 1 : col["opacity"]]
    return {
        "means": data[:, 0:3].clone(),
        "quats": data[:, col["rot_0"] : col["rot_3"] + 1].clone(),
        "scales": data[:, col["scale_0"] : col["scale_2"] + 1].clone(),
        "opacities": data[:, col["opacity"]].clone(),
        "sh0": data[:, col["f_dc_0"] : col["f_dc_2"] + 1].reshape(n, 1, 3).clone(),
        "shN": rest.reshape(n, 3, k - 1).transpose(1, 2).contiguous(),
    }
