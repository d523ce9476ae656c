"""Monte Carlo TRN accuracy for the landing requirement (validation.trn_mc_solve).

A synthetic campaign with a known answer: run k has a_k, b_k ~ N(0, I_3) and lands with
the error ``sigma * A * a_k + B * b_k`` (m) at TRN accuracy sigma, so the same runs are
flown at every sigma (common random numbers), the true 3-sigma landing error is
``L(sigma) = 3 sqrt(3 (sigma^2 A^2 + B^2))`` and the true root of ``L = req`` is
``sqrt((req^2 / 27 - B^2) / A^2)``.
"""

import json
import math
import time

import numpy as np
import pytest
from scipy import stats

from lunarnav.errors import InputError
from validation import trn_mc_solve as ms
from validation.trn_mc_solve import (McSolution, Trial, bootstrap_root_interval,
                                     landing_3sigma, solve_requirement)

REQ = 100.0
A, B = 10.0, 10.0  # true root 1.6443; d ln L / d ln sigma there = 270 / 370 = 0.73


def true_landing(sigma, A=A, B=B):
    """True 3-sigma landing error of the synthetic campaign, m."""
    return 3.0 * math.sqrt(3.0 * (sigma**2 * A**2 + B**2))


def true_root(A=A, B=B, req=REQ):
    """Accuracy at which :func:`true_landing` is ``req``."""
    return math.sqrt((req**2 / 27.0 - B**2) / A**2)


class Campaign:
    """``evaluate(sigma)`` of N seeded runs; records the sigmas it is asked for."""

    def __init__(self, n, seed, A=A, B=B):
        rng = np.random.default_rng(seed)
        self.a = rng.standard_normal((n, 3))
        self.b = rng.standard_normal((n, 3))
        self.A, self.B = A, B
        self.calls = []

    def __call__(self, sigma):
        self.calls.append(sigma)
        return sigma * self.A * self.a + self.B * self.b


def trials_at(campaign, sigmas):
    return [Trial(s, campaign(s), landing_3sigma(campaign(s))) for s in sigmas]


def plain(value):
    """True when ``value`` holds only JSON's plain Python types."""
    if isinstance(value, dict):
        return all(isinstance(k, str) and plain(v) for k, v in value.items())
    if isinstance(value, list):
        return all(plain(v) for v in value)
    return value is None or type(value) in (bool, int, float, str)


# --------------------------------------------------------------------------- basics
def test_true_root_of_the_synthetic_problem():
    """The closed forms agree with each other (the problem's known answer)."""
    assert true_landing(true_root()) == pytest.approx(REQ, rel=1e-12)
    assert true_root() == pytest.approx(1.644294287, rel=1e-9)


def test_landing_3sigma_is_three_times_the_rss_of_the_sigmas_about_zero():
    e = Campaign(400, 1)(1.3)
    expected = 3.0 * math.sqrt(sum(np.mean(e[:, c] ** 2) for c in range(3)))
    assert landing_3sigma(e) == pytest.approx(expected, rel=1e-13)
    e[5, 1] = np.nan
    with pytest.raises(InputError, match="e holds 1 runs with non-finite"):
        landing_3sigma(e)
    with pytest.raises(InputError, match=r"e must have shape \(N, 3\)"):
        landing_3sigma(np.zeros((5, 2)))


# ------------------------------------------------------------------ 1. convergence
@pytest.mark.parametrize("start", [1.3, 0.7])
def test_converges_to_the_sample_root_from_30_percent_off(start):
    """From a LinCov answer 30 % off, a few trials solve the sample L within rtol."""
    ev = Campaign(500, 11)
    sol = solve_requirement(ev, start * true_root(), rtol=0.01, bootstrap=500)
    assert sol.status == "solved" and sol.converged
    assert len(sol.trials) <= 4 and len(ev.calls) == len(sol.trials)
    assert [t.sigma for t in sol.trials] == ev.calls
    assert sol.trials[0].sigma == start * true_root()
    # sigma_mc solves the sample L (a fresh evaluation there) to rtol
    assert landing_3sigma(ev(sol.sigma_mc)) / REQ == pytest.approx(1.0, abs=0.01)
    assert sol.ratio == pytest.approx(sol.sigma_mc / sol.sigma_lincov, rel=1e-15)
    lo, hi = sol.interval
    assert lo < sol.sigma_mc < hi
    # sampling error of 500 runs: about 2.5 % in sigma (1 sigma); within 4 of them
    assert sol.sigma_mc == pytest.approx(true_root(), rel=0.10)


def test_first_trial_already_converged_takes_one_more_trial_for_the_slope():
    """A LinCov answer within rtol stops at once, plus one trial across the requirement."""
    ev = Campaign(500, 11)
    first = solve_requirement(ev, 1.3 * true_root(), bootstrap=500)
    sol = solve_requirement(Campaign(500, 11), first.sigma_mc, bootstrap=500)
    assert sol.converged and len(sol.trials) == 2
    y = [math.log(t.landing_3sigma_m / REQ) for t in sol.trials]
    assert y[0] * y[1] <= 0  # the second trial brackets the requirement
    assert sol.sigma_mc == pytest.approx(first.sigma_mc, rel=0.01)


def test_max_trials_ends_the_search_unconverged_with_the_interpolated_root():
    ev = Campaign(300, 3)
    sol = solve_requirement(ev, 0.7 * true_root(), max_trials=3, rtol=1e-6, bootstrap=200)
    assert sol.status == "solved" and not sol.converged
    assert len(sol.trials) == 3
    assert abs(landing_3sigma(ev(sol.sigma_mc)) / REQ - 1) < 0.01
    assert sol.to_json()["converged"] is False
    s = sorted(sol.trials, key=lambda t: t.sigma)
    x = np.log([t.sigma for t in s])
    y = np.log([t.landing_3sigma_m for t in s]) - math.log(REQ)
    assert math.log(sol.sigma_mc) == pytest.approx(float(ms._interp_root(x, y)), abs=1e-14)


# ------------------------------------------------------------- 2. interval coverage
def test_bootstrap_interval_equals_a_plain_loop_over_resamples():
    """The vectorized bootstrap against a slow reference: a Python loop over the same
    resamples, each run's landing error recomputed from its rows and the root
    interpolated by hand."""
    ev = Campaign(60, 5)
    trials = trials_at(ev, (1.9, 1.3, 1.6))  # unsorted on purpose
    n, nb, seed, conf = 60, 300, 7, 0.9
    idx = np.concatenate(list(ms._resample_blocks(n, nb, seed)))
    assert idx.shape == (nb, n)
    s = sorted(trials, key=lambda t: t.sigma)
    roots = []
    for rows in idx:
        x = [math.log(t.sigma) for t in s]
        y = [math.log(landing_3sigma(t.errors[rows]) / REQ) for t in s]
        brackets = [j for j in range(2) if y[j] * y[j + 1] <= 0]
        if brackets:
            j = min(brackets, key=lambda j: min(abs(y[j]), abs(y[j + 1])))
        else:
            j = 0 if abs(y[0]) <= abs(y[2]) else 1
        roots.append(x[j] - y[j] * (x[j + 1] - x[j]) / (y[j + 1] - y[j]))
    expected = np.exp(np.quantile(roots, (0.05, 0.95)))
    got = bootstrap_root_interval(trials, REQ, confidence=conf, bootstrap=nb, seed=seed)
    np.testing.assert_allclose(got, expected, rtol=1e-12)


def test_interval_covers_the_true_root_at_its_confidence():
    """M = 200 independent campaigns of N = 200 runs, trials at 0.85, 1 and 1.15 times the
    true root, 500 resamples: the 95 % interval covers the true root in a count that must
    lie in the central 99.9 % range of Binomial(200, 0.95).

    If the intervals have their nominal coverage, each replication covers independently
    with probability 0.95, so the count K ~ Binomial(200, 0.95). With
    lo = binom.ppf(0.0005) and hi = binom.ppf(0.9995) (179 and 198),
    P(K < lo) <= 0.0005 and P(K > hi) <= 0.0005: a correct interval fails this test with
    probability at most 0.1 % (and the test is seeded, so the outcome is fixed), while an
    interval covering 90 % (K about 180 +- 4) or less fails it most of the time.
    """
    M, n, nb = 200, 200, 500
    root = true_root()
    covered = 0
    for k, child in enumerate(np.random.SeedSequence(2024).spawn(M)):
        ev = Campaign(n, child)
        trials = trials_at(ev, (0.85 * root, root, 1.15 * root))
        lo, hi = bootstrap_root_interval(trials, REQ, confidence=0.95, bootstrap=nb, seed=k)
        covered += lo <= root <= hi
    lo_count = stats.binom.ppf(0.0005, M, 0.95)
    hi_count = stats.binom.ppf(0.9995, M, 0.95)
    assert (lo_count, hi_count) == (179, 198)
    assert lo_count <= covered <= hi_count, covered


def test_interval_through_the_solver_covers_the_true_root():
    """20 replications through :func:`solve_requirement` (LinCov 20 % off): the same
    binomial range for Binomial(20, 0.95), [15, 20]; and the solver's interval is the one
    :func:`bootstrap_root_interval` gives on its trials."""
    M = 20
    root = true_root()
    covered = 0
    for k, child in enumerate(np.random.SeedSequence(77).spawn(M)):
        sol = solve_requirement(Campaign(200, child), (1.2 if k % 2 else 0.8) * root,
                                bootstrap=500, seed=k)
        assert sol.status == "solved" and sol.converged
        if k < 3:
            assert sol.interval == bootstrap_root_interval(sol.trials, REQ, bootstrap=500,
                                                           seed=k)
        covered += sol.interval[0] <= root <= sol.interval[1]
    assert stats.binom.ppf(0.0005, M, 0.95) <= covered <= stats.binom.ppf(0.9995, M, 0.95)


def test_interval_is_fast_for_ten_thousand_runs():
    """N = 10,000 runs, 8 trials, 2,000 resamples: well under a second (about 0.3 s)."""
    ev = Campaign(10_000, 9)
    trials = trials_at(ev, np.linspace(1.2, 2.2, 8))
    t0 = time.perf_counter()
    lo, hi = bootstrap_root_interval(trials, REQ, bootstrap=2000, seed=1)
    elapsed = time.perf_counter() - t0
    assert lo < true_root() < hi
    assert elapsed < 1.0, elapsed


# ----------------------------------------------------------------- 3. reproducible
def test_same_seed_same_json_other_seed_other_interval_same_root():
    kw = dict(sigma_lincov=1.25 * true_root(), bootstrap=400)
    a = solve_requirement(Campaign(300, 21), seed=4, **kw)
    b = solve_requirement(Campaign(300, 21), seed=4, **kw)
    c = solve_requirement(Campaign(300, 21), seed=5, **kw)
    ja, jb, jc = a.to_json(), b.to_json(), c.to_json()
    assert json.dumps(ja) == json.dumps(jb)
    assert jc["sigma_mc"] == ja["sigma_mc"]
    assert jc["trial_sigmas"] == ja["trial_sigmas"]
    assert jc["sigma_mc_interval"] != ja["sigma_mc_interval"]
    assert jc["lincov_landing_mc_interval"] != ja["lincov_landing_mc_interval"]


def test_json_holds_plain_types_and_the_listed_keys():
    sol = solve_requirement(Campaign(200, 2), 1.1 * true_root(), bootstrap=200)
    j = sol.to_json()
    assert isinstance(sol, McSolution) and plain(j)
    assert {"sigma_mc", "sigma_mc_interval", "sigma_lincov", "ratio", "trials",
            "trial_sigmas", "trial_landing_3sigma_m", "verdict", "status", "runs",
            "runs_used", "runs_failed", "lincov_landing_mc_m", "lincov_landing_mc_interval",
            "converged"} <= set(j)
    assert j["trials"] == len(sol.trials) == len(j["trial_sigmas"])
    assert j["lincov_landing_mc_m"] == j["trial_landing_3sigma_m"][0]
    assert "bootstrap" in sol.method and "200 resamples" in sol.method
    json.dumps(j)


# ---------------------------------------------------------- 4. the unsolved statuses
def test_cannot_meet_when_a_perfect_instrument_misses_the_requirement():
    """B = 25 m a component: L(0) = 3 sqrt(3) 25 = 130 m > 100 m at any accuracy."""
    sol = solve_requirement(Campaign(300, 4, B=25.0), 1.0, bootstrap=200)
    assert sol.status == "cannot meet"
    assert sol.sigma_mc is None and sol.interval is None and sol.ratio is None
    assert not sol.converged
    assert min(t.sigma for t in sol.trials) == pytest.approx(1e-4, rel=1e-9)
    assert all(t.landing_3sigma_m > REQ for t in sol.trials)
    # a first step of 1.28 (slope 1), then steps of 4 (L flat): 8 root-finding trials end
    # at 1 / 16,000 > 1e-4, and a ninth at the limit decides
    assert len(sol.trials) == 9
    j = sol.to_json()
    assert j["sigma_mc"] is None and j["sigma_mc_interval"] is None and j["ratio"] is None
    assert sol.verdict == "LinCov optimistic"  # L(1) = 200 m against 100 m


def test_cannot_meet_with_few_trials_takes_one_at_the_search_limit():
    """max_trials = 3 ends far from the limit; one more trial, at sigma_lincov / 1e4,
    decides."""
    sol = solve_requirement(Campaign(300, 4, B=25.0), 1.0, max_trials=3, bootstrap=200)
    assert sol.status == "cannot meet" and len(sol.trials) == 4
    assert sol.trials[-1].sigma == pytest.approx(1e-4, rel=1e-9)


def test_any_accuracy_when_the_instrument_barely_matters():
    """A = 1e-9: L is about 3 sqrt(3) 5 = 26 m up to sigma_lincov * 1e4."""
    sol = solve_requirement(Campaign(300, 4, A=1e-9, B=5.0), 1.0, bootstrap=200)
    assert sol.status == "any accuracy"
    assert sol.sigma_mc is None and sol.interval is None and sol.ratio is None
    assert max(t.sigma for t in sol.trials) == pytest.approx(1e4, rel=1e-9)
    assert all(t.landing_3sigma_m < REQ for t in sol.trials)
    assert sol.verdict == "LinCov conservative"


# ----------------------------------------------------------------- 5. failed runs
def test_a_run_failed_at_one_trial_is_left_out_of_every_trial():
    base = Campaign(200, 8)

    def evaluate(sigma):
        e = base(sigma)
        if len(base.calls) == 2:
            e[7] = np.nan  # run 7 fails at the second trial only
        if len(base.calls) == 3:
            e[11, 2] = np.nan  # run 11 loses one component at the third
        return e

    sol = solve_requirement(evaluate, 1.3 * true_root(), bootstrap=200)
    assert len(sol.trials) >= 3
    assert (sol.runs, sol.runs_used, sol.runs_failed) == (200, 198, 2)
    keep = np.ones(200, dtype=bool)
    keep[[7, 11]] = False
    for t in sol.trials:
        assert t.errors.shape == (200, 3)
        assert t.landing_3sigma_m == pytest.approx(landing_3sigma(t.errors[keep]), rel=1e-13)
    # the first trial was finite everywhere, yet runs 7 and 11 are left out of it too
    assert np.isfinite(sol.trials[0].errors).all()
    assert sol.lincov_landing_mc_m != pytest.approx(landing_3sigma(sol.trials[0].errors),
                                                    rel=1e-12)
    j = sol.to_json()
    assert (j["runs"], j["runs_used"], j["runs_failed"]) == (200, 198, 2)


def test_too_few_runs_left_is_an_input_error():
    base = Campaign(12, 8)

    def evaluate(sigma):
        e = base(sigma)
        e[:3] = np.nan
        return e

    with pytest.raises(InputError, match="only 9 of 12 runs are finite at every trial"):
        solve_requirement(evaluate, true_root(), bootstrap=200)


# --------------------------------------------------------------------- 6. verdicts
@pytest.mark.parametrize("factor, runs, verdict", [
    (1.5, 2000, "LinCov optimistic"),    # L = 138 m, Monte Carlo larger than the 100 m
    (1.0, 2000, "LinCov holds"),         # L = 100 m +- 2 % (95 %)
    (0.5, 2000, "LinCov conservative"),  # L = 67 m
    (1.135, 200, "inconclusive"),        # L = 110 m, the band's edge, +- 8 % with 200 runs
])
def test_verdict_from_the_first_trial_against_the_band(factor, runs, verdict):
    sol = solve_requirement(Campaign(runs, 31), factor * true_root(), bootstrap=500)
    lo, hi = (v / REQ for v in sol.lincov_landing_mc_interval)
    assert lo < sol.lincov_landing_mc_m / REQ < hi
    assert sol.lincov_landing_mc_m == sol.trials[0].landing_3sigma_m
    assert sol.verdict == verdict, (lo, hi)
    # the rule, spelled out on the interval
    expected = ("LinCov holds" if 0.9 <= lo and hi <= 1.1 else
                "LinCov optimistic" if lo > 1.1 else
                "LinCov conservative" if hi < 0.9 else "inconclusive")
    assert sol.verdict == expected


# ------------------------------------------------------------------ 7. bad inputs
@pytest.mark.parametrize("kwargs, field", [
    (dict(sigma_lincov=-1.0), "sigma_lincov"),
    (dict(sigma_lincov=float("inf")), "sigma_lincov"),
    (dict(requirement_m=float("nan")), "requirement_m"),
    (dict(requirement_m="far"), "requirement_m"),
    (dict(rtol=0.5), "rtol"),
    (dict(max_trials=1), "max_trials"),
    (dict(max_trials=2.5), "max_trials"),
    (dict(slope=0.0), "slope"),
    (dict(confidence=1.0), "confidence"),
    (dict(bootstrap=50), "bootstrap"),
    (dict(seed=-1), "seed"),
    (dict(tol=1.0), "tol"),
])
def test_bad_options_are_input_errors_before_any_evaluation(kwargs, field):
    ev = Campaign(50, 1)
    args = dict(sigma_lincov=1.0) | kwargs
    with pytest.raises(InputError, match=rf"^{field} "):
        solve_requirement(ev, **args)
    assert ev.calls == []


def test_evaluate_results_of_the_wrong_shape_are_input_errors():
    with pytest.raises(InputError, match=r"evaluate\(sigma=1\) must have shape \(N, 3\).*"
                                         r"got shape \(50, 2\)"):
        solve_requirement(lambda s: np.zeros((50, 2)), 1.0)
    with pytest.raises(InputError, match=r"evaluate\(sigma=1\) must be a numeric array"):
        solve_requirement(lambda s: "landing", 1.0)
    base = Campaign(50, 1)
    with pytest.raises(InputError, match=r"returned 49 runs, the first trial 50"):
        solve_requirement(lambda s: base(s)[: 50 - len(base.calls) + 1], 1.0)
    with pytest.raises(InputError, match="evaluate must be a callable"):
        solve_requirement(None, 1.0)


def test_bad_trials_for_the_interval_are_input_errors():
    ev = Campaign(50, 1)
    one = trials_at(ev, (1.5,))
    with pytest.raises(InputError, match="trials must hold at least 2 trials"):
        bootstrap_root_interval(one, REQ)
    with pytest.raises(InputError, match="trials must be at distinct sigmas"):
        bootstrap_root_interval(one + one, REQ)
    short = Trial(2.0, ev(2.0)[:40], 0.0)
    with pytest.raises(InputError, match=r"trials\[1\].errors has 40 runs"):
        bootstrap_root_interval(one + [short], REQ)
    with pytest.raises(InputError, match=r"trials\[1\].sigma must be finite and > 0"):
        bootstrap_root_interval(one + [Trial(-2.0, ev(2.0), 0.0)], REQ)
    with pytest.raises(InputError, match="^requirement_m "):
        bootstrap_root_interval(one + trials_at(ev, (2.0,)), -5.0)


def _shaped(seed, n, level):
    """``evaluate(sigma)``: n seeded runs scaled so that L(sigma) = level(sigma, ln sigma)."""
    b = np.random.default_rng(seed).normal(size=(n, 3))
    unit = 3.0 * np.sqrt(np.mean(np.sum(b * b, axis=1)))
    return lambda sigma: b * (level(sigma, math.log(sigma)) / unit)


def test_a_floor_just_above_the_requirement_is_cannot_meet_not_an_extrapolation():
    """The Monte Carlo response of a single angles fix: a floor of 103 m that the sampling
    makes slightly non-monotone at small sigma (L grows a little as sigma falls). No trial
    brackets 100 m, and the end segment extrapolates to a root far above the trials; that
    root is refused and the trial at the search limit decides: cannot meet."""
    evaluate = _shaped(8, 200, lambda s, x: 103.0 + 20.0 * s
                       + (0.05 * (-x - 2.3) if x < -2.3 else 0.0))
    sol = solve_requirement(evaluate, 1.0, bootstrap=200)
    assert sol.status == "cannot meet", [t.landing_3sigma_m for t in sol.trials]
    assert sol.sigma_mc is None and sol.ratio is None
    assert min(t.sigma for t in sol.trials) == pytest.approx(1e-4, rel=1e-9)


def test_a_floor_whose_minimum_is_inside_the_trials_steps_beyond_them():
    """The floor of a single-fix cell as flown (high, angles, II, start): L falls to 103 m
    and, below that, rises a little with the sampling. The trial nearest the requirement
    is then inside the tried range and a plain step from it lands on a tried sigma; the
    search must go on below the smallest trial to the limit: cannot meet."""
    evaluate = _shaped(3, 300, lambda s, x: 103.0 + 18.0 * s + 0.02 * max(0.0, -x - 1.5) ** 2)
    sol = solve_requirement(evaluate, 1.0, slope=0.9, bootstrap=200)
    assert sol.status == "cannot meet", [(t.sigma, t.landing_3sigma_m) for t in sol.trials]
    assert sol.sigma_mc is None
