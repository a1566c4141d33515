"""Where a bake's chunks run: this process, a local process pool, or a Dask cluster.

Each executor is a context manager with ``run(chunks)``, an iterator over
finished chunks (:class:`usd_shexp.usd.bake.fit.ChunkResult` of
:func:`usd_shexp.usd.bake.fit.run_chunk`) in completion order, and
``cancel()``.  Order does not matter: a chunk's result depends only on its
members.  :func:`executor` picks one from the options.

* :class:`InProcess` (``--jobs 0``): debugging; uses the client's renderer.
* :class:`LocalPool` (``--jobs N``): ``N`` spawned processes (neither pxr
  nor Embree survives ``fork``), BLAS pinned to one thread so results are
  bit-identical for any ``N``, SIGINT ignored in workers (Ctrl-C is the
  client's: it cancels pending chunks).  A killed worker breaks the pool:
  :class:`WorkerLost` is raised, and the finished chunks stay journaled.
  A worker whose parent dies (the bake killed with SIGKILL, or by the
  kernel for memory) exits too (:func:`exit_with_parent`: ``PR_SET_PDEATHSIG``
  on Linux, and a thread that watches ``os.getppid()`` everywhere).
* :class:`DaskCluster` (``--scheduler ADDRESS``): one task per chunk on a
  ``distributed`` cluster; the bake's shared state is scattered to every
  worker once and cached per worker process.  Workers need only
  ``usd-shexp`` installed (no pxr, no shared filesystem): captures come
  back as bytes.  Dask re-runs the chunks of a worker that dies.
"""

from __future__ import annotations

import concurrent.futures
import multiprocessing
import os
import signal
import sys
import threading
import time as _time
from dataclasses import replace

from usd_shexp.usd.bake import fit as bake_fit
from usd_shexp.usd.bake.guard import BakeInputError

#: Environment variables that pin BLAS/OpenMP to one thread in workers.
THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "BLIS_NUM_THREADS")


class WorkerLost(RuntimeError):
    """A worker process died (killed, out of memory): the bake stops; finished chunks are journaled."""


def exit_with_parent(poll_s: float = 1.0) -> None:
    """End this process when its parent dies (module doc).  Call once, in a spawned worker."""
    parent = os.getppid()
    if sys.platform.startswith("linux"):
        try:
            import ctypes

            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(1, signal.SIGKILL, 0, 0, 0)  # PR_SET_PDEATHSIG = 1
        except (OSError, AttributeError):
            pass
    if os.getppid() != parent:  # the parent died before the signal was armed
        os._exit(1)

    def watch():
        while True:
            _time.sleep(poll_s)
            if os.getppid() != parent:
                os._exit(1)

    threading.Thread(target=watch, name="usd-shexp-parent-watch", daemon=True).start()


def _pool_worker(shared: bake_fit.WorkerSetup) -> None:
    """A pool process's initialiser: Ctrl-C is the client's, exit with the client, one thread; then set up."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the client handles Ctrl-C (it cancels the pool)
    exit_with_parent()
    import OpenImageIO as oiio

    # one thread per worker, as for BLAS: the pool already fills the cores, and OpenEXR's
    # compression threads cost a worker ~20 % more CPU per capture (same bytes either way)
    oiio.attribute("threads", 1)
    oiio.attribute("exr_threads", 1)
    bake_fit.setup(shared)


def executor(options, shared: bake_fit.WorkerSetup, renderer, chunks: int):
    """Where ``chunks`` chunks run: ``options.scheduler``'s Dask cluster, else ``options.jobs`` processes (at most
    one per chunk), or this process (``jobs`` 0, with the client's ``renderer``)."""
    if options.scheduler:
        try:
            return DaskCluster(shared, options.scheduler)
        except (ConnectionError, ValueError) as exc:
            raise BakeInputError(f"--scheduler {options.scheduler}: {exc}") from None
    jobs = min(options.jobs, chunks)
    if jobs <= 0:
        return InProcess(shared, renderer)
    return LocalPool(shared, jobs)


class InProcess:
    remote = False

    def __init__(self, shared: bake_fit.WorkerSetup, renderer=None):
        bake_fit.setup(shared, renderer)

    def run(self, chunks):
        for chunk in chunks:
            yield bake_fit.run_chunk(chunk)

    def cancel(self):
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


class LocalPool:
    remote = False

    def __init__(self, shared: bake_fit.WorkerSetup, jobs: int):
        self.shared, self.jobs, self.pool = shared, jobs, None

    def __enter__(self):
        return self

    def run(self, chunks):
        saved = {k: os.environ.get(k) for k in THREAD_VARS}
        os.environ.update({k: "1" for k in THREAD_VARS})
        try:  # workers are spawned on the first submit, with the pinned environment
            self.pool = concurrent.futures.ProcessPoolExecutor(
                self.jobs, multiprocessing.get_context("spawn"), _pool_worker, (self.shared,)
            )
            futures = [self.pool.submit(bake_fit.run_chunk, c) for c in chunks]
        finally:
            for k, v in saved.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v
        for future in concurrent.futures.as_completed(futures):
            try:
                yield future.result()
            except concurrent.futures.process.BrokenProcessPool as exc:
                raise WorkerLost(f"a worker process died ({exc})") from None

    def cancel(self):
        if self.pool is not None:
            self.pool.shutdown(wait=True, cancel_futures=True)

    def __exit__(self, *exc):
        self.cancel()
        return False


class DaskCluster:
    remote = True

    def __init__(self, shared: bake_fit.WorkerSetup, address: str):
        from distributed import Client

        self.shared = replace(shared, fitter=None)  # workers build their own tables
        try:
            self.client = Client(address, set_as_default=False, timeout="30s")
        except (OSError, TimeoutError) as exc:
            raise ConnectionError(f"cannot reach the Dask scheduler at {address}: {exc}") from None
        self.futures = []

    def __enter__(self):
        return self

    def run(self, chunks):
        from distributed import as_completed

        shared = self.client.scatter([self.shared], broadcast=True)[0]
        key = self.shared.key[:12]
        window = max(4, 2 * sum(self.client.nthreads().values()))  # chunks in flight: bounded memory
        pending = iter(chunks)
        done = as_completed(loop=self.client.loop)

        def submit_next() -> None:
            chunk = next(pending, None)
            if chunk is not None:
                future = self.client.submit(bake_fit.run_chunk_with, shared, chunk,
                                            key=f"usd-shexp-{key}-chunk-{chunk.index}", pure=False)
                self.futures.append(future)
                done.add(future)

        for _ in range(window):
            submit_next()
        for future in done:
            try:
                yield future.result()
            except Exception as exc:  # KilledWorker after Dask's retries, or a task error
                raise WorkerLost(f"Dask task {future.key} failed: {type(exc).__name__}: {exc}") from None
            finally:
                self.futures.remove(future)
                future.release()
            submit_next()

    def cancel(self):
        if self.futures:
            self.client.cancel(self.futures)
            self.futures = []

    def __exit__(self, *exc):
        self.cancel()
        self.client.close()
        return False


__all__ = ["executor", "InProcess", "LocalPool", "DaskCluster", "WorkerLost", "exit_with_parent", "THREAD_VARS"]
