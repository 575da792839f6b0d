"""Ctrl-C between training steps: the first SIGINT is held until the running step ends; a second one is not."""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator
from dataclasses import dataclass

__all__ = ["DeferredInterrupt", "deferred_interrupt"]


@dataclass
class DeferredInterrupt:
    """Whether a Ctrl-C arrived while :func:`deferred_interrupt` held it."""

    requested: bool = False


@contextlib.contextmanager
def deferred_interrupt() -> Iterator[DeferredInterrupt]:
    """Hold the first SIGINT inside the block: it sets ``requested`` instead of raising ``KeyboardInterrupt``.

    The caller checks ``requested`` where stopping is safe (between two steps), so an interrupted run is saved
    whole, never halfway through a step. The first SIGINT also puts back the handler that was there before, so a
    second Ctrl-C interrupts at once, as usual. Nothing is installed outside the main thread (where Python delivers
    no SIGINT), when SIGINT is ignored, or when its handler was not set from Python. The previous handler is
    restored when the block ends.

    Yields:
        The flag.
    """
    flag = DeferredInterrupt()
    previous = signal.getsignal(signal.SIGINT) if threading.current_thread() is threading.main_thread() else None
    if previous is None or previous == signal.SIG_IGN:  # not the main thread, a handler from C, or ignored
        yield flag
        return

    def hold(signum, frame) -> None:
        flag.requested = True
        signal.signal(signal.SIGINT, previous)

    signal.signal(signal.SIGINT, hold)
    try:
        yield flag
    finally:
        signal.signal(signal.SIGINT, previous)
