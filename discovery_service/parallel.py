"""Process pools for the science, started by the CLI (``pipeline`` starts none).

:func:`fit_in_processes` fits one discovery step's candidate models across
the machine's cores, and runs discovery's other independent work there (its
``each``: the refits of a recording's halves and blocks, the damping range's
two walks).  A step's fits are tasks like the others.  The workers are
forked after the tasks (closures over the cycle batch) are set, so the batch
is shared with them, not pickled per task; where ``fork`` is not available
the work runs one after another.

Each fit runs with BLAS on one thread (:func:`contract.pools.one_blas_thread`).  Its linear
algebra is a tall, narrow Jacobian (samples × a few parameters), where
OpenBLAS's threads cost more than they give, and two workers each starting two
threads on two cores fight for them (docs/performance.md has the figures).

Every pool here runs in :func:`contract.pools.process_pool`, which terminates
its workers when the caller stops with an exception.
"""

from __future__ import annotations

import multiprocessing as mp
import os
from collections.abc import Callable
from contextlib import nullcontext
from functools import partial
from typing import Any, TypeVar

import numpy as np

from contract.pools import one_blas_thread, process_pool
from pipeline.discovery import data as dd
from pipeline.discovery.fitting import Fit, FitMany
from pipeline.discovery.judging import fit_one
from pipeline.discovery.models import Spec

_TASKS: list[Callable[[], Any]] | None = None
_T = TypeVar("_T")


def _run_shared(i: int) -> Any:
    assert _TASKS is not None
    return _TASKS[i]()


def fit_in_processes(workers: int | None = None, one_thread: bool = True) -> FitMany:
    """``one_thread=False`` leaves BLAS at its default threads (for
    ``benchmarks.blas_threads``, which measures what the limit saves)."""
    return _InProcesses(workers if workers is not None else (os.cpu_count() or 1), one_thread)


class _InProcesses:
    def __init__(self, workers: int, one_thread: bool):
        self.n = workers
        self.one_thread = one_thread

    def _parallel(self, tasks: int) -> bool:
        return self.n > 1 and tasks > 1 and "fork" in mp.get_all_start_methods()

    def __call__(self, specs: list[Spec], b: dd.CycleBatch, judge: bool = True,
                 against: np.ndarray | None = None) -> list[Fit]:
        return self.each([partial(fit_one, s, b, judge, against) for s in specs])

    def each(self, tasks: list[Callable[[], _T]]) -> list[_T]:
        """Each task's result, in order: the tasks (closures over the batch) are
        inherited by the forked workers, and only their results are pickled."""
        global _TASKS
        with one_blas_thread() if self.one_thread else nullcontext():
            if not self._parallel(len(tasks)):
                return [t() for t in tasks]
            _TASKS = list(tasks)
            try:
                with process_pool(min(self.n, len(tasks)), mp.get_context("fork")) as pool:
                    return list(pool.map(_run_shared, range(len(tasks))))
            finally:
                _TASKS = None
