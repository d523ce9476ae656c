"""LinCov engine: closed-form toy problem, positive definiteness, flight = truth, budget sums."""

from dataclasses import dataclass

import numpy as np
import pytest

from flight_sw.schedule import Schedule
from lincov.engine import SOURCES, event_ticks, propagate_covariances, run_lincov
from lincov.model import Measurement, Step
from lunarnav.scenario import load_scenario
from trajectory.design import build_nominal


# ---------------------------------------------------------------- toy problem
@dataclass
class ToyModel:
    """1-D constant velocity with a random-constant position-fix bias.

    Truth [p, v | b], navigation [p_hat, v_hat | b_hat]; z = p + b + nu. Structured order
    [p, v, p_hat, v_hat, b, b_hat].
    """

    sig0: tuple = (30.0, 2.0, 5.0)
    r_truth: float = 4.0
    r_filter: float = 4.0
    nd: int = 4
    nd_nav: int = 2
    n_aug: int = 6

    def __post_init__(self):
        self.truth_in_struct = np.array([0, 1, 4])
        self.nav_in_struct = np.array([2, 3, 5])
        self.nav_in_truth = np.array([0, 1, 2])
        e = np.zeros((3, 6))
        e[[0, 1, 2], [2, 3, 5]] = 1.0
        e[[0, 1, 2], [0, 1, 4]] = -1.0
        self.sel_err = e
        self.m_err = e
        d = np.zeros((3, 6))
        d[[0, 1, 2], [0, 1, 4]] = 1.0
        self.sel_disp = d
        self.sel_onb = np.eye(3)
        self.resets = {}

    def lvlh_at(self, t):
        return np.eye(3)

    def initial_truth_covariance(self, which):
        return np.diag(np.square(self.sig0))

    def step(self, t0, t1, accel_on, thrusting):
        f = np.zeros((4, 4))
        f[0, 1] = 1.0
        f[2, 3] = 1.0
        fh = np.zeros((2, 2))
        fh[0, 1] = 1.0
        return Step(f_dd=f, f_dp=np.zeros((4, 2)), lam=np.zeros(2), b_w=np.zeros((4, 1)),
                    s_w=np.zeros(1), var_p=np.array([self.sig0[2] ** 2, 0.0]), fh_dd=fh,
                    fh_dp=np.zeros((2, 1)), lam_h=np.zeros(1), sh_dd=np.zeros((2, 2)),
                    var_h=np.array([self.sig0[2] ** 2]))

    def measurement(self, tick, sensor):
        h = np.array([[1.0, 0.0, 1.0]])
        h_aug = np.zeros((1, 6))
        h_aug[0, self.truth_in_struct] = h[0]
        h_aug[0, self.nav_in_struct] = -h[0]
        return Measurement(sensor=0, h_aug=h_aug, h_truth=h, h_nav=h,
                           r_truth=np.array([[self.r_truth]]), r_filter=np.array([[self.r_filter]]))


def _toy_schedule(n=20, meas=(3, 7, 8, 12, 19)):
    return Schedule(step=1.0, n_ticks=n, accel_on=np.zeros(n, bool), thrusting=np.zeros(n, bool),
                    meas_tick=np.array(meas, dtype=np.int64), meas_sensor=np.zeros(len(meas), np.int64),
                    output_ticks=np.arange(n + 1, dtype=np.int64), map_near_tick=-1,
                    terrain_near_tick=-1)


def test_toy_matches_closed_form_information_filter():
    model = ToyModel()
    sched = _toy_schedule()
    ticks = event_ticks(sched, 1.5, 1.5)
    out = propagate_covariances(model, sched, ticks)
    # closed form: information on the initial state x0 = (p0, v0, b), H_k = (1, t_k, 1)
    info = np.diag(1.0 / np.square(model.sig0))
    for tk in (3, 7, 8, 12, 19):
        hk = np.array([1.0, tk, 1.0])
        info += np.outer(hk, hk) / model.r_truth
    p_post = np.linalg.inv(info)
    t = 20.0
    phi = np.array([[1.0, t, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    expected = phi @ p_post @ phi.T
    np.testing.assert_allclose(out["nav_error"][-1], expected, rtol=1e-10)
    np.testing.assert_allclose(out["onboard"][-1], expected, rtol=1e-10)
    # before the first fix: the prior propagated
    phi2 = np.array([[1.0, 2.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    np.testing.assert_allclose(out["nav_error"][2], phi2 @ np.diag(np.square(model.sig0)) @ phi2.T,
                               rtol=1e-12)


def test_toy_suboptimal_gain_true_covariance():
    """A filter that believes R four times too large: the true covariance follows the
    Joseph form with the filter's gain, not the filter's own covariance."""
    model = ToyModel(r_filter=16.0)
    sched = _toy_schedule()
    out = propagate_covariances(model, sched, event_ticks(sched, 1.0, 1.0))
    # naive dense reference on the error state e = (p, v, b) errors
    e_cov = np.diag(np.square(model.sig0))
    p_hat = e_cov.copy()
    h = np.array([[1.0, 0.0, 1.0]])
    last = 0
    for tk in (3, 7, 8, 12, 19, 20):
        phi = np.array([[1.0, tk - last, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
        e_cov = phi @ e_cov @ phi.T
        p_hat = phi @ p_hat @ phi.T
        last = tk
        if tk == 20:
            break
        k = p_hat @ h.T / (h @ p_hat @ h.T + model.r_filter)
        a = np.eye(3) - k @ h
        e_cov = a @ e_cov @ a.T + k @ k.T * model.r_truth
        p_hat = a @ p_hat @ a.T + k @ k.T * model.r_filter
    np.testing.assert_allclose(out["nav_error"][-1], e_cov, rtol=1e-10)
    np.testing.assert_allclose(out["onboard"][-1], p_hat, rtol=1e-10)
    assert not np.allclose(out["nav_error"][-1], out["onboard"][-1], rtol=1e-3)


# ---------------------------------------------------------------- lunar baseline
@pytest.fixture(scope="module")
def high():
    sc = load_scenario("high")
    return sc, build_nominal(sc)


def test_flight_equals_truth_check(high):
    sc, nom = high
    res = run_lincov(sc, nominal=nom, check_consistency=True)
    assert np.max(res.consistency) <= 1e-8
    # the check is sensitive: a filter that mistunes the star-camera noise fails it
    bad = sc.with_overrides({"filter.noise_scale.star_camera": 4.0})
    res_bad = run_lincov(bad, nominal=nom, check_consistency=True)
    assert np.max(res_bad.consistency) > 1e-3


def _assert_psd(cov, name, tick):
    d = np.diag(cov)
    nz = d > 0
    sub = cov[np.ix_(nz, nz)] / np.sqrt(np.outer(d[nz], d[nz]))
    np.testing.assert_allclose(sub, sub.T, atol=1e-12, err_msg=f"{name} asymmetric at tick {tick}")
    try:
        np.linalg.cholesky(sub + 1e-9 * np.eye(sub.shape[0]))
    except np.linalg.LinAlgError:  # pragma: no cover - the assertion below reports it
        pytest.fail(f"{name} not positive semi-definite at tick {tick}")


@pytest.mark.parametrize("stress", [False, True])
def test_covariances_symmetric_positive_definite(high, stress):
    sc, nom = high
    if stress:
        # tiny measurement noise at low altitude: altimeter 1 mm, velocimeter 1 mm/s
        sc = sc.with_overrides({"sensors.altimeter.noise_m": [0.001, 5.0, 10.0],
                                "sensors.velocimeter.noise_m_per_s": 0.001})
    from lincov.engine import prepare

    nominal, sched, model, ticks = prepare(sc, nom)
    seen = []

    def check(tick, c, p_hat):
        if tick >= sched.events["pdi"] or tick % 200 == 0:
            _assert_psd(c, "C", tick)
            _assert_psd(p_hat, "P_hat", tick)
            seen.append(tick)

    propagate_covariances(model, sched, ticks, on_tick=check)
    assert len(seen) > 200


def test_budget_contributions_sum_to_total(high):
    sc, nom = high
    res = run_lincov(sc, nominal=nom, budget=True)
    total = sum(res.budget.values())
    scale = np.abs(res.nav_error).max(axis=(1, 2))[:, None, None]
    assert np.max(np.abs(total - res.nav_error) / scale) <= 1e-9
    total_d = sum(res.budget_dispersion.values())
    scale_d = np.abs(res.dispersion).max(axis=(1, 2))[:, None, None]
    assert np.max(np.abs(total_d - res.dispersion) / scale_d) <= 1e-9
    assert set(res.budget) == set(SOURCES)
    # each contribution is itself a covariance: non-negative variances
    for name, cov in res.budget.items():
        assert np.all(np.diagonal(cov, axis1=1, axis2=2) >= -1e-9 * scale[:, :, 0]), name


def test_unknown_budget_source_refused(high):
    sc, nom = high
    with pytest.raises(ValueError, match="unknown error source 'gravty'"):
        run_lincov(sc, nominal=nom, budget=("gravty",))


def test_near_site_tiers_hold_after_the_switch(high):
    """After the terrain and map tier switches the Markov driving noise follows the near
    tier: the truth terrain variance stays at the near value (not the far one)."""
    sc, nom = high
    from lincov.engine import prepare
    from lincov.model import TRUTH_IN_STRUCT
    from lunarnav.states import TRUTH

    nominal, sched, model, ticks = prepare(sc, nom)
    k_ter = TRUTH_IN_STRUCT[TRUTH.index("alt_terrain")][0]
    seen = {}

    def grab(tick, c, p_hat):
        if tick > sched.terrain_near_tick:
            seen[tick] = c[k_ter, k_ter]

    propagate_covariances(model, sched, ticks, on_tick=grab)
    near = sc.terrain_sigma(0.0) ** 2
    far = sc.terrain_sigma(np.inf) ** 2
    assert seen and near < 0.02 * far
    vals = np.array(list(seen.values()))
    assert np.all(vals <= near * (1 + 1e-4))  # far-tier memory decays as exp(-2 dt/tau)
    assert vals[-1] > 0.5 * near
