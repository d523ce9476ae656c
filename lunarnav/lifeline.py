"""Worker processes that end with the command that started them, however it ends.

A campaign's or a study's workers come from multiprocessing's fork server, so their parent
is the fork server, not the command; and each worker holds the pipe the fork server waits
on to learn that the command is gone. A command killed outright (``kill -9``, an
out-of-memory killer, a batch scheduler's time limit) therefore left the fork server and
its workers running forever. Two guards end them within a second:

* **Parent-death signal** (Linux, ``prctl(PR_SET_PDEATHSIG)``): the fork server started by
  :func:`start_fork_server` gets SIGKILL when the command dies, each worker when the fork
  server does (:func:`worker_init`).
* **Liveness watch** (every platform): each worker waits on the command's process (a
  pidfd on Linux, else a check every half second) on a thread of its own, between runs and
  during them, and ends itself when the command has ended.

Importing this module in the fork server (it is in the fork server's preload list) arms
the first guard there.
"""

import ctypes
import multiprocessing as mp
import os
import select
import signal
import sys
import threading
import time
from multiprocessing import forkserver

#: Set in the fork server's environment by :func:`start_fork_server`: the command's PID.
COMMAND_ENV = "LUNARNAV_COMMAND_PID"
_PR_SET_PDEATHSIG = 1
#: Seconds between two liveness checks where no pidfd can be waited on.
POLL_S = 0.5


def die_with_parent(sig=signal.SIGKILL):
    """Ask the kernel (Linux) to send ``sig`` to this process when the thread that started
    it ends; returns whether it is armed (False elsewhere)."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(_PR_SET_PDEATHSIG, int(sig), 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def alive(pid):
    """Whether process ``pid`` exists (a zombie counts as ended on Linux)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rpartition(")")[2].split()[0] != "Z"
    except OSError:
        return True


def _watch(pid):
    fd = None
    if hasattr(os, "pidfd_open"):
        try:
            fd = os.pidfd_open(pid)
        except OSError:
            fd = None
    if fd is not None:
        while alive(pid):
            select.select([fd], [], [], POLL_S * 4)  # readable once the process has ended
    else:
        while alive(pid):
            time.sleep(POLL_S)
    os._exit(1)


def watch(pid):
    """End this process (``os._exit(1)``) as soon as process ``pid`` has ended, from a
    daemon thread; returns the thread."""
    thread = threading.Thread(target=_watch, args=(int(pid),), name="lunarnav-lifeline",
                              daemon=True)
    thread.start()
    return thread


def worker_init(command_pid):
    """Initializer of a pool worker: dies with its parent when that is a fork server (a
    worker the command started itself may come from a thread that ends before it) and
    watches the command ``command_pid``; ends at once if the command is already gone."""
    if os.getppid() != command_pid:
        die_with_parent()
    if not alive(command_pid):
        os._exit(1)
    watch(command_pid)


def start_fork_server():
    """Start multiprocessing's fork server now, from this thread, if it is not running.

    From the main thread the fork server is told the command's PID (:data:`COMMAND_ENV`),
    and this module, in its preload list, arms its parent-death signal: the kernel ties
    that signal to the thread that forked it, so only the main thread, which lives as long
    as the command, may start it.
    """

    if threading.current_thread() is not threading.main_thread():
        return
    os.environ[COMMAND_ENV] = str(os.getpid())
    try:
        forkserver.ensure_running()
    finally:
        os.environ.pop(COMMAND_ENV, None)


if os.environ.get(COMMAND_ENV) == str(os.getppid()):  # in the fork server
    die_with_parent()


def pool_context(preload=()):
    """The multiprocessing context of the project's process pools, never ``fork`` (the
    caller may run threads, and a fork copies a lock another thread holds into a child
    that then waits for it forever): ``forkserver`` where the platform has it, its server
    preloading this module and ``preload`` and started now (:func:`start_fork_server`);
    else ``spawn``. Pools pass :func:`worker_init` the command's PID."""

    if "forkserver" not in mp.get_all_start_methods():
        return mp.get_context("spawn")
    ctx = mp.get_context("forkserver")
    ctx.set_forkserver_preload([__name__, *preload])
    start_fork_server()
    return ctx
