"""Monte Carlo versus LinCov comparison on plain arrays.

:func:`build_comparison` takes Monte Carlo samples and LinCov sigmas of named scalar
outputs at common output times and returns a :class:`Comparison`: the per-(output, time)
sigma-ratio table, the NEES series, checkpoint summaries, the failing items with their
evidence, and a verdict. It knows nothing of the engines that produced the arrays.

Headline versus informative outputs
-----------------------------------
The **headline** outputs decide the verdict: the navigation error (estimate minus truth)
in position and velocity along each LVLH axis (downrange, cross-track, altitude), named
as in :data:`HEADLINE`. Every other output handed in is **informative**: it appears in the
table, the CSV and the plots, but does not enter the verdict.

Verdict
-------
* ``disagree`` -- some headline item at a checkpoint is demonstrably outside +-tol (the
  one-sided ``1 - alpha`` bound on its true sigma ratio lies beyond ``1 +- tol``), or the
  headline equality tests over all output times fail more often than the multiple-
  comparison allowance at times where agreement within +-tol is not shown.
* ``agree`` -- every headline item at every checkpoint passes the equivalence test
  (within +-tol shown) and the failures stay within the allowance.

An equality failure at a time where the equivalence test passes is a difference the
campaign is large enough to detect yet demonstrably smaller than +-tol (at 10,000 runs
the equality test sees a 3 % difference): it is reported in the notes, with the worst
ratio and its interval, and does not count against the verdict, whose question is
agreement within +-tol. Below a few thousand runs the Bonferroni equality band is wider
than the equivalence band, so no such failure can occur there.
* ``inconclusive`` -- otherwise: either the run count is below the minimum at which
  agreement within +-tol can be shown at all, or some checkpoint items are neither shown
  within nor shown outside +-tol (more runs would decide; the failing items say how many).
"""

from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from validation import statistics as st
from validation.samples import ArraySamples, blocks

__all__ = ["HEADLINE", "CHECKPOINTS", "PHASES", "CheckpointSummary", "Comparison",
           "build_comparison", "per_run_nees", "worst_runs"]

#: headline groups -> output names (navigation error, LVLH axes; m and m/s)
HEADLINE = {
    "nav_position": ("nav_pos_downrange", "nav_pos_crosstrack", "nav_pos_altitude"),
    "nav_velocity": ("nav_vel_downrange", "nav_vel_crosstrack", "nav_vel_altitude"),
}

#: checkpoint names, in flight order
CHECKPOINTS = ("pdi", "braking_end", "landing")

#: phase labels: before PDI, PDI to the end of braking, end of braking to landing
PHASES = ("before_pdi", "braking", "final_descent")

_MULTIPLICITY = ("binomial", "bonferroni")


@dataclass(frozen=True)
class CheckpointSummary:
    """Headline comparison at one checkpoint.

    Attributes
    ----------
    name : str
        Checkpoint name (``pdi``, ``braking_end``, ``landing``).
    time_requested, time : float
        Checkpoint time asked for and the nearest output time used, s.
    index : int
        Index of ``time`` in the output times.
    group_ratios : dict
        ``"<group>_ratio"`` -> RSS sigma ratio of the group, ``sqrt(sum s^2) /
        sqrt(sum sigma_l^2)`` over its LVLH axes (e.g. ``nav_position_ratio``).
    ratios, intervals, status : dict
        Per headline output: sigma ratio, its ``1 - alpha`` interval, and
        ``"equivalent"``, ``"outside"`` or ``"undetermined"``.
    passed : bool
        Every headline output equivalent at this checkpoint.
    """

    name: str
    time_requested: float
    time: float
    index: int
    group_ratios: dict
    ratios: dict
    intervals: dict
    status: dict
    passed: bool


@dataclass(frozen=True)
class Comparison:
    """Monte Carlo versus LinCov comparison (see the module docstring for the verdict).

    Attributes
    ----------
    table : pandas.DataFrame
        One row per (output, time): the columns of
        :data:`validation.statistics.TABLE_COLUMNS` plus ``group`` (headline group or
        ``"informative"``), ``headline``, ``phase``, ``checkpoint`` (name or ``""``) and
        ``failed`` (counted as a failure under the multiplicity rule: a headline equality
        failure where agreement within +-tol is not shown) and ``unequal_within_tol`` (a
        headline equality failure where it is shown; not counted).
    nees : pandas.DataFrame or None
        ``time, nees, lo, hi, inside`` when position-velocity errors were given.
    checkpoints : dict
        Checkpoint name -> :class:`CheckpointSummary`.
    failing : pandas.DataFrame
        Failing headline items with their evidence (one row per checkpoint item not shown
        equivalent, and one per (output, phase) with equality failures).
    verdict : str
        ``"agree"``, ``"disagree"`` or ``"inconclusive"``.
    reasons : tuple of str
        Why the verdict is what it is.
    notes : tuple of str
        Informative findings that do not enter the verdict (mean bias, NEES, kurtosis).
    runs, comparisons, failures, allowed_failures, min_runs : int
        Monte Carlo runs N, headline comparisons M (outputs x times), failed headline
        comparisons (counted), the allowance, and the run count needed to show agreement
        at all.
    failures_within_tol : int
        Headline equality failures at times where agreement within +-tol is shown (not
        counted in ``failures``).
    nees_outside, nees_allowed : int
        Times with the NEES outside its band and the binomial allowance (-1 without NEES).
    times : ndarray, shape (T,)
        Output times, s.
    headline : dict
        Headline groups -> output names used.
    settings : dict
        alpha, tol, about_zero, multiplicity, failure_quantile, kurtosis_threshold,
        bootstrap.
    """

    table: pd.DataFrame
    nees: object
    checkpoints: dict
    failing: pd.DataFrame
    verdict: str
    reasons: tuple
    notes: tuple
    runs: int
    comparisons: int
    failures: int
    allowed_failures: int
    min_runs: int
    nees_outside: int
    nees_allowed: int
    times: np.ndarray = field(repr=False)
    headline: dict = field(repr=False)
    settings: dict = field(repr=False)
    run_nees: object = field(default=None, repr=False)
    failures_within_tol: int = 0

    @property
    def headline_outputs(self):
        """Headline output names, group by group."""
        return tuple(n for names in self.headline.values() for n in names)

    @property
    def outputs(self):
        """All compared output names, in table order."""
        return tuple(pd.unique(self.table["output"]))

    def series(self, output):
        """Rows of ``table`` for one output, in time order."""
        rows = self.table[self.table["output"] == output]
        if rows.empty:
            raise KeyError(f"no output named {output!r}; outputs are {self.outputs}")
        return rows

    def failing_groups(self):
        """Failing headline items as ``(title, [evidence, ...])``, checkpoint items first."""
        out = []
        cp = self.failing[self.failing["kind"] == "checkpoint"]
        if len(cp):
            out.append((f"headline checkpoint items not shown within "
                        f"+-{100 * self.settings['tol']:.0f} %", list(cp["evidence"])))
        eq = self.failing[self.failing["kind"] == "equality"]
        if len(eq):
            verdict = ("more than" if self.failures > self.allowed_failures else "within")
            out.append((f"headline equality failures over time ({self.failures} of "
                        f"{self.comparisons}, {verdict} the allowance of "
                        f"{self.allowed_failures})", list(eq["evidence"])))
        return out

    def summary_lines(self):
        """Plain-text summary: verdict, reasons, failing items, notes."""
        lines = [f"verdict: {self.verdict.upper()} (N = {self.runs} runs, "
                 f"tolerance +-{100 * self.settings['tol']:.0f} %)"]
        lines += [f"- {r}" for r in self.reasons]
        for title, items in self.failing_groups():
            lines.append(title + ":")
            lines += [f"- {e}" for e in items]
        if self.notes:
            lines.append("notes:")
            lines += [f"- {n}" for n in self.notes]
        return lines


# --------------------------------------------------------------------------- helpers
def _check_times(times):
    times = np.asarray(times, dtype=float)
    if times.ndim != 1 or times.size < 1:
        raise ValueError(f"times must be a non-empty 1-D array of output times, got shape {times.shape}")
    if not np.all(np.isfinite(times)):
        raise ValueError("times must be finite")
    if times.size > 1 and not np.all(np.diff(times) > 0):
        raise ValueError("times must be strictly increasing")
    return times


def _checkpoint_indices(checkpoints, times):
    """Checkpoint name -> (requested time, index of the nearest output time)."""
    if not isinstance(checkpoints, dict):
        raise ValueError("checkpoints must be a dict name -> time in s")
    missing = [c for c in CHECKPOINTS if c not in checkpoints]
    extra = [c for c in checkpoints if c not in CHECKPOINTS]
    if missing or extra:
        raise ValueError(f"checkpoints must name exactly {CHECKPOINTS}; "
                         f"missing {missing}, unknown {extra}")
    half_step = 0.5 * float(np.median(np.diff(times))) if times.size > 1 else 0.0
    out = {}
    for name in CHECKPOINTS:
        t = float(checkpoints[name])
        if not np.isfinite(t):
            raise ValueError(f"checkpoint {name!r} time must be finite, got {t}")
        if t < times[0] - half_step or t > times[-1] + half_step:
            raise ValueError(f"checkpoint {name!r} at {t} s lies outside the output times "
                             f"[{times[0]}, {times[-1]}] s")
        out[name] = (t, int(np.argmin(np.abs(times - t))))
    order = [out[c][0] for c in CHECKPOINTS]
    if not all(a < b for a, b in zip(order, order[1:])):
        raise ValueError(f"checkpoints must be in flight order {CHECKPOINTS}: got {order} s")
    return out


def _phase(times, cp):
    t_pdi, t_be = cp["pdi"][0], cp["braking_end"][0]
    return np.where(times < t_pdi, PHASES[0], np.where(times < t_be, PHASES[1], PHASES[2]))


def _fmt_interval(lo, hi):
    return f"[{lo:.3f}, {hi:.3f}]"


def _evidence(row, where, tol):
    """One-line evidence for a failing headline row."""
    bias = (f"MC mean {row.mean_over_sigma:+.3f} sigma_l "
            f"({'within' if row.mean_ok else 'beyond'} +-{row.mean_limit:.3f})")
    g2 = "n/a" if not np.isfinite(row.gamma2) else f"{row.gamma2:.2f}"
    return (f"{row.output} at {where} (t = {row.time:g} s): ratio {row.ratio:.3f} "
            f"{_fmt_interval(row.ratio_lo, row.ratio_hi)}, equivalence band "
            f"{_fmt_interval(row.equiv_lo, row.equiv_hi)} for +-{100 * tol:.0f} %; {bias}; "
            f"excess kurtosis {g2} ({row.method})")


# ---------------------------------------------------------------------------- builder
def build_comparison(mc, lc, times, checkpoints, *, pv_errors=None, pv_cov=None,
                     headline=None, alpha=0.05, tol=0.10, about_zero=False,
                     multiplicity="binomial", failure_quantile=0.99,
                     kurtosis_threshold=1.0, bootstrap=0, rng=None):
    """Compare Monte Carlo samples with LinCov sigmas and reach a verdict.

    Parameters
    ----------
    mc : dict of str -> array_like, shape (N, T), or samples
        Monte Carlo samples of each output over N runs at T output times (SI); or a
        samples object of :mod:`validation.samples` holding at least the outputs of
        ``lc`` (a campaign read column by column: the comparison then holds one block of
        output times of one output at a time, whatever N).
    lc : dict of str -> array_like, shape (T,)
        LinCov standard deviations of the same outputs (same names, same units).
    times : array_like, shape (T,)
        Output times, s, strictly increasing.
    checkpoints : dict
        ``{"pdi": t, "braking_end": t, "landing": t}`` in s; the nearest output time is used.
    pv_errors : array_like, shape (N, T, n), or sequence of n column names, optional
        Position-velocity navigation errors for the NEES (e.g. n = 6, m and m/s); names
        when ``mc`` is a samples object holding them.
    pv_cov : array_like, shape (T, n, n), optional
        LinCov covariances of the same errors.
    headline : dict, optional
        Headline groups -> output names; default :data:`HEADLINE`.
    alpha, tol, about_zero, kurtosis_threshold, bootstrap, rng
        See :func:`validation.statistics.sigma_ratio_test`.
    multiplicity : {"binomial", "bonferroni"}
        ``binomial``: headline equality failures at level alpha must not exceed the
        binomial ``failure_quantile`` of Binomial(M, alpha) (assumes independent tests).
        ``bonferroni``: none may fail at level alpha / M (valid under any correlation
        between times, more conservative).
    failure_quantile : float
        Quantile for the binomial allowance (0.99).

    Returns
    -------
    Comparison
        ``run_nees``: each run's NEES averaged over the output times (with ``pv_errors``).
    """
    headline = dict(HEADLINE if headline is None else headline)
    if multiplicity not in _MULTIPLICITY:
        raise ValueError(f"multiplicity must be one of {_MULTIPLICITY}, got {multiplicity!r}")
    times = _check_times(times)
    T = times.size
    samples = mc if hasattr(mc, "block") else _as_samples(mc, lc)
    head_names, names, sigmas = _check_outputs(samples, lc, headline, T,
                                               list(mc) if isinstance(mc, dict) else list(lc))
    N = samples.shape[0]
    if (pv_errors is None) != (pv_cov is None):
        raise ValueError("pv_errors and pv_cov go together: give both or neither")
    pv_names = None
    if pv_errors is not None:
        samples, pv_names = _pv_samples(samples, pv_errors, N, T)
    cp = _checkpoint_indices(checkpoints, times)

    table = _sigma_table(samples, names, sigmas, times, dict(
        about_zero=about_zero, alpha=alpha, tol=tol, kurtosis_threshold=kurtosis_threshold,
        bootstrap=bootstrap, rng=rng))
    _label_rows(table, headline, names, times, cp)
    head = table["headline"].to_numpy()
    M = int(np.count_nonzero(head))
    if multiplicity == "binomial":
        unequal = head & ~table["equal"].to_numpy()
        allowance = st.allowed_failures(M, alpha, failure_quantile)
    else:
        unequal = head & (table["p_equal"].to_numpy() < st.bonferroni_alpha(alpha, M))
        allowance = 0
    shown_within = table["equivalent"].to_numpy()
    failed = unequal & ~shown_within
    within = unequal & shown_within
    table["failed"] = failed
    table["unequal_within_tol"] = within
    n_failed = int(np.count_nonzero(failed))
    n_within = int(np.count_nonzero(within))
    min_runs = st.min_runs_for_equivalence(alpha, tol, about_zero)

    summaries, fail_rows = _checkpoint_summaries(table, head_names, headline, times, cp,
                                                 alpha, tol, about_zero)
    fail_rows += _equality_failures(table[failed], tol)
    failing = pd.DataFrame(fail_rows, columns=_FAILING_COLUMNS)

    nees_df, nees_out, nees_allow, run_nees = None, -1, -1, None
    if pv_names is not None:
        nees_df, run_nees = _nees(samples, pv_names, pv_cov, times, alpha)
        nees_out = int(np.count_nonzero(~nees_df["inside"].to_numpy()))
        nees_allow = st.allowed_failures(T, alpha, failure_quantile)

    rule = (f"binomial {100 * failure_quantile:g} % allowance" if multiplicity == "binomial"
            else f"Bonferroni, level {alpha:g}/{M}")
    count_text = (f"{n_failed} of {M} headline equality tests failed where agreement within "
                  f"+-{100 * tol:.0f} % is not shown (allowed {allowance}, {rule})")
    verdict, reasons = _verdict(summaries, n_failed > allowance, count_text, N, min_runs, alpha,
                                tol)
    notes = _notes(table, head, M, alpha, kurtosis_threshold, nees_df, nees_out, nees_allow, T)
    if n_within:
        notes = [_within_tol_note(table[within], N, tol)] + notes

    return Comparison(
        table=table, nees=nees_df, checkpoints=summaries, failing=failing, verdict=verdict,
        reasons=tuple(reasons), notes=tuple(notes), runs=int(N), comparisons=M,
        failures=n_failed, allowed_failures=int(allowance), min_runs=int(min_runs),
        nees_outside=nees_out, nees_allowed=nees_allow, times=times, headline=headline,
        settings=dict(alpha=float(alpha), tol=float(tol), about_zero=bool(about_zero),
                      multiplicity=multiplicity, failure_quantile=float(failure_quantile),
                      kurtosis_threshold=float(kurtosis_threshold), bootstrap=int(bootstrap)),
        run_nees=run_nees, failures_within_tol=n_within)


# The phases of build_comparison, in order: check the inputs, label the table rows, summarize
# the checkpoints, group the equality failures, reach the verdict, write the notes.
_FAILING_COLUMNS = ["kind", "output", "group", "where", "time", "status", "count", "ratio",
                    "ratio_lo", "ratio_hi", "mean_over_sigma", "mean_ok", "gamma2",
                    "runs_needed", "evidence"]


def _as_samples(mc, lc):
    if not isinstance(mc, dict) or not isinstance(lc, dict) or not mc:
        raise ValueError("mc and lc must be non-empty dicts output name -> array")
    if set(mc) != set(lc):
        raise ValueError(f"mc and lc must name the same outputs; only in mc: "
                         f"{sorted(set(mc) - set(lc))}, only in lc: {sorted(set(lc) - set(mc))}")
    return ArraySamples(mc)


def _check_outputs(samples, lc, headline, T, order):
    """Headline names, all names (headline first, then in ``order``) and the LinCov
    sigmas (T, K); every output's samples checked against (N, T)."""
    if not isinstance(lc, dict) or not lc:
        raise ValueError("lc must be a non-empty dict output name -> array")
    head_names = [n for names in headline.values() for n in names]
    if not head_names or len(set(head_names)) != len(head_names):
        raise ValueError("headline must name at least one output, each once")
    missing = [n for n in head_names if n not in samples]
    if missing:
        raise ValueError(f"headline outputs missing from the Monte Carlo data: {missing}")
    absent = [n for n in lc if n not in samples]
    if absent:
        raise ValueError(f"outputs of lc missing from the Monte Carlo data: {absent}")
    names = head_names + [n for n in order if n not in head_names]
    for n in names:
        samples.check(n, T)
    sig = []
    for n in names:
        s = np.asarray(lc[n], dtype=float)
        if s.shape != (T,):
            raise ValueError(f"lc[{n!r}] must have shape (T,) = {(T,)}, got {s.shape}")
        sig.append(s)
    return head_names, names, np.stack(sig, axis=1)


def _pv_samples(samples, pv_errors, N, T):
    """``(samples, names)`` of the NEES error components: the named columns of
    ``samples``, or an (N, T, n) array added as columns of a copy of in-memory samples."""
    if isinstance(pv_errors, (list, tuple)) and all(isinstance(c, str) for c in pv_errors):
        missing = [c for c in pv_errors if c not in samples]
        if missing:
            raise ValueError(f"pv_errors names columns missing from the samples: {missing}")
        return samples, list(pv_errors)
    pv = np.asarray(pv_errors, dtype=float)
    if pv.ndim != 3 or pv.shape[:2] != (N, T):
        raise ValueError(f"pv_errors must have shape (N, T, n) = ({N}, {T}, n), got {pv.shape}")
    if type(samples) is not ArraySamples:
        raise ValueError("pv_errors as an array goes with mc as arrays; with a samples "
                         "object give the names of its error columns")
    names = [f"_pv_{i}" for i in range(pv.shape[2])]
    cols = {n: samples.block(n, 0, T) for n in samples.names}
    cols.update({n: pv[:, :, i] for i, n in enumerate(names)})
    return ArraySamples(cols), names


def _sigma_table(samples, names, sigmas, times, opts):
    """The sigma-ratio table, output-major, computed one block of output times of one
    output at a time (the bootstrap draws in the same order as over all at once)."""
    parts = []
    for k, n in enumerate(names):
        for j0, j1 in blocks(times.size, samples.block_size):
            parts.append(st.sigma_ratio_table(samples.block(n, j0, j1)[:, :, None],
                                              sigmas[j0:j1, k:k + 1], [n], times[j0:j1],
                                              **opts))
    return pd.concat(parts, ignore_index=True)


def _nees(samples, pv_names, pv_cov, times, alpha):
    """The NEES series (one row per output time) and each run's NEES averaged over the
    times, one block of output times at a time."""
    T = times.size
    P = np.asarray(pv_cov, dtype=float)
    n = len(pv_names)
    if P.shape != (T, n, n):
        raise ValueError(f"pv_cov must have shape (T, n, n) = {(T, n, n)}, got {P.shape}")
    rows, total = [], None
    for j0, j1 in blocks(T, samples.block_size):
        E = np.stack([samples.block(c, j0, j1) for c in pv_names], axis=2)
        for j in range(j0, j1):
            try:
                r = st.nees(E[:, j - j0, :], P[j], alpha)
            except ValueError as exc:
                raise ValueError(f"at time {times[j]} s (index {j}): {exc}") from None
            rows.append((times[j], r.mean, r.lo, r.hi, r.inside))
            total = r.values.copy() if total is None else total + r.values
    frame = pd.DataFrame(rows, columns=["time", "nees", "lo", "hi", "inside"])
    return frame, total / T


def _label_rows(table, headline, names, times, cp):
    """Insert the group, headline, phase and checkpoint columns (in place)."""
    T = times.size
    group_of = {n: g for g, ns in headline.items() for n in ns}
    table.insert(1, "group", [group_of.get(n, "informative") for n in table["output"]])
    table.insert(2, "headline", table["group"] != "informative")
    cp_label = np.full(T, "", dtype=object)
    for name in CHECKPOINTS:
        j = cp[name][1]
        cp_label[j] = name if not cp_label[j] else cp_label[j] + "+" + name
    table.insert(4, "phase", np.tile(_phase(times, cp), len(names)))
    table.insert(5, "checkpoint", np.tile(cp_label, len(names)))


def _failing_row(kind, r, where, status, count, runs_needed, evidence):
    return dict(kind=kind, output=r.output, group=r.group, where=where, time=float(r.time),
                status=status, count=count, ratio=float(r.ratio), ratio_lo=float(r.ratio_lo),
                ratio_hi=float(r.ratio_hi), mean_over_sigma=float(r.mean_over_sigma),
                mean_ok=bool(r.mean_ok), gamma2=float(r.gamma2), runs_needed=runs_needed,
                evidence=evidence)


def _checkpoint_summaries(table, head_names, headline, times, cp, alpha, tol, about_zero):
    """``{checkpoint: CheckpointSummary}`` and a failing row per headline item not shown
    equivalent there."""
    head = table["headline"].to_numpy()
    summaries, fail_rows = {}, []
    for name in CHECKPOINTS:
        t_req, j = cp[name]
        rows = table[head & (table["time"] == times[j])]
        rows = rows.set_index("output", drop=False).loc[head_names]
        status = {out: ("equivalent" if r.equivalent else "outside" if r.outside
                        else "undetermined") for out, r in rows.iterrows()}
        group_ratios = {}
        for g, ns in headline.items():
            rr = rows.loc[list(ns)]
            group_ratios[f"{g}_ratio"] = float(np.sqrt(np.sum(rr.sigma_mc**2)
                                                       / np.sum(rr.sigma_lc**2)))
        summaries[name] = CheckpointSummary(
            name=name, time_requested=t_req, time=float(times[j]), index=j,
            group_ratios=group_ratios,
            ratios={o: float(r.ratio) for o, r in rows.iterrows()},
            intervals={o: (float(r.ratio_lo), float(r.ratio_hi)) for o, r in rows.iterrows()},
            status=status, passed=all(v == "equivalent" for v in status.values()))
        for out, r in rows.iterrows():
            if status[out] == "equivalent":
                continue
            need = None
            ev = _evidence(r, f"checkpoint {name}", tol)
            if status[out] == "outside":
                ev += f"; outside +-{100 * tol:.0f} %"
            else:
                need = st.runs_to_resolve(r.ratio, alpha, tol, about_zero)
                ev += "; neither within nor outside +-{:.0f} %{}".format(
                    100 * tol, "" if need is None else f" (about {need} runs would decide)")
            fail_rows.append(_failing_row("checkpoint", r, name, status[out], 1, need, ev))
    return summaries, fail_rows


def _equality_failures(failed_rows, tol):
    """One failing row per (output, phase) with equality failures, at its worst time."""
    rows = []
    for (out, ph), grp in failed_rows.groupby(["output", "phase"], sort=False):
        worst = grp.iloc[int(np.argmax(np.abs(np.log(grp["ratio"].to_numpy()))))]
        ev = _evidence(worst, f"phase {ph}", tol).replace(
            f" at phase {ph} (t = ", f": {len(grp)} equality failure(s) in phase {ph}, worst (t = ",
            1)
        rows.append(_failing_row("equality", worst, ph, "unequal", int(len(grp)), None, ev))
    return rows


def _within_tol_note(rows, N, tol):
    """The note on equality failures where agreement within +-tol is shown."""
    worst = rows.iloc[int(np.argmax(np.abs(np.log(rows["ratio"].to_numpy()))))]
    per = ", ".join(f"{o} ({k})" for o, k in rows.groupby("output", sort=False).size().items())
    return (f"{len(rows)} headline equality test(s) failed where agreement within "
            f"+-{100 * tol:.0f} % is shown: differences that N = {N} runs detect but smaller "
            f"than the tolerance, not counted against the verdict; {per}; worst "
            f"{worst.output} at t = {worst.time:g} s ({worst.phase}): ratio {worst.ratio:.3f} "
            f"[{worst.ratio_lo:.3f}, {worst.ratio_hi:.3f}], equivalence band "
            f"[{worst.equiv_lo:.3f}, {worst.equiv_hi:.3f}]")


def _verdict(summaries, too_many, count_text, N, min_runs, alpha, tol):
    """``(verdict, reasons)`` from the checkpoint statuses and the failure count."""
    outside = [f"{o} at {c.name}" for c in summaries.values()
               for o, s in c.status.items() if s == "outside"]
    undetermined = [(c.name, o) for c in summaries.values() for o, s in c.status.items()
                    if s == "undetermined"]
    band = f"+-{100 * tol:.0f} %"
    if outside or too_many:
        reasons = []
        if outside:
            reasons.append(f"{len(outside)} headline checkpoint item(s) demonstrably outside "
                           f"{band}: " + ", ".join(outside))
        reasons.append(count_text + (": more than chance explains" if too_many else ""))
        return "disagree", reasons
    if N < min_runs:
        return "inconclusive", [
            f"N = {N} runs cannot demonstrate agreement within {band} at level {alpha:g}: at "
            f"least {min_runs} runs are needed", count_text]
    if undetermined:
        return "inconclusive", [
            f"{len(undetermined)} headline checkpoint item(s) neither shown within nor outside "
            f"{band}: " + ", ".join(f"{o} at {c}" for c, o in undetermined), count_text]
    items = sum(len(c.status) for c in summaries.values())
    return "agree", [f"all {items} headline checkpoint items shown within {band} (two one-sided "
                     f"tests at {alpha:g})", count_text]


def _notes(table, head, M, alpha, kurtosis_threshold, nees_df, nees_out, nees_allow, T):
    """Informative notes that are not part of the verdict."""
    notes = []
    hb = table[head & ~table["mean_ok"].to_numpy()]
    if len(hb):
        notes.append(f"mean check failed at {len(hb)} of {M} headline comparisons "
                     f"(expected about {alpha * M:.0f} by chance); worst |mean| = "
                     f"{np.max(np.abs(hb['mean_over_sigma'])):.3f} sigma_l")
    heavy = table[table["method"] != "chi2"]
    if len(heavy):
        notes.append(f"{len(heavy)} comparisons with excess kurtosis > {kurtosis_threshold:g} used "
                     f"widened bands ({', '.join(sorted(set(heavy['method'])))}); outputs: "
                     + ", ".join(pd.unique(heavy["output"])))
    if nees_df is not None:
        notes.append(f"NEES outside its {100 * (1 - alpha):g} % band at {nees_out} of {T} times "
                     f"(binomial allowance {nees_allow}); informative, not part of the verdict")
    info = table[~head & ~table["equal"].to_numpy()]
    if len(info):
        notes.append(f"informative outputs: {len(info)} of {int(np.count_nonzero(~head))} "
                     "equality tests failed (not part of the verdict)")
    return notes


# ------------------------------------------------------------------------ worst runs
def per_run_nees(pv_errors, pv_cov):
    """Each run's NEES averaged over the output times: mean over t of e^T P(t)^-1 e.

    ``pv_errors`` (N, T, n) errors, ``pv_cov`` (T, n, n) their predicted covariance.
    Returns (N,); about n for a run consistent with the covariance.
    """
    pv = np.asarray(pv_errors, dtype=float)
    P = np.asarray(pv_cov, dtype=float)
    if pv.ndim != 3 or P.shape != (pv.shape[1], pv.shape[2], pv.shape[2]):
        raise ValueError(f"pv_errors (N, T, n) and pv_cov (T, n, n) do not match: {pv.shape}, "
                         f"{P.shape}")
    return np.mean([st.nees(pv[:, j, :], P[j]).values for j in range(pv.shape[1])], axis=0)


def worst_runs(runs, pv_errors, pv_cov, landing_errors, k=5, run_nees=None):
    """The ``k`` runs with the largest NEES (:func:`per_run_nees`, or ``run_nees`` (N,)
    when already computed, e.g. :attr:`Comparison.run_nees`; then ``pv_errors`` and
    ``pv_cov`` may be None) and the ``k`` with the largest landing navigation position
    error (Euclidean norm of ``landing_errors``, (N, 3), m).

    Returns a DataFrame ``criterion`` ("nees" / "landing_error_m"), ``rank`` (1 = worst),
    ``run`` (index from ``runs``) and ``value``; ties keep the lower run first.
    """
    runs = np.asarray(runs)
    nees_of_run = (per_run_nees(pv_errors, pv_cov) if run_nees is None
                   else np.asarray(run_nees, dtype=float))
    values = {"nees": nees_of_run,
              "landing_error_m": np.linalg.norm(np.asarray(landing_errors, dtype=float), axis=1)}
    rows = []
    for name, v in values.items():
        if v.shape != runs.shape:
            raise ValueError(f"{name}: {v.shape[0]} runs, but {runs.size} run indices")
        order = np.lexsort((runs, -v))[:k]
        rows += [dict(criterion=name, rank=r + 1, run=int(runs[i]), value=float(v[i]))
                 for r, i in enumerate(order)]
    return pd.DataFrame(rows, columns=["criterion", "rank", "run", "value"])
