"""Compile the kernels a command needs before it starts, independent ones in parallel.

numba compiles a kernel the first time it is called with new types, one kernel at a time
per process. On a cold cache (a fresh install, or an edit that reaches the kernels:
:mod:`lunarnav.kernel_cache`) the Monte Carlo run kernel and LinCov's kernels are
independent of each other once the nominal is flown, so :func:`compile_kernels` flies the
nominal (compiling the trajectory kernels) and then compiles each cold group in a
process of its own, on as many cores as there are groups, each storing its machine code in
numba's cache; the command and its workers then load it. A group whose kernels are already
cached costs nothing here.

``lunarnav compile`` runs it for every group (a cluster image or a Dask worker can run it at
start-up); ``lunarnav mc`` and ``lunarnav validate`` run it for what they need, so that a
campaign's workers load the run kernel instead of each compiling it at the same time.
"""

import multiprocessing
import threading
import time

from lunarnav.cores import default_workers
from lunarnav.kernel_cache import announce, compile_seconds, is_cold
from trajectory.design import build_nominal

#: Kernel groups: the module whose cache tells whether the group is compiled.
GROUPS = {"mc": "truth_sim.kernel", "lincov": "lincov.loop"}


def _compile_group(group, scenario, nominal):
    if group == "mc":
        from truth_sim.simulator import prepare, simulate_run  # here: a child loads one engine

        setup = prepare(scenario, t_end=scenario.simulation.imu_step, nominal=nominal)
        simulate_run(setup, 0, 0)
    elif group == "lincov":
        from lincov.engine import load_kernels  # here: a child loads one engine

        load_kernels(scenario, nominal)
    else:
        raise ValueError(f"unknown kernel group {group!r}; known: {', '.join(GROUPS)}")


def _child(group, scenario, nominal, conn):
    try:
        _compile_group(group, scenario, nominal)
        conn.send(None)
    except BaseException as exc:  # noqa: BLE001 - reported to the parent
        conn.send(f"{type(exc).__name__}: {exc}")
    finally:
        conn.close()


def cold_groups(groups):
    """The groups among ``groups`` with nothing compiled for their current sources."""
    for g in groups:
        if g not in GROUPS:
            raise ValueError(f"unknown kernel group {g!r}; known: {', '.join(GROUPS)}")
    return [g for g in groups if is_cold(GROUPS[g])]


def compile_kernels(scenario, groups=tuple(GROUPS), jobs=None):
    """Compile the kernels of ``groups`` (names of :data:`GROUPS`) for ``scenario`` when
    they are not in numba's cache: the nominal here, then the cold groups at once, one
    process each (at most ``jobs``, default the number of cores), this process taking one.

    Returns ``{"compile_s": s, "groups": [compiled groups]}``: with cold groups, the wall
    time of the whole (the nominal's flight included), else the time this process spent
    compiling (the nominal's kernels when they alone were cold, else 0). A
    failure to compile in a child process is raised here (RuntimeError naming the group).
    """
    t0 = time.perf_counter()
    before = compile_seconds()
    cold = cold_groups(groups)
    if cold:
        announce()  # here, once, rather than in each compiling process
    nominal = build_nominal(scenario) if cold else None
    jobs = default_workers() if jobs is None else max(1, int(jobs))
    children = []
    # fork only a single-threaded process: a fork copies a lock another thread may hold
    if (len(cold) > 1 and jobs > 1 and threading.active_count() == 1
            and "fork" in multiprocessing.get_all_start_methods()):
        ctx = multiprocessing.get_context("fork")  # the nominal and scenario without copies
        for group in cold[1:jobs]:
            recv, send = ctx.Pipe(duplex=False)
            proc = ctx.Process(target=_child, args=(group, scenario, nominal, send),
                               name=f"lunarnav-compile-{group}", daemon=True)
            proc.start()
            send.close()
            children.append((group, proc, recv))
    mine = [g for g in cold if g not in {c[0] for c in children}]
    errors = []
    try:
        for group in mine:
            _compile_group(group, scenario, nominal)
    finally:
        for group, proc, recv in children:
            try:
                err = recv.recv()
            except EOFError:
                err = "the compiling process ended without an answer"
            proc.join()
            if err is not None:
                errors.append(f"{group}: {err}")
    if errors:
        raise RuntimeError("compiling the kernels failed: " + "; ".join(errors))
    here = compile_seconds() - before
    return {"compile_s": time.perf_counter() - t0 if cold else here, "groups": cold}
