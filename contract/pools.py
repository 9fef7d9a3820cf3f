"""The process pools every service runs its work in (``pipeline`` starts none).

:func:`process_pool` is the executor: when the caller stops with an exception
(Ctrl-C, a test's timeout), it terminates its workers rather than wait for
them, so neither a hung worker nor a queue of work still to do holds up the
parent's exit.  :func:`as_done` yields a pool's results as they end, so that
a long command can report each one.  :func:`one_blas_thread` is the thread
limit every fit runs under.  Here on the ground floor because the study and
batch services, discovery's runs and the harnesses all use them.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import Executor, ProcessPoolExecutor, as_completed
from contextlib import AbstractContextManager, contextmanager
from multiprocessing.context import BaseContext
from typing import Any, TypeVar

from threadpoolctl import threadpool_limits

_T = TypeVar("_T")
_R = TypeVar("_R")


def as_done(pool: Executor, fn: Callable[[_T], _R], items: Iterable[_T]) -> Iterator[_R]:
    """``fn`` over ``items`` on ``pool``, each result as soon as it is ready (so that a
    caller can report it); the first failure is raised as it arrives."""
    futures = [pool.submit(fn, x) for x in items]
    for f in as_completed(futures):
        yield f.result()


def one_blas_thread() -> AbstractContextManager[object]:
    """BLAS limited to one thread in this process (and in workers forked inside):
    a fit's tall, narrow Jacobian gains nothing from OpenBLAS's threads, and two
    workers on two cores each starting two fight for them (docs/performance.md)."""
    return threadpool_limits(limits=1, user_api="blas")


@contextmanager
def process_pool(workers: int, context: BaseContext,
                 initializer: Callable[..., Any] | None = None) -> Iterator[ProcessPoolExecutor]:
    """A ``ProcessPoolExecutor`` that, left by an exception, terminates its workers
    before it shuts down (``with ProcessPoolExecutor()`` would wait for them for
    ever if one hung); left normally, it shuts down as usual."""
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=context, initializer=initializer)
    try:
        yield pool
    except BaseException:
        stop = getattr(pool, "terminate_workers", None)     # public from Python 3.14
        if stop is not None:
            stop()
        else:
            for p in list((getattr(pool, "_processes", None) or {}).values()):
                p.terminate()
        raise
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
