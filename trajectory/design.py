"""Reference (nominal) trajectories: deorbit burn, coast, powered descent (docs/trajectories.md).

The nominal is flown through the project's truth dynamics with every error off:
point-mass + J2 gravity (:mod:`lunarnav.models.gravity`), fixed-step RK4
(:func:`lunarnav.models.integrators.rk4_translational`) and the Moon's rotation (the
landing site and the guidance frame turn with the Moon, :mod:`lunarnav.frames`).

Timeline (``t = 0`` at the start of the deorbit burn, integer step counter, step
``DT = 0.1 s`` everywhere, one record per step):

1. Deorbit burn: retrograde (thrust along ``-v_i``) at a constant acceleration for a
   whole number of steps, from a circular orbit (so the burn point is the apolune of the
   descent orbit).
2. Coast to PDI (engine off).
3. Braking: Apollo-style quadratic guidance to high gate, fixed final time.
4. Approach: the same law to the vertical-descent gate.
5. Vertical descent: constant speed, then constant deceleration to the touchdown
   speed, tracked with a PD law on the planned profile.

Guidance (phases 3-4), in the site-centred guidance frame ``g`` (x downrange, y up,
z = x cross y, fixed to the Moon)::

    a_kin = a_T - 6 (v_T + v) / t_go + 12 (r_T - r) / t_go^2
    a_thrust = a_kin - (g - 2 w x v - w x (w x r))

with ``v`` relative to the rotating frame. For the last ``open_loop_time`` of a phase
the quadratic acceleration polynomial implied at that instant is flown open loop
(the ``1/t_go^2`` gains blow up). The braking target acceleration is the approach
law's acceleration at the high-gate target state.

Two unknowns are re-solved with J2 and rotation on so that PDI lands on its range
and altitude targets: the deorbit delta-v and the phase of the deorbit point along
the orbit (equivalently the deorbit time relative to the site's passage). The coast
duration is fixed by a Keplerian design (the time from apolune to the point of the
descent orbit at the PDI altitude, with the configured perilune as guess) and
rounded to the step grid.

The module is one recipe (about 800 lines): the guidance kernels, the attitude rule, the
two-unknown solve and the on-disk cache of its result read top to bottom in the order the
nominal is built; importing a trajectory from another tool is :mod:`trajectory.importer`.
"""

import functools
import hashlib
import math
import os

import numba
import numpy as np
from numba import njit

from lunarnav.constants import G0, GM_MOON, J2_MOON, OMEGA_MOON, R_J2_MOON, RHO_MOON
from lunarnav.frames import moon_rotation_dcm, site_fixed_dcm
from lunarnav.io import atomic_write_bytes, private_dir
from lunarnav.models.gravity import gravity_accel
from lunarnav.models.integrators import rk4_translational
from lunarnav.provenance import module_key
from lunarnav.rotations import cross
from lunarnav.scenario import ScenarioError, TrajectoryConfig, VehicleConfig, load_scenario
from trajectory.attitude import _norm, _quat_x_axis, attitude_history, site_track
from trajectory.importer import load_nominal_of
from trajectory.nominal import DT, STEPS_PER_S, NominalTrajectory, trn_regions_from_events

#: Vertical-descent PD tracking: natural frequency (rad/s) and damping ratio.
VD_OMEGA_N = 0.5
VD_ZETA = 1.0
#: Deorbit burn length margin: the burn gets ceil(margin * dv / (a_max dt)) steps, so
#: its throttle is about 1/margin of full.
DEORBIT_MARGIN = 1.05


# ============================================================== numba kernels
@njit(cache=True)
def deorbit_coast(r0_i, v0_i, m0, accel, thrust, ve, n_burn, n_coast, dt, mu, j2, r_ref):
    """Fly the retrograde deorbit burn and the coast to PDI.

    Parameters
    ----------
    r0_i, v0_i : (3,) inertial position (m) and velocity (m/s) at deorbit start
    m0 : mass at deorbit start (kg); accel : burn thrust acceleration (m/s^2, constant)
    thrust : full engine thrust (N, for the throttle); ve : exhaust speed Isp g0 (m/s)
    n_burn, n_coast : numbers of burn and coast steps of ``dt`` (s)

    Returns
    -------
    r_i, v_i, a_thrust_i : (n+1, 3); mass, throttle : (n+1,), with n = n_burn + n_coast.
    Row k holds the state at ``k dt`` and the thrust applied over ``[k dt, (k+1) dt)``
    (held constant over the RK4 step); the mass follows the rocket equation for the
    applied acceleration, ``m_{k+1} = m_k exp(-|a_k| dt / ve)``.
    """
    n = n_burn + n_coast
    r = np.empty((n + 1, 3))
    v = np.empty((n + 1, 3))
    a = np.zeros((n + 1, 3))
    m = np.empty(n + 1)
    thr = np.zeros(n + 1)
    r[0] = r0_i
    v[0] = v0_i
    m[0] = m0
    for k in range(n):
        if k < n_burn:
            a[k] = -accel * v[k] / _norm(v[k])
            thr[k] = accel * m[k] / thrust
            m[k + 1] = m[k] * math.exp(-accel * dt / ve)
        else:
            m[k + 1] = m[k]
        rn, vn = rk4_translational(r[k], v[k], a[k], dt, mu, j2, r_ref)
        r[k + 1] = rn
        v[k + 1] = vn
    return r, v, a, m, thr


@njit(cache=True)
def quadratic_guidance(r_g, v_g, r_t, v_t, a_t, t_go):
    """Kinematic acceleration of the quadratic guidance law (docs/model_reference.md, "Reference trajectories").

    ``a = a_T - 6 (v_T + v) / t_go + 12 (r_T - r) / t_go^2``; all (3,) in the guidance
    frame (m, m/s, m/s^2), ``t_go`` (s) > 0.
    """
    return a_t - 6.0 * (v_t + v_g) / t_go + 12.0 * (r_t - r_g) / (t_go * t_go)


@njit(cache=True)
def quadratic_coefficients(r_g, v_g, r_t, v_t, a_t, t_go):
    """Jerk ``j`` and snap ``s`` of the quadratic-acceleration polynomial through the state.

    With ``tau = t - t_f``, ``a(tau) = a_T + j tau + s tau^2 / 2`` and the matching
    ``v``, ``r`` reach (r_T, v_T, a_T) at ``tau = 0`` and pass through (r_g, v_g) at
    ``tau = -t_go``; ``a(-t_go)`` equals :func:`quadratic_guidance`.
    """
    big_t = t_go
    aa = r_g - r_t + v_t * big_t - 0.5 * a_t * big_t * big_t
    bb = v_g - v_t + a_t * big_t
    j = -24.0 * (aa + 0.25 * bb * big_t) / big_t ** 3
    s = (3.0 * j * big_t * big_t - 6.0 * bb) / big_t ** 3
    return j, s


@njit(cache=True)
def powered_descent(r0_i, v0_i, m0, t0, thrust, ve, dt, mu, j2, r_ref, omega_moon,
                    t_f_g, rs_f, n_brake, n_app, n_ol, target_brake, target_app,
                    n_vd, vd_h0, vd_v0, vd_t1, vd_acc, kp, kd, thr_min, thr_max):
    """Fly braking, approach and vertical descent from PDI to touchdown.

    Parameters
    ----------
    r0_i, v0_i : (3,) inertial state at PDI (m, m/s); m0 : mass at PDI (kg)
    t0 : PDI time (s from deorbit start, Moon rotation angle ``omega_moon t``)
    thrust : full thrust (N); ve : exhaust speed (m/s); dt : step (s)
    t_f_g : (3, 3) DCM Moon-fixed -> guidance frame (rows x, y, z of ``g``)
    rs_f : (3,) landing-site position, Moon-fixed (m)
    n_brake, n_app : phase lengths (steps); n_ol : open-loop steps at the end of each
    target_brake, target_app : (3, 3) rows r_T, v_T, a_T in the guidance frame
    n_vd : vertical-descent steps; vd_h0 (m), vd_v0 (m/s, downward speed), vd_t1 (s,
    constant-speed part), vd_acc (m/s^2, net deceleration); kp (1/s^2), kd (1/s)
    thr_min, thr_max : throttle limits (fraction of full thrust)

    Returns
    -------
    r_i, v_i, a_thrust_i : (n+1, 3); mass, throttle : (n+1,); n_sat : number of steps
    on a throttle limit. The last row (touchdown) repeats the last thrust command.
    """
    n = n_brake + n_app + n_vd
    r = np.empty((n + 1, 3))
    v = np.empty((n + 1, 3))
    a = np.zeros((n + 1, 3))
    m = np.empty(n + 1)
    thr = np.zeros(n + 1)
    r[0] = r0_i
    v[0] = v0_i
    m[0] = m0
    w_i = np.zeros(3)
    w_i[2] = omega_moon
    jerk = np.zeros(3)
    snap = np.zeros(3)
    n_sat = 0
    for k in range(n):
        t = t0 + k * dt
        t_i_f = moon_rotation_dcm(t, omega_moon)
        t_i_g = t_f_g @ t_i_f
        r_site = t_i_f.T @ rs_f
        r_g = t_i_g @ (r[k] - r_site)
        rc_g = t_i_g @ r[k]
        v_g = t_i_g @ (v[k] - cross(w_i, r[k]))
        w_g = t_i_g @ w_i
        g_g = t_i_g @ gravity_accel(r[k], mu, j2, r_ref)
        g_eff = g_g - 2.0 * cross(w_g, v_g) - cross(w_g, cross(w_g, rc_g))
        if k < n_brake + n_app:
            if k < n_brake:
                kk = k
                nph = n_brake
                tgt = target_brake
            else:
                kk = k - n_brake
                nph = n_app
                tgt = target_app
            t_go = (nph - kk) * dt
            if nph - kk > n_ol:
                a_kin = quadratic_guidance(r_g, v_g, tgt[0], tgt[1], tgt[2], t_go)
            else:
                if nph - kk == n_ol:
                    jerk, snap = quadratic_coefficients(r_g, v_g, tgt[0], tgt[1], tgt[2], t_go)
                tau = -t_go
                a_kin = tgt[2] + jerk * tau + 0.5 * snap * tau * tau
        else:
            tau = (k - n_brake - n_app) * dt
            if tau <= vd_t1:
                yp = vd_h0 - vd_v0 * tau
                vyp = -vd_v0
            else:
                s = tau - vd_t1
                yp = vd_h0 - vd_v0 * vd_t1 - vd_v0 * s + 0.5 * vd_acc * s * s
                vyp = -vd_v0 + vd_acc * s
            # profile acceleration averaged over the step (the switch may fall inside it)
            ayp = vd_acc * min(max((tau + dt - vd_t1) / dt, 0.0), 1.0)
            a_kin = np.empty(3)
            a_kin[0] = -kp * r_g[0] - kd * v_g[0]
            a_kin[1] = ayp + kp * (yp - r_g[1]) + kd * (vyp - v_g[1])
            a_kin[2] = -kp * r_g[2] - kd * v_g[2]
        a_g = a_kin - g_eff
        acc = _norm(a_g)
        throttle = acc * m[k] / thrust
        if throttle > thr_max:
            a_g = a_g * (thr_max / throttle)
            throttle = thr_max
            n_sat += 1
        elif throttle < thr_min:
            a_g = a_g * (thr_min / throttle)
            throttle = thr_min
            n_sat += 1
        acc = _norm(a_g)
        a[k] = t_i_g.T @ a_g
        thr[k] = throttle
        m[k + 1] = m[k] * math.exp(-acc * dt / ve)
        rn, vn = rk4_translational(r[k], v[k], a[k], dt, mu, j2, r_ref)
        r[k + 1] = rn
        v[k + 1] = vn
    a[n] = a[n - 1]
    thr[n] = thr[n - 1] * m[n] / m[n - 1]
    return r, v, a, m, thr, n_sat


# ============================================================== configuration
def default_configs(name):
    """The design (docs/model_reference.md, "Reference trajectories") of the ``"high"`` or ``"low"`` nominal, SI units.

    Returns ``(TrajectoryConfig, VehicleConfig)``, equal to the shipped ``high`` / ``low``
    scenarios' tables (kept for tests and for use without scenario files). The nominal
    does not depend on the vehicle mass and inertia, only on the thrust acceleration.
    """
    common = dict(orbit_altitude=100.0e3, site_latitude=0.0, site_longitude=0.0,
                  orbit_inclination=0.0, touchdown_speed=1.0, open_loop_time=2.0,
                  trn_region_duration=60.0)
    if name == "high":
        traj = TrajectoryConfig(
            name="high", perilune_altitude=16.79e3, pdi_range=300.0e3, pdi_altitude=17.0e3,
            braking_duration=298.3, high_gate_range=5.0e3, high_gate_altitude=5.85e3,
            high_gate_velocity=(232.2, -68.7), approach_duration=55.8,
            vd_gate_altitude=3.0e3, vd_gate_velocity=(0.0, -35.0),
            vd_gate_acceleration=(0.0, 0.0), vd_deceleration=2.0, **common)
        accel = 4.40
    elif name == "low":
        traj = TrajectoryConfig(
            name="low", perilune_altitude=18.98e3, pdi_range=312.0e3, pdi_altitude=19.2e3,
            braking_duration=158.5, high_gate_range=99.6e3, high_gate_altitude=16.18e3,
            high_gate_velocity=(1002.4, -57.4), approach_duration=195.5,
            vd_gate_altitude=200.0, vd_gate_velocity=(0.0, -23.0),
            vd_gate_acceleration=(-5.32, 1.53), vd_deceleration=1.32, **common)
        accel = 4.25
    else:
        raise ScenarioError(f"unknown trajectory {name!r}: expected 'high' or 'low'")
    veh = VehicleConfig(isp=450.0, initial_thrust_accel=accel, throttle_min=0.15,
                        throttle_max=1.0, initial_mass=36000.0,
                        inertia=(1.2e5, 1.5e5, 1.5e5), throttle_saturation=False)
    return traj, veh


def _configs_of(scenario_or_configs):
    """(TrajectoryConfig, VehicleConfig) from a scenario object, a pair, or a name/path."""
    obj = scenario_or_configs
    if isinstance(obj, str):
        obj = load_scenario(obj)
    if hasattr(obj, "trajectory") and hasattr(obj, "vehicle"):
        return obj.trajectory, obj.vehicle
    if isinstance(obj, tuple) and len(obj) == 2:
        return obj[0], obj[1]
    raise TypeError("build_nominal expects a scenario (with .trajectory and .vehicle), "
                    "a (TrajectoryConfig, VehicleConfig) pair or a scenario name")


def _steps(duration, what):
    n = int(round(duration / DT))
    if n <= 0:
        raise ScenarioError(f"trajectory.{what} = {duration} s must be at least one {DT} s step")
    return n


def _validate(traj, veh):
    if not 0.0 < traj.pdi_altitude < traj.orbit_altitude:
        raise ScenarioError("trajectory.pdi_altitude must lie between 0 and orbit_altitude")
    if not 0.0 < traj.perilune_altitude <= traj.pdi_altitude:
        raise ScenarioError("trajectory.perilune_altitude must be positive and not above "
                            "pdi_altitude (PDI is reached before perilune)")
    if traj.vd_gate_velocity[1] >= 0.0:
        raise ScenarioError("trajectory.vd_gate_velocity must point down (negative up part)")
    if not 0.0 < traj.touchdown_speed < -traj.vd_gate_velocity[1]:
        raise ScenarioError("trajectory.touchdown_speed must be positive and below the "
                            "vertical-descent gate speed")
    if traj.vd_deceleration <= 0.0:
        raise ScenarioError("trajectory.vd_deceleration must be positive")
    if not 0.0 <= veh.throttle_min < veh.throttle_max:
        raise ScenarioError("vehicle.throttle_min must be below vehicle.throttle_max")
    lat = traj.site_latitude
    inc = traj.orbit_inclination
    if math.sin(inc) < 1e-9 and abs(lat) > 1e-9:
        raise ScenarioError("an equatorial orbit cannot fly over a site off the equator")
    if abs(lat) > min(inc, math.pi - inc) + 1e-12 and math.sin(inc) >= 1e-9:
        raise ScenarioError("trajectory.site_latitude exceeds the orbit inclination: "
                            "the ground track never passes over the site")


def _vertical_descent_profile(traj):
    """Grid-aligned vertical descent: (n_steps, t1, deceleration, touchdown speed).

    The configured profile (gate speed ``v0`` down from ``h0``, constant speed for
    ``t1``, then constant deceleration ``a`` to the touchdown speed ``v_td``) lasts
    ``T = h0/v0 + (v0 - v_td)^2 / (2 a v0)``. ``T`` is rounded to the step grid and:

    * with a constant-speed part of at least 1 s, ``a`` is re-solved (``v_td`` kept);
    * otherwise (pure deceleration from the gate, the low trajectory) ``t1 = 0`` and
      ``a`` and ``v_td`` are re-solved from ``h0 = v0 T - a T^2 / 2``.

    The changes are below 1 % of ``a`` (high) and 5 % of ``v_td`` (low).
    """
    h0 = traj.vd_gate_altitude
    v0 = -traj.vd_gate_velocity[1]
    vtd = traj.touchdown_speed
    acc = traj.vd_deceleration
    h_dec = (v0 * v0 - vtd * vtd) / (2.0 * acc)
    if h_dec > h0 * (1.0 + 1e-9) and (h_dec - h0) / v0 > 0.5:
        raise ScenarioError("trajectory.vd_deceleration is too small to reach the touchdown "
                            "speed from the vertical-descent gate")
    t1 = (h0 - h_dec) / v0
    t_total = t1 + (v0 - vtd) / acc
    n = int(round(t_total / DT))
    t_grid = n * DT
    if t1 >= 1.0:
        acc_grid = (v0 - vtd) ** 2 / (2.0 * v0 * (t_grid - h0 / v0))
        t1_grid = t_grid - (v0 - vtd) / acc_grid
        vtd_grid = vtd
    else:
        acc_grid = 2.0 * (v0 * t_grid - h0) / t_grid ** 2
        vtd_grid = v0 - acc_grid * t_grid
        t1_grid = 0.0
        if not 0.0 < vtd_grid < v0:
            raise ScenarioError("the vertical descent cannot be fitted to the step grid")
    return n, t1_grid, acc_grid, vtd_grid


def _guidance_point(range_m, alt_m, v_h, v_v):
    """Guidance-frame position and velocity of a gate given by surface range and altitude."""
    phi = range_m / RHO_MOON
    rad = RHO_MOON + alt_m
    r = np.array([-rad * math.sin(phi), rad * math.cos(phi) - RHO_MOON, 0.0])
    e_h = np.array([math.cos(phi), math.sin(phi), 0.0])
    e_up = np.array([-math.sin(phi), math.cos(phi), 0.0])
    return r, v_h * e_h + v_v * e_up


def _orbit_normal(lat, lon_i, inc):
    """Unit orbit normal (inertial) of an ascending pass over a site at inertial longitude lon_i."""
    si = math.sin(inc)
    if si < 1e-9:
        return np.array([0.0, 0.0, 1.0 if math.cos(inc) > 0.0 else -1.0])
    x = -math.cos(inc) * math.tan(lat) / si
    node = lon_i + math.asin(max(-1.0, min(1.0, x)))
    return np.array([si * math.sin(node), -si * math.cos(node), math.cos(inc)])


def _great_circle(r_i, s_i):
    c = np.cross(r_i, s_i)
    return RHO_MOON * math.atan2(np.linalg.norm(c), float(np.dot(r_i, s_i)))


class _Design:
    """Everything fixed before the numerical solve (Keplerian design and geometry)."""

    def __init__(self, traj, veh):
        _validate(traj, veh)
        self.traj = traj
        self.veh = veh
        self.ve = veh.isp * G0
        mu = GM_MOON
        r0 = RHO_MOON + traj.orbit_altitude
        rp = RHO_MOON + traj.perilune_altitude
        sma = 0.5 * (r0 + rp)
        self.r0 = r0
        self.v_circ = math.sqrt(mu / r0)
        self.dv_guess = self.v_circ - math.sqrt(mu * (2.0 / r0 - 1.0 / sma))
        # burn: whole number of steps, throttle near 1/margin of full
        a_pdi = veh.initial_thrust_accel
        self.a_full0_guess = a_pdi * math.exp(-self.dv_guess / self.ve)
        self.n_burn = int(math.ceil(DEORBIT_MARGIN * self.dv_guess / (self.a_full0_guess * DT)))
        t_burn = self.n_burn * DT
        # apolune -> PDI altitude on the descent ellipse (before perilune)
        ecc = (r0 - rp) / (r0 + rp)
        p = sma * (1.0 - ecc * ecc)
        r_pdi = RHO_MOON + traj.pdi_altitude
        cos_nu = min(1.0, (p / r_pdi - 1.0) / ecc)
        nu = -math.acos(cos_nu)
        ecc_anom = 2.0 * math.atan(math.sqrt((1.0 - ecc) / (1.0 + ecc)) * math.tan(0.5 * nu))
        mean = (ecc_anom - ecc * math.sin(ecc_anom)) % (2.0 * math.pi)
        t_from_apo = (mean - math.pi) / math.sqrt(mu / sma ** 3)
        self.nu_pdi_design = nu
        self.n_coast = int(round((0.5 * t_burn + t_from_apo - t_burn) / DT))
        self.k_pdi = self.n_burn + self.n_coast
        self.t_pdi = self.k_pdi / STEPS_PER_S
        # powered phases
        self.n_brake = _steps(traj.braking_duration, "braking_duration")
        self.n_app = _steps(traj.approach_duration, "approach_duration")
        self.n_ol = int(round(traj.open_loop_time / DT))
        self.n_vd, self.vd_t1, self.vd_acc, self.vd_vtd = _vertical_descent_profile(traj)
        self.t_land = (self.k_pdi + self.n_brake + self.n_app + self.n_vd) / STEPS_PER_S
        # geometry: site (Moon-fixed), orbit plane through the site at landing
        lat, lon = traj.site_latitude, traj.site_longitude
        t_fs = site_fixed_dcm(lat, lon)
        self.rs_f = t_fs[0] * RHO_MOON
        t_if_land = moon_rotation_dcm(self.t_land, OMEGA_MOON)
        e1 = t_if_land.T @ t_fs[0]
        lon_i = math.atan2(e1[1], e1[0])
        self.normal = _orbit_normal(lat, lon_i, traj.orbit_inclination)
        self.e1 = e1 - np.dot(e1, self.normal) * self.normal
        self.e1 /= np.linalg.norm(self.e1)
        self.e2 = np.cross(self.normal, self.e1)
        # guidance frame: y up at the site, x the ground-track direction, z = x cross y
        up_f = t_fs[0]
        d_f = t_if_land @ self.e2
        x_g = d_f - np.dot(d_f, up_f) * up_f
        x_g /= np.linalg.norm(x_g)
        self.t_f_g = np.array([x_g, up_f, np.cross(x_g, up_f)])
        # guidance targets
        hg_r, hg_v = _guidance_point(traj.high_gate_range, traj.high_gate_altitude,
                                     traj.high_gate_velocity[0], traj.high_gate_velocity[1])
        vd_r = np.array([0.0, traj.vd_gate_altitude, 0.0])
        vd_v = np.array([traj.vd_gate_velocity[0], traj.vd_gate_velocity[1], 0.0])
        vd_a = np.array([traj.vd_gate_acceleration[0], traj.vd_gate_acceleration[1], 0.0])
        hg_a = quadratic_guidance(hg_r, hg_v, vd_r, vd_v, vd_a, float(traj.approach_duration))
        self.target_brake = np.array([hg_r, hg_v, hg_a])
        self.target_app = np.array([vd_r, vd_v, vd_a])
        # phase of the deorbit point: site angle at PDI minus PDI range minus travel
        s_pdi = moon_rotation_dcm(self.t_pdi, OMEGA_MOON).T @ t_fs[0]
        site_ang = math.atan2(np.dot(s_pdi, self.e2), np.dot(s_pdi, self.e1))
        travel = math.pi + nu + self.v_circ * 0.5 * t_burn / r0
        self.alpha_guess = site_ang - traj.pdi_range / RHO_MOON - travel

    def initial_state(self, alpha):
        c, s = math.cos(alpha), math.sin(alpha)
        r = self.r0 * (c * self.e1 + s * self.e2)
        v = self.v_circ * (-s * self.e1 + c * self.e2)
        return r, v

    def burn(self, dv):
        """Deorbit thrust acceleration (m/s^2) for ``dv`` and the full thrust (N).

        The burn holds a constant acceleration ``dv / (n_burn dt)`` (the throttle
        falls by ~0.4 % as the mass drops), so the mass at PDI is exactly
        ``m0 exp(-dv / ve)`` and full thrust gives ``initial_thrust_accel`` there.
        """
        m_pdi = self.veh.initial_mass * math.exp(-dv / self.ve)
        return dv / (self.n_burn * DT), self.veh.initial_thrust_accel * m_pdi

    def coast(self, x):
        dv, alpha = x
        r0, v0 = self.initial_state(alpha)
        accel, thrust = self.burn(dv)
        return deorbit_coast(r0, v0, self.veh.initial_mass, accel, thrust, self.ve,
                             self.n_burn, self.n_coast, DT, GM_MOON, J2_MOON, R_J2_MOON)

    def pdi_residual(self, x):
        r, v, _, _, _ = self.coast(x)
        s_i = moon_rotation_dcm(self.t_pdi, OMEGA_MOON).T @ self.rs_f
        rng = _great_circle(r[-1], s_i)
        alt = np.linalg.norm(r[-1]) - RHO_MOON
        return np.array([(rng - self.traj.pdi_range) / 1.0e3,
                         (alt - self.traj.pdi_altitude) / 1.0e3])


def _cache_dir():
    """Folder of the on-disk nominal cache: ``$LUNARNAV_CACHE_DIR`` (empty: no disk cache),
    else ``$XDG_CACHE_HOME/lunarnav`` or ``~/.cache/lunarnav``."""
    env = os.environ.get("LUNARNAV_CACHE_DIR")
    if env is not None:
        return env or None
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "lunarnav")


def _cache_key(traj, veh):
    """Hash of the configs, the sources this module can reach
    (:func:`lunarnav.provenance.module_key`) and the numerical packages' versions."""

    h = hashlib.sha256(repr((traj, veh)).encode())
    h.update(f"{module_key('trajectory.design')} {np.__version__} {numba.__version__}".encode())
    return h.hexdigest()[:40]


def _load_disk(traj, veh):
    """(nominal or None, cache file path or None): the on-disk cache entry of the configs.

    An entry is plain data (:meth:`NominalTrajectory.from_npz`, never unpickled); one
    that does not read back as a nominal of these configs is a miss."""
    folder = _cache_dir()
    if folder is None:
        return None, None
    path = os.path.join(folder, f"nominal-{_cache_key(traj, veh)}.npz")
    try:
        nom = NominalTrajectory.from_npz(path)
        if nom.config == traj and nom.vehicle == veh:
            return nom, path
    except (OSError, ValueError, TypeError):
        pass
    return None, path


@functools.lru_cache(maxsize=4)
def _build_cached(traj, veh, code):
    """The nominal from the on-disk cache when a valid entry exists, else flown and stored
    (``code``: the key of the sources this module reaches, part of the in-process key as of
    the disk key)."""
    nom, path = _load_disk(traj, veh)
    if nom is not None:
        return nom
    nom = _fly(traj, veh)
    if path is not None:
        try:
            private_dir(os.path.dirname(path))
            atomic_write_bytes(path, nom.to_npz_bytes())
        except OSError:
            pass  # a read-only cache folder only costs the rebuild
    return nom


def _fly(traj, veh):
    from scipy.optimize import fsolve  # here: a cached nominal needs no scipy import

    des = _Design(traj, veh)
    x0 = np.array([des.dv_guess, des.alpha_guess])
    sol, info, ier, msg = fsolve(des.pdi_residual, x0, full_output=True, xtol=1e-12)
    res = des.pdi_residual(sol)
    if ier != 1 or np.max(np.abs(res)) > 1e-3:
        raise RuntimeError(f"PDI targeting did not converge for {traj.name!r}: {msg} "
                           f"(residual {res * 1e3} m)")
    _, thrust = des.burn(sol[0])
    r_c, v_c, a_c, m_c, thr_c = des.coast(sol)
    throttle = float(np.max(thr_c))
    if throttle > veh.throttle_max or np.min(thr_c[:des.n_burn]) < veh.throttle_min:
        raise ScenarioError(f"the deorbit burn needs throttle up to {throttle:.3f}, outside "
                            "the vehicle's throttle range")
    kp = VD_OMEGA_N ** 2
    kd = 2.0 * VD_ZETA * VD_OMEGA_N
    r_p, v_p, a_p, m_p, thr_p, n_sat = powered_descent(
        r_c[-1].copy(), v_c[-1].copy(), m_c[-1], des.t_pdi, thrust, des.ve, DT, GM_MOON,
        J2_MOON, R_J2_MOON, OMEGA_MOON, des.t_f_g, des.rs_f, des.n_brake, des.n_app,
        des.n_ol, des.target_brake, des.target_app, des.n_vd, traj.vd_gate_altitude,
        -traj.vd_gate_velocity[1], des.vd_t1, des.vd_acc, kp, kd, veh.throttle_min,
        veh.throttle_max)
    r_i = np.vstack([r_c[:-1], r_p])
    v_i = np.vstack([v_c[:-1], v_p])
    a_i = np.vstack([a_c[:-1], a_p])
    mass = np.concatenate([m_c[:-1], m_p])
    thr = np.concatenate([thr_c[:-1], thr_p])
    n = r_i.shape[0]
    t = np.arange(n) / STEPS_PER_S
    k_pdi = des.k_pdi
    k_vd = k_pdi + des.n_brake + des.n_app
    q, omega, jumps, jump_angles = attitude_history(
        t, r_i, v_i, a_i, des.n_burn, k_pdi, (k_pdi + des.n_brake, k_vd), -des.t_f_g[2])
    r_site = site_track(t, des.rs_f)
    events = {
        "deorbit": 0.0,
        "deorbit_end": des.n_burn / STEPS_PER_S,
        "pdi": k_pdi / STEPS_PER_S,
        "braking_end": (k_pdi + des.n_brake) / STEPS_PER_S,
        "vertical_descent": (k_pdi + des.n_brake + des.n_app) / STEPS_PER_S,
        "landing": (n - 1) / STEPS_PER_S,
    }
    dv_deorbit = float(np.sum(np.linalg.norm(a_c[:des.n_burn], axis=1)) * DT)
    dv_powered = float(np.sum(np.linalg.norm(a_p[:-1], axis=1)) * DT)
    x_axis = np.array([_quat_x_axis(qk) for qk in q[k_pdi:]])
    a_dir = a_i[k_pdi:] / np.linalg.norm(a_i[k_pdi:], axis=1)[:, None]
    misalign = np.arccos(np.clip(np.sum(x_axis * a_dir, axis=1), -1.0, 1.0))
    info = {
        "step_s": DT,
        "deorbit_dv_mps": dv_deorbit,
        "deorbit_max_throttle": throttle,
        "deorbit_duration_s": des.n_burn / STEPS_PER_S,
        "deorbit_phase_rad": float(sol[1]),
        "coast_duration_s": des.n_coast / STEPS_PER_S,
        "powered_dv_mps": dv_powered,
        "mass_ratio_powered": float(mass[-1] / mass[k_pdi]),
        "mass_ratio_total": float(mass[-1] / mass[0]),
        "full_thrust_n": float(thrust),
        "throttle_saturated_steps": int(n_sat),
        "vd_deceleration_mps2": float(des.vd_acc),
        "vd_constant_speed_s": float(des.vd_t1),
        "vd_touchdown_speed_mps": float(des.vd_vtd),
        "attitude_switches": [{"t_s": float(t[j]), "jump_rad": float(ang)}
                              for j, ang in zip(jumps, jump_angles)],
        "max_thrust_attitude_offset_rad": float(np.max(misalign)),
    }
    nom = NominalTrajectory(
        t=t, r_i=r_i, v_i=v_i, a_thrust_i=a_i, q_i_l=q, omega_l=omega, mass=mass,
        throttle=thr, r_site_i=r_site, events=events,
        trn_regions=trn_regions_from_events(events, traj.trn_region_duration),
        config=traj, vehicle=veh, info=info)
    return nom


def cached_nominal(scenario_or_configs):
    """The nominal of a scenario if it is in the on-disk cache, else None (nothing flown)."""
    if getattr(scenario_or_configs, "nominal_file", None):
        return load_nominal_of(scenario_or_configs)
    traj, veh = _configs_of(scenario_or_configs)
    return _load_disk(traj, veh)[0]


def build_nominal(scenario_or_configs):
    """Fly the nominal trajectory of a scenario (cached per configuration in-process).

    Parameters
    ----------
    scenario_or_configs : a scenario object (``.trajectory``, ``.vehicle``), a
        ``(TrajectoryConfig, VehicleConfig)`` pair, or a scenario name/path for
        :func:`lunarnav.scenario.load_scenario`.

    Returns
    -------
    NominalTrajectory (read-only arrays; the same object for equal configurations). A
    scenario with a ``[nominal]`` file flies that file instead
    (:func:`trajectory.importer.load_nominal_of`).
    Flown nominals are also kept on disk (:func:`_cache_dir`), keyed by the configs and a
    hash of the code that flies them, so a second invocation loads instead of flying.
    """
    if isinstance(scenario_or_configs, str):
        scenario_or_configs = load_scenario(scenario_or_configs)
    if getattr(scenario_or_configs, "nominal_file", None):
        return load_nominal_of(scenario_or_configs)
    traj, veh = _configs_of(scenario_or_configs)
    if not isinstance(traj, TrajectoryConfig) or not isinstance(veh, VehicleConfig):
        raise TypeError("build_nominal needs a TrajectoryConfig and a VehicleConfig")
    return _build_cached(traj, veh, module_key("trajectory.design"))
