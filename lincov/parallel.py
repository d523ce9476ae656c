"""Independent LinCov cases spread over the local cores, results in input order.

:func:`map_ordered` is ``[func(x) for x in items]`` on a pool of worker processes, used by
the sweep (:func:`lincov.studies.sweep`), the sensor-configuration study and the TRN
requirement study. LinCov is deterministic, so the results are the same, bit for bit,
whatever the number of workers (tests check it).

Workers are started by the ``forkserver`` (where the platform has one, else ``spawn``),
never forked from the caller: the caller may run threads (the LinCov look-ahead), and a
fork copies whatever lock one of them holds into a child that then waits for it forever.
``func`` and ``items`` are pickled to the workers (a module-level function, not a
closure); each worker loads the compiled kernels from numba's cache and the nominals from
the nominal cache. The workers end when the command ends, however it ends
(:mod:`lunarnav.lifeline`).
Each worker ignores Ctrl-C (and knows it is one, :func:`in_worker`): the caller receives it, stops the workers and re-raises
:class:`KeyboardInterrupt`. The first task that raises stops the others, and its exception
is re-raised in the caller with a note naming the task (its remote traceback chained).
"""

import multiprocessing as mp
import os
import signal
import time
from concurrent.futures import FIRST_EXCEPTION, ProcessPoolExecutor, wait

from lunarnav.cores import default_workers  # noqa: F401  (the one default, re-exported)
from lunarnav.lifeline import pool_context, worker_init

#: True in a worker process of :func:`map_ordered`
_IN_WORKER = False
#: True while this process runs a :func:`map_ordered` pool
_RUNNING = False


def resolve_workers(workers, n_tasks):
    """Worker count for ``n_tasks`` tasks: ``workers`` (None: :func:`default_workers`), at
    most ``n_tasks``, at least 1. Raises ValueError for ``workers < 1``."""
    if workers is None:
        workers = default_workers()
    elif isinstance(workers, bool) or int(workers) != workers or workers < 1:
        raise ValueError(f"workers must be an integer >= 1, got {workers!r}")
    return max(1, min(int(workers), int(n_tasks)))


def _init_worker(command_pid):
    global _IN_WORKER

    _IN_WORKER = True
    signal.signal(signal.SIGINT, signal.SIG_IGN)

    worker_init(command_pid)  # ends with the command, however it ends


def in_worker():
    """Whether this process is a worker of :func:`map_ordered` (whose workers already
    keep the cores busy)."""
    return _IN_WORKER


def _stop(pool, before):
    """Cancel what has not started and end the worker processes now. ``before``: the
    child processes that existed before the pool; any other child still alive after the
    pool's own are ended is a worker the pool had not yet registered (an interrupt that
    lands while it starts one), and is ended too."""
    terminate = getattr(pool, "terminate_workers", None)  # Python >= 3.14
    if terminate is not None:
        terminate()
    else:
        procs = list((getattr(pool, "_processes", None) or {}).values())  # shutdown clears it
        pool.shutdown(wait=False, cancel_futures=True)
        for proc in procs:
            proc.terminate()
        for proc in procs:
            proc.join()
    for _ in range(3):  # a worker still starting shows up a moment later
        stray = [p for p in mp.active_children() if p not in before]
        for proc in stray:
            proc.terminate()
        for proc in stray:
            proc.join()
        time.sleep(0.01)


def map_ordered(func, items, workers=None):
    """``[func(x) for x in items]``, computed on ``workers`` processes.

    Parameters
    ----------
    func : picklable callable of one item (a module-level function)
    items : sequence of the tasks' arguments
    workers : processes (None: :func:`default_workers`); 1, a single item, or a call made
        by a task of another :func:`map_ordered` runs in this process, without a pool

    Returns
    -------
    list of the results, in the order of ``items``

    Raises the exception of the first failing task (in item order among those finished),
    with a note ``task k of n``; :class:`KeyboardInterrupt` after stopping the workers.
    """
    global _RUNNING

    items = list(items)
    n = resolve_workers(workers, len(items))
    if n == 1 or _IN_WORKER or _RUNNING:  # a task's own parallel study runs in its worker
        return [func(x) for x in items]

    _RUNNING = True
    before = set(mp.active_children())

    pool = ProcessPoolExecutor(max_workers=n, mp_context=pool_context(),
                               initializer=_init_worker, initargs=(os.getpid(),))
    try:
        futures = [pool.submit(func, x) for x in items]
        wait(futures, return_when=FIRST_EXCEPTION)
        for k, fut in enumerate(futures):
            if fut.done() and not fut.cancelled() and fut.exception() is not None:
                exc = fut.exception()
                exc.add_note(f"(in parallel task {k + 1} of {len(items)}: {items[k]!r:.200})")
                raise exc
        results = [fut.result() for fut in futures]
    except BaseException:
        _stop(pool, before)
        raise
    finally:
        _RUNNING = False
    pool.shutdown(wait=True)
    return results
