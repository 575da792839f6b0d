"""Motion of the built-in scene's objects: a bouncing sphere, a tumbling box and a blob with travelling waves.

All motion is a deterministic function of time, of ``motion_speed`` and of random parameters drawn once from the
seed. ``motion_speed = 0`` freezes every object at its pose of time 0; larger values make things move faster
(more bounces, faster tumbling, faster waves), wider (higher bounces, larger waves, more wave lobes) and more
erratically (the sphere's direction and the box's spin axis change at more random instants).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["SCENE_RADIUS", "MotionParams", "blob_wave", "box_rotation", "draw_motion", "sphere_center"]

SCENE_RADIUS = 1.5
"""Every object stays inside the sphere of this radius around the origin, at any time and speed."""

SPHERE_RADIUS = 0.3
BOX_CENTER = (-0.55, 0.5, -0.05)
BOX_HALF = (0.32, 0.26, 0.2)
BLOB_CENTER = (0.55, 0.5, 0.05)
BLOB_RADIUS = 0.36
_SPHERE_RANGE = ((0.0, 0.65), (-0.5, 0.25))  # (centre, half range) of the sphere's x and y
_FLOOR_Z = -0.6
_SPHERE_SPEED = 1.2  # world units per unit time at motion_speed 1
_BOX_SPIN = 2 * math.pi * 0.6  # radians per unit time at motion_speed 1
_WAVE_SPEED = 2 * math.pi * 1.5  # phase per unit time at motion_speed 1


@dataclass(frozen=True)
class MotionParams:
    """Random parameters of the motion, drawn once from the seed.

    Attributes:
        speed: the configuration's ``motion_speed``.
        sphere_start: the sphere's horizontal start, [2].
        sphere_headings: headings (radians) of the sphere's straight segments, [S].
        bounce_phase: phase of the sphere's bounce.
        box_start: the box's initial rotation, [3, 3].
        box_axes: unit spin axes of the box's segments, [S, 3].
        wave_phase: initial phase of the blob's waves.
    """

    speed: float
    sphere_start: np.ndarray
    sphere_headings: np.ndarray
    bounce_phase: float
    box_start: np.ndarray
    box_axes: np.ndarray
    wave_phase: float


def _rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues' rotation about a unit axis."""
    x, y, z = axis
    k = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    return np.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * (k @ k)


def _unit_vectors(rng: np.random.Generator, n: int) -> np.ndarray:
    v = rng.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def _excess(speed: float) -> float:
    """How far beyond the default speed a configuration goes (0 up to motion_speed 1)."""
    return max(0.0, speed - 1.0)


def draw_motion(seed: int, speed: float) -> MotionParams:
    """Draw the motion parameters of a seed; the number of random segments grows with the speed.

    The poses at time 0 do not depend on the speed up to ``motion_speed = 1`` (they are drawn first).
    """
    rng = np.random.default_rng([seed, 20250101])
    sphere_start = rng.uniform(-0.5, 0.5, size=2)
    bounce_phase = float(rng.uniform(0.3, 1.2))
    box_start = _rotation(_unit_vectors(rng, 1)[0], float(rng.uniform(0, 2 * math.pi)))
    wave_phase = float(rng.uniform(0, 2 * math.pi))
    segments = 1 + math.floor(2 * speed)
    return MotionParams(
        speed=speed,
        sphere_start=sphere_start,
        sphere_headings=rng.uniform(0, 2 * math.pi, size=segments),
        bounce_phase=bounce_phase,
        box_start=box_start,
        box_axes=_unit_vectors(rng, segments),
        wave_phase=wave_phase,
    )


def _segment_lengths(n: int, t: float) -> np.ndarray:
    """Time spent in each of n equal segments of [0, 1] up to time t, [n]."""
    edges = np.linspace(0.0, 1.0, n + 1)
    return np.clip(t - edges[:-1], 0.0, np.diff(edges))


def _fold(x: float, center: float, half: float) -> float:
    """Reflect x into [center - half, center + half], as a ball bouncing between two walls."""
    y = (x - center + half) % (4 * half)
    return center + half - abs(y - 2 * half)


def sphere_center(params: MotionParams, t: float) -> np.ndarray:
    """Centre of the bouncing sphere at time t, [3]."""
    lengths = _segment_lengths(len(params.sphere_headings), t) * _SPHERE_SPEED * params.speed
    shift = np.array(
        [(lengths * np.cos(params.sphere_headings)).sum(), (lengths * np.sin(params.sphere_headings)).sum()]
    )
    (cx, hx), (cy, hy) = _SPHERE_RANGE
    x = _fold(cx + hx * params.sphere_start[0] + shift[0], cx, hx)
    y = _fold(cy + hy * params.sphere_start[1] + shift[1], cy, hy)
    height = min(1.0, 0.7 * (1 + 0.3 * _excess(params.speed)))
    bounces = 2.0 * params.speed
    z = _FLOOR_Z + height * abs(math.sin(math.pi * bounces * t + params.bounce_phase))
    return np.array([x, y, z])


def box_rotation(params: MotionParams, t: float) -> np.ndarray:
    """Local-to-world rotation of the tumbling box at time t, [3, 3]."""
    rotation = params.box_start
    spin = _BOX_SPIN * params.speed
    for axis, length in zip(params.box_axes, _segment_lengths(len(params.box_axes), t), strict=True):
        rotation = _rotation(axis, spin * float(length)) @ rotation
    return rotation


def blob_wave(params: MotionParams, t: float) -> tuple[float, float, int, float]:
    """Blob waves at time t: ``(amplitude, lobes_z, lobes_azimuth, phase)``."""
    excess = _excess(params.speed)
    amplitude = min(0.3, 0.14 * (1 + 0.5 * excess))
    lobes_z = 2.0 + excess
    lobes_azimuth = 3 + math.floor(excess)
    phase = params.wave_phase + _WAVE_SPEED * params.speed * t
    return amplitude, lobes_z, lobes_azimuth, phase
