"""Where Monte Carlo runs execute: a small interface and two local backends.

A campaign hands an executor a picklable callable ``fn(index) -> result`` and the run
indices; the executor yields ``(index, result)`` pairs as runs finish, in any order.
Results never depend on the backend: each run draws from its own seed
(:func:`truth_sim.simulator.run_seed_sequence`). A distributed backend (Dask, a batch
queue) implements the same two methods and plugs in without touching the simulator.

This module imports nothing heavy at import time, so that a worker process can set
its thread limits before numpy, BLAS and numba load.
"""

import importlib
import os
import threading
from concurrent.futures import FIRST_COMPLETED, wait

from lunarnav.cores import default_workers
from lunarnav.lifeline import pool_context, worker_init

#: Environment variables pinning every numerical library to one thread per worker.
THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS",
               "NUMBA_NUM_THREADS", "VECLIB_MAXIMUM_THREADS", "NUMEXPR_NUM_THREADS")


def limit_threads():
    """Set every thread-count variable of :data:`THREAD_VARS` to 1 in this process."""
    for name in THREAD_VARS:
        os.environ[name] = "1"


def _worker_init(command_pid):
    limit_threads()
    worker_init(command_pid)  # ends with the command, however it ends


def _warm_worker(modules):
    """Import ``modules`` in a fresh worker (a no-op after a fork-server preload)."""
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

    Workers are started with ``forkserver`` where available (else ``spawn``), never
    forked from this (possibly multi-threaded) process, and end within a second when the
    command ends, however it ends (:mod:`lunarnav.lifeline`): no state is inherited from
    the parent but the environment, in which every library is pinned
    to one thread (:func:`limit_threads`, also applied by the worker initializer);
    ``preload`` names modules the fork server imports once (workers then start without
    import time). At most ``2 * workers`` runs are in flight, so memory does not grow
    with the campaign. :meth:`start` launches the workers at once (the fork server
    imports ``preload`` while the caller builds the nominal), instead of on the first run;
    with ``preload=("truth_sim.preload", ...)`` the fork server also loads the compiled
    simulator once, so the workers fork warm.
    """

    def __init__(self, workers=None, start_method=None, preload=()):
        import multiprocessing as mp  # here: fast --help

        n = default_workers() if workers is None else int(workers)
        if n < 1:
            raise ValueError(f"workers must be >= 1, got {workers}")
        self.workers = n
        methods = mp.get_all_start_methods()
        if start_method is None:
            start_method = "forkserver" if "forkserver" in methods else "spawn"
        if start_method not in ("forkserver", "spawn"):
            raise ValueError("start_method must be 'forkserver' or 'spawn'")
        self._method = start_method
        self._ctx = mp.get_context(start_method)
        self._preload = tuple(preload)
        self._pool = None
        self._warm = None
        self._starter = None
        self._start_error = None

    def _join_starter(self):
        """Wait for a background :meth:`start`; returns the error it met (or None)."""
        starter, self._starter = self._starter, None
        if starter is not None:
            starter.join()
        err, self._start_error = self._start_error, None
        return err

    def _ensure_pool(self):
        err = self._join_starter()
        if err is not None:
            raise err
        if self._pool is None:
            self._start_server()
        return self._make_pool()

    def _start_server(self):
        """In the calling thread: the fork server (workers fork from a server that has
        the simulator imported already; started from the main thread, it dies with the
        command)."""
        if self._method == "forkserver":
            limit_threads()  # inherited by the server and the workers before numpy loads
            self._ctx = pool_context(self._preload)

    def _make_pool(self):
        if self._pool is None:
            from concurrent.futures import ProcessPoolExecutor  # here: fast --help

            limit_threads()  # inherited by the workers before they import numpy
            self._pool = ProcessPoolExecutor(max_workers=self.workers, mp_context=self._ctx,
                                             initializer=_worker_init, initargs=(os.getpid(),))
        return self._pool

    def _start_now(self):
        try:
            pool = self._make_pool()
            self._warm = [pool.submit(_warm_worker, self._preload) for _ in range(self.workers)]
        except BaseException as exc:  # re-raised by the next map_runs
            self._start_error = exc

    def start(self):
        """Start the worker processes in the background (the fork server imports
        ``preload``, then the workers fork); returns at once. Starting a process waits
        for the fork server's imports, so this happens on a thread of its own while the
        caller loads the scenario and prepares the campaign."""
        if self._pool is None and self._starter is None:
            self._start_server()
            self._starter = threading.Thread(target=self._start_now, name="lunarnav-pool-start",
                                             daemon=True)
            self._starter.start()

    def map_runs(self, fn, run_indices):
        pool = self._ensure_pool()
        todo = iter(run_indices)  # taken as runs are submitted: no list of every run
        pending = {}
        limit = 2 * self.workers
        while True:
            for k in todo:
                pending[pool.submit(fn, int(k))] = int(k)
                if len(pending) >= limit:
                    break
            if not pending:
                break
            done, _ = wait(pending, return_when=FIRST_COMPLETED)
            for fut in done:
                k = pending.pop(fut)
                yield k, fut.result()

    def close(self):
        self._join_starter()  # a failed start leaves nothing more to close
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None
            self._warm = None


def stop_fork_server():
    """Stop this process's multiprocessing fork server, if one runs (it holds the
    preloaded simulator: a few hundred MB the caller no longer needs once its campaign is
    flown; a later pool starts it again). Uses the standard library's own stop method,
    which is not public: where it is missing, nothing happens."""
    from multiprocessing import forkserver  # here: fast --help

    server = getattr(forkserver, "_forkserver", None)
    stop = getattr(server, "_stop", None)
    if stop is not None and getattr(server, "_forkserver_pid", None) is not None:
        stop()

