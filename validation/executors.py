"""Where Monte Carlo runs execute: a small interface and two local backends.

A campaign hands an executor a picklable callable ``fn(index) -> result`` and the run
indices; the executor yields ``(index, result)`` pairs as runs finish, in any order.
Results never depend on the backend: each run draws from its own seed
(:func:`truth_sim.simulator.run_seed_sequence`). A distributed backend (Dask, a batch
queue) implements the same two methods and plugs in without touching the simulator.

This module imports nothing heavy at import time, so that a worker process can set
its thread limits before numpy, BLAS and numba load.
"""

import os

#: Environment variables pinning every numerical library to one thread per worker.
THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS",
               "NUMBA_NUM_THREADS", "VECLIB_MAXIMUM_THREADS", "NUMEXPR_NUM_THREADS")


def limit_threads():
    """Set every thread-count variable of :data:`THREAD_VARS` to 1 in this process."""
    for name in THREAD_VARS:
        os.environ[name] = "1"


def _worker_init():
    limit_threads()


def _warm_worker(modules):
    """Import ``modules`` in a fresh worker (a no-op after a fork-server preload)."""
    import importlib

    for name in modules:
        importlib.import_module(name)
    return os.getpid()


class Executor:
    """Interface of a run executor.

    ``map_runs(fn, run_indices)`` returns an iterator of ``(index, result)`` with
    ``result = fn(index)``, in completion order; ``workers`` is the number of runs
    executed at once; ``close()`` releases the resources (also on ``with`` exit).
    ``start()`` (optional, idempotent) may bring the workers up ahead of the first
    ``map_runs``, so that they start while the caller prepares the campaign.
    """

    workers = 1

    def start(self):
        pass

    def map_runs(self, fn, run_indices):
        raise NotImplementedError

    def close(self):
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


class SerialExecutor(Executor):
    """Runs one after the other in this process."""

    workers = 1

    def map_runs(self, fn, run_indices):
        for k in run_indices:
            yield int(k), fn(int(k))


class LocalProcessExecutor(Executor):
    """Runs in a pool of local worker processes (``concurrent.futures``).

    Workers are started with ``forkserver`` where available (else ``spawn``): no state
    is inherited from the parent but the environment, in which every library is pinned
    to one thread (:func:`limit_threads`, also applied by the worker initializer);
    ``preload`` names modules the fork server imports once (workers then start without
    import time). At most ``2 * workers`` runs are in flight, so memory does not grow
    with the campaign. :meth:`start` launches the workers at once (the fork server
    imports ``preload`` while the caller builds the nominal), instead of on the first run.
    """

    def __init__(self, workers=None, start_method=None, preload=()):
        import multiprocessing as mp

        n = (os.cpu_count() or 1) if workers is None else int(workers)
        if n < 1:
            raise ValueError(f"workers must be >= 1, got {workers}")
        self.workers = n
        methods = mp.get_all_start_methods()
        if start_method is None:
            start_method = "forkserver" if "forkserver" in methods else "spawn"
        if start_method not in ("forkserver", "spawn"):
            raise ValueError("start_method must be 'forkserver' or 'spawn'")
        self._ctx = mp.get_context(start_method)
        if start_method == "forkserver":
            # workers fork from a server that has the simulator imported already
            self._ctx.set_forkserver_preload(list(preload))
        self._preload = tuple(preload)
        self._pool = None
        self._warm = None

    def _ensure_pool(self):
        if self._pool is None:
            from concurrent.futures import ProcessPoolExecutor

            limit_threads()  # inherited by the workers before they import numpy
            self._pool = ProcessPoolExecutor(max_workers=self.workers, mp_context=self._ctx,
                                             initializer=_worker_init)
        return self._pool

    def start(self):
        """Start the worker processes now (each imports ``preload``); returns at once."""
        pool = self._ensure_pool()
        if self._warm is None:
            self._warm = [pool.submit(_warm_worker, self._preload) for _ in range(self.workers)]

    def map_runs(self, fn, run_indices):
        from concurrent.futures import FIRST_COMPLETED, wait

        pool = self._ensure_pool()
        todo = [int(k) for k in run_indices]
        pending = {}
        pos = 0
        limit = 2 * self.workers
        while pos < len(todo) or pending:
            while pos < len(todo) and len(pending) < limit:
                k = todo[pos]
                pending[pool.submit(fn, k)] = k
                pos += 1
            done, _ = wait(pending, return_when=FIRST_COMPLETED)
            for fut in done:
                k = pending.pop(fut)
                yield k, fut.result()

    def close(self):
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None
            self._warm = None


