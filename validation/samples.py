"""Monte Carlo samples for the comparison, in bounded memory.

The comparison needs, per compared output, the N runs' values at T output times. Held at
once that is N x T x outputs float64 (about 0.4 GB at 1000 full runs, 4 GB at 10,000).
:class:`ArraySamples` wraps arrays already in memory (tests, small campaigns);
:class:`CampaignSamples` reads a campaign's run files once, a group of runs at a time,
and writes each column to a scratch file of its own, laid out block by block of
:func:`block_size` output times (each block N x block, run-major, contiguous; blocks
narrow as N grows, so that one is at most :data:`BLOCK_BYTES`). The comparison
then reads one column's block of output times at a time (:meth:`block`) with a plain
sequential read of that block alone, so its memory is set by one block, whatever N. (A
memory map of a run-major N x T file would not do: reading one block of times touches a
page in every run's row, and the kernel's fault-around then maps nearly the whole column,
0.3 GB per column at 10,000 full runs.)

Both give the same values in the same order, so the comparison's numbers do not depend on
which one it reads (tested).
"""

import os
import shutil
import tempfile
import time

import numpy as np
import pyarrow.parquet as pq

from validation.campaign import result_files

#: output times per block handed to the statistics, at most (N x block float64 per column)
BLOCK = 256
#: bytes of one column's block, at most: blocks narrow as N grows (:func:`block_size`)
BLOCK_BYTES = 4 * 2**20


#: scratch folders of :class:`CampaignSamples`: ``<prefix>XXXX`` in the campaign folder,
#: holding the PID of the process that writes them in :data:`OWNER_FILE`
SCRATCH_PREFIX = ".samples-"
OWNER_FILE = "owner.pid"


def _alive(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:      # another user's live process
        return True
    return True


def remove_stale_scratch(folder):
    """Delete the scratch folders in ``folder`` left by a comparison that was killed:
    its owner process is gone, or it has no owner file and is over a minute old. Those
    of a live comparison are kept. Returns the paths removed."""
    removed = []
    try:
        names = os.listdir(folder)
    except OSError:
        return removed
    for name in names:
        path = os.path.join(folder, name)
        if not name.startswith(SCRATCH_PREFIX) or not os.path.isdir(path):
            continue
        try:
            with open(os.path.join(path, OWNER_FILE)) as fh:
                pid = int(fh.read().strip())
        except (OSError, ValueError):
            pid = None
            try:                     # being created this very moment?
                if time.time() - os.path.getmtime(path) < 60.0:
                    continue
            except OSError:
                continue
        if pid is not None and (pid == os.getpid() or _alive(pid)):
            continue
        shutil.rmtree(path, ignore_errors=True)
        removed.append(path)
    return removed


def block_size(runs):
    """Output times per block for ``runs`` runs: :data:`BLOCK`, or fewer so that one
    column's block (runs x block float64) stays within :data:`BLOCK_BYTES` (at least 8
    times): 256 at 1000 runs, 52 at 10,000. The comparison's memory then does not grow
    with N."""
    return int(max(8, min(BLOCK, BLOCK_BYTES // (8 * max(1, int(runs))))))


class ArraySamples:
    """Samples held in memory: ``columns`` ``{name: (N, T)}`` (one array per column)."""

    def __init__(self, columns):
        if not isinstance(columns, dict) or not columns:
            raise ValueError("samples need a non-empty dict column name -> (N, T) array")
        self._cols = {n: np.asarray(a, dtype=float) for n, a in columns.items()}
        self._names = list(self._cols)
        self.shape = next(iter(self._cols.values())).shape

    @property
    def names(self):
        return list(self._names)

    @property
    def block_size(self):
        """Output times per block the comparison asks for (:func:`block_size`)."""
        return block_size(self.shape[0])

    def __contains__(self, name):
        return name in self._names

    def check(self, name, T):
        """Raise ValueError unless column ``name`` is (N, T) with the first column's N."""
        a = self._cols[name]
        if a.ndim != 2 or a.shape[1] != T:
            raise ValueError(f"mc[{name!r}] must have shape (N, T) with T = {T}, got {a.shape}")
        if a.shape[0] != self.shape[0]:
            raise ValueError(f"mc[{name!r}] has {a.shape[0]} runs, {self.names[0]!r} has "
                             f"{self.shape[0]}")

    def block(self, name, j0, j1):
        """Column ``name`` at output times ``j0:j1``: (N, j1 - j0), C-contiguous."""
        return np.ascontiguousarray(self._cols[name][:, j0:j1])

    def rows(self, name, runs):
        """Column ``name`` of the runs at positions ``runs``: (len(runs), T)."""
        return self._cols[name][np.asarray(runs, dtype=int)]

    def close(self):
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class CampaignSamples(ArraySamples):
    """The successful runs of a campaign on the output times ``times``, column by column
    in scratch files under ``scratch_dir`` (default: a temporary folder inside the
    campaign folder), removed by :meth:`close` (or ``with``). ``columns``: the campaign's
    column names, or ``{name: column}`` to see them under other names.

    Attributes
    ----------
    runs : ndarray of int
        Run indices kept (every output time present), in index order.
    dropped : ndarray of int
        Runs with result files that miss some of ``times`` (left out).
    shape : tuple
        ``(N, T)``.
    """

    #: bytes of run values buffered (all columns) before they are written out block by block
    BUFFER_BYTES = 32 * 2**20

    def __init__(self, mc_dir, columns, times, scratch_dir=None):
        times = np.asarray(times, dtype=float)
        key = np.round(times, 6)
        source = dict(columns) if isinstance(columns, dict) else {c: c for c in columns}
        self._names = list(source)
        paths = result_files(mc_dir)
        self._slots = len(paths)  # rows reserved per block: one per run file
        self._block = block_size(self._slots)
        T = times.size
        n_blocks = -(-T // self._block)
        width = n_blocks * self._block  # the last block padded
        group = max(1, self.BUFFER_BYTES // (8 * width * max(1, len(source))))
        scratch = scratch_dir or mc_dir
        remove_stale_scratch(scratch)
        self._dir = tempfile.mkdtemp(prefix=SCRATCH_PREFIX, dir=scratch)
        with open(os.path.join(self._dir, OWNER_FILE), "w") as fh:
            fh.write(str(os.getpid()))
        files = {n: open(self._path(n), "wb") for n in self._names}
        buf = {n: np.zeros((group, width)) for n in self._names}
        read = sorted(set(source.values()) | {"run", "t"})
        runs, dropped = [], []

        def flush(first, count):
            for n, fh in files.items():
                for b in range(n_blocks):
                    fh.seek(8 * self._block * (b * self._slots + first))
                    fh.write(np.ascontiguousarray(
                        buf[n][:count, b * self._block:(b + 1) * self._block]).tobytes())

        try:
            filled = 0
            for path in paths:  # one run file (about 0.4 MB read) at a time
                table = pq.read_table(path, columns=read)
                keep = np.isin(np.round(table.column("t").to_numpy(), 6), key)
                run = int(table.column("run")[0].as_py())
                if np.count_nonzero(keep) != T:
                    dropped.append(run)
                    continue
                for n, c in source.items():
                    buf[n][filled, :T] = table.column(c).to_numpy()[keep]
                runs.append(run)
                filled += 1
                if filled == group:
                    flush(len(runs) - filled, filled)
                    filled = 0
            if filled:
                flush(len(runs) - filled, filled)
        finally:
            for fh in files.values():
                fh.close()
        self.runs = np.asarray(runs, dtype=int)
        self.dropped = np.asarray(dropped, dtype=int)
        self.shape = (self.runs.size, T)

    def _path(self, name):
        return os.path.join(self._dir, f"{name}.f8")

    @property
    def block_size(self):
        return self._block

    def check(self, name, T):
        if T != self.shape[1]:
            raise ValueError(f"mc[{name!r}] holds {self.shape[1]} output times, not {T}")

    def _stored_block(self, name, b):
        """Stored block ``b`` of column ``name``: (N, BLOCK), read in one sequential read."""
        N, B = self.shape[0], self._block
        out = np.fromfile(self._path(name), dtype=np.float64, count=N * B,
                          offset=8 * B * b * self._slots)
        return out.reshape(N, B)

    def block(self, name, j0, j1):
        B = self._block
        parts = [self._stored_block(name, b)[:, max(j0 - b * B, 0):min(j1 - b * B, B)]
                 for b in range(j0 // B, -(-j1 // B))]
        return np.ascontiguousarray(parts[0] if len(parts) == 1 else np.hstack(parts))

    def rows(self, name, runs):
        runs = np.asarray(runs, dtype=int)
        return np.hstack([self._stored_block(name, b)[runs]
                          for b in range(-(-self.shape[1] // self._block))])[:, :self.shape[1]]

    def close(self):
        shutil.rmtree(self._dir, ignore_errors=True)


def blocks(T, size=None):
    """``(j0, j1)`` blocks of ``size`` (default :data:`BLOCK`) output times covering
    ``0 .. T``."""
    size = int(size or BLOCK)
    return [(j, min(j + size, T)) for j in range(0, T, size)]
