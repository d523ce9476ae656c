"""Analyses built on the LinCov engine: time histories, error budgets, the paper's studies.

Every function takes a :class:`lunarnav.scenario.Scenario` (load one, change fields with
``with_overrides``), runs the engine and returns pandas DataFrames, for notebooks::

    from lunarnav.scenario import load_scenario
    from lincov import studies
    sc = load_scenario("high").with_overrides({"sensors.altimeter.max_altitude_km": 2})
    frame = studies.history_frame(studies.run(sc))          # 3-sigma histories
    table = studies.error_sources_study(sc)                 # the "Table 5" design
    grid = studies.sweep(sc, {"sensors.altimeter.max_altitude_km": [2, 20]})  # one row each

The studies made of many independent LinCov runs (:func:`sweep`, :func:`sensor_config_study`)
spread them over the local cores (:func:`lincov.parallel.map_ordered`); their results do not
depend on the number of workers.
"""

import itertools

import numpy as np
import pandas as pd

from lincov.engine import GROUPS, SOURCES, run_lincov
from lincov.parallel import map_ordered
from lunarnav.constants import RHO_MOON
from lunarnav.provenance import code_hash, nominal_provenance
from lunarnav.scenario import ScenarioError
from trajectory.design import build_nominal

#: Checkpoints reported everywhere: key -> nominal event.
CHECKPOINTS = {"pdi": "pdi", "braking_end": "braking_end", "landing": "landing"}

#: "Table 5" rows: source -> budget sources (inertial configuration, altimeter and velocimeter off).
ERROR_SOURCE_ROWS = {
    "imu_starcam": ("accel", "accel_noise", "gyro", "gyro_noise", "starcam", "starcam_noise"),
    "gravity": ("gravity",),
    "nongrav": ("nongrav",),
    "initial_high": ("initial_state",),
    "initial_low": ("initial_state",),
}

#: "Table 6" columns, cumulative.
SENSOR_CONFIGS = ("inertial", "altimeter", "velocimeter", "gravity_compensation")
MAX_ALTITUDES_KM = (120, 20, 2)


def _nominal(scenario):
    return build_nominal(scenario)


def run(scenario, budget=None, check_consistency=False):
    """Run LinCov on ``scenario`` (the nominal is built, and cached, from its trajectory)."""
    return run_lincov(scenario, nominal=_nominal(scenario), budget=budget,
                      check_consistency=check_consistency)


def _event_index(res):
    return {k: res.index_at(res.nominal.events[e]) for k, e in CHECKPOINTS.items()}


def history_frame(res):
    """Tidy 1-sigma and 3-sigma RSS histories of a run (one row per output time).

    Columns: ``t`` (s), ``altitude_m``, ``range_m``, then for ``nav`` (true navigation
    error), ``disp`` (truth dispersion), ``onboard`` (filter): per-axis 1-sigma in LVLH
    (``*_pos_downrange_m`` ...), and 3-sigma RSS ``*_pos_3sigma_m``, ``*_vel_3sigma_mps``,
    ``*_att_3sigma_rad``, ``*_rel_3sigma_m`` (lander relative to the landing site).
    """
    st = res.nominal.state_at(res.t)
    alt = np.linalg.norm(st.r_i, axis=1) - RHO_MOON
    c = np.linalg.norm(np.cross(st.r_i, st.r_site_i), axis=1)
    d = np.sum(st.r_i * st.r_site_i, axis=1)
    rng = RHO_MOON * np.arctan2(c, d)
    cols = {"t": res.t, "altitude_m": alt, "range_m": rng}
    axes = ("downrange", "crosstrack", "altitude")
    for key, what in (("nav", "nav_error"), ("disp", "dispersion"), ("onboard", "onboard")):
        sig = res.sigma_lvlh(what)
        for k, blk in enumerate(("pos", "vel", "att", "rel")):
            unit = {"pos": "m", "vel": "mps", "att": "rad", "rel": "m"}[blk]
            names = axes if blk != "att" else ("x", "y", "z")
            for a in range(3):
                cols[f"{key}_{blk}_{names[a]}_{unit}"] = sig[:, 3 * k + a]
        for blk, unit in (("r", "m"), ("v", "mps"), ("theta", "rad"), ("rel", "m")):
            short = {"r": "pos", "v": "vel", "theta": "att", "rel": "rel"}[blk]
            cols[f"{key}_{short}_3sigma_{unit}"] = res.rss3(what, blk)
    return pd.DataFrame(cols)


def summary(res):
    """The JSON summary of ``lunarnav lincov``."""

    ev = res.nominal.events
    return {
        "scenario": res.scenario.name,
        "scenario_hash": res.scenario.content_hash,
        "nominal": nominal_provenance(res.scenario),
        "code_hash": code_hash(),
        "runtime_s": res.runtime_s,
        "events": {k: float(ev[e]) for k, e in CHECKPOINTS.items()},
        "nav_position_3sigma_m": res.event_values("nav_error", "r"),
        "nav_velocity_3sigma_mps": res.event_values("nav_error", "v"),
        "nav_attitude_3sigma_rad": res.event_values("nav_error", "theta"),
        "relative_position_3sigma_m": res.event_values("nav_error", "rel"),
        "dispersion_position_3sigma_m": res.event_values("dispersion", "r"),
    }


# ---------------------------------------------------------------- budgets
def budget_frame(res, groups="inertial", block="r"):
    """3-sigma contribution of each budget group to a navigation-error block over time.

    ``groups``: a key of :data:`lincov.engine.GROUPS` or a dict {group: sources}. Columns
    ``t``, ``altitude_m``, one column per group, ``total`` (from the full covariance) and
    ``rss`` (root-sum-square of the groups; equals ``total``).
    """
    groups = GROUPS[groups] if isinstance(groups, str) else groups
    missing = [s for g in groups.values() for s in g if s not in res.budget]
    if missing:
        raise ValueError(f"the run has no budget for sources {missing}; run with budget=True")
    base = history_frame(res)[["t", "altitude_m", "range_m"]]
    out = base.copy()
    sq = np.zeros(res.t.size)
    for g, srcs in groups.items():
        cov = sum(res.budget[s] for s in srcs)
        v = res.rss3(cov, block)
        out[g] = v
        sq += v ** 2
    out["total"] = res.rss3("nav_error", block)
    out["rss"] = np.sqrt(sq)
    return out


def check_groups_cover(groups):
    """Raise unless the groups partition :data:`SOURCES` (so that their RSS is the total)."""
    flat = [s for g in groups.values() for s in g]
    dup = sorted({s for s in flat if flat.count(s) > 1})
    miss = sorted(set(SOURCES) - set(flat))
    if dup or miss:
        raise ValueError(f"budget groups must partition the sources: duplicated {dup}, missing {miss}")


for _g in GROUPS.values():
    check_groups_cover(_g)


def budget_scenario(scenario, initial=None, gravity_compensation=False):
    """The scenario of ``lunarnav budget``: optional initial-error set and gravity compensation."""
    ov = {}
    if initial is not None:
        ov["initial_error.set"] = initial
    if gravity_compensation:
        ov["environment.gravity.compensation"] = True
    return scenario.with_overrides(ov) if ov else scenario


# ---------------------------------------------------------------- "Table 5"
def inertial_scenario(scenario):
    """Inertial navigation only: altimeter, velocimeter and TRN sensors off."""
    return scenario.with_overrides({
        "sensors.altimeter.enabled": False, "sensors.velocimeter.enabled": False,
        "sensors.trn_position.enabled": False, "sensors.trn_angles.enabled": False,
        "trn.region": "none"})


def error_sources_study(scenario):
    """Navigation position error 3-sigma by error source (the paper's "Table 5" design).

    One row per source with every other source and the altimeter and velocimeter off:
    the inertial configuration is run once with its error budget (gains fixed by the full
    model, so each row equals a run with only that source switched on); the HIGH and LOW
    initial-error rows re-run with that initial-error set (the filter's initial covariance
    follows it).

    Returns a DataFrame with columns ``source, pdi_m, braking_end_m, landing_m``.
    """
    base = inertial_scenario(scenario)
    srcs = sorted({s for k, v in ERROR_SOURCE_ROWS.items() if not k.startswith("initial")
                   for s in v})
    res = run(base, budget=srcs)
    rows = []
    for name, group in ERROR_SOURCE_ROWS.items():
        if name.startswith("initial"):
            sc = base.with_overrides({"initial_error.set": name.split("_")[1]})
            r = run(sc, budget=group)
        else:
            r = res
        cov = sum(r.budget[s] for s in group)
        v = r.rss3(cov, "r")
        idx = _event_index(r)
        rows.append({"source": name, **{f"{k}_m": float(v[i]) for k, i in idx.items()}})
    return pd.DataFrame(rows)


# ---------------------------------------------------------------- "Table 6"
def sensor_config_scenario(scenario, initial, max_altitude_km, config):
    """Scenario of one "Table 6" cell: cumulative configuration up to ``config``."""
    if config not in SENSOR_CONFIGS:
        raise ValueError(f"config: unknown sensor configuration {config!r}; "
                         f"known: {', '.join(SENSOR_CONFIGS)}")
    k = SENSOR_CONFIGS.index(config)
    ov = {"initial_error.set": initial,
          "sensors.altimeter.enabled": k >= 1, "sensors.velocimeter.enabled": k >= 2,
          "environment.gravity.compensation": k >= 3,
          "sensors.trn_position.enabled": False, "sensors.trn_angles.enabled": False,
          "trn.region": "none"}
    if k >= 1:
        ov["sensors.altimeter.max_altitude_km"] = float(max_altitude_km)
    if k >= 2:
        ov["sensors.velocimeter.max_altitude_km"] = float(max_altitude_km)
    return scenario.with_overrides(ov)


def sensor_config_study(scenario, initials=("high", "low"), max_altitudes_km=MAX_ALTITUDES_KM,
                        workers=None):
    """Navigation position error (km, 3-sigma) by sensor configuration ("Table 6" design).

    Rows: initial-error set x altimeter/velocimeter maximum operating altitude; columns,
    cumulative: inertial; + altimeter; + velocimeter; + gravity-error compensation.
    Identical configurations are run once (the inertial column does not depend on the
    operating altitude). The runs are spread over ``workers`` processes (None: every local
    core, 1: this process; :func:`lincov.parallel.map_ordered`), with the same results.
    Returns a tidy DataFrame: ``initial, max_altitude_km, config, pdi_km, braking_end_km,
    landing_km``.
    """
    cells = [(initial, alt, config) for initial in initials for alt in max_altitudes_km
             for config in SENSOR_CONFIGS]
    scenarios = [sensor_config_scenario(scenario, *c) for c in cells]
    unique = {}
    for sc in scenarios:
        unique.setdefault(sc.content_hash, sc)
    values = dict(zip(unique, map_ordered(_nav_position, list(unique.values()), workers)))
    rows = []
    for (initial, alt, config), sc in zip(cells, scenarios):
        v = values[sc.content_hash]
        rows.append({"initial": initial, "max_altitude_km": alt, "config": config,
                     **{f"{k}_km": v[k] / 1000.0 for k in CHECKPOINTS}})
    return pd.DataFrame(rows)


def _nav_position(scenario):
    """3-sigma navigation position error (m) at the checkpoints of one LinCov run."""
    return run(scenario).event_values("nav_error", "r")


def sensor_config_table(frame, checkpoint="landing"):
    """Pivot of :func:`sensor_config_study` for one checkpoint (rows initial x altitude)."""
    return frame.pivot_table(index=["initial", "max_altitude_km"], columns="config",
                             values=f"{checkpoint}_km", sort=False)[list(SENSOR_CONFIGS)]


# ---------------------------------------------------------------- sweeps
#: Columns of a sweep row after the varied keys: (column, block, checkpoint). 3-sigma RSS of
#: the navigation error; ``rel``: lander relative to the landing site.
SWEEP_METRICS = tuple(
    [(f"nav_pos_3sigma_{k}_m", "r", k) for k in CHECKPOINTS]
    + [(f"nav_vel_3sigma_{k}_mps", "v", k) for k in CHECKPOINTS]
    + [("rel_pos_3sigma_landing_m", "rel", "landing")])


def _same(a, b):
    """Two override values are the same setting (``2`` and ``2.0`` are; ``1`` and ``true``
    are not)."""
    return type(a) is type(b) and a == b or (
        isinstance(a, (int, float)) and isinstance(b, (int, float))
        and not isinstance(a, bool) and not isinstance(b, bool) and a == b)


def sweep_scenarios(scenario, variations):
    """The validated scenarios of a sweep: one per combination of the varied values.

    Parameters
    ----------
    scenario : Scenario the values are applied to
    variations : {dotted key: sequence of values}, keys and values in the scenario file's
        own units, as :meth:`Scenario.with_overrides` takes them

    Returns
    -------
    (combinations, scenarios): the tuples of values (key order, last key fastest) and the
    scenario of each

    Raises :class:`lunarnav.scenario.ScenarioError` naming the key and the problem (no
    values, a value given twice, an unknown key, a value the key does not accept, a
    combination the scenario's cross checks refuse) before any LinCov run.
    """

    if not variations:
        raise ScenarioError("sweep: no key to vary")
    grid = {}
    for key, values in dict(variations).items():
        if not isinstance(key, str) or not key:
            raise ScenarioError(f"{key!r}: sweep keys are dotted scenario keys")
        vals = [values] if isinstance(values, (str, bytes)) else list(values)
        if not vals:
            raise ScenarioError(f"{key}: no values to sweep")
        for k, v in enumerate(vals):
            if any(_same(v, w) for w in vals[:k]):
                raise ScenarioError(f"{key}: value {v!r} given twice")
            scenario.with_overrides({key: v})  # names the key and the problem
        grid[key] = vals
    combos = list(itertools.product(*grid.values()))
    scenarios = [scenario.with_overrides(dict(zip(grid, c))) for c in combos]
    return combos, scenarios


def sweep_row(scenario):
    """The metrics of one sweep row (:data:`SWEEP_METRICS`) from one LinCov run: dict of
    3-sigma errors in m and m/s."""
    res = run(scenario)
    idx = _event_index(res)
    return {col: float(res.rss3("nav_error", block)[idx[cp]]) for col, block, cp in SWEEP_METRICS}


def sweep(scenario, variations, workers=None):
    """LinCov over the full grid of combinations of the varied keys.

    Parameters
    ----------
    scenario : Scenario the varied values are applied to (any ``--set`` already in it)
    variations : {dotted key: sequence of values}, in the scenario file's own units
        (``{"sensors.altimeter.max_altitude_km": [2, 5, 10]}``), checked as
        :func:`sweep_scenarios` says before any run
    workers : processes (None: every local core, 1: this process)

    Returns
    -------
    DataFrame, one row per combination (last key varying fastest): one column per varied
    key (named as the key, values as given), then the 3-sigma navigation position error at
    PDI, end of braking and landing (``nav_pos_3sigma_<checkpoint>_m``), the velocity error
    (``nav_vel_3sigma_<checkpoint>_mps``) and the relative (lander-to-site) position error
    at landing (``rel_pos_3sigma_landing_m``).
    """
    combos, scenarios = sweep_scenarios(scenario, variations)
    keys = list(dict(variations))
    rows = map_ordered(sweep_row, scenarios, workers)
    frame = pd.DataFrame([dict(zip(keys, c)) for c in combos])
    metrics = pd.DataFrame(rows, columns=[m[0] for m in SWEEP_METRICS])
    return pd.concat([frame, metrics], axis=1)
