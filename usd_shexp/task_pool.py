"""Independent ``(function, args)`` tasks run in this process or in a ``spawn`` process pool.

What ``validate``'s QA uses for its per-capture work (the reference
quadrature, the split-sum prefilter; ``preview`` batches its captures in
one compiled call instead and uses only :data:`TASK_ERRORS` and
:func:`default_jobs`): the functions are the maths
core's, so workers import no ``pxr``.  A worker costs a few seconds of
imports, so callers start a pool only when there is enough work
(:func:`pool_size`); each worker runs the compiled quadrature on one thread
(the workers share the CPUs).  A task's result is its value, or the
``ValueError``/``MemoryError``/``OSError`` it raised (the others go on).
This module imports no ``pxr``.
"""

from __future__ import annotations

import os
import sys
from functools import lru_cache

#: A pool is started only above this many tasks' worth of captures per job (see :func:`pool_size`).
MIN_ITEMS_PER_JOB = 2
#: Exceptions that make one task's result, not the run's failure.
TASK_ERRORS = (ValueError, MemoryError, OSError)


def default_jobs() -> int:
    """The CPUs this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


def pool_size(items: int, jobs: int) -> int:
    """Worker processes for ``items`` independent captures: ``jobs`` above
    :data:`MIN_ITEMS_PER_JOB` per job, else 1 (this process; the quadrature is multi-threaded)."""
    return jobs if items > MIN_ITEMS_PER_JOB * jobs else 1


@lru_cache(maxsize=1)
def _blas_controller():
    from threadpoolctl import ThreadpoolController

    return ThreadpoolController()


def one_blas_thread():
    """Context holding the BLAS library to one thread.

    The fit's matrix products and the light search run inside it, so their
    bits do not depend on the BLAS thread count (a threaded BLAS splits
    reductions, a dot product of a face-64 cube's 24,576 texels included,
    differently), and small products do not pay for a spinning thread pool
    on a busy machine.
    """
    return _blas_controller().limit(limits=1, user_api="blas")


def _one_thread() -> None:
    """Pool initializer: one thread per worker for the compiled quadrature."""
    import numba

    numba.set_num_threads(1)


def run_tasks(tasks: list, jobs: int, progress: bool = False, desc: str = "tasks") -> list:
    """Run ``(function, args)`` tasks, in this process (``jobs <= 1``) or a ``spawn`` pool of ``jobs``.

    Results in task order; progress as a tqdm bar on stderr.
    """
    from tqdm import tqdm

    bar = tqdm(total=len(tasks), desc=desc, unit="task", file=sys.stderr, disable=not (progress and tasks))
    results = [None] * len(tasks)
    with bar:
        if jobs <= 1 or len(tasks) <= 1:
            for i, (fn, args) in enumerate(tasks):
                try:
                    results[i] = fn(*args)
                except TASK_ERRORS as exc:
                    results[i] = exc
                bar.update()
            return results
        import multiprocessing

        with multiprocessing.get_context("spawn").Pool(min(jobs, len(tasks)), _one_thread) as pool:
            pending = [pool.apply_async(fn, args) for fn, args in tasks]
            for i, item in enumerate(pending):
                try:
                    results[i] = item.get()
                except TASK_ERRORS as exc:
                    results[i] = exc
                bar.update()
    return results


__all__ = ["MIN_ITEMS_PER_JOB", "default_jobs", "pool_size", "run_tasks", "one_blas_thread"]
