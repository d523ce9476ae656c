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
    Bonferroni level ``alpha / K``, ``K`` the number of items of the family. The
    dispersion items test the truth dynamics' linearization inside the closed loop,
    which the partials check of :func:`validation.verify.verify` cannot reach.
``sensor`` items
    per sensor, three statistics of its innovation ratios (the Monte Carlo's innovation
    spread over LinCov's predicted true innovation sigma, one per update and row,
    :func:`validation.residuals.check_residuals`). Under agreement each ratio is
    distributed as ``sqrt(chi2(N) / N)``, and whatever the correlation between updates a
    share ``f`` of them beyond ``q`` has probability at most ``P(one ratio beyond q) / f``
    (Markov's inequality on the count): so the *median* lies in a two-sided band and the
    *5th percentile* above, the *95th percentile* below a one-sided bound, each band set
    so that its false alarm is at most ``alpha / K`` (for a percentile of ``n`` values
    by linear interpolation, ``f = (floor(0.05 (n - 1)) + 1) / n``). The median catches a
    partial or a noise that moves every update a little; the percentiles one that moves a
    share of them far (a noise that dominates the innovation in one altitude band only). A
    wrong measurement partial or noise moves LinCov's predicted innovation covariance and
    not the Monte Carlo's innovations: the sensor is named.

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

__all__ = ["SCALE", "OUTPUT_GROUPS", "SENSOR_STATISTICS", "LinearLimit", "linear_limit",
           "linear_limit_scenario", "check_linear_limit", "sensor_bands"]

#: Scale of every error source in the linear limit.
SCALE = 0.01
#: Output groups the campaign keeps: what the comparison reads, and the filter residuals.
OUTPUT_GROUPS = "nav_error,rel_error,dispersion,residuals"


@dataclass
class LinearLimit:
    """Result of the linear-limit check: ``table`` (one row per item: ``kind`` state or
    sensor, ``item``, ``checkpoint``, ``statistic``, ``value``, ``lo``, ``hi``, ``ok``), ``runs``,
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
            if r.kind == "state":
                what = f" at {r.checkpoint}: sigma ratio"
            else:
                what = f": {_STAT_WORDS[r.statistic]} of the innovation ratio"
            band = (f"outside [{r.lo:.4f}, {r.hi:.4f}]" if np.isfinite(r.lo) and np.isfinite(r.hi)
                    else f"below {r.lo:.4f}" if np.isfinite(r.lo) else f"above {r.hi:.4f}")
            out.append(f"linear limit: {r.kind} {r.item}{what} {r.value:.4f} {band} "
                       f"({self.runs} runs, every source at {self.scale:g})")
        return out

    def to_json(self):
        items = [{k: (None if isinstance(v, float) and not np.isfinite(v) else v)
                  for k, v in row.items()} for row in self.table.to_dict(orient="records")]
        return {"runs": int(self.runs), "alpha": float(self.alpha), "scale": float(self.scale),
                "ok": self.ok, "failures": self.failures(), "items": items}


_STAT_WORDS = {"median": "median", "p05": "5th percentile", "p95": "95th percentile"}


def linear_limit_scenario(scenario, scale=SCALE):
    """``scenario`` with every error source at ``scale``."""
    if not 0.0 < float(scale) <= 0.1:
        raise ValueError(f"linear limit: scale must be in (0, 0.1], got {scale}")
    return scenario.with_overrides({f"sources.{s}.scale": float(scale) for s in SOURCE_NAMES})


#: The sensor statistics: (name, percentile of the ratios, side of the band).
SENSOR_STATISTICS = (("median", 50.0, "both"), ("p05", 5.0, "low"), ("p95", 95.0, "high"))


def _share(q, n):
    """Smallest share of ``n`` values on the far side of the ``q``-th percentile (linear
    interpolation) when that percentile is beyond a bound: ``(floor(q/100 (n - 1)) + 1) / n``
    for the lower percentiles, the mirror for the upper."""
    q = min(q, 100.0 - q)
    return (np.floor(q / 100.0 * (n - 1)) + 1.0) / n


def check_linear_limit(comparison, residuals, runs, alpha=0.05):
    """The items of the check (see the module docstring) from a validation's
    ``comparison`` and its residual summary ``residuals`` (``summary["residuals"]``: per
    sensor ``ratio_median``, ``ratio_p05``, ``ratio_p95``, ``updates``, ``rows``), as a
    DataFrame: ``kind``, ``item``, ``checkpoint`` (state items), ``statistic`` (``sigma
    ratio``, or the sensor's ``median``, ``p05``, ``p95``), ``value``, ``lo``, ``hi`` (NaN on
    a one-sided item's open side), ``ok``."""
    t = comparison.table
    sensors = {name: r for name, r in ((residuals or {}).get("sensors") or {}).items()
               if r.get("updates")}
    n_items = len(OUTPUTS) * len(CHECKPOINTS) + len(SENSOR_STATISTICS) * len(sensors)
    each = alpha / n_items                      # every item's false alarm at most this
    lo, hi = equality_band(runs, alpha=each, about_zero=True)
    rows = []
    for cp in CHECKPOINTS:
        at = t[np.isclose(t["time"], comparison.checkpoints[cp].time)]
        ratio = dict(zip(at["output"], at["ratio"]))
        for name in OUTPUTS:
            v = float(ratio.get(name, np.nan))
            rows.append({"kind": "state", "item": name, "checkpoint": cp,
                         "statistic": "sigma ratio", "value": v, "lo": lo, "hi": hi,
                         "ok": bool(lo <= v <= hi)})
    for name, r in sensors.items():
        bands = sensor_bands(runs, int(r["updates"]) * int(r.get("rows", 1)), each)
        for stat, (a, b) in bands.items():
            v = r.get(f"ratio_{stat}")
            v = np.nan if v is None else float(v)
            ok = (np.isnan(a) or v >= a) and (np.isnan(b) or v <= b)
            rows.append({"kind": "sensor", "item": name, "checkpoint": None, "statistic": stat,
                         "value": v, "lo": a, "hi": b, "ok": bool(ok)})
    return pd.DataFrame(rows)


def sensor_bands(runs, n, level):
    """``{statistic: (lo, hi)}`` of one sensor's :data:`SENSOR_STATISTICS` over ``n``
    innovation ratios of ``runs`` runs, each with false alarm at most ``level`` whatever the
    correlation between the ratios (NaN on a one-sided band's open side)."""
    out = {}
    for stat, q, side in SENSOR_STATISTICS:
        # a share f of the ratios beyond the bound: P <= P(one ratio beyond) / f
        per_ratio = _share(q, n) * level
        a, b = equality_band(runs, alpha=per_ratio if side == "both" else 2.0 * per_ratio,
                             about_zero=True)
        out[stat] = (np.nan if side == "high" else a, np.nan if side == "low" else b)
    return out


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
