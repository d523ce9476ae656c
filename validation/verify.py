"""Model verification: each model's analytic partials against central differences.

Both engines use one measurement function per sensor and its analytic rows
(:mod:`lunarnav.models.measurements`: ``*_truth_rows`` on the 84-state truth error,
``*_nav_rows`` on the 81-state navigation error). A wrong partial does not crash anything:
LinCov simply predicts the wrong covariance, and the onboard filter mis-weights the
measurement. :func:`verify` recomputes every row by central differences of the measurement
function itself, at points along the scenario's nominal (the sensor's scheduled updates,
or the powered descent for a sensor the scenario does not schedule) and at dispersed
states drawn from the scenario's initial truth covariance, and compares them block by
block of the state layout.

Central differences: a step of 1 m in positions and map errors, 1e-2 m/s in velocities,
1e-2 m in the metre-valued biases, 1e-3 m/s in the velocimeter's, 1e-6 in everything else
(rad, scale factors, the other biases); the attitude is perturbed
multiplicatively, ``dq(dtheta) (x) q``, as the error state defines it, and the star
camera's quaternion output compared through the attitude error; one Richardson step (h and
h/2) cancels the leading truncation term. Truncation and round-off then stay below 1e-6
relative for these models at every point tried (the TRN angles near touchdown included), so
a relative error above :data:`TOLERANCE` is a wrong partial, not numerics.

The onboard navigation dynamics (:func:`flight_sw.navigation.nav_jacobian`, the 81 x 81
``F_hat`` of eqs. 46-53 that the EKF and LinCov propagate with) is checked the same way
(model ``navigation_dynamics``): central differences of
:func:`flight_sw.navigation.nav_derivative` in the error state (the attitude error's rate
from the Gibbs vector of ``q_p (x) q_0^-1``), per block row and column, at the same kind of
points with the nominal's thrust acceleration and body rate as the IMU outputs. The truth
dynamics enter LinCov inside the closed loop's assembly, whose linearization the Monte
Carlo checks in the linear limit (docs/validation.md).

``lunarnav verify [--scenario S]`` prints the table and exits 1 naming the model, the
layout, the row, the state and the point of the worst element of each failing block.
"""

from dataclasses import dataclass

import numpy as np
import pandas as pd

from flight_sw.navigation import dense_F, nav_derivative, nav_jacobian
from flight_sw.schedule import SENSORS, build_schedule
from lincov.model import truth_full_on
from lunarnav import sensors
from lunarnav.constants import GM_MOON, J2_MOON, OMEGA_MOON, R_J2_MOON
from lunarnav.frames import site_dcm
from lunarnav.model_arrays import initial_truth_covariance, scenario_arrays
from lunarnav.models import measurements as ms
from lunarnav.rotations import attitude_error, dcm_apply_into, dq_small, quat_conj, quat_mul
from lunarnav.states import NAV, NAV_FULL, TRUTH, TRUTH_FULL, nav_full_of_truth
from trajectory.design import build_nominal

__all__ = ["TOLERANCE", "SENSOR_ROWS", "verify", "Verification"]

#: Largest relative error of a block's rows (Frobenius norm of the difference over the
#: analytic rows' norm) that passes.
TOLERANCE = 1e-5


#: sensor -> (truth rows, navigation rows, extra arguments of a point, output is a quaternion),
#: from the declarations (:mod:`lunarnav.sensors`)
SENSOR_ROWS = {d.name: (*d.rows_functions(), lambda p, d=d: d.rows_args(p.rows_context()),
                        d.quat_out) for d in sensors.SENSORS}


@dataclass
class _Point:
    """A truth state (TRUTH_FULL, 85) at time ``t`` and what the measurements need there."""

    label: str
    t: float
    x: np.ndarray
    arrays: object

    @property
    def T_s_i(self):
        return site_dcm(self.t, self.arrays.site_lat, self.arrays.site_lon, OMEGA_MOON).T.copy()

    def rows_context(self):
        """The rows' context at this point (truth mounts; a missed landmark is NaN)."""
        F, tr = TRUTH_FULL, self.arrays.truth
        return ms.RowsContext(tr, tr, self.t, self.x[F["r"]].copy(), self.x[F["r_o"]].copy(),
                              self.x[F["q"]].copy(), self.T_s_i, strict=False)


def _step(layout, j):
    """The difference step of error-state component ``j``: sized to its unit against the
    measurement's magnitude (a metre-valued bias beside a 10 km range wants 1e-2 m, not
    1e-6: round-off)."""
    name = layout.names[j]
    if name.startswith(("r_o", "r_", "eps_map")):
        return 1.0
    if name.startswith(("v_", "alt_b", "alt_terrain", "trnpos_b")):
        return 1e-2
    if name.startswith("vel_b"):
        return 1e-3
    return 1e-6


def _perturb(x, layout, j, h):
    """``x`` (full layout, quaternion) moved by ``h`` along error-state component ``j``."""
    th = layout["theta"]
    xp = x.copy()
    if th.start <= j < th.stop:
        e = np.zeros(3)
        e[j - th.start] = h
        xp[th.start:th.start + 4] = quat_mul(dq_small(e), x[th.start:th.start + 4])
    else:
        xp[j if j < th.start else j + 1] += h
    return xp


def _central(fun, x, layout, j, h, extra, z0, quat_out):
    outs = []
    for s in (1.0, -1.0):
        z = fun(_perturb(x, layout, j, s * h), *extra)[0]
        outs.append(attitude_error(z, z0) if quat_out else np.atleast_1d(z))
    return (outs[0] - outs[1]) / (2.0 * h)


def central_rows(fun, x, layout, extra, quat_out=False):
    """Central-difference rows of ``fun(x_full, *extra)[0]`` over the error state of
    ``layout`` (:data:`lunarnav.states.TRUTH` or :data:`~lunarnav.states.NAV`), with one
    Richardson step (steps h and h/2: ``(4 D(h/2) - D(h)) / 3``, truncation of order h^4,
    which keeps a landmark a hundred metres away, near touchdown, within 1e-8)."""
    z0 = fun(x, *extra)[0]
    cols = []
    for j in range(layout.size):
        h = _step(layout, j)
        d1 = _central(fun, x, layout, j, h, extra, z0, quat_out)
        d2 = _central(fun, x, layout, j, h / 2.0, extra, z0, quat_out)
        cols.append((4.0 * d2 - d1) / 3.0)
    return np.array(cols).T


def _points(scenario, nominal, sensor, n_nominal, n_dispersed, rng):
    """The points of one sensor: along the nominal at its scheduled updates (or the powered
    descent), and dispersed about those."""
    arrays = scenario_arrays(scenario)
    sched = build_schedule(scenario, nominal)
    ticks = sched.meas_tick[sched.meas_sensor == SENSORS.index(sensor)]
    if ticks.size == 0:
        ev = nominal.events
        ticks = np.arange(int(round(ev["pdi"] / sched.step)),
                          int(round(ev["landing"] / sched.step)))
    pick = ticks[np.unique(np.linspace(0, ticks.size - 1, n_nominal).round().astype(int))]
    sig = np.sqrt(np.maximum(np.diag(initial_truth_covariance(scenario, nominal, "truth")), 0.0))
    out = []
    for k in pick:
        t = int(k) * sched.step
        out.append(_Point(f"nominal t = {t:.1f} s", t, truth_full_on(nominal.state_at(t)),
                          arrays))
    for i in range(n_dispersed):
        base = out[i % len(out)]
        d = sig * rng.standard_normal(TRUTH.size)
        x = base.x.copy()
        for j in range(TRUTH.size):
            x = _perturb(x, TRUTH, j, d[j])
        out.append(_Point(f"dispersed #{i + 1} about {base.label}", base.t, x, arrays))
    return out


@dataclass(frozen=True)
class Verification:
    """:func:`verify`'s result: ``table`` (pandas, one row per sensor, layout and state
    block: ``model``, ``layout``, ``block``, ``points``, ``worst_rel``, ``row``, ``state``,
    ``point``, ``ok``), the ``tolerance`` and ``skipped`` ({sensor: why})."""

    table: object
    tolerance: float
    skipped: dict

    @property
    def ok(self):
        return bool(self.table["ok"].all())

    def failures(self):
        """One line per failing block, naming the sensor, row, state and point."""
        return [f"{r.model} ({r.layout} rows): row {r.row}, state {r.state} at {r.point}: "
                f"relative error {r.worst_rel:.3g} > {self.tolerance:g} (block {r.block})"
                for r in self.table.itertuples() if not r.ok]


def _compare(h, h_fd, layout):
    """Per block of ``layout``: ``(block, rel, (row, column))``: the relative error of the
    block's rows (the difference's norm over the analytic block's norm; over the norm of
    all the rows where the analytic block is zero) and its worst element."""
    out = []
    scale_all = float(np.linalg.norm(h)) or 1.0
    for name, _ in layout.blocks:
        sl = layout[name]
        a, b = h[:, sl], h_fd[:, sl]
        diff = np.abs(b - a)
        ref = float(np.linalg.norm(a)) or scale_all
        rel = float(np.linalg.norm(b - a)) / ref
        i, k = np.unravel_index(int(np.argmax(diff)), diff.shape)
        out.append((name, rel, (int(i), sl.start + int(k))))
    return out


#: The dynamics models :func:`verify` checks beside the sensors.
DYNAMICS = ("navigation_dynamics",)


def _error_rate(xd_p, x_p, xd_0, x_0):
    """Error-state (81) derivative of a perturbed navigation state relative to a reference:
    differences of the additive states' derivatives; for the attitude the rate of the Gibbs
    vector ``2 E_v / E_4`` of ``E = q_p (x) q_0^-1``."""
    q = NAV_FULL["q"]
    out = np.empty(NAV.size)
    out[:q.start] = xd_p[:q.start] - xd_0[:q.start]
    out[NAV["theta"].stop:] = xd_p[q.stop:] - xd_0[q.stop:]
    e = quat_mul(x_p[q], quat_conj(x_0[q]))
    ed = quat_mul(xd_p[q], quat_conj(x_0[q])) + quat_mul(x_p[q], quat_conj(xd_0[q]))
    out[NAV["theta"]] = 2.0 * (ed[:3] * e[3] - e[:3] * ed[3]) / e[3] ** 2
    return out


def _nav_dynamics_check(p, nominal, step):
    """(F_hat analytic, F_hat by central differences) at point ``p``: the nominal's thrust
    acceleration (body axes) and body rate at ``p.t`` as the IMU outputs, the filter's
    Markov rates, the accelerometer in use when the nominal thrusts."""
    j = int(round(p.t / step))
    x = nav_full_of_truth(p.x)
    a_meas = np.empty(3)
    dcm_apply_into(x[NAV_FULL["q"]].copy(), nominal.a_thrust_i[j], False, a_meas)
    w_meas = np.asarray(nominal.omega_l[j], dtype=float)
    use_accel = bool(np.linalg.norm(nominal.a_thrust_i[j]) > 0.0)
    args = (a_meas, w_meas, p.arrays.filter.rate, p.arrays.filter.env_rate, GM_MOON, J2_MOON,
            R_J2_MOON, OMEGA_MOON, use_accel)
    f = dense_F(*nav_jacobian(x, *args))
    xd0 = nav_derivative(x, *args)
    cols = []
    for k in range(NAV.size):
        h = _step(NAV, k)

        def d(hh):
            pm = []
            for s in (1.0, -1.0):
                xp = _perturb(x, NAV, k, s * hh)
                pm.append(_error_rate(nav_derivative(xp, *args), xp, xd0, x))
            return (pm[0] - pm[1]) / (2.0 * hh)

        cols.append((4.0 * d(h / 2.0) - d(h)) / 3.0)
    return f, np.array(cols).T


def _dynamics_records(scenario, nominal, n_nominal, n_dispersed, rng, tolerance, check):
    step = build_schedule(scenario, nominal).step
    worst, used = {}, 0
    for p in _points(scenario, nominal, "star_camera", n_nominal, n_dispersed, rng):
        f, f_fd = check(p, nominal, step)
        used += 1
        for rname, _ in NAV.blocks:
            rows = NAV[rname]
            for block, rel, (i, k) in _compare(f[rows], f_fd[rows], NAV):
                key = (rname, block)
                if key not in worst or rel > worst[key][0]:
                    worst[key] = (rel, NAV.names[rows.start + i], NAV.names[k], p.label)
    return [{"model": "navigation_dynamics", "layout": "nav", "block": f"{r}/{c}",
             "points": used, "worst_rel": rel, "row": row, "state": state, "point": label,
             "ok": bool(rel <= tolerance)}
            for (r, c), (rel, row, state, label) in worst.items()]


def verify(scenario, nominal=None, sensors=None, n_nominal=4, n_dispersed=4, seed=0,
           tolerance=TOLERANCE, rows=None, dynamics=True, dynamics_check=None):
    """Check every sensor's analytic truth and navigation rows against central differences.

    ``sensors``: names of :data:`SENSOR_ROWS` (default all); ``rows``: a replacement of
    :data:`SENSOR_ROWS` (tests); ``dynamics``: also check the navigation dynamics
    (``dynamics_check``, a replacement of its ``(point, nominal, step) -> (F, F_fd)``, for
    tests). Points where a sensor has no measurement (a TRN
    landmark not found) are left out; a sensor left with none is in ``skipped``.
    """
    rows = SENSOR_ROWS if rows is None else rows
    nominal = build_nominal(scenario) if nominal is None else nominal
    rng = np.random.default_rng(seed)
    recs, skipped = [], {}
    for sensor in list(rows) if sensors is None else sensors:
        f_truth, f_nav, extra_of, quat_out = rows[sensor]
        worst = {}
        used = 0
        for p in _points(scenario, nominal, sensor, n_nominal, n_dispersed, rng):
            extra = extra_of(p)
            if any(np.ndim(e) and not np.all(np.isfinite(e)) for e in extra):
                continue
            z, h = f_truth(p.x, *extra)
            if not np.all(np.isfinite(z)):
                continue
            used += 1
            xn = nav_full_of_truth(p.x)
            for lay_name, layout, fun, x in (("truth", TRUTH, f_truth, p.x),
                                             ("nav", NAV, f_nav, xn)):
                h_an = fun(x, *extra)[1]
                h_fd = central_rows(fun, x, layout, extra, quat_out)
                for block, rel, (i, k) in _compare(h_an, h_fd, layout):
                    key = (lay_name, block)
                    if key not in worst or rel > worst[key][0]:
                        worst[key] = (rel, i, layout.names[k], p.label)
        if not used:
            skipped[sensor] = "no point of the nominal gives it a measurement"
            continue
        for (lay_name, block), (rel, i, state, label) in worst.items():
            recs.append({"model": sensor, "layout": lay_name, "block": block, "points": used,
                         "worst_rel": rel, "row": i, "state": state, "point": label,
                         "ok": bool(rel <= tolerance)})
    if dynamics:
        recs += _dynamics_records(scenario, nominal, n_nominal, n_dispersed, rng, tolerance,
                                  dynamics_check or _nav_dynamics_check)
    return Verification(pd.DataFrame(recs), float(tolerance), skipped)
