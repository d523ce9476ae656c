"""Reading a scenario's raw TOML content against the schema: types, units, checks, errors.

:func:`_parse_table` resolves one table of written values against the :class:`Key` of
each field of its dataclass (:func:`lunarnav.scenario.schema.keys`), converting numbers
to SI; every problem is collected with its dotted path so that all are reported at once.
:func:`_check_models` and :func:`_check_top` are the cross-field checks;
:func:`_set_dotted` and :func:`_deep_merge` apply overrides and ``base`` files.
"""

import copy
import difflib
import logging
import math

import numpy as np

from lunarnav import sensors

from lunarnav.config_fields import TABLE_KINDS, keys

from .schema import TRN_REGIONS, ScenarioError
from .units import UNIT_SUFFIXES, _split_suffix, _to_si


def _join(path, key):
    return f"{path}.{key}" if path else key


class _Collector:
    """Errors found while resolving, as (path, problem)."""

    def __init__(self, prefix="", accept_beyond_validity=False):
        self.items = []
        self.prefix = prefix
        #: values beyond a validity range warned (stress tests), not refused
        self.accept_beyond_validity = accept_beyond_validity

    def add(self, path, problem):
        self.items.append((self.prefix + path, problem))

    def raise_if_any(self):
        if self.items:
            msg = "\n".join(f"{p}: {m}" for p, m in self.items)
            raise ScenarioError(msg, self.items)


def _fmt(v):
    return repr(v)


def _check_number(v, check, path, err):
    """Validate one number written in its file units; returns True when valid."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        what = "a boolean" if isinstance(v, bool) else f"{type(v).__name__} {_fmt(v)}"
        err.add(path, f"expected a number, got {what}")
        return False
    v = float(v)
    if math.isnan(v):
        err.add(path, "NaN is not allowed")
        return False
    inf_ok = check in ("tau", "dist")
    if math.isinf(v) and not (inf_ok and v > 0):
        err.add(path, f"must be finite, got {v}" + (" (inf means no correlation decay only when "
                                                      "positive)" if inf_ok else ""))
        return False
    problem = None
    if check in ("pos", "tau", "dist") and not v > 0:
        problem = f"must be > 0, got {v:g}"
    elif check == "nonneg" and v < 0:
        problem = f"must be >= 0, got {v:g}"
    elif check == "corr" and not -1.0 <= v <= 1.0:
        problem = f"a correlation must lie in [-1, 1], got {v:g}"
    elif check == "frac" and not 0.0 < v <= 1.0:
        problem = f"must lie in (0, 1], got {v:g}"
    elif check == "unit" and not 0.0 <= v <= 1.0:
        problem = f"must lie in [0, 1], got {v:g}"
    elif isinstance(check, tuple) and check[0] == "range" and not check[1] <= v <= check[2]:
        problem = f"must lie in [{check[1]:g}, {check[2]:g}], got {v:g}"
    if problem:
        err.add(path, problem)
        return False
    return True


def _parse_value(v, f, path, err):
    """Written value of key ``f`` -> (SI value, written value) or None after recording an error."""
    if f.kind == "bool":
        if not isinstance(v, bool):
            err.add(path, f"expected true or false, got {type(v).__name__} {_fmt(v)}")
            return None
        return v, v
    if f.kind in ("str", "enum"):
        if not isinstance(v, str):
            err.add(path, f"expected a string, got {type(v).__name__} {_fmt(v)}")
            return None
        if f.kind == "enum" and v not in f.choices:
            err.add(path, f"unknown value {v!r}; choose one of {', '.join(f.choices)}")
            return None
        if f.kind == "str" and not v.strip():
            err.add(path, "must not be empty")
            return None
        return v, v
    if f.kind in ("vec", "list"):
        if not isinstance(v, list):
            err.add(path, f"expected a list of numbers, got {type(v).__name__} {_fmt(v)}")
            return None
        if f.kind == "vec" and len(v) != f.n:
            err.add(path, f"expected {f.n} numbers, got {len(v)}")
            return None
        if f.kind == "list" and not v:
            err.add(path, "expected at least one number")
            return None
        ok = all([_check_number(x, f.check, f"{path}[{k}]", err) for k, x in enumerate(v)])
        if not ok:
            return None
        return tuple(_to_si(float(x), f.unit, f.sigma3) for x in v), list(v)
    if not _check_number(v, f.check, path, err) or not _check_validity(v, f, path, err):
        return None
    return _to_si(float(v), f.unit, f.sigma3), v


#: The beyond-validity warnings already given in this process.
_WARNED = set()


def _check_validity(v, f, path, err):
    """A value beyond the validity range of the model it feeds (``Key.valid``) is refused,
    naming the field, the value and the limit; returns True when within it. With
    ``simulation.accept_beyond_validity`` it is accepted with a warning saying the same."""
    if not f.valid or abs(float(v)) <= f.valid[0]:
        return True
    unit = f" {f.unit.replace('_per_', '/')}" if f.unit else ""
    what = (f"{float(v):g}{unit} is beyond the validity of its linearized model: at most "
            f"{f.valid[0]:g}{unit} ({f.valid[1]}; docs/model_reference.md, \"Validity "
            "ranges\")")
    if err.accept_beyond_validity:
        msg = (f"{err.prefix}{path}: {what}; accepted (simulation.accept_beyond_validity = "
               "true)")
        if msg not in _WARNED:  # once per process: a scenario is re-read per --set
            _WARNED.add(msg)
            logging.getLogger("lunarnav.scenario").warning("%s", msg)
        return True
    err.add(path, what)
    return False


def _unknown_key_message(key, cls):
    """Problem text for an unknown key of the table of ``cls``, with a suggestion."""
    base, suffix = _split_suffix(key)
    for f in keys(cls):
        if f.kind in TABLE_KINDS or base not in (f.name, f.name + "_3sigma"):
            continue
        if suffix == f.unit:
            level = "3-sigma" if f.sigma3 else "1-sigma"
            return f"unknown key: {f.name} is written as a {level} value; use {f.key}"
        want = UNIT_SUFFIXES[f.unit][0] if f.unit else "no unit"
        got = UNIT_SUFFIXES[suffix][0] if suffix else "no unit"
        return (f"unknown key (unit mix-up?): written in {got}, but {f.name} is expected in "
                f"{want}; use {f.key}")
    known = [f.key for f in keys(cls)]
    close = difflib.get_close_matches(key, known, n=3, cutoff=0.6)
    hint = f"; did you mean {' or '.join(close)}?" if close else ""
    return f"unknown key{hint} (known keys: {', '.join(known)})"


def _flat_overrides(raw, path, err):
    """``filter.overrides`` (nested or dotted keys) -> ((dotted key, value), ...) sorted."""
    if not isinstance(raw, dict):
        err.add(path, "expected a table of dotted keys")
        return ()
    flat = []

    def flatten(d, prefix):
        for k, x in d.items():
            if isinstance(x, dict):
                flatten(x, prefix + k + ".")
            else:
                flat.append((prefix + k, tuple(x) if isinstance(x, list) else x))

    flatten(raw, "")
    return tuple(sorted(flat))


def _parse_sub(raw, f, path, err, entries):
    """The value of sub-table key ``f`` (kind 'table', 'map' or 'overrides'), or None."""
    if f.kind == "overrides":
        return _flat_overrides(raw.get(f.name, {}), path, err)
    if f.name not in raw:
        err.add(path, f"missing table [{path}]")
        return None
    if f.kind == "table":
        return _parse_table(raw[f.name], f.item, path, err, entries)
    if not isinstance(raw[f.name], dict) or not raw[f.name]:
        err.add(path, "expected a table of named sub-tables")
        return None
    return tuple((name, _parse_table(raw[f.name][name], f.item, _join(path, name), err, entries))
                 for name in sorted(raw[f.name]))


def _parse_values(raw, cls, path, err, entries):
    """Resolve one table against the keys of ``cls``: ``{field: SI value}``, or None.

    Appends one entry per value to ``entries``: (SI path, SI value, SI unit, written key
    path, written value, written unit, 3-sigma).
    """
    if not isinstance(raw, dict):
        err.add(path or "<top>", f"expected a table, got {type(raw).__name__} {_fmt(raw)}")
        return None
    n_err = len(err.items)
    known = {f.key for f in keys(cls)}
    mixups = set()
    for key in raw:
        if key in known:
            continue
        err.add(_join(path, key), _unknown_key_message(key, cls))
        base, _ = _split_suffix(key)
        mixups.add(base)
        mixups.add(base.replace("_3sigma", ""))
    values = {}
    for f in keys(cls):
        kpath = _join(path, f.key)
        if f.kind in TABLE_KINDS:
            values[f.name] = _parse_sub(raw, f, kpath, err, entries)
            continue
        if f.key not in raw:
            if f.name not in mixups and f.name + "_3sigma" not in mixups:
                unit = f"in {UNIT_SUFFIXES[f.unit][0]}" if f.unit else f.kind
                err.add(kpath, f"missing key ({f.doc}, {unit})")
            continue
        parsed = _parse_value(raw[f.key], f, kpath, err)
        if parsed is None:
            continue
        si, written = parsed
        values[f.name] = si
        si_unit = UNIT_SUFFIXES[f.unit][2] if f.unit else ("1" if f.kind in ("float", "vec", "list")
                                                           else "-")
        w_unit = UNIT_SUFFIXES[f.unit][0] if f.unit else ""
        entries.append((_join(path, f.name), si, si_unit, kpath, written, w_unit, f.sigma3))
    if len(err.items) > n_err:
        return None
    return values


def _parse_table(raw, cls, path, err, entries):
    """Resolve one table and build its ``cls``, or None (see :func:`_parse_values`)."""
    values = _parse_values(raw, cls, path, err, entries)
    return None if values is None else cls(**values)


def _deep_merge(base, over):
    out = copy.deepcopy(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _deep_merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def _set_dotted(raw, dotted, value, err_path=None):
    """Set ``raw[a][b][c] = value`` for ``dotted = "a.b.c"`` (creating tables)."""
    parts = dotted.split(".")
    if not all(parts):
        raise ScenarioError(f"{err_path or dotted}: malformed dotted key")
    node = raw
    for k, p in enumerate(parts[:-1]):
        nxt = node.get(p)
        if nxt is None:
            nxt = node[p] = {}
        elif not isinstance(nxt, dict):
            raise ScenarioError(f"{err_path or '.'.join(parts[:k + 1])}: is a value, not a table")
        node = nxt
    node[parts[-1]] = copy.deepcopy(value)


# ===================================================================== cross checks


def _multiple(a, b):
    """True when a/b is a positive integer (to 1e-9 relative)."""
    r = a / b
    return round(r) >= 1 and abs(r - round(r)) <= 1e-9 * max(1.0, r)


def _check_models(v, err):
    """Cross-field checks of one model copy (environment, initial_error, sensors, actuators)."""
    ie = v["initial_error"]
    names = [n for n, _ in ie.sets]
    if ie.set not in names:
        err.add("initial_error.set", f"unknown initial-error set {ie.set!r}; choose one of "
                                     f"{', '.join(names)}")
    for name, s in ie.sets:
        try:
            np.linalg.cholesky(s.covariance())
        except np.linalg.LinAlgError:
            err.add(f"initial_error.sets.{name}", "initial position/velocity covariance is not "
                                                  "positive definite (check the correlations)")
    sen = v["sensors"]
    for sname in (d.name for d in sensors.SENSORS if d.schedule == "altitude_band"):
        s = getattr(sen, sname)
        if s.min_altitude >= s.max_altitude:
            err.add(f"sensors.{sname}.max_altitude_km",
                    f"operating range is empty: min {s.min_altitude / 1e3:g} km >= max "
                    f"{s.max_altitude / 1e3:g} km")
    for d in sensors.SENSORS:  # a sensor's own consistency checks (its section's problems())
        section = getattr(sen, d.name)
        for key, problem in getattr(section, "problems", lambda: ())():
            err.add(f"sensors.{d.name}.{key}", problem)
    for sname in ("accelerometer", "gyro"):
        if not getattr(sen, sname).enabled:
            err.add(f"sensors.{sname}.enabled", "the navigation runs in model-replacement mode and "
                                                "needs the IMU; to remove its errors use "
                                                f"sources.{'accel' if sname == 'accelerometer' else 'gyro'}")


def _check_top(v, err):
    t = v["trajectory"]
    if t.perilune_altitude >= t.orbit_altitude:
        err.add("trajectory.perilune_altitude_km", "must be below orbit_altitude_km")
    if t.pdi_altitude >= t.orbit_altitude:
        err.add("trajectory.pdi_altitude_km", "must be below orbit_altitude_km")
    if t.high_gate_altitude >= t.pdi_altitude:
        err.add("trajectory.high_gate_altitude_km", "must be below pdi_altitude_km")
    if t.high_gate_range >= t.pdi_range:
        err.add("trajectory.high_gate_range_km", "must be below pdi_range_km")
    if t.vd_gate_altitude >= t.high_gate_altitude:
        err.add("trajectory.vd_gate_altitude_m", f"must be below high_gate_altitude_km "
                                                 f"({t.vd_gate_altitude:g} m >= {t.high_gate_altitude:g} m)")
    if t.open_loop_time >= min(t.braking_duration, t.approach_duration):
        err.add("trajectory.open_loop_time_s", "must be shorter than the braking and approach phases")
    veh = v["vehicle"]
    if veh.throttle_min >= veh.throttle_max:
        err.add("vehicle.throttle_max", f"must exceed throttle_min ({veh.throttle_min:g})")
    _check_models(v, err)
    trn = v["trn"]
    for r in TRN_REGIONS:
        t0, t1 = getattr(trn.windows, r)
        if t1 <= t0:
            err.add(f"trn.windows.{r}_s", f"window end {t1:g} s must come after its start {t0:g} s")
        elif abs((t1 - t0) - t.trn_region_duration) > 1e-6:
            err.add(f"trn.windows.{r}_s", f"window lasts {t1 - t0:g} s but "
                                          f"trajectory.trn_region_duration_s is {t.trn_region_duration:g} s")
        for q in ("altitude", "range"):
            lo, hi = getattr(trn.table8, f"{r}_{q}")
            if hi < lo:
                err.add(f"trn.table8.{r}_{q}_km", "interval must be written (low, high)")
    sen = v["sensors"]
    trn_on = sen.trn_position.enabled or sen.trn_angles.enabled
    if trn.region != "none" and not trn_on:
        err.add("trn.region", f"region {trn.region!r} selected but neither sensors.trn_position nor "
                              "sensors.trn_angles is enabled")
    if trn.region == "none" and trn_on:
        err.add("trn.region", "a TRN sensor is enabled but no operating region is selected")
    sim = v["simulation"]
    if not _multiple(sim.imu_step, sim.dynamics_step):
        err.add("simulation.imu_step_s", "must be an integer multiple of dynamics_step_s")
    if not _multiple(sim.output_interval, sim.imu_step):
        err.add("simulation.output_interval_s", "must be an integer multiple of imu_step_s")
    for sname in (d.name for d in sensors.SENSORS):
        s = getattr(sen, sname)
        if s.enabled and not _multiple(1.0 / s.rate, sim.imu_step):
            err.add(f"sensors.{sname}.rate_hz", f"the period 1/rate_hz = {1.0 / s.rate:g} s must be an "
                                                f"integer multiple of simulation.imu_step_s")
    if trn.schedule in ("30s", "10s") and not _multiple(float(trn.schedule[:-1]), sim.imu_step):
        err.add("trn.schedule", "the schedule interval must be an integer multiple of simulation.imu_step_s")
