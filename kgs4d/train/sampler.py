"""Shuffled batches of training views from a seeded generator whose state can be saved and restored."""

from __future__ import annotations

from typing import Any

import torch

__all__ = ["ViewSampler"]


class ViewSampler:
    """Draws batches of view indices, epoch by epoch, each epoch a fresh permutation.

    Args:
        n_views: number of training views.
        batch_size: views per batch (at most ``n_views``).
        seed: seed of the sampler's own generator.
    """

    def __init__(self, n_views: int, batch_size: int, seed: int) -> None:
        if n_views < 1:
            raise ValueError("the scene has no training views")
        self.n_views = n_views
        self.batch_size = min(batch_size, n_views)
        self.generator = torch.Generator().manual_seed(seed)
        self._order = torch.randperm(n_views, generator=self.generator)
        self._pos = 0

    def next(self) -> torch.Tensor:
        """The next batch of view indices, [batch_size], int64."""
        if self._pos + self.batch_size > self.n_views:
            self._order = torch.randperm(self.n_views, generator=self.generator)
            self._pos = 0
        batch = self._order[self._pos : self._pos + self.batch_size]
        self._pos += self.batch_size
        return batch

    def state_dict(self) -> dict[str, Any]:
        """Generator state, current permutation and position."""
        return {"rng": self.generator.get_state(), "order": self._order.clone(), "pos": self._pos}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict`'s output.

        Raises:
            ValueError: the state's permutation is of another number of views (another scene).
        """
        n = int(state["order"].numel())
        if n != self.n_views:
            raise ValueError(f"the sampler state is for {n} training views, this scene has {self.n_views}")
        self.generator.set_state(state["rng"])
        self._order = state["order"].clone()
        self._pos = int(state["pos"])
