"""The daemon's planning worker: one spawned process that runs each plan, so that a
plan never blocks the event loop (the numba core holds the GIL: a thread would).

The worker keeps its searches for replans (planning.keep_searches), dies
with the daemon, and is replaced when it crashes. This module is an edge: it
starts processes and holds no physics.
"""

from __future__ import annotations

import asyncio
import multiprocessing
import os
import signal
import sys
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from typing import Any

_PR_SET_PDEATHSIG = 1  # <linux/prctl.h>


class PlanningWorker:
    """One planning process, started by `start` and stopped by `stop`.

    Parameters
    ----------
    keep_searches_mb : float
        Memory for the search trees the worker keeps so that replans reuse them.

    Example
    -------
    (the last two inside a coroutine, and they start a process: not run as doctests)

    >>> worker = PlanningWorker(300.0)
    >>> await worker.start()                      # doctest: +SKIP
    >>> await worker.run(prepare.prepare, ...)   # doctest: +SKIP
    """

    def __init__(self, keep_searches_mb: float) -> None:
        self.keep_searches_mb = keep_searches_mb
        self._pool: ProcessPoolExecutor | None = None

    async def start(self) -> None:
        """Start the process and import the planner in it, before the first goal needs it."""
        self._pool = _planning_pool(self.keep_searches_mb)
        await self.run(_warm_up)

    async def run(self, function: Callable[..., Any], *args: Any) -> Any:
        """`function(*args)` in the planning process (both picklable).

        Raises
        ------
        RuntimeError
            The process died (it is replaced for the next call).
        """
        try:
            return await asyncio.get_running_loop().run_in_executor(self._pool, function, *args)
        except BrokenProcessPool:
            self._pool = _planning_pool(self.keep_searches_mb)
            raise RuntimeError("the planning worker died; it was restarted") from None

    def stop(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(cancel_futures=True)


def _planning_pool(keep_searches_mb: float) -> ProcessPoolExecutor:
    # spawn, not fork: MAVSDK runs threads, and a forked copy of them is undefined.
    return ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn"),
                               initializer=_init_worker,
                               initargs=(os.getpid(), keep_searches_mb))


def _init_worker(parent_pid: int, keep_searches_mb: float) -> None:
    """Planning worker: die with the daemon, and keep searches so that a replan to the
    same goal (the vehicle has moved, or a low-battery return) resumes the last search
    instead of starting over (planning.keep_searches). In the initializer, so that a
    restarted worker keeps them too."""
    _die_with_parent(parent_pid)
    from ecoflight_companion import planning

    planning.keep_searches(keep_searches_mb)


def _die_with_parent(parent_pid: int) -> None:
    """In the planning worker, first of all: end when the daemon `parent_pid` ends.

    The worker waits for work on a pipe whose write end it holds itself, so it
    never sees the daemon go: without this a daemon killed with SIGKILL (or by
    the OOM killer, or a crash) leaves the worker, the planner loaded (~250 MB),
    and through it multiprocessing's resource tracker, running under init for
    good. On Linux the kernel kills the worker the moment the daemon dies
    (PR_SET_PDEATHSIG; it follows the thread that started the worker: the pool
    starts it from the thread that submits, the event loop's, which lives as
    long as the daemon). Elsewhere a thread watches the parent pid; it cannot
    run while a plan holds the GIL, so there the worker ends after that plan.
    """
    if sys.platform.startswith("linux"):
        import ctypes

        try:
            libc = ctypes.CDLL(None, use_errno=True)
            armed = libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0) == 0
        except (OSError, AttributeError):
            armed = False
        if armed:
            if os.getppid() != parent_pid:  # the daemon died before the prctl took hold
                os._exit(1)
            return
    import threading

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(1.0)
        os._exit(1)

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


def _warm_up() -> None:
    """Import the planner in the worker before the first goal needs it."""
    import ecoflight_companion.planning  # noqa: F401


__all__ = ["PlanningWorker"]
