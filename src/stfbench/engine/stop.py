"""Ctrl-C: stop after the current step, keep the checkpoint, start nothing new, exit with status 130.

One flag per process. Inside :func:`catching` (the training loop), SIGINT sets the flag instead of
raising ``KeyboardInterrupt``; the loop checks :func:`requested` after every step, writes a checkpoint
and raises :class:`~stfbench.engine.train.Interrupted`. Parallel runs (``--jobs N``) share one
``multiprocessing`` event with their parent: a worker's SIGINT sets its own flag, the parent sets the
event when it is interrupted, and a worker checks both before a job starts, after every training step
and between evaluated batches, so queued jobs start nothing and running ones stop within one step.
Worker processes are started with SIGINT blocked until their handler is installed, so a Ctrl-C
during their start-up cannot kill them half-way (with a traceback).
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

from ..errors import StfbenchError


class Interrupted(StfbenchError):
    """Stopped by Ctrl-C; the message says what was kept and how to resume (the CLI exits 130)."""


_flag = False
_event: Any = None  # a multiprocessing Event shared with the parent of a pool of workers


class NotStarted(Interrupted):
    """A queued job that saw the stop request before it began (nothing of it was written)."""


def requested() -> bool:
    """Has this process, or the pool it works for, been asked to stop?"""
    return _flag or (_event is not None and _event.is_set())


def _on_sigint(signum, frame) -> None:
    global _flag
    _flag = True


@contextmanager
def catching() -> Iterator[None]:
    """Within: SIGINT only sets the flag (main thread only; a no-op elsewhere). A solo process clears
    the flag on entry and exit (outside, Ctrl-C raises ``KeyboardInterrupt`` as usual); a worker keeps
    it, so that an interrupted pool starts nothing new."""
    global _flag
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    if _event is None:
        _flag = False
    previous = signal.signal(signal.SIGINT, _on_sigint)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
        if _event is None:
            _flag = False


def init_worker(event: Any) -> None:
    """A pool worker's initializer: share the parent's event; SIGINT sets the flag, never raises."""
    global _event
    _event = event
    signal.signal(signal.SIGINT, _on_sigint)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})


@contextmanager
def sigint_blocked() -> Iterator[None]:
    """Block SIGINT in this thread while worker processes are started (they inherit the mask); a
    Ctrl-C that arrives meanwhile is delivered when the block ends."""
    old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)
