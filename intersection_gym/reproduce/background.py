"""One low-priority worker process for the work of a reproduction that waits for nothing.

The stages of :mod:`.pipeline` run one after the other, and some use one core of several: the demonstrations, and
the pretraining (one process, two with the vehicle-attention ablation, whose second finishes first). Other work
depends on nothing but the preset: the baselines' evaluations, the DQN runs of variants that start from no
pretrained network. :class:`Background` runs such work in a process of its own from the start, at the lowest CPU
priority there is (Linux's ``SCHED_IDLE``: it runs only on a core that nothing else wants; elsewhere ``nice``
:data:`NICENESS`), so the stages keep the cores they use and it takes what they leave idle. The stage that would
have done an item first takes back what the background has not started (:meth:`Background.take_back`: it spreads
those over its own worker processes, where one low-priority process would finish them alone while the other cores
idle), then leaves the rest alone and waits for it (:meth:`Background.wait`).

What the items produce does not depend on where they run: an evaluation episode depends only on its seed and the
decision-maker, a DQN run only on its preset and seed (the reports are the same at ``run.workers = 1`` and ``2``).
Each item saves its own artifact atomically, so an interrupted run keeps the finished ones and redoes the rest.
"""

from __future__ import annotations

import multiprocessing
import os
import time
from collections.abc import Callable, Hashable, Iterable
from concurrent.futures import Future, ProcessPoolExecutor
from typing import Any

NICENESS = 19  # where SCHED_IDLE is not available: CFS weight 15 against a normal process's 1024


class Background:
    """Items (a key, a module-level function and its picklable arguments) run in order in one spawned process at
    lower priority. A context manager: leaving it cancels what has not started and waits for what has.

    :param enabled: ``False``: no process, :meth:`claims` is always false and the stages do every item themselves
        (the pipeline's choice without a spare core, :func:`~.pipeline.background_wanted`).
    """

    def __init__(self, enabled: bool = True) -> None:
        self._pool = ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn"),
                                         initializer=_lower_priority) if enabled else None
        self._items: dict[Hashable, Future] = {}
        self._started = time.perf_counter()
        self._finished: dict[Hashable, float] = {}  # key -> seconds after the start when it completed

    def __enter__(self) -> Background:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None

    @property
    def enabled(self) -> bool:
        return self._pool is not None

    def start(self, key: Hashable, function: Callable[..., Any], *args: Any) -> None:
        """Queue ``function(*args)`` under ``key`` (after the items queued before it)."""
        if self._pool is None:
            raise RuntimeError("this Background is disabled (enabled=False): the stage should do the work itself")
        if key in self._items:
            raise ValueError(f"{key!r} is already queued in the background")
        future = self._pool.submit(function, *args)
        future.add_done_callback(lambda _: self._finished.setdefault(key, time.perf_counter() - self._started))
        self._items[key] = future

    def take_back(self, keys: Iterable[Hashable]) -> list[Hashable]:
        """Cancel those of ``keys`` that have not started; return them: they are no longer claimed. (The executor
        hands the worker one item ahead of the running one; that one is not taken back.)"""
        taken = [key for key in keys if key in self._items and self._items[key].cancel()]
        for key in taken:
            del self._items[key]
            self._finished.pop(key, None)  # (the done callback ran at the cancel)
        return taken

    def claims(self, key: Hashable) -> bool:
        """Whether ``key`` is the background's to do (queued, running or done): the stage must not do it too."""
        return key in self._items

    def wait(self, keys: Iterable[Hashable]) -> None:
        """Block until every claimed one of ``keys`` is done; raise the first error among them."""
        for key in keys:
            if key in self._items:
                self._items[key].result()

    def summary(self) -> dict[str, Any]:
        """What the background did: items done, and the seconds from its start to its last completion."""
        return {"items": len(self._finished), "seconds": max(self._finished.values(), default=0.0)}


def _lower_priority() -> None:
    import torch

    if hasattr(os, "sched_setscheduler") and hasattr(os, "SCHED_IDLE"):
        os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
    else:
        os.nice(NICENESS)
    torch.set_num_threads(1)  # one core, as every worker process of the reproduction
