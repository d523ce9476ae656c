"""The import format's table, events and checks (:mod:`trajectory.importer` imports with them).

:func:`read_table` and :func:`check_table` read and check the columns; the events come
from :func:`read_events_file`, :func:`parse_events_arg` or :func:`derive_events`; the
physics checks (:func:`consistency`, :func:`check_thrust`, :func:`check_vehicle`) refuse a
table whose motion the project's models would not fly, naming the column, the time and
the value (:class:`TrajectoryImportError`); :func:`_resample` and :func:`_refly` put an
accepted table on the Monte Carlo's step grid.
"""

import dataclasses
import math
import os

import numpy as np
import pandas as pd
from numba import njit

from lunarnav.constants import G0, GM_MOON, J2_MOON, OMEGA_MOON, R_J2_MOON, RHO_MOON
from lunarnav.errors import InputError
from lunarnav.frames import moon_rotation_dcm
from lunarnav.io import read_toml
from lunarnav.models.integrators import rk4_translational
from trajectory.nominal import EVENT_NAMES, NominalTrajectory, gravity_many

#: Required columns of the import format, in order.
STATE_COLUMNS = ("t_s",
                 "r_i_x_m", "r_i_y_m", "r_i_z_m",
                 "v_i_x_mps", "v_i_y_mps", "v_i_z_mps",
                 "a_thrust_i_x_mps2", "a_thrust_i_y_mps2", "a_thrust_i_z_mps2",
                 "mass_kg")
#: Optional attitude columns (all four or none), scalar last.
ATTITUDE_COLUMNS = ("q_i_l_x", "q_i_l_y", "q_i_l_z", "q_i_l_w")
#: Thrust readings between rows.
THRUST_MODES = ("hold", "linear", "force")
#: What each reading holds between a row and the next.
THRUST_READINGS = {"hold": "the row's thrust acceleration held",
                   "linear": "the thrust acceleration linear to the next row's",
                   "force": "the row's thrust force held, the acceleration rising as the mass "
                            "falls"}
#: Default tolerance of the dynamical-consistency check: the largest unmodelled
#: acceleration (m/s^2) that the residual between consecutive rows may imply, as
#: ``max(|dv| / h, 2 |dr| / h^2)`` for an interval of ``h`` s. About 2x the J2
#: acceleration at the surface: a file flown with point-mass gravity passes, a 1 %
#: thrust scale error (about 0.02-0.04 m/s^2 in powered flight) or a unit mistake fails.
CONSISTENCY_TOLERANCE = 1.0e-3
#: Thrust magnitude (m/s^2) below which a row counts as coasting.
COAST_THRUST = 1.0e-9
#: Angle (rad) from the local vertical within which the surface-relative velocity must
#: stay from the vertical-descent event to landing (the rule deriving it).
VERTICAL_ANGLE = math.radians(1.0)
#: Lowest altitude (m, above the mean radius) a sample may have: the touchdown check.
SURFACE_TOLERANCE = 1.0


class TrajectoryImportError(InputError):
    """A trajectory file cannot be imported: the message names the column or event, the
    time and the value."""


@dataclasses.dataclass(frozen=True)
class ImportedTrajectory:
    """An imported nominal and the report of its checks (JSON-ready dict)."""

    nominal: NominalTrajectory
    report: dict


# ===================================================================== reading
def read_table(path):
    """The trajectory table of ``path`` (``.parquet``/``.pq``: Parquet, else CSV; lines
    starting with ``#`` are comments) as a pandas DataFrame."""

    path = os.fspath(path)
    if not os.path.isfile(path):
        raise TrajectoryImportError(f"{path}: no such file")
    try:
        if path.endswith((".parquet", ".pq")):
            return pd.read_parquet(path)
        return pd.read_csv(path, comment="#")
    except Exception as exc:  # noqa: BLE001 - any reader error is a bad file
        raise TrajectoryImportError(f"{path}: cannot read the table: {exc}") from None


def _fmt_t(t):
    return f"t = {t:.6g} s"


def _data_row(k):
    """The data row of 0-based sample ``k``, saying how it counts."""
    return f"data row {k + 1} (counting from 1, the header and comment lines not counted)"


def check_table(frame):
    """Arrays ``(t, r, v, a, mass, q or None)`` of a table, after the column and value checks.

    Refuses missing and extra columns, non-numeric, NaN and infinite values, a time that
    does not increase, positions, velocities and masses whose magnitude says the unit is
    wrong (km, km/s) or that lie below the surface.
    """
    cols = list(frame.columns)
    known = set(STATE_COLUMNS) | set(ATTITUDE_COLUMNS)
    for what, bad in (("missing", [c for c in STATE_COLUMNS if c not in cols]),
                      ("unknown", [str(c) for c in cols if c not in known])):
        if bad:
            raise TrajectoryImportError(
                f"{what} column{'s' if len(bad) > 1 else ''} {', '.join(bad)} (the import "
                f"format: {', '.join(STATE_COLUMNS)}, optionally {', '.join(ATTITUDE_COLUMNS)})")
    att = [c for c in ATTITUDE_COLUMNS if c in cols]
    if att and len(att) != 4:
        raise TrajectoryImportError(f"attitude columns {', '.join(att)} without "
                                    f"{', '.join(c for c in ATTITUDE_COLUMNS if c not in att)}: "
                                    "give all four or none")
    names = list(STATE_COLUMNS) + att
    data = {}
    for c in names:
        try:
            data[c] = frame[c].to_numpy(dtype=np.float64)
        except (ValueError, TypeError):
            bad = next(x for x in frame[c] if not _is_number(x))
            raise TrajectoryImportError(f"column {c}: {bad!r} is not a number") from None
    n = len(frame)
    if n < 2:
        raise TrajectoryImportError(f"the table has {n} row{'s' if n != 1 else ''}; a "
                                    "trajectory needs at least 2")
    t = data["t_s"]
    for c in names:
        bad = np.nonzero(~np.isfinite(data[c]))[0]
        if bad.size:
            k = int(bad[0])
            where = _data_row(k) if c == "t_s" or not np.isfinite(t[k]) else _fmt_t(t[k])
            raise TrajectoryImportError(f"column {c}: {data[c][k]} at {where} (values must be "
                                        "finite numbers)")
    dt = np.diff(t)
    bad = np.nonzero(dt <= 0.0)[0]
    if bad.size:
        k = int(bad[0])
        raise TrajectoryImportError(f"column t_s: time does not increase at {_data_row(k + 1)}: "
                                    f"{float(t[k + 1])!r} s after {float(t[k])!r} s")
    r = np.column_stack([data[c] for c in STATE_COLUMNS[1:4]])
    v = np.column_stack([data[c] for c in STATE_COLUMNS[4:7]])
    a = np.column_stack([data[c] for c in STATE_COLUMNS[7:10]])
    mass = data["mass_kg"]
    rn = np.linalg.norm(r, axis=1)
    k = int(np.argmin(rn))
    if rn[k] < 0.01 * RHO_MOON:
        unit = " (km instead of m?)" if 0.5e3 < rn[k] < 1.0e5 else ""
        raise TrajectoryImportError(f"columns r_i_*_m: |r| = {rn[k]:.6g} at {_fmt_t(t[k])} is "
                                    f"far inside the Moon (radius {RHO_MOON:.6g} m){unit}")
    k = int(np.argmax(rn))
    if rn[k] > 100.0 * RHO_MOON:
        raise TrajectoryImportError(f"columns r_i_*_m: |r| = {rn[k]:.6g} m at {_fmt_t(t[k])} is "
                                    "not near the Moon (Moon-centred inertial metres expected)")
    alt = rn - RHO_MOON
    k = int(np.argmin(alt))
    if alt[k] < -SURFACE_TOLERANCE:
        what = "touchdown" if k == n - 1 else "the trajectory"
        raise TrajectoryImportError(f"columns r_i_*_m: {what} below the surface: altitude "
                                    f"{alt[k]:.6g} m at {_fmt_t(t[k])} (mean radius "
                                    f"{RHO_MOON:.6g} m)")
    # velocity unit: the displacement between rows against the mean velocity times the step
    dr = np.linalg.norm(r[1:] - r[:-1], axis=1)
    vdt = np.linalg.norm(0.5 * (v[1:] + v[:-1]), axis=1) * dt
    moving = vdt > 0.0
    if np.any(moving):
        ratio = float(np.median(dr[moving] / vdt[moving]))
        if ratio > 100.0 or ratio < 0.01:
            hint = " (km/s instead of m/s?)" if 300.0 < ratio < 3000.0 else ""
            raise TrajectoryImportError(f"columns v_i_*_mps: the positions move {ratio:.4g} x the "
                                        f"distance the velocities imply between rows{hint}")
    k = int(np.argmin(mass))
    if mass[k] <= 0.0:
        raise TrajectoryImportError(f"column mass_kg: {mass[k]!r} at {_fmt_t(t[k])} (must be > 0)")
    q = None
    if att:
        q = np.column_stack([data[c] for c in ATTITUDE_COLUMNS])
        qn = np.linalg.norm(q, axis=1)
        k = int(np.argmax(np.abs(qn - 1.0)))
        if abs(qn[k] - 1.0) > 1.0e-6:
            raise TrajectoryImportError(f"columns q_i_l_*: |q| = {qn[k]:.9g} at {_fmt_t(t[k])} "
                                        "(a unit quaternion, scalar last, expected)")
        off = np.abs(qn - 1.0) > 4.0 * np.finfo(float).eps  # a written unit quaternion as is
        q[off] /= qn[off, None]
        _check_thrust_axis(t, a, q)
    return t, r, v, a, mass, q


#: Largest angle (rad) between the body x axis of the attitude columns and the thrust in
#: powered rows. The project's own attitude rule stays within 3.5 deg (its slews); a
#: quaternion of another convention (conjugated, scalar first) is off by far more.
THRUST_AXIS_ANGLE = math.radians(10.0)


def _check_thrust_axis(t, a, q):
    """Refuses attitude columns whose body x axis (the first row of the DCM, docs/
    own_lander.md "Attitude") is more than :data:`THRUST_AXIS_ANGLE` from the thrust."""
    an = np.linalg.norm(a, axis=1)
    on = an > COAST_THRUST
    if not np.any(on):
        return
    x, y, z, w = (q[on, j] for j in range(4))
    body_x = np.column_stack([w * w + x * x - y * y - z * z, 2.0 * (x * y + w * z),
                              2.0 * (x * z - w * y)])
    cos = np.sum(body_x * a[on], axis=1) / an[on]
    k = int(np.argmin(cos))
    if cos[k] < math.cos(THRUST_AXIS_ANGLE):
        ang = math.degrees(math.acos(max(-1.0, min(1.0, float(cos[k])))))
        raise TrajectoryImportError(
            f"columns q_i_l_*: the body x axis is {ang:.3g} deg from the thrust at "
            f"{_fmt_t(t[on][k])} (at most {math.degrees(THRUST_AXIS_ANGLE):g} deg): the "
            "quaternion must be scalar last and give the body axes relative to the inertial "
            "ones, body x along the thrust (docs/own_lander.md, 'Attitude', has the formula); "
            "a scalar-first or conjugated quaternion fails this")


def _is_number(x):
    try:
        float(x)
        return True
    except (TypeError, ValueError):
        return False


# ===================================================================== events
def read_events_file(path):
    """``(events, site)`` of a sidecar ``FILE.events.toml`` (s in file time; site
    ``(lat_deg, lon_deg)`` or None), or ``({}, None)`` when there is none."""
    if not os.path.isfile(path):
        return {}, None
    raw = read_toml(path, TrajectoryImportError)
    site = raw.pop("site", None)
    events = {}
    for key, val in raw.items():
        events[key] = _event_value(key, val, path)
    if site is not None:
        if (not isinstance(site, dict) or set(site) != {"latitude_deg", "longitude_deg"}
                or not all(_is_number(x) and not isinstance(x, bool) for x in site.values())):
            raise TrajectoryImportError(f"{path}: [site] holds latitude_deg and longitude_deg "
                                        "(numbers)")
        site = (float(site["latitude_deg"]), float(site["longitude_deg"]))
    return events, site


def _event_value(key, val, where):
    if key not in EVENT_NAMES:
        raise TrajectoryImportError(f"{where}: unknown event {key!r}; events: "
                                    f"{', '.join(EVENT_NAMES)}")
    if isinstance(val, bool) or not _is_number(val) or not math.isfinite(float(val)):
        raise TrajectoryImportError(f"{where}: event {key}: expected a time in s, got {val!r}")
    return float(val)


def parse_events_arg(text):
    """``"pdi=T,braking_end=T"`` (s, file time) -> ``{name: T}``."""
    out = {}
    for item in filter(None, (x.strip() for x in (text or "").split(","))):
        key, sep, val = item.partition("=")
        if not sep:
            raise TrajectoryImportError(f"--events: {item!r}: expected NAME=SECONDS")
        try:
            seconds = float(val)
        except ValueError:
            raise TrajectoryImportError(f"--events: event {key.strip()}: expected a time in s, "
                                        f"got {val.strip()!r}") from None
        out[key.strip()] = _event_value(key.strip(), seconds, "--events")
    return out


def _thrust_arcs(t, a):
    """``[(start_s, end_s), ...]``: the thrusting intervals (a row's thrust is held to the
    next row)."""
    on = np.linalg.norm(a, axis=1) > COAST_THRUST
    arcs = []
    k, n = 0, len(t)
    while k < n:
        if on[k]:
            j = k
            while j + 1 < n and on[j + 1]:
                j += 1
            arcs.append((float(t[k]), float(t[min(j + 1, n - 1)])))
            k = j + 1
        else:
            k += 1
    return arcs


def derive_events(t, r, v, a, given):
    """All events (s, file time) and one note per derived one: ``(events, notes)``.

    Rules: ``landing`` is the last sample; ``pdi`` the start of the last thrust arc;
    with two arcs or more ``deorbit`` and ``deorbit_end`` are the first arc's start and
    end, with one they are the first sample (no deorbit burn in the file);
    ``vertical_descent`` is the first sample from which the surface-relative velocity
    stays within :data:`VERTICAL_ANGLE` of the downward vertical. ``braking_end`` (the
    high gate) has no rule: it must be given.
    """
    events = dict(given)
    notes = []
    arcs = _thrust_arcs(t, a)

    def put(name, value, rule):
        if name not in events:
            events[name] = float(value)
            notes.append(f"{name} = {value:.6g} s: {rule}")

    put("landing", t[-1], "the last sample")
    if not arcs:
        raise TrajectoryImportError("columns a_thrust_i_*_mps2: the thrust is zero at every "
                                    "sample; a powered descent is expected")
    put("pdi", arcs[-1][0], "start of the last thrust arc")
    if len(arcs) >= 2:
        put("deorbit", arcs[0][0], "start of the first thrust arc")
        put("deorbit_end", arcs[0][1], "end of the first thrust arc")
    else:
        put("deorbit", t[0], "the first sample (one thrust arc: no deorbit burn in the file)")
        put("deorbit_end", events["deorbit"], "no deorbit burn in the file")
    if "vertical_descent" not in events:
        w = np.array([0.0, 0.0, OMEGA_MOON])
        v_rel = v - np.cross(w, r)
        up = r / np.linalg.norm(r, axis=1)[:, None]
        speed = np.linalg.norm(v_rel, axis=1)
        cos_down = -np.sum(v_rel * up, axis=1) / np.where(speed > 0.0, speed, 1.0)
        ok = (cos_down >= math.cos(VERTICAL_ANGLE)) | (speed == 0.0)
        bad = np.nonzero(~ok)[0]
        k = 0 if bad.size == 0 else int(bad[-1]) + 1
        if k >= len(t) - 1:
            raise TrajectoryImportError(
                "event vertical_descent: the surface-relative velocity is never within "
                f"{math.degrees(VERTICAL_ANGLE):g} deg of vertical before landing; give "
                "--events vertical_descent=T")
        put("vertical_descent", t[k], "first sample from which the surface-relative velocity "
            f"stays within {math.degrees(VERTICAL_ANGLE):g} deg of the downward vertical")
    if "braking_end" not in events:
        raise TrajectoryImportError("event braking_end (the end of braking, high gate): no rule "
                                    "derives it from the samples; give --events braking_end=T "
                                    "(s, file time) or put it in the FILE.events.toml sidecar")
    order = [e for e in EVENT_NAMES]
    for e in order:
        if not t[0] - 1e-9 <= events[e] <= t[-1] + 1e-9:
            raise TrajectoryImportError(f"event {e} = {events[e]:.6g} s lies outside the file's "
                                        f"time [{t[0]:.6g}, {t[-1]:.6g}] s")
    for e0, e1 in zip(order, order[1:]):
        strict = e0 not in ("deorbit", "deorbit_end")
        if events[e1] < events[e0] or (strict and events[e1] == events[e0]):
            raise TrajectoryImportError(f"events out of order: {e1} = {events[e1]:.6g} s "
                                        f"{'before' if events[e1] < events[e0] else 'at'} "
                                        f"{e0} = {events[e0]:.6g} s (order: "
                                        f"{', '.join(order)})")
    return events, notes


# ===================================================================== dynamics
@njit(cache=True)
def _propagate_rows(t, r, v, a, mass, mode, max_step, mu, j2, r_ref):
    """Each row's state flown to the next row's time: ``(r_pred, v_pred)`` (n-1, 3).

    RK4 substeps of at most ``max_step`` s with the project's gravity; the thrust
    acceleration at each substep's middle is the row's (``mode`` 0, hold), the linear
    interpolation to the next row's (1, linear) or the row's thrust force ``a m`` over
    the mass there, the mass varying linearly to the next row's (2, force).
    """
    n = t.shape[0]
    rp = np.empty((n - 1, 3))
    vp = np.empty((n - 1, 3))
    for k in range(n - 1):
        h = t[k + 1] - t[k]
        m = max(1, int(math.ceil(h / max_step - 1e-9)))
        hs = h / m
        rr = r[k].copy()
        vv = v[k].copy()
        for j in range(m):
            u = (j + 0.5) / m
            if mode == 1:
                ak = a[k] + u * (a[k + 1] - a[k])
            elif mode == 2:
                ak = a[k] * (mass[k] / (mass[k] + u * (mass[k + 1] - mass[k])))
            else:
                ak = a[k]
            rr, vv = rk4_translational(rr, vv, ak, hs, mu, j2, r_ref)
        rp[k] = rr
        vp[k] = vv
    return rp, vp


def _coast_intervals(a, thrust):
    """Boolean per interval between rows: no thrust over it (the row's thrust is zero, and
    with ``linear`` the next row's too). The engine is off exactly there: the file's thrust
    says so, never a residual."""
    off = np.linalg.norm(a, axis=1) <= COAST_THRUST
    return off[:-1] & off[1:] if thrust == "linear" else off[:-1]


def residuals(t, r, v, a, mass, thrust="hold", max_step=0.1):
    """Per interval between rows: ``(res, er, ev, acc)``, the unmodelled acceleration
    (m/s^2, see :data:`CONSISTENCY_TOLERANCE`), the position (m) and velocity (m/s)
    misses of each row flown to the next, and the implied acceleration vector
    ``(v_next - v_flown) / h`` (m/s^2, inertial)."""
    rp, vp = _propagate_rows(t, r, v, a, mass, THRUST_MODES.index(thrust), max_step, GM_MOON,
                             J2_MOON, R_J2_MOON)
    h = np.diff(t)
    er = np.linalg.norm(rp - r[1:], axis=1)
    ev = np.linalg.norm(vp - v[1:], axis=1)
    return np.maximum(ev / h, 2.0 * er / h ** 2), er, ev, (v[1:] - vp) / h[:, None]


def _worst(t, res, er, ev, sel):
    if not np.any(sel):
        return {"intervals": 0, "residual_mps2": 0.0, "worst_t_s": None,
                "position_residual_m": 0.0, "velocity_residual_mps": 0.0}
    k = int(np.flatnonzero(sel)[np.argmax(res[sel])])
    return {"intervals": int(sel.sum()), "residual_mps2": float(res[k]),
            "worst_t_s": float(t[k]), "position_residual_m": float(er[k]),
            "velocity_residual_mps": float(ev[k])}


def consistency(t, r, v, a, mass, thrust="hold", max_step=0.1):
    """Dynamical consistency of a table: each row flown to the next with the project's
    gravity and the given thrust.

    Returns a dict: ``worst_t_s`` (start of the worst interval, file time),
    ``residual_mps2`` there (the unmodelled acceleration it implies, see
    :data:`CONSISTENCY_TOLERANCE`), ``position_residual_m`` and ``velocity_residual_mps``
    there, the largest of each over the file, and the same worst figures over the
    coasting (``coast``) and the powered (``powered``) intervals.
    """
    res, er, ev, _ = residuals(t, r, v, a, mass, thrust, max_step)
    coast = _coast_intervals(a, thrust)
    out = _worst(t, res, er, ev, np.ones(len(res), dtype=bool))
    del out["intervals"]
    out.update({"max_position_residual_m": float(er.max()),
                "max_velocity_residual_mps": float(ev.max()),
                "coast": _worst(t, res, er, ev, coast), "powered": _worst(t, res, er, ev, ~coast)})
    return out


def rotating_frame_acceleration(r, v):
    """The Coriolis and centrifugal acceleration ``-2 w x v - w x (w x r)`` (m/s^2) that a
    trajectory written in Moon-fixed (rotating) axes shows against inertial dynamics."""
    w = np.array([0.0, 0.0, OMEGA_MOON])
    return -2.0 * np.cross(w, v) - np.cross(w, np.cross(w, r))


#: A coast residual "matches" a signature when the signature explains it to this fraction
#: (the misfit ``|acc - signature| / |acc|`` below it at the coast's failing intervals).
SIGNATURE_MATCH = 0.2


def _coast_refusal(t, r, v, a, mass, thrust, tolerance):
    """A :class:`TrajectoryImportError` naming the likely cause of a coast whose residual
    exceeds ``tolerance``: the file's axes turning with the Moon (the residual is the
    Coriolis and centrifugal acceleration), a gravity other than the project's (the
    residual is radial), or else the units or a thrust missing from the file."""
    res, er, ev, acc = residuals(t, r, v, a, mass, thrust)
    bad = _coast_intervals(a, thrust) & (res > tolerance)
    k = int(np.flatnonzero(bad)[np.argmax(res[bad])])
    mid_r, mid_v = 0.5 * (r[:-1] + r[1:]), 0.5 * (v[:-1] + v[1:])
    norm = np.linalg.norm(acc[bad], axis=1)
    rot = rotating_frame_acceleration(mid_r[bad], mid_v[bad])
    misfit_rot = float(np.median(np.linalg.norm(acc[bad] - rot, axis=1) / norm))
    up = mid_r[bad] / np.linalg.norm(mid_r[bad], axis=1)[:, None]
    radial = float(np.median(np.abs(np.sum(acc[bad] * up, axis=1)) / norm))
    g = GM_MOON / np.sum(mid_r[bad] ** 2, axis=1)
    head = (f"dynamical consistency: the coast (no thrust in the file) misses the next row by "
            f"{er[k]:.3g} m and {ev[k]:.3g} m/s after {_fmt_t(t[k])}, flown with the project's "
            f"gravity: an unmodelled acceleration of {res[k]:.3g} m/s^2 (tolerance "
            f"{tolerance:g} m/s^2) in {int(bad.sum())} coast interval"
            f"{'s' if bad.sum() > 1 else ''}. A coast is not re-flown or corrected")
    rot_k = float(np.linalg.norm(rotating_frame_acceleration(mid_r[k], mid_v[k])))
    if misfit_rot < SIGNATURE_MATCH:
        cause = (f"the residual is the Coriolis and centrifugal acceleration of Moon-fixed "
                 f"axes (-2 w x v - w x (w x r): {rot_k:.3g} m/s^2 there; it explains the "
                 f"residual to {100 * misfit_rot:.2g} %): the file looks written in a "
                 "rotating, Moon-fixed frame; the import takes Moon-centred inertial positions and velocities "
                 "(docs/own_lander.md, 'Frame')")
    elif radial > 1.0 - SIGNATURE_MATCH:
        scale = float(np.median(np.sum(acc[bad] * up, axis=1) / g))
        cause = (f"the residual is radial, {100 * scale:+.3g} % of the point-mass gravity "
                 f"(the Coriolis and centrifugal size there is only {rot_k:.3g} m/s^2): the "
                 "file was flown with another gravity than the project's (GM = "
                 f"{GM_MOON:.10g} m^3/s^2, J2 = {J2_MOON:g} at {R_J2_MOON:g} m)")
    else:
        cause = (f"the residual matches neither a rotating frame (Coriolis and centrifugal "
                 f"{rot_k:.3g} m/s^2 there) nor a gravity error (not radial): check the units "
                 "(s, m, m/s) and that the thrust is written wherever the engine fires")
    return TrajectoryImportError(f"{head}; {cause}")


def check_thrust(t, a, mass, vehicle, t_pdi):
    """Throttle history (fraction of full thrust) after the vehicle check: refuses a row
    whose thrust ``|a| m`` exceeds ``vehicle.throttle_max`` of full thrust, or is on (not
    zero) below ``vehicle.throttle_min`` of it (the engine cannot throttle that deep); a
    start or a stop, rows below the minimum next to a coast row over at most
    :data:`START_STOP_S`, is not refused: a cycle in which the engine starts or stops holds
    part of a cycle's thrust."""
    m_pdi = float(np.interp(t_pdi, t, mass))
    full = vehicle.full_thrust(m_pdi)
    throttle = np.linalg.norm(a, axis=1) * mass / full
    k = int(np.argmax(throttle))
    if throttle[k] > vehicle.throttle_max * (1.0 + 1.0e-6):
        raise TrajectoryImportError(
            f"columns a_thrust_i_*_mps2: thrust {throttle[k] * full:.6g} N (|a| = "
            f"{np.linalg.norm(a[k]):.6g} m/s^2 at {mass[k]:.6g} kg) at {_fmt_t(t[k])}, a "
            f"throttle of {100 * throttle[k]:.4g} %, exceeds "
            f"the vehicle's {vehicle.throttle_max:g} x {full:.6g} N (vehicle."
            f"initial_thrust_accel_m_per_s2 = {vehicle.initial_thrust_accel:g} at the PDI mass "
            f"{m_pdi:.6g} kg); use a scenario whose [vehicle] can fly it")
    low = _deep_throttle(t, throttle, vehicle.throttle_min * (1.0 - 1.0e-6))
    if low.size:
        k = int(low[np.argmin(throttle[low])])
        raise TrajectoryImportError(
            f"columns a_thrust_i_*_mps2: thrust {throttle[k] * full:.6g} N (|a| = "
            f"{np.linalg.norm(a[k]):.6g} m/s^2 at {mass[k]:.6g} kg) at {_fmt_t(t[k])}, a "
            f"throttle of {100 * throttle[k]:.4g} %, is below the vehicle's minimum "
            f"{vehicle.throttle_min:g} x {full:.6g} N ({low.size} engine-on sample(s) below it; "
            "vehicle.throttle_min): an engine-on row needs at least the minimum throttle, a "
            "coast row zero thrust")
    return throttle


#: Longest stretch (s) of engine-on rows below the minimum throttle next to a coast row
#: that is read as the engine starting or stopping within a sample (not refused).
START_STOP_S = 2.0


def _deep_throttle(t, throttle, limit):
    """Indices of the engine-on rows below ``limit``, but for stretches of at most
    :data:`START_STOP_S` that start or end next to an engine-off row (or the file's end)."""
    on = throttle > 0.0
    low = on & (throttle < limit)
    out = []
    k, n = 0, throttle.size
    while k < n:
        if not low[k]:
            k += 1
            continue
        j = k
        while j + 1 < n and low[j + 1]:
            j += 1
        edge = not (k > 0 and on[k - 1] and j + 1 < n and on[j + 1])
        if not edge or t[j] - t[k] > START_STOP_S:
            out.extend(range(k, j + 1))
        k = j + 1
    return np.array(out, dtype=np.int64)


#: Relative difference between the scenario's Isp and the one the nominal's mass flow
#: implies above which a nominal is refused (the thrust integrated over 0.1 s steps
#: against the mass lost: exact for the project's own nominals to about 1e-6).
ISP_TOLERANCE = 0.01


def isp_of(t, a, mass):
    """The specific impulse (s) the samples' mass flow implies, or None when the mass does
    not fall: the thrust acceleration held per row burns ``m_{k+1} = m_k exp(-|a_k| h /
    (Isp g0))`` (the project's own mass model), so ``Isp g0 = sum |a_k| h / ln(m_0 / m_n)``."""
    ratio = float(mass[0] / mass[-1])
    if not ratio > 1.0 + 1e-9:
        return None
    dv = float(np.sum(np.linalg.norm(a[:-1], axis=1) * np.diff(t)))
    return dv / (math.log(ratio) * G0)


def vehicle_of(t, a, mass, vehicle, taken=()):
    """The vehicle of a trajectory file: ``(VehicleConfig, notes)``. The mass at the first
    sample and the Isp of the mass flow come from the file (unless their scenario keys are
    in ``taken``, the ``--set`` keys); the full thrust, throttle limits and inertia from
    ``vehicle`` (the scenario's), which the file cannot say. ``notes``: ``{key: (value,
    where)}`` in written units."""
    isp = isp_of(t, a, mass)
    notes = {}
    fields = {}
    for key, attr, value, rule in (("vehicle.initial_mass_kg", "initial_mass", float(mass[0]),
                                    "the file's first sample"),
                                   ("vehicle.isp_s", "isp", isp, "the file's mass flow")):
        if value is not None and abs(value - getattr(vehicle, attr)) <= 1e-9 * value:
            value = getattr(vehicle, attr)  # the file confirms the scenario's: kept exact
        if key in taken or value is None:
            why = "--set" if key in taken else "the scenario (the file's mass does not fall)"
            notes[key] = (getattr(vehicle, attr), why)
        else:
            fields[attr] = value
            notes[key] = (value, rule)
    for key, attr in (("vehicle.initial_thrust_accel_m_per_s2", "initial_thrust_accel"),
                      ("vehicle.throttle_min", "throttle_min"),
                      ("vehicle.throttle_max", "throttle_max"),
                      ("vehicle.inertia_kg_m2", "inertia")):
        val = getattr(vehicle, attr)
        notes[key] = (list(val) if isinstance(val, tuple) else val,
                      "--set" if key in taken else "the scenario")
    return dataclasses.replace(vehicle, **fields), notes


def check_vehicle(nominal, vehicle, where):
    """The throttle history of ``nominal`` flown by ``vehicle``, after the checks that it
    can fly it: no thrust above ``throttle_max`` of full thrust (:func:`check_thrust`), the
    mass at the first sample equal to ``vehicle.initial_mass``, the Isp of the mass flow
    within :data:`ISP_TOLERANCE` of ``vehicle.isp``. ``where`` names the nominal."""
    t, m = nominal.t, nominal.mass
    if abs(float(m[0]) - vehicle.initial_mass) > 1e-9 * float(m[0]):
        raise TrajectoryImportError(
            f"vehicle.initial_mass_kg = {vehicle.initial_mass:.10g} differs from the mass of "
            f"the nominal {where} at its first sample ({float(m[0]):.10g} kg): the nominal "
            "fixes the mass (--nominal sets it; a --set of it must agree)")
    isp = isp_of(t, nominal.a_thrust_i, m)
    if isp is not None and abs(isp - vehicle.isp) > ISP_TOLERANCE * isp:
        raise TrajectoryImportError(
            f"vehicle.isp_s = {vehicle.isp:.6g} differs from the {isp:.6g} s the mass flow of "
            f"the nominal {where} implies (by more than {100 * ISP_TOLERANCE:g} %): the "
            "nominal fixes the Isp (--nominal sets it; a --set of it must agree)")
    try:
        return check_thrust(t, nominal.a_thrust_i, m, vehicle, nominal.events["pdi"])
    except TrajectoryImportError as exc:
        raise TrajectoryImportError(f"the nominal {where} cannot be flown by this vehicle: "
                                    f"{exc}") from None


# ===================================================================== resampling
def _on_grid(t, step):
    x = (t - t[0]) / step
    return bool(np.all(np.abs(x - np.round(x)) <= 1e-9 * np.maximum(1.0, x))
                and np.all(np.diff(np.round(x)) == 1))


def _resample(t, r, v, a, mass, q, step, thrust):
    """The table on the grid ``t[0] + k step`` (every k up to the last sample): cubic
    Hermite r (derivative v) and v (derivative gravity + thrust), the thrust held over each
    grid step at the file's value (``hold``), its mean over the step (``linear``) or the
    row's force over the mass at the step's middle (``force``), mass and attitude linear
    (normalized)."""
    n = int(math.floor((t[-1] - t[0]) / step + 1e-9)) + 1
    tg = t[0] + np.arange(n) * step
    k = np.clip(np.searchsorted(t, tg, side="right") - 1, 0, len(t) - 2)
    h = (t[k + 1] - t[k])[:, None]
    u = (tg - t[k])[:, None] / h
    g = gravity_many(r, GM_MOON, J2_MOON, R_J2_MOON)
    acc0 = g[k] + a[k]
    if thrust == "hold":
        acc1 = g[k + 1] + a[k]
    elif thrust == "force":
        acc1 = g[k + 1] + a[k] * (mass[k] / mass[k + 1])[:, None]
    else:
        acc1 = g[k + 1] + a[k + 1]
    h00 = 2 * u ** 3 - 3 * u ** 2 + 1
    h10 = u ** 3 - 2 * u ** 2 + u
    h01 = -2 * u ** 3 + 3 * u ** 2
    h11 = u ** 3 - u ** 2
    rg = h00 * r[k] + h10 * h * v[k] + h01 * r[k + 1] + h11 * h * v[k + 1]
    vg = h00 * v[k] + h10 * h * acc0 + h01 * v[k + 1] + h11 * h * acc1
    if thrust == "hold":
        ag = a[k]
    elif thrust == "force":
        um = np.minimum(u + 0.5 * step / h, 1.0)
        ag = a[k] * (mass[k, None] / (mass[k, None] + um * (mass[k + 1] - mass[k])[:, None]))
    else:
        tm = np.minimum(tg + 0.5 * step, t[-1])
        ag = np.column_stack([np.interp(tm, t, a[:, j]) for j in range(3)])
    mg = np.interp(tg, t, mass)
    qg = None
    if q is not None:
        q1 = q[k + 1] * np.where(np.sum(q[k] * q[k + 1], axis=1) < 0.0, -1.0, 1.0)[:, None]
        qg = q[k] + u * (q1 - q[k])
        qg /= np.linalg.norm(qg, axis=1)[:, None]
    return tg, rg, vg, ag, mg, qg


def _held_on_grid(a, mass, thrust):
    """The thrust acceleration held over each step of a file already on the grid: the row's
    (``hold``), the mean of the row's and the next (``linear``), or the row's force over
    the mean inverse mass of the step (``force``; the mass linear between rows)."""
    if thrust == "hold":
        return a
    a = a.copy()
    if thrust == "linear":
        a[:-1] = 0.5 * (a[:-1] + a[1:])
    else:
        m0, m1 = mass[:-1], mass[1:]
        same = np.abs(m0 - m1) <= 1e-12 * m0
        ratio = np.where(same, 1.0, m0 * np.log(m0 / m1) / np.where(same, 1.0, m0 - m1))
        a[:-1] *= ratio[:, None]
    return a


#: Largest thrust corrections a re-flight may make over the powered rows, as fractions of
#: the vehicle's full thrust acceleration at PDI: ``(rms, max)``. RMS 1 %: a correction
#: persisting through the powered flight at that size is a thrust the file does not have
#: (twice the default scenarios' 0.5 % 1-sigma thrust scale-factor error, and the error the
#: consistency check exists to catch), and every analysis would study the control law's
#: flight, not the file's. Max 10 %: filling in the thrust between samples gives short
#: spikes where the file's thrust jumps (3 % at a phase switch of a 1 s file); a tenth of
#: the engine at one time is a manoeuvre the file lacks.
REFLY_CORRECTION_LIMIT = (0.01, 0.10)


def _refly(t, r, v, a, step, k_r, k_v):
    """Fly the table through the project's dynamics: RK4 steps of the grid with the file's
    thrust plus, where the file's engine is on, the translational control law (eq. 63)
    with perfect navigation, tracking the file's position and velocity. A row without
    thrust stays without: a coast is flown as a coast. Returns ``(r, v, a)`` of the
    flight."""
    n = len(t)
    rf = np.empty_like(r)
    vf = np.empty_like(v)
    af = np.zeros_like(a)
    rf[0], vf[0] = r[0], v[0]
    on = np.linalg.norm(a, axis=1) > COAST_THRUST
    for k in range(n - 1):
        if on[k]:
            af[k] = a[k] + k_r * (r[k] - rf[k]) + k_v * (v[k] - vf[k])
        rf[k + 1], vf[k + 1] = rk4_translational(rf[k], vf[k], af[k], t[k + 1] - t[k],
                                                 GM_MOON, J2_MOON, R_J2_MOON)
    af[-1] = af[-2] if on[-1] else 0.0
    return rf, vf, af


# ===================================================================== the import
def site_from_position(r_i, t):
    """``(lat_deg, lon_deg)``, Moon-fixed, of the point below ``r_i`` (m) at ``t`` (s)."""
    rf = moon_rotation_dcm(float(t), OMEGA_MOON) @ np.asarray(r_i, float)
    return (math.degrees(math.asin(rf[2] / np.linalg.norm(rf))),
            math.degrees(math.atan2(rf[1], rf[0])))


def _powered_refusal(t, r, v, a, mass, thrust, tolerance, powered):
    """The refusal of a powered flight that misses its rows, with the advice that can help:
    the thrust readings under which the file passes (tried here), else ``--refly``."""
    passing = []
    for mode in THRUST_MODES:
        if mode != thrust:
            other = consistency(t, r, v, a, mass, mode)
            if max(other["coast"]["residual_mps2"], other["powered"]["residual_mps2"]) <= tolerance:
                passing.append(f"--thrust {mode} ({THRUST_READINGS[mode]}) passes")
    advice = ("; ".join(passing) if passing else
              "no other --thrust reading passes; check the units and frames "
              "(docs/own_lander.md), or --refly to fly the powered segments through the "
              "project's dynamics with the control law filling in the thrust between rows "
              "(refused when it must correct the thrust by more than "
              f"{100 * REFLY_CORRECTION_LIMIT[0]:g} % of full thrust RMS)")
    return TrajectoryImportError(
        f"dynamical consistency: flying each row to the next with the project's gravity and "
        f"the given thrust ({thrust}: {THRUST_READINGS[thrust]}) misses the next row by "
        f"{powered['position_residual_m']:.3g} m and {powered['velocity_residual_mps']:.3g} m/s "
        f"after {_fmt_t(powered['worst_t_s'])} (engine on): an unmodelled acceleration of "
        f"{powered['residual_mps2']:.3g} m/s^2, above the tolerance {tolerance:g} m/s^2. "
        f"{advice[0].upper()}{advice[1:]}")


def _refly_report(t, r, v, a, r_new, v_new, a_new, vehicle):
    """The re-flight's figures (file time): its distance from the file, the thrust
    correction on the powered rows (max, RMS, where) and the coast thrust (zero); refuses a
    correction above :data:`REFLY_CORRECTION_LIMIT` of full thrust."""
    on = np.linalg.norm(a, axis=1) > COAST_THRUST
    dr = np.linalg.norm(r_new - r, axis=1)
    dv = np.linalg.norm(v_new - v, axis=1)
    da = np.linalg.norm(a_new - a, axis=1)[on]
    k = int(np.argmax(da))
    full = float(vehicle.initial_thrust_accel)
    lim_rms, lim_max = (x * full for x in REFLY_CORRECTION_LIMIT)
    rms = float(np.sqrt(np.mean(da ** 2)))
    rep = {"max_position_difference_m": float(dr.max()),
           "max_velocity_difference_mps": float(dv.max()),
           "worst_t_s": float(t[int(np.argmax(dr))]),
           "landing_position_difference_m": float(dr[-1]),
           "max_thrust_correction_mps2": float(da[k]),
           "rms_thrust_correction_mps2": rms,
           "max_thrust_correction_t_s": float(t[on][k]),
           "thrust_correction_limits_mps2": {"rms": lim_rms, "max": lim_max},
           "powered_rows": int(on.sum()),
           "coast_rows": int((~on).sum()),
           "coast_max_thrust_mps2": float(np.abs(a_new[~on]).max()) if np.any(~on) else 0.0}
    if rms > lim_rms or da[k] > lim_max:
        what, lim, frac = (("RMS", lim_rms, REFLY_CORRECTION_LIMIT[0]) if rms > lim_rms
                           else ("max", lim_max, REFLY_CORRECTION_LIMIT[1]))
        raise TrajectoryImportError(
            f"--refly: the re-flight corrects the file's powered thrust by up to {da[k]:.3g} "
            f"m/s^2 (at {_fmt_t(t[on][k])}), RMS {rms:.3g} m/s^2: the {what} is above "
            f"{100 * frac:g} % of the vehicle's full thrust acceleration ({lim:.3g} m/s^2), a "
            "thrust the file does not have rather than the thrust between its rows; check the "
            "file's thrust and mass columns and the vehicle (vehicle."
            "initial_thrust_accel_m_per_s2)")
    return rep
