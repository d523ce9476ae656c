"""The linear-limit check: every error source scaled down, the Monte Carlo must be LinCov.

With every error source of the scenario at ``scale`` (1/100 by default) the closed loop is
linear to high accuracy, so a Monte Carlo campaign and LinCov must agree to within the
sampling noise alone, not within the 10 % of the validation: whatever differs is a
modelling or linearization bug (a wrong partial, a dynamics term one engine lacks, a noise
entering one side only), not nonlinearity. :func:`linear_limit` flies such a campaign with
the filter residuals kept (:mod:`validation.residuals`) and checks, in one family at level
``alpha``:

``state`` items
    at each checkpoint (PDI, end of braking, landing), the sigma ratio (Monte Carlo spread
    about zero over LinCov's sigma) of every compared output of
    :data:`validation.harness.OUTPUTS`: navigation error (position, velocity, attitude,
    site-relative position) and truth dispersion (position, velocity). Each must lie in
    the equality band of ``N`` runs (:func:`validation.statistics.equality_band`) at the
    Bonferroni level ``alpha / (2 K)``, ``K`` the number of items of the family. The
    dispersion items test the truth dynamics' linearization inside the closed loop,
    which the partials check of :func:`validation.verify.verify` cannot reach.
``sensor`` items
    per sensor, the median over its updates and rows of the innovation ratio (the Monte
    Carlo's innovation spread over LinCov's predicted true innovation sigma,
    :func:`validation.residuals.check_residuals`). Under agreement each ratio is
    distributed as ``sqrt(chi2(N) / N)``; whatever the correlation between the updates,
    P(median above q) <= 2 P(one ratio above q) (at least half of them must be above q,
    and the expected share above q is P(one above q)), so a band at level ``alpha / (2 K)``
    for one ratio bounds the median's two-sided false alarm by ``alpha / K``. A wrong
    measurement partial moves LinCov's predicted innovation covariance and not the Monte
    Carlo's innovations: the sensor is named.

The whole family's false-alarm probability is at most ``alpha`` (union bound). The check
is deliberately strict (no 10 % tolerance): in the linear limit the engines are the same
linear system.
"""

from dataclasses import dataclass

import numpy as np
import pandas as pd

from lunarnav.scenario import SOURCE_NAMES
from validation.compare import CHECKPOINTS
from validation.harness import OUTPUTS, validate
from validation.statistics import equality_band

__all__ = ["SCALE", "OUTPUT_GROUPS", "LinearLimit", "linear_limit", "linear_limit_scenario",
           "check_linear_limit"]

#: Scale of every error source in the linear limit.
SCALE = 0.01
#: Output groups the campaign keeps: what the comparison reads, and the filter residuals.
OUTPUT_GROUPS = "nav_error,rel_error,dispersion,residuals"


@dataclass
class LinearLimit:
    """Result of the linear-limit check: ``table`` (one row per item: ``kind`` state or
    sensor, ``item``, ``checkpoint``, ``value``, ``lo``, ``hi``, ``ok``), ``runs``,
    ``alpha``, ``scale``, the validation's ``summary`` and report ``paths``."""

    table: pd.DataFrame
    runs: int
    alpha: float
    scale: float
    summary: dict
    paths: dict

    @property
    def ok(self):
        return bool(self.table["ok"].all())

    def failures(self):
        """One line per failing item, naming it."""
        out = []
        for r in self.table[~self.table["ok"]].itertuples():
            where = f" at {r.checkpoint}" if r.kind == "state" else ""
            what = "sigma ratio" if r.kind == "state" else "median innovation ratio"
            out.append(f"linear limit: {r.kind} {r.item}{where}: {what} {r.value:.4f} outside "
                       f"[{r.lo:.4f}, {r.hi:.4f}] ({self.runs} runs, every source at "
                       f"{self.scale:g})")
        return out

    def to_json(self):
        return {"runs": int(self.runs), "alpha": float(self.alpha), "scale": float(self.scale),
                "ok": self.ok, "failures": self.failures(),
                "items": self.table.to_dict(orient="records")}


def linear_limit_scenario(scenario, scale=SCALE):
    """``scenario`` with every error source at ``scale``."""
    if not 0.0 < float(scale) <= 0.1:
        raise ValueError(f"linear limit: scale must be in (0, 0.1], got {scale}")
    return scenario.with_overrides({f"sources.{s}.scale": float(scale) for s in SOURCE_NAMES})


def check_linear_limit(comparison, residuals, runs, alpha=0.05):
    """The items of the check (see the module docstring) from a validation's
    ``comparison`` and its residual summary ``residuals`` (``summary["residuals"]``: per
    sensor ``ratio_median``, ``updates``), as a DataFrame."""
    t = comparison.table
    sensors = {name: r for name, r in ((residuals or {}).get("sensors") or {}).items()
               if r.get("updates")}
    n_items = len(OUTPUTS) * len(CHECKPOINTS) + len(sensors)
    level = alpha / (2.0 * n_items)
    lo, hi = equality_band(runs, alpha=level, about_zero=True)
    rows = []
    for cp in CHECKPOINTS:
        at = t[np.isclose(t["time"], comparison.checkpoints[cp].time)]
        ratio = dict(zip(at["output"], at["ratio"]))
        for name in OUTPUTS:
            v = float(ratio.get(name, np.nan))
            rows.append({"kind": "state", "item": name, "checkpoint": cp, "value": v,
                         "lo": lo, "hi": hi, "ok": bool(lo <= v <= hi)})
    for name, r in sensors.items():
        v = r.get("ratio_median")
        v = np.nan if v is None else float(v)
        rows.append({"kind": "sensor", "item": name, "checkpoint": None, "value": v,
                     "lo": lo, "hi": hi, "ok": bool(lo <= v <= hi)})
    return pd.DataFrame(rows)


def linear_limit(scenario, out_dir, runs=300, seed=0, scale=SCALE, alpha=0.05, executor=None,
                 progress=False, _lincov_scenario=None):
    """Fly the linear-limit campaign of ``scenario`` into ``out_dir`` (resumed or reused
    as by :func:`validation.harness.validate`, whose report it also writes) and check it.

    ``_lincov_scenario`` (tests only): LinCov's scenario before the scaling, to show that
    the check names a mismatch.
    """
    sc = linear_limit_scenario(scenario, scale)
    lc = None if _lincov_scenario is None else linear_limit_scenario(_lincov_scenario, scale)
    comp, summary, paths = validate(sc, out_dir, runs, seed, executor=executor,
                                    progress=progress, alpha=alpha, outputs=OUTPUT_GROUPS,
                                    _lincov_scenario=lc)
    n = int(summary.get("runs", runs))
    table = check_linear_limit(comp, summary.get("residuals"), n, alpha)
    return LinearLimit(table, n, float(alpha), float(scale), summary, paths)
