"""Benchmark helpers: the CPU peer rasterizers (splax, gswarp) and kgs4d on one fixed-seed scene.

Each ``*_peer`` module has ``setup()`` (CPU patches, imports, the settings to report) and ``prepare(scene)`` returning
``(forward, forward_backward)`` closures; ``scene`` holds the scene in kgs4d's conventions and the image agreement.
Peer modules import their framework lazily, so this package imports with numpy alone.
"""

from __future__ import annotations

from benchmarks.peers.scene import Scene, agreement, make_scene, parse_size

__all__ = ["Scene", "agreement", "make_scene", "parse_size"]
