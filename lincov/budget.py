"""The error budget of a LinCov run: one covariance (or sensitivity) per error source.

:func:`source_masks` gives each source of :data:`lunarnav.sources.SOURCES` its initial
covariance blocks, Markov driving noise, white-noise inputs and measurement noises;
:class:`_Budget` carries the sources through the run with the full run's gains (random
constants as sensitivity matrices, the others as covariances on the states they can
reach), so that the contributions sum exactly to the total covariance; :class:`_NoBudget`
is the empty budget the compiled loop takes without one.
"""



import numpy as np

from flight_sw.schedule import SENSORS
from lincov.model import NOISE_INPUTS
from lunarnav.covariance import (density_stack, joseph_stack, propagate_stack, psi_propagate,
                                 psi_update, select_blocks, select_stack)
from lunarnav.sources import SOURCES
from lunarnav.states import TRUTH


def source_masks(model, sources):
    """Per budget source: initial covariance (structured), Markov-noise mask, noise columns,
    sensors whose measurement noise it owns, resets it owns."""
    c0_truth = model.initial_truth_covariance("truth")
    out = {}
    n_aug = model.n_aug
    for name in sources:
        spec = SOURCES[name]
        idx = np.concatenate([TRUTH.index(b) for b in spec.get("init", ())] or [np.zeros(0, int)])
        c0 = np.zeros((n_aug, n_aug))
        if idx.size:
            sidx = model.truth_in_struct[idx]
            c0[np.ix_(sidx, sidx)] = c0_truth[np.ix_(idx, idx)]
        mk = np.zeros(n_aug - model.nd)
        for b in spec.get("markov", ()):
            mk[TRUTH.index(b) - TRUTH["params"].start] = 1.0
        cols = np.concatenate([np.arange(NOISE_INPUTS[n].start, NOISE_INPUTS[n].stop)
                               for n in spec.get("noise", ())] or [np.zeros(0, int)])
        out[name] = dict(c0=c0, markov=mk, cols=cols.astype(int),
                         sensors=tuple(SENSORS.index(s) for s in spec.get("sensors", ())),
                         resets=spec.get("resets", ()))
    return out


def reset_state(c, idx, var):
    """Fresh independent draw of the states ``idx`` (zero cross-covariances)."""
    c[idx, :] = 0.0
    c[:, idx] = 0.0
    if var is not None:
        c[idx, idx] = var


class _Budget:
    """The per-source contributions of an error budget, each in its cheapest exact form.

    A source whose only input is an initial covariance of random constants (no dense
    noise columns, no measurement noise, and Markov states that receive no driving noise)
    is carried as a sensitivity matrix: ``C_s = Psi_s C0_s Psi_s^T`` with ``Psi_s``
    (n_aug, k_s) propagated like a state (``Phi Psi``, ``(I - K H) Psi``). An owned reset
    appends fresh columns; the first nonzero Markov driving noise turns it into a covariance.
    Every other source is a covariance restricted to its active set
    (:func:`lunarnav.covariance.propagate_stack`), all of them in one kernel call; a
    source that never receives anything (a sensor that is never used) costs nothing.
    """

    def __init__(self, model, masks, c_src):
        self.names = list(masks)
        self.masks = masks
        n, nd = model.n_aug, model.nd
        self.n, self.nd = n, nd
        npar = n - nd
        psi_names = [b for b in self.names if not masks[b]["cols"].size and not masks[b]["sensors"]]
        # ---- sensitivities
        self.psi_names = []
        self._psi_blocks = {}
        self._pack()
        for b in psi_names:
            self._add_psi(b, c_src[b])
        # ---- covariances on active sets (one slot per source that may need one)
        n_src = len(self.names)
        self.cs = np.zeros((n_src, n, n))
        self.idx = np.zeros((n_src, n), dtype=np.int64)
        self.na = np.zeros(n_src, dtype=np.int64)
        self.pos = -np.ones((n_src, n), dtype=np.int64)
        self.pmask = np.zeros((n_src, npar))
        self.qsel = -np.ones(n_src, dtype=np.int64)
        self.sensors = np.zeros((n_src, max(8, len(SENSORS))), dtype=np.bool_)
        self.slot = {}
        self.full_order = np.zeros(0, dtype=np.int64)
        self.noise_cols = []
        for b in self.names:
            if b not in self._psi_blocks:
                self._add_full(b, c_src[b])
        self.flags = np.zeros(n_src, dtype=np.int8)
        self.noise_group = None

    # ------------------------------------------------------------ representation
    def _add_psi(self, name, cov):
        a = np.flatnonzero(np.any(cov != 0.0, axis=1))
        blk = np.zeros((self.n, a.size))
        blk[a, np.arange(a.size)] = 1.0
        self._psi_blocks[name] = (blk, cov[np.ix_(a, a)].copy())
        self.psi_names.append(name)
        self._pack()

    def _pack(self):
        """Rebuild ``psi`` from the per-source blocks (contiguous columns per source)."""
        blocks = [self._psi_blocks[b][0] for b in self.psi_names]
        self.psi = np.ascontiguousarray(np.hstack(blocks)) if blocks else np.zeros((self.n, 0))
        k = [blk.shape[1] for blk in blocks]
        stops = np.cumsum(k).astype(np.int64)
        self.psi_ranges = np.stack([stops - k, stops], axis=1).reshape(-1, 2).astype(np.int64)
        kt = int(stops[-1]) if len(k) else 0
        self.psi_c0 = np.zeros((kt, kt))
        for (a0, a1), b in zip(self.psi_ranges, self.psi_names):
            self.psi_c0[a0:a1, a0:a1] = self._psi_blocks[b][1]
        self.pmask_psi = np.array([self.masks[b]["markov"] for b in self.psi_names]).reshape(
            len(self.psi_names), self.n - self.nd)
        self.psi_order = np.array([self.names.index(b) for b in self.psi_names], dtype=np.int64)

    def _unpack(self):
        """Store the current ``psi`` columns back into the per-source blocks."""
        for (a0, a1), b in zip(self.psi_ranges, self.psi_names):
            self._psi_blocks[b] = (self.psi[:, a0:a1].copy(), self._psi_blocks[b][1])

    def _psi_cov(self, name):
        k = self.psi_names.index(name)
        a0, a1 = self.psi_ranges[k]
        p = self.psi[:, a0:a1]
        c = p @ self.psi_c0[a0:a1, a0:a1] @ p.T
        return 0.5 * (c + c.T)

    def _add_full(self, name, cov):
        s = len(self.slot)
        self.slot[name] = s
        self.full_order = np.append(self.full_order, self.names.index(name))
        mk = self.masks[name]
        self.pmask[s] = mk["markov"]
        for sensor in mk["sensors"]:
            self.sensors[s, sensor] = True
        if mk["cols"].size:
            self.qsel[s] = len(self.noise_cols)
            self.noise_cols.append(mk["cols"])
        a = np.flatnonzero(np.any(cov != 0.0, axis=1))
        self._grow(s, a)
        m = self.na[s]
        self.cs[s, :m, :m] = cov[np.ix_(self.idx[s, :m], self.idx[s, :m])]

    def _to_full(self, name):
        cov = self._psi_cov(name)
        self._unpack()
        self.psi_names.remove(name)
        del self._psi_blocks[name]
        self._pack()
        self._add_full(name, cov)

    def _grow(self, s, add):
        """Widen the active set of slot ``s`` by the states ``add`` (all dynamic ones or none)."""
        old = self.idx[s, :self.na[s]].copy()
        new = np.union1d(old, np.asarray(add, dtype=np.int64))
        if new.size and new[0] < self.nd:
            new = np.union1d(new, np.arange(self.nd))
        if new.size == old.size:
            return
        m = new.size
        block = np.zeros((m, m))
        p_old = np.searchsorted(new, old)
        block[np.ix_(p_old, p_old)] = self.cs[s, :old.size, :old.size]
        self.cs[s, :m, :m] = block
        self.idx[s, :m] = new
        self.na[s] = m
        self.pos[s] = -1
        self.pos[s, new] = np.arange(m)

    @property
    def n_full(self):
        return len(self.slot)

    # ------------------------------------------------------------ operations
    def noise_groups(self, n_inputs):
        """``(group (n_inputs,), n_groups)``: the noise group of each input column, the
        sources with noise inputs in slot order, then the inputs no source owns (if any)."""
        if self.noise_group is None or self.noise_group.size != n_inputs:
            self.noise_group = -np.ones(n_inputs, dtype=np.int64)
            for g, cols in enumerate(self.noise_cols):
                self.noise_group[cols] = g
            self.n_groups = len(self.noise_cols)
            if np.any(self.noise_group < 0) or not self.n_groups:
                self.noise_group[self.noise_group < 0] = self.n_groups   # inputs no source owns
                self.n_groups += 1
        return self.noise_group, self.n_groups

    def noise_densities(self, b_w, s_w):
        """Dense-block noise densities (n_groups, nd, nd) of the groups of
        :meth:`noise_groups`."""
        group, n_groups = self.noise_groups(b_w.shape[1])
        return density_stack(b_w, s_w, group, n_groups)

    def propagate(self, phi_dd, phi_dp, phi_p, q_src, q_p):
        self.to_full_where_driven(q_p)
        if self.psi.shape[1]:
            psi_propagate(self.psi, self.nd, phi_dd, phi_dp, phi_p)
        self.propagate_full(np.ones(self.n_full, dtype=np.bool_), phi_dd, phi_dp, phi_p, q_src,
                            q_p)

    def to_full_where_driven(self, q_p):
        """Sensitivity sources whose Markov states receive driving noise ``q_p`` become
        covariances."""
        if self.psi_names:
            hit = np.any(self.pmask_psi * q_p != 0.0, axis=1)
            for b in [b for b, h in zip(self.psi_names, hit) if h]:
                self._to_full(b)

    def propagate_full(self, todo, phi_dd, phi_dp, phi_p, q_src, q_p):
        """:func:`lunarnav.covariance.propagate_stack` of the covariance sources ``todo``,
        widening the active sets that it flags."""
        nf = self.n_full
        if not nf:
            return
        q_stack = np.ascontiguousarray(q_src) if len(q_src) else np.zeros((1, self.nd, self.nd))
        args = (phi_dd, phi_dp, phi_p, q_stack, self.qsel[:nf], q_p, self.pmask[:nf])
        flags = self.flags[:nf]
        for _ in range(3):
            propagate_stack(self.cs[:nf], self.idx[:nf], self.na[:nf], self.pos[:nf], todo,
                            self.nd, *args, flags)
            if not flags.any():
                return
            todo = flags.astype(np.bool_)
            for s in np.flatnonzero(todo):
                add = list(self.nd + np.flatnonzero(q_p * self.pmask[s] != 0.0))
                qs = self.qsel[s]
                act_p = self.idx[s, :self.na[s]] - self.nd
                if ((qs >= 0 and np.any(q_stack[qs] != 0.0))
                        or np.any(phi_dp[:, act_p[act_p >= 0]] != 0.0)):
                    add.extend(range(self.nd))
                self._grow(s, add)
        raise RuntimeError("budget: active sets did not converge")  # pragma: no cover

    def update(self, k, h, r, sensor):
        if self.psi.shape[1]:
            psi_update(self.psi, k, h)
        self.update_full(np.ones(self.n_full, dtype=np.bool_), k, h, r, sensor)

    def update_full(self, todo, k, h, r, sensor):
        """:func:`lunarnav.covariance.joseph_stack` of the covariance sources ``todo``,
        widening the active sets that it flags."""
        nf = self.n_full
        if not nf:
            return
        r_on = np.ascontiguousarray(self.sensors[:nf, sensor])
        flags = self.flags[:nf]
        for _ in range(2):
            joseph_stack(self.cs[:nf], self.idx[:nf], self.na[:nf], self.pos[:nf], todo, k, h, r,
                         r_on, flags)
            if not flags.any():
                return
            todo = flags.astype(np.bool_)
            rows = np.flatnonzero(np.any(k != 0.0, axis=1))
            for s in np.flatnonzero(todo):
                self._grow(s, rows)
        raise RuntimeError("budget: active sets did not converge")  # pragma: no cover

    def reset(self, rs):
        if self.psi.shape[1]:
            self.psi[rs.truth_struct, :] = 0.0
            self.psi[rs.nav_struct, :] = 0.0
        owners = [b for b in self.psi_names if rs.owner in self.masks[b]["resets"]]
        if owners:
            self._unpack()
            k = rs.truth_struct.size
            for b in owners:
                blk, c0 = self._psi_blocks[b]
                new = np.zeros((self.n, k))
                new[rs.truth_struct, np.arange(k)] = 1.0
                c1 = np.zeros((c0.shape[0] + k,) * 2)
                c1[:c0.shape[0], :c0.shape[0]] = c0
                c1[c0.shape[0]:, c0.shape[0]:] = np.eye(k) * rs.var_truth
                self._psi_blocks[b] = (np.hstack([blk, new]), c1)
            self._pack()
        for b, s in self.slot.items():
            own = rs.owner in self.masks[b]["resets"]
            if own:
                self._grow(s, rs.truth_struct)
            m = self.na[s]
            view = self.cs[s, :m, :m]
            for idx, var in ((rs.truth_struct, rs.var_truth if own else None),
                             (rs.nav_struct, None)):
                p = self.pos[s, idx]
                reset_state(view, p[p >= 0], var)

    def select_into(self, cols, sel, out, i):
        """``out[k, i] = S C_k S^T`` for every source ``k`` (in :attr:`names` order)."""
        nf = self.n_full
        if nf:
            out[self.full_order, i] = select_stack(self.cs[:nf], self.pos[:nf], cols, sel)
        if self.psi_names and self.psi.shape[1]:
            out[self.psi_order, i] = select_blocks(self.psi, cols, sel, self.psi_c0,
                                                   self.psi_ranges)

    def covariances(self):
        """{source: full (n_aug, n_aug) contribution} (structured order)."""
        out = {}
        for b in self.names:
            if b in self._psi_blocks:
                out[b] = self._psi_cov(b)
            else:
                s = self.slot[b]
                m = self.na[s]
                c = np.zeros((self.n, self.n))
                a = self.idx[s, :m]
                c[np.ix_(a, a)] = self.cs[s, :m, :m]
                out[b] = c
        return out


def _support(sel):
    """(nonzero columns, their block) of a selector matrix."""
    cols = np.flatnonzero(np.any(sel != 0.0, axis=0)).astype(np.int64)
    return cols, np.ascontiguousarray(sel[:, cols])


class _NoBudget:
    """The arrays of an empty :class:`_Budget` (no source), for :func:`_run_intervals`."""

    def __init__(self, model):
        n, npar = model.n_aug, model.n_aug - model.nd
        self.n_full = 0
        self.psi = np.zeros((n, 0))
        self.pmask_psi = np.zeros((0, npar))
        self.cs = np.zeros((0, n, n))
        self.idx = np.zeros((0, n), dtype=np.int64)
        self.na = np.zeros(0, dtype=np.int64)
        self.pos = np.zeros((0, n), dtype=np.int64)
        self.qsel = np.zeros(0, dtype=np.int64)
        self.pmask = np.zeros((0, npar))
        self.sensors = np.zeros((0, max(8, len(SENSORS))), dtype=np.bool_)
        self.flags = np.zeros(0, dtype=np.int8)
        self.full_order = np.zeros(0, dtype=np.int64)
        self.psi_order = np.zeros(0, dtype=np.int64)
        self.psi_c0 = np.zeros((0, 0))
        self.psi_ranges = np.zeros((0, 2), dtype=np.int64)
