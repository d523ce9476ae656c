"""Reference trajectories from other tools: import, checks, export (docs/own_lander.md).

The import format is a table (CSV or Parquet), one row per sample, SI units and the
project's frames (docs/conventions.md):

========================================  ===============================================
column                                    meaning
========================================  ===============================================
``t_s``                                   time (s), strictly increasing, any spacing;
                                          t = 0 when Moon-fixed and inertial axes coincide
``r_i_x_m``, ``r_i_y_m``, ``r_i_z_m``     position, Moon-centred inertial
``v_i_x_mps`` ...                         velocity, inertial
``a_thrust_i_x_mps2`` ...                 commanded thrust (non-gravitational)
                                          acceleration, inertial
``mass_kg``                               vehicle mass
``q_i_l_x`` ... ``q_i_l_w`` (optional)    body attitude, scalar last; when absent, the
                                          project's attitude rule derives it
========================================  ===============================================

The thrust acceleration of a row is held until the next row (``--thrust hold``, the
project's own convention) or varies linearly to the next row's (``--thrust linear``).
Events (:data:`trajectory.nominal.EVENT_NAMES`, s in the file's time) come from the
caller or from a sidecar ``FILE.events.toml``; the missing ones are derived where a rule
exists (:func:`derive_events`). Every check runs before anything is written and refuses
with the column, the time and the value (:class:`TrajectoryImportError`).

The imported nominal is resampled onto the Monte Carlo's step grid (0.1 s) when the file
is on another grid, its time shifted to start at 0 (the Moon's rotation at the file's
first sample then goes into the site longitude: every Moon-fixed quantity the models use
is the site, the gravity field being symmetric about the spin axis), and written in the
project's own format (:meth:`NominalTrajectory.to_csv`) with a scenario that flies it.
"""

import dataclasses
import io
import json
import math
import os

import numpy as np
import pandas as pd

from lunarnav.constants import OMEGA_MOON, RHO_MOON
from lunarnav.frames import moon_rotation_dcm, site_fixed_dcm
from lunarnav.io import atomic_write_bytes, atomic_write_json, atomic_write_text, float_csv_text
from lunarnav.scenario import _deep_merge, _set_dotted, load_scenario
from lunarnav.scenario.load import _dump_toml, file_sha256
from trajectory.attitude import attitude_history, body_rate_from_quat, site_track
from trajectory.import_checks import (ATTITUDE_COLUMNS, COAST_THRUST, CONSISTENCY_TOLERANCE,
                                      STATE_COLUMNS, THRUST_MODES, ImportedTrajectory,
                                      TrajectoryImportError, _coast_refusal, _held_on_grid,
                                      _on_grid, _powered_refusal, _refly, _refly_report, _resample,
                                      check_table, check_thrust, check_vehicle, consistency,
                                      derive_events, parse_events_arg, read_events_file, read_table,
                                      site_from_position, vehicle_of)
from trajectory.nominal import _CSV_MAGIC, EVENT_NAMES, NominalTrajectory, trn_regions_from_events

#: The importer's API (the format's columns, events and errors are
#: :mod:`trajectory.import_checks`').
__all__ = ["import_trajectory", "write_import", "export_trajectory", "export_frame",
           "load_nominal_of", "with_nominal", "nominal_path", "imported_names",
           "load_scenario_name", "read_table", "read_events_file", "parse_events_arg",
           "TrajectoryImportError", "STATE_COLUMNS", "ATTITUDE_COLUMNS", "CONSISTENCY_TOLERANCE",
           "THRUST_MODES", "NOMINAL_CSV", "SCENARIO_TOML", "REPORT_JSON"]


def import_trajectory(path, scenario, events=None, site=None, refly=False, thrust="hold",
                      tolerance=CONSISTENCY_TOLERANCE, name=None, vehicle_sets=()):
    """Import the trajectory file ``path`` for ``scenario`` (a Scenario: its vehicle, its
    Monte Carlo step and its TRN region length): :class:`ImportedTrajectory`.

    Parameters
    ----------
    events : {name: s in file time}, optional; with the sidecar ``path + ".events.toml"``
        (the argument wins) and the rules of :func:`derive_events`
    site : (lat_deg, lon_deg) Moon-fixed, optional: default the sidecar's ``[site]``, else
        the point below the last sample
    refly : when the file's powered flight fails the dynamical-consistency check, fly it
        through the project's dynamics with the control law where the engine is on
        (:func:`_refly`) instead of refusing, and use the flight; its distance from the
        file and the thrust correction are reported, and a correction above
        :data:`REFLY_CORRECTION_LIMIT` is refused. A coast that fails is always refused
        with its likely cause (:func:`_coast_refusal`)
    thrust : :data:`THRUST_MODES`: "hold" (the row's thrust acceleration until the next
        row), "linear" (to the next row's) or "force" (the row's thrust force held)
    tolerance : m/s^2, :data:`CONSISTENCY_TOLERANCE`
    name : the nominal's trajectory name (default: the file's base name)
    vehicle_sets : the ``vehicle.*`` keys the caller set (``--set``): taken from
        ``scenario`` instead of derived from the file (:func:`vehicle_of`)
    """
    if thrust not in THRUST_MODES:
        raise TrajectoryImportError(f"--thrust: {thrust!r}; choose {' or '.join(THRUST_MODES)}")
    if not tolerance > 0.0 or not math.isfinite(tolerance):
        raise TrajectoryImportError(f"--tolerance must be a positive number of m/s^2, got "
                                    f"{tolerance}")
    path = os.fspath(path)
    frame = read_table(path)
    t, r, v, a, mass, q = check_table(frame)
    side_events, side_site = read_events_file(path + ".events.toml")
    given = dict(side_events)
    given.update(events or {})
    cons = consistency(t, r, v, a, mass, thrust)
    if cons["coast"]["residual_mps2"] > tolerance:
        raise _coast_refusal(t, r, v, a, mass, thrust, tolerance)
    ev_file, notes = derive_events(t, r, v, a, given)
    throttle_file = check_thrust(t, a, mass, scenario.vehicle, ev_file["pdi"])
    report = {"source": os.path.abspath(path), "source_sha256": _sha256(path),
              "rows": int(len(t)), "thrust_interpolation": thrust,
              "consistency": {**cons, "tolerance_mps2": tolerance}, "derived_events": notes,
              "max_throttle": float(throttle_file.max())}
    powered = cons["powered"]
    if powered["residual_mps2"] > tolerance and not refly:
        raise _powered_refusal(t, r, v, a, mass, thrust, tolerance, powered)
    step = float(scenario.simulation.imu_step)
    t0 = float(t[0])
    resampled = not _on_grid(t, step)
    if resampled:
        t, r, v, a, mass, q = _resample(t, r, v, a, mass, q, step, thrust)
    else:
        a = _held_on_grid(a, mass, thrust)
    report["resampled_to_step_s"] = step if resampled else None
    if powered["residual_mps2"] > tolerance:
        sc = scenario.control
        r_new, v_new, a_new = _refly(t, r, v, a, step, sc.K_r, sc.K_v)
        report["refly"] = _refly_report(t, r, v, a, r_new, v_new, a_new, scenario.vehicle)
        r, v, a = r_new, v_new, a_new
    # internal time from the first sample; the Moon's rotation at t0 goes into the site
    per_s = 1.0 / step  # the grid is k / per_s, as the design's (k / 10 for 0.1 s)
    tt = np.arange(len(t)) / per_s
    if site is None:
        site = side_site
    site_note = "given"
    if site is None:
        site = site_from_position(r[-1], t0 + tt[-1])
        site_note = "the point below the last sample"
    lat_deg, lon_deg = float(site[0]), float(site[1])
    if not -90.0 <= lat_deg <= 90.0:
        raise TrajectoryImportError(f"--site-lat: {lat_deg} deg outside [-90, 90]")
    lon_int = math.degrees(math.radians(lon_deg) + OMEGA_MOON * t0)
    lon_int = (lon_int + 180.0) % 360.0 - 180.0
    lat, lon = math.radians(lat_deg), math.radians(lon_int)
    site_f = site_fixed_dcm(lat, lon)[0] * RHO_MOON
    r_site = site_track(tt, site_f)
    ev = {k: float(np.round((val - t0) * per_s) / per_s) for k, val in ev_file.items()}
    ev["landing"] = float(tt[-1])
    k_of = {k: int(round(val / step)) for k, val in ev.items()}
    if q is None:
        if np.any(np.linalg.norm(a[:k_of["deorbit_end"]], axis=1) <= COAST_THRUST):
            raise TrajectoryImportError(
                "columns q_i_l_*: the file has a deorbit burn but starts before it: without "
                "attitude columns the project's attitude rule needs a file with a deorbit "
                "burn to start with it (a file without one may start anywhere in the coast "
                "before PDI); start the file at the deorbit burn or give the attitude columns")
        w = np.array([0.0, 0.0, OMEGA_MOON])
        kp = k_of["pdi"]
        rf = moon_rotation_dcm(tt[kp], OMEGA_MOON)
        n_f = rf @ np.cross(r[kp], v[kp] - np.cross(w, r[kp]))
        n_f /= np.linalg.norm(n_f)
        q, omega, _, _ = attitude_history(tt, r, v, a, k_of["deorbit_end"], kp,
                                          (k_of["braking_end"], k_of["vertical_descent"]), n_f)
        report["attitude"] = "derived by the project's attitude rule"
    else:

        q = np.ascontiguousarray(q)
        omega = body_rate_from_quat(tt, q)
        report["attitude"] = "from the file"
    vehicle, veh_notes = vehicle_of(tt, a, mass, scenario.vehicle, vehicle_sets)
    report["vehicle"] = {k: {"value": v, "from": w} for k, (v, w) in veh_notes.items()}
    traj = dataclasses.replace(scenario.trajectory, name=name or _stem(path),
                               site_latitude=lat, site_longitude=lon)
    report.update({"time_offset_s": t0, "site": {"latitude_deg": lat_deg,
                                                 "longitude_deg": lon_deg, "from": site_note,
                                                 "longitude_at_start_deg": lon_int},
                   "events_s": ev_file, "samples": int(len(tt))})
    info = {"step_s": step, "imported": True, "source": report["source"],
            "source_sha256": report["source_sha256"], "time_offset_s": t0,
            "site_longitude_file_deg": lon_deg}
    nominal = NominalTrajectory(
        t=tt, r_i=r, v_i=v, a_thrust_i=a, q_i_l=q, omega_l=omega, mass=mass,
        throttle=np.zeros(len(tt)), r_site_i=r_site, events=ev,
        trn_regions=trn_regions_from_events(ev, traj.trn_region_duration), config=traj,
        vehicle=vehicle, info=info)
    throttle = check_vehicle(nominal, vehicle, path)
    report["max_throttle"] = float(throttle.max())
    nominal = dataclasses.replace(nominal, throttle=throttle)
    return ImportedTrajectory(nominal=nominal, report=report)


def _stem(path):
    base = os.path.basename(os.fspath(path))
    for ext in (".csv", ".parquet", ".pq"):
        if base.endswith(ext):
            return base[:-len(ext)]
    return base


def _sha256(path):
    return file_sha256(path)


# ===================================================================== writing
NOMINAL_CSV = "nominal.csv"
SCENARIO_TOML = "scenario.toml"
REPORT_JSON = "import.json"


def write_import(imported, out_dir, base_name, overrides=None):
    """Write ``out_dir/nominal.csv`` (the project's format), ``import.json`` (the report)
    and ``scenario.toml`` (``base_name`` with ``overrides``, written-unit dotted keys as
    ``--set`` takes them, flying the nominal): the paths."""
    os.makedirs(out_dir, exist_ok=True)
    nom_path = os.path.join(out_dir, NOMINAL_CSV)
    imported.nominal.to_csv(nom_path)
    traj = imported.nominal.config
    base = base_name
    if base_name.endswith(".toml") or os.sep in base_name:
        base = os.path.abspath(base_name)
    raw = {}
    for key, value in (overrides or {}).items():
        _set_dotted(raw, key, value)
    veh = imported.nominal.vehicle
    names = imported_names(traj.name, imported.report["source"],
                           load_scenario_name(base_name))
    raw = _deep_merge(raw, {
        "name": names["name"], "description": names["description"],
        "vehicle": {"isp_s": veh.isp, "initial_thrust_accel_m_per_s2": veh.initial_thrust_accel,
                    "throttle_min": veh.throttle_min, "throttle_max": veh.throttle_max,
                    "initial_mass_kg": veh.initial_mass, "inertia_kg_m2": list(veh.inertia)},
        "nominal": {"file": NOMINAL_CSV},
        "trajectory": {"name": traj.name,
                       "site_latitude_deg": math.degrees(traj.site_latitude),
                       "site_longitude_deg": math.degrees(traj.site_longitude)}})
    text = (f"# {base_name} flying the nominal imported from {imported.report['source']}\n"
            "# (lunarnav trajectory import; import.json says what was checked and derived).\n"
            "# The site longitude is the site's at the nominal's first sample.\n"
            f"base = {json.dumps(base)}\n\n" + _dump_toml(raw))
    sc_path = os.path.join(out_dir, SCENARIO_TOML)
    atomic_write_text(sc_path, text)
    report = dict(imported.report, nominal_sha256=_sha256(nom_path), scenario=base_name,
                  overrides=dict(overrides or {}))
    atomic_write_json(os.path.join(out_dir, REPORT_JSON), report, sort_keys=True)
    return {"nominal": nom_path, "scenario": sc_path, "report": os.path.join(out_dir, REPORT_JSON)}


def load_scenario_name(base):
    """The ``name`` of the scenario ``base`` (a shipped name or a file)."""
    return load_scenario(base).name


def export_frame(nominal):
    """The nominal as a table of the import format (pandas DataFrame), file time."""

    t0 = float(nominal.info.get("time_offset_s", 0.0))
    cols = {"t_s": nominal.t + t0}
    for j, c in enumerate("xyz"):
        cols[f"r_i_{c}_m"] = nominal.r_i[:, j]
    for j, c in enumerate("xyz"):
        cols[f"v_i_{c}_mps"] = nominal.v_i[:, j]
    for j, c in enumerate("xyz"):
        cols[f"a_thrust_i_{c}_mps2"] = nominal.a_thrust_i[:, j]
    cols["mass_kg"] = nominal.mass
    for j, c in enumerate("xyzw"):
        cols[f"q_i_l_{c}"] = nominal.q_i_l[:, j]
    return pd.DataFrame(cols)


def export_trajectory(nominal, path):
    """Write ``nominal`` in the import format to ``path`` (``.parquet``: Parquet, else CSV
    with every float exact) and its events and site to ``path + ".events.toml"``, so
    that :func:`import_trajectory` reads it back; atomic. Returns the two paths."""
    path = os.fspath(path)
    frame = export_frame(nominal)
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    if path.endswith((".parquet", ".pq")):
        buf = io.BytesIO()
        frame.to_parquet(buf, index=False)
        atomic_write_bytes(path, buf.getvalue())
    else:
        atomic_write_text(path, float_csv_text(frame))
    t0 = float(nominal.info.get("time_offset_s", 0.0))
    cfg = nominal.config
    lon = nominal.info.get("site_longitude_file_deg", math.degrees(cfg.site_longitude))
    lines = [f"# events of {os.path.basename(path)} (s, its time t_s) and the landing site "
             "(Moon-fixed, deg)"]
    for e in EVENT_NAMES:
        lines.append(f"{e} = {nominal.events[e] + t0!r}")
    lines += ["", "[site]", f"latitude_deg = {math.degrees(cfg.site_latitude)!r}",
              f"longitude_deg = {float(lon)!r}", ""]
    side = path + ".events.toml"
    atomic_write_text(side, "\n".join(lines))
    return path, side


# ===================================================================== flying a nominal file
def nominal_path(path):
    """The nominal file of ``path``: a folder holding ``nominal.csv`` (an import or a
    ``lunarnav trajectory`` output), or the file itself."""
    path = os.fspath(path)
    if os.path.isdir(path):
        inner = os.path.join(path, NOMINAL_CSV)
        if not os.path.isfile(inner):
            raise TrajectoryImportError(f"--nominal {path}: the folder holds no {NOMINAL_CSV} "
                                        "(lunarnav trajectory import --out DIR writes one)")
        return inner
    if not os.path.isfile(path):
        raise TrajectoryImportError(f"--nominal {path}: no such file or folder")
    return path


def _read_meta(path):
    """The JSON metadata lines of a nominal file (:meth:`NominalTrajectory.to_csv`)."""
    meta = {}
    with open(path) as fh:
        if fh.readline().rstrip("\n") != _CSV_MAGIC:
            raise TrajectoryImportError(f"{path}: not a lunarnav nominal trajectory file "
                                        "(import a trajectory with lunarnav trajectory import)")
        for line in fh:
            if not line.startswith("# "):
                break
            key, _, val = line[2:].partition(": ")
            meta[key] = json.loads(val)
    return meta


def imported_names(name, source, base):
    """The scenario keys naming an imported nominal's scenario: its name (the trajectory's)
    and a description saying where it comes from (``my-lander, imported from lander.csv,
    base high``), so headers, manifests and reports name it rather than the base."""
    return {"name": name, "trajectory.name": name,
            "description": f"{name}, imported from {os.path.basename(source)}, base {base}"}


def with_nominal(scenario, path):
    """``scenario`` flying the nominal file (or folder) ``path``: its ``[nominal]`` file set
    and its landing site and vehicle set to the nominal's (the nominal fixes the site; the
    vehicle it was imported or flown with is the default, which ``--set`` may change and
    :func:`load_nominal_of` checks)."""
    path = nominal_path(path)
    meta = _read_meta(path)
    cfg = meta["config"]
    sets = {"nominal.file": os.path.abspath(path),
            "trajectory.site_latitude_deg": math.degrees(cfg["site_latitude"]),
            "trajectory.site_longitude_deg": math.degrees(cfg["site_longitude"])}
    if meta.get("info", {}).get("imported"):
        sets.update(imported_names(cfg["name"], meta["info"]["source"], scenario.name))
    veh = meta.get("vehicle")
    if veh:
        sets.update({"vehicle.isp_s": veh["isp"],
                     "vehicle.initial_thrust_accel_m_per_s2": veh["initial_thrust_accel"],
                     "vehicle.throttle_min": veh["throttle_min"],
                     "vehicle.throttle_max": veh["throttle_max"],
                     "vehicle.initial_mass_kg": veh["initial_mass"],
                     "vehicle.inertia_kg_m2": list(veh["inertia"])})
    return scenario.with_overrides(sets)


_LOADED = {}


def load_nominal_of(scenario):
    """The nominal of a scenario with a ``[nominal]`` file: read (cached per file content
    and configuration), checked against the recorded sha256, the scenario's site and its
    vehicle (:func:`check_vehicle`: the throttle within the limits, the mass and Isp the
    nominal's), with the scenario's trajectory and vehicle tables, the throttle of its
    vehicle and TRN regions."""
    path, sha = scenario.nominal_file, scenario.nominal_sha256
    key = (path, sha, scenario.trajectory, scenario.vehicle)
    hit = _LOADED.get(key)
    if hit is not None:
        return hit
    if not os.path.isfile(path):
        raise TrajectoryImportError(f"nominal.file: {path}: no such file")
    actual = _sha256(path)
    if actual != sha:
        raise TrajectoryImportError(f"nominal.file: {path} changed since the scenario recorded "
                                    f"it (sha256 {actual[:12]}... instead of {sha[:12]}...)")
    nom = NominalTrajectory.from_csv(path)
    traj = scenario.trajectory
    for what in ("site_latitude", "site_longitude"):
        a, b = getattr(nom.config, what), getattr(traj, what)
        if abs(a - b) > 1e-12:
            raise TrajectoryImportError(
                f"trajectory.{what}_deg = {math.degrees(b):.9g} differs from the site of the "
                f"nominal {path} ({math.degrees(a):.9g} deg): the nominal fixes the site "
                "(use --nominal, which sets it)")
    traj = dataclasses.replace(traj, name=nom.config.name)
    throttle = check_vehicle(nom, scenario.vehicle, path)
    nom = dataclasses.replace(nom, config=traj, vehicle=scenario.vehicle, throttle=throttle,
                              trn_regions=trn_regions_from_events(nom.events,
                                                                  traj.trn_region_duration))
    if len(_LOADED) > 4:
        _LOADED.clear()
    _LOADED[key] = nom
    return nom


__all__ = ["import_trajectory", "export_trajectory", "export_frame", "write_import",
           "with_nominal", "load_nominal_of", "nominal_path", "check_table", "derive_events",
           "consistency", "check_thrust", "read_table", "parse_events_arg", "ImportedTrajectory",
           "TrajectoryImportError", "STATE_COLUMNS", "ATTITUDE_COLUMNS", "CONSISTENCY_TOLERANCE"]
