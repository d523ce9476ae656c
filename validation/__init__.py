"""Monte Carlo versus LinCov validation: statistics, comparison, reports.

The core takes plain arrays, independent of the engines that produce them:

* :mod:`validation.statistics` -- sigma-ratio equality, equivalence and "outside"
  tests, Holm's family-wise rule, NEES, campaign sizing and power, tail quantiles with
  distribution-free intervals, requirement tests;
* :mod:`validation.compare` -- :func:`build_comparison` turns Monte Carlo samples and
  LinCov sigmas into a :class:`Comparison` with a verdict (agree / disagree /
  inconclusive);
* :mod:`validation.report` -- :func:`write_report` (Markdown, self-contained HTML, CSV,
  PNG plots) and :func:`summary_json`.

See ``docs/validation.md`` for what each test means and how to read a report.
"""

import importlib

import lunarnav  # noqa: F401  first: numba's cache is keyed by the code identity (lunarnav.provenance)

__all__ = [
    "CHECKPOINTS", "HEADLINE", "PHASES", "CheckpointSummary", "Comparison", "build_comparison",
    "summary_json", "write_report",
    "NeesResult", "SigmaRatioResult", "bonferroni_alpha", "detectable_ratios",
    "equality_band", "equivalence_band", "gaussian_norm_cdf", "gaussian_norm_quantile",
    "holm", "mean_limit", "min_runs_for_equivalence", "nees", "nees_series",
    "outside_pvalue", "power_of_equality", "power_of_equivalence", "quantile_interval",
    "requirement_test", "runs_for_success", "runs_to_agree", "runs_to_detect",
    "runs_to_resolve", "sigma_ratio_table", "sigma_ratio_test",
]

_HOME = {name: "validation.compare" for name in __all__[:6]}
_HOME.update({name: "validation.report" for name in ("summary_json", "write_report")})
_HOME.update({name: "validation.statistics" for name in __all__[8:]})


def __getattr__(name):
    """Import on first use, so that ``import validation.campaign`` (the command line, the
    worker processes) does not pay for scipy and pandas."""
    if name in _HOME:
        return getattr(importlib.import_module(_HOME[name]), name)
    raise AttributeError(f"module 'validation' has no attribute {name!r}")
