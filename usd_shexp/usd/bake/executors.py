"""Where a bake's chunks run: this process, a local process pool, or a Dask cluster.

Each executor is a context manager with ``run(chunks)``, an iterator over
finished chunks (:func:`usd_shexp.usd.bake.worker.run_chunk` results) in
completion order, and ``cancel()``.  Order does not matter: a chunk's result
depends only on its members.

* :class:`InProcess` (``--jobs 0``): debugging; uses the client's renderer.
* :class:`LocalPool` (``--jobs N``): ``N`` spawned processes (neither pxr
  nor Embree survives ``fork``), BLAS pinned to one thread so results are
  bit-identical for any ``N``, SIGINT ignored in workers (Ctrl-C is the
  client's: it cancels pending chunks).  A killed worker breaks the pool:
  :class:`WorkerLost` is raised, and the finished chunks stay journaled.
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

from usd_shexp.usd.bake import worker as bake_worker

#: Environment variables that pin BLAS/OpenMP to one thread in workers.
THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "BLIS_NUM_THREADS")


class WorkerLost(RuntimeError):
    """A worker process died (killed, out of memory): the bake stops; finished chunks are journaled."""


class InProcess:
    remote = False

    def __init__(self, shared: dict, renderer=None):
        bake_worker.setup(shared, renderer)

    def run(self, chunks):
        for chunk in chunks:
            yield bake_worker.run_chunk(chunk)

    def cancel(self):
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


class LocalPool:
    remote = False

    def __init__(self, shared: dict, jobs: int):
        self.shared, self.jobs, self.pool = shared, jobs, None

    def __enter__(self):
        return self

    def run(self, chunks):
        saved = {k: os.environ.get(k) for k in THREAD_VARS}
        os.environ.update({k: "1" for k in THREAD_VARS})
        try:  # workers are spawned on the first submit, with the pinned environment
            self.pool = concurrent.futures.ProcessPoolExecutor(
                self.jobs, multiprocessing.get_context("spawn"), bake_worker.setup, (self.shared, None, True)
            )
            futures = [self.pool.submit(bake_worker.run_chunk, c) for c in chunks]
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

    def __init__(self, shared: dict, address: str):
        from distributed import Client

        self.shared = {k: v for k, v in shared.items() if k != "fitter"}  # workers build their own tables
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
        key = self.shared["key"][:12]
        window = max(4, 2 * sum(self.client.nthreads().values()))  # chunks in flight: bounded memory
        pending = iter(chunks)
        done = as_completed(loop=self.client.loop)

        def submit_next() -> None:
            chunk = next(pending, None)
            if chunk is not None:
                future = self.client.submit(bake_worker.run_chunk_with, shared, chunk,
                                            key=f"usd-shexp-{key}-chunk-{chunk['index']}", pure=False)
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


__all__ = ["InProcess", "LocalPool", "DaskCluster", "WorkerLost", "THREAD_VARS"]
