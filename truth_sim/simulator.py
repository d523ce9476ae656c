"""Nonlinear closed-loop Monte Carlo run: the Python layer of the run kernel.

:func:`prepare` packs a scenario once into the kernel's inputs (:mod:`truth_sim.kernel`
holds the kernel, its layout constants, its input and state tuples and its output
columns); :func:`simulate_run` flies one run, a pure function of ``(scenario, run index,
root seed)``, drawing from the run's generators, one per error source
(:func:`run_generators`); :func:`simulate_to` and :func:`fly_from` stop a run at a tick
and continue it; :func:`check_continuation` checks that a continued run equals the run
flown in one go.
"""

from dataclasses import dataclass, field

import numpy as np

from flight_sw.ekf import covariance_ticks, initial_covariance, initial_estimate
from flight_sw.schedule import SENSORS, TRN_ANGLES, TRN_POSITION, build_schedule, update_counts
from lunarnav.constants import OMEGA_MOON
from lunarnav.frames import lvlh_dcm, moon_rotation_dcm, relative_velocity
from lunarnav.model_arrays import initial_truth_covariance, scenario_arrays
from lunarnav.models.markov import markov_phi_q
from lunarnav.rotations import quat_from_rotvec, quat_mul, rotvec_from_quat, step_rotvecs
from lunarnav.scenario import ScenarioError, load_scenario
from lunarnav.sources import STREAM, STREAMS, stream_generators
from lunarnav.states import N_PARAM, TRUTH, TRUTH_FULL
from trajectory.design import build_nominal, cached_nominal
# the run's table columns, status codes and state, re-exported: what a caller of a run reads
from truth_sim.kernel import (_E_P, _P_TRN0, _P_TRN1, _T_Q, _T_R, _T_RO, _T_V, _T_W,
                              DIVERGENCE_LIMIT_M, N_OUTPUT_COLUMNS, N_RESIDUAL_COLUMNS,
                              N_TOUCHDOWN_COLUMNS, OUTPUT_COLUMNS, OUTPUT_GROUPS, OUTPUT_UNITS,
                              PSD_ORDER, RESIDUAL_COLUMNS, STATUS_COVARIANCE, STATUS_DIVERGED,
                              STATUS_EXCEPTION, STATUS_NONFINITE, STATUS_OK, STATUS_TEXT,
                              TOUCHDOWN_COLUMNS, TOUCHDOWN_UNITS, FilterArrays, GeometryArrays,
                              NominalArrays, RunState, ScheduleArrays, TruthArrays, _param_streams,
                              _run_kernel, _site_altitude, touchdown_into)

__all__ = [
    "prepare", "SimulationSetup", "simulate_run", "simulate_to", "fly_from", "fly_state",
    "RunResult", "RunPoint", "RunState", "initial_state", "copy_state", "initial_truth",
    "initial_normals", "truth_of_normals", "N_INITIAL_DRAWS", "run_seed_sequence",
    "run_generators", "generator_states", "generators_of", "touchdown_of",
    "TOUCHDOWN_EXTRAPOLATION_S", "check_continuation", "warm_up",
    "OUTPUT_COLUMNS", "N_OUTPUT_COLUMNS", "OUTPUT_GROUPS", "OUTPUT_UNITS", "RESIDUAL_COLUMNS",
    "N_RESIDUAL_COLUMNS", "TOUCHDOWN_COLUMNS", "N_TOUCHDOWN_COLUMNS", "TOUCHDOWN_UNITS",
    "STATUS_OK", "STATUS_NONFINITE", "STATUS_DIVERGED", "STATUS_COVARIANCE", "STATUS_EXCEPTION",
    "STATUS_TEXT", "DIVERGENCE_LIMIT_M",
]


# ================================================================ Python layer
@dataclass(frozen=True, eq=False)
class SimulationSetup:
    """Everything a run needs, packed once per scenario (arrays for the kernel).

    Build it with :func:`prepare`. ``n_run`` is the last tick flown (``t_end``);
    ``output_ticks`` the recorded ticks; ``arrays`` the scenario's model arrays
    (:class:`lunarnav.model_arrays.ScenarioArrays`) the kernel's are packed from.
    """

    scenario: object
    nominal: object
    schedule: object
    n_run: int
    output_ticks: np.ndarray
    arrays: object
    nom: tuple
    sch: tuple
    tru: tuple
    flt: tuple
    geo: tuple
    init: dict = field(default_factory=dict)


def _mean_rates(nominal):
    """Nominal mean body rate over the tick ending at each tick (rad/s); tick 0: the rate."""
    q = np.ascontiguousarray(nominal.q_i_l)
    return np.vstack([nominal.omega_l[:1], step_rotvecs(q) / nominal.dt])


def _cov_sqrt(c):
    """A square root ``L`` with ``L L^T = c`` (Cholesky; eigen-decomposition if singular)."""
    c = np.asarray(c, dtype=float)
    if not np.any(c):
        return np.zeros_like(c)
    try:
        return np.linalg.cholesky(c)
    except np.linalg.LinAlgError:
        w, v = np.linalg.eigh(0.5 * (c + c.T))
        return v * np.sqrt(np.clip(w, 0.0, None))


def _read_only(x):
    """``x`` as a read-only C-contiguous float64 array (a view when it already is one).
    Every nominal array reaches the kernel read-only, whether the nominal was just built
    (writable arrays) or read from the cache (some read-only), so the kernel has one
    signature and compiles once, not once per kind of nominal."""
    out = np.ascontiguousarray(x, dtype=np.float64).view()
    out.flags.writeable = False
    return out


def _thrust_limits(vehicle, nominal):
    """(n, 2) thrust acceleration (m/s^2) at the vehicle's minimum and maximum throttle
    along the nominal: the full thrust (:meth:`VehicleConfig.full_thrust` at the nominal's
    PDI mass) over the nominal's mass at each sample."""
    mass = np.asarray(nominal.mass, dtype=float)
    full = vehicle.full_thrust(np.interp(nominal.events["pdi"], nominal.t, mass)) / mass
    return np.ascontiguousarray(np.stack([vehicle.throttle_min * full,
                                          vehicle.throttle_max * full], axis=1))


def prepare(scenario, t_end=None, coast_ticks=20, burn_ticks=10, nominal=None):
    """Pack a scenario into the kernel's arrays (nominal, schedule, models, geometry).

    Parameters
    ----------
    scenario : lunarnav.scenario.Scenario
    t_end : float, optional, s from deorbit start: stop the runs there (short segments
        for tests); default the landing
    coast_ticks, burn_ticks : covariance-propagation segment limits
        (:func:`flight_sw.ekf.covariance_ticks`)
    nominal : optional NominalTrajectory of the scenario (default: built, cached)
    """
    if nominal is None:
        nominal = build_nominal(scenario)
    sim = scenario.simulation
    dt = float(sim.imu_step)
    if abs(dt - nominal.dt) > 1e-12:
        raise ScenarioError(f"simulation.imu_step_s: the Monte Carlo runs on the nominal's "
                            f"{nominal.dt} s grid, got {dt} s")
    n_sub = int(round(dt / sim.dynamics_step))
    schedule = build_schedule(scenario, nominal)
    n = schedule.n_ticks
    n_run = n if t_end is None else int(round(float(t_end) / dt))
    if not 1 <= n_run <= n:
        raise ValueError(f"t_end must lie in (0, {n * dt}] s, got {t_end}")
    n_rows = n + 1
    arrays = scenario_arrays(scenario)
    nom = NominalArrays(
        r=_read_only(nominal.r_i[:n_rows]), v=_read_only(nominal.v_i[:n_rows]),
        a=_read_only(nominal.a_thrust_i[:n_rows]), q=_read_only(nominal.q_i_l[:n_rows]),
        w_prev=_read_only(_mean_rates(nominal)[:n_rows]),
        tff=_read_only(nominal.torque_feedforward(arrays.inertia)[:n_rows]),
        site=_read_only(nominal.r_site_i[:n_rows]),
        a_lim=_read_only(_thrust_limits(scenario.vehicle, nominal)[:n_rows]))
    cov_epoch = np.zeros(n + 1, dtype=np.bool_)
    cov_epoch[covariance_ticks(schedule, n_run, coast_ticks, burn_ticks)] = True
    out_ticks = schedule.output_ticks[schedule.output_ticks <= n_run].astype(np.int64)
    if out_ticks[-1] != n_run:
        out_ticks = np.append(out_ticks, n_run)
        cov_epoch[n_run] = True
    keep = schedule.meas_tick <= n_run
    if schedule.meas_sensor.size and not (0 <= schedule.meas_sensor.min()
                                          and schedule.meas_sensor.max() < len(SENSORS)):
        raise ValueError(f"schedule: sensor codes must lie in [0, {len(SENSORS)}) (the kernel's "
                         f"counts), got {schedule.meas_sensor.min()} .. "
                         f"{schedule.meas_sensor.max()}")
    trn = schedule.meas_tick[(schedule.meas_sensor == TRN_POSITION)
                             | (schedule.meas_sensor == TRN_ANGLES)]
    sch = ScheduleArrays(
        accel_on=np.asarray(schedule.accel_on, dtype=np.bool_),
        thrusting=np.asarray(schedule.thrusting, dtype=np.bool_),
        meas_tick=np.ascontiguousarray(schedule.meas_tick[keep], dtype=np.int64),
        meas_sensor=np.ascontiguousarray(schedule.meas_sensor[keep], dtype=np.int64),
        out_tick=out_ticks, cov_epoch=cov_epoch,
        map_near_tick=int(schedule.map_near_tick), terrain_near_tick=int(schedule.terrain_near_tick),
        trn_start_tick=int(trn.min()) - 1 if trn.size else -1)

    tr, fl = arrays.truth, arrays.filter
    # The truth carries the TRN errors at unit sigma and scales them where a TRN
    # measurement reads them: before the first fix nothing else depends on the TRN
    # accuracy (the filter's TRN states are set to their steady state at
    # ``trn_start_tick``), so runs that differ only in it share that part bit for bit.
    sig_unit = np.array(tr.sigma, dtype=float)
    sig_unit[_P_TRN0:_P_TRN1] = 1.0
    phi, qd = markov_phi_q(sig_unit, tr.tau, dt)
    tru = TruthArrays(
        p_phi=phi, p_sq=np.sqrt(qd), terrain_d=tr.terrain_d, terrain_far=tr.terrain_far,
        terrain_near=tr.terrain_near, env_sigma=tr.env_sigma, env_d=tr.env_d,
        map_near=tr.map_near, psd=np.array([tr.psd[k] for k in PSD_ORDER]),
        inertia=arrays.inertia, inertia_inv=arrays.inertia_inv,
        sc_sig=tr.meas_sigma["star_camera"], vel_sig=tr.meas_sigma["velocimeter"],
        trnpos_sig=tr.meas_sigma["trn_position"], trnang_sig=tr.meas_sigma["trn_angles"],
        alt_edges=tr.alt_edges, alt_sig=tr.alt_sigma, q_l_sc=tr.q_l_sc,
        T_l_vel=tr.mounts["velocimeter"], T_l_trnpos=tr.mounts["trn_position"],
        T_l_trnang=tr.mounts["trn_angles"],
        trn_scale=np.ascontiguousarray(tr.sigma[_P_TRN0:_P_TRN1], dtype=float))
    flt = FilterArrays(
        inv_tau=fl.rate, inv_d=fl.env_rate, var_m=fl.var, terrain_d=fl.terrain_d,
        terrain_near_var=fl.terrain_near ** 2, map_near_var=fl.map_near ** 2,
        s_a=np.full(3, fl.psd["nongrav"]), s_accel=np.full(3, fl.psd["accel"]),
        s_gyro=np.full(3, fl.psd["gyro"]), sc_var=fl.meas_sigma["star_camera"] ** 2,
        vel_var=fl.meas_sigma["velocimeter"] ** 2, trnpos_var=fl.meas_sigma["trn_position"] ** 2,
        trnang_var=fl.meas_sigma["trn_angles"] ** 2, alt_edges=fl.alt_edges, alt_sig=fl.alt_sigma)
    geo = GeometryArrays(
        q_l_sc=fl.q_l_sc, T_l_vel=fl.mounts["velocimeter"], T_l_trnpos=fl.mounts["trn_position"],
        T_l_trnang=fl.mounts["trn_angles"], K_r=arrays.K_r, K_v=arrays.K_v, K_th=arrays.K_theta,
        K_w=arrays.K_omega, site_lat=arrays.site_lat, site_lon=arrays.site_lon,
        moon_step=moon_rotation_dcm(dt, OMEGA_MOON), dt=dt, n_sub=n_sub,
        saturate=bool(scenario.vehicle.throttle_saturation))
    # the initial truth errors are drawn block by block (initial_truth)
    c0 = initial_truth_covariance(scenario, nominal, "truth")
    init = {"xh0": initial_estimate(nominal, 0), "p0": initial_covariance(scenario, nominal)}
    for key, blk in (("L_rv", ("r", "v")), ("L_att", ("theta",)), ("L_rate", ("omega",)),
                     ("L_site", ("r_o",))):
        idx = np.concatenate([TRUTH.index(b) for b in blk])
        init[key] = _cov_sqrt(c0[np.ix_(idx, idx)])
    init["sig_p"], init["sig_e"] = sig_unit, tr.env_sigma
    return SimulationSetup(scenario=scenario, nominal=nominal, schedule=schedule, n_run=n_run,
                           output_ticks=out_ticks, arrays=arrays, nom=nom, sch=sch, tru=tru,
                           flt=flt, geo=geo, init=init)


def run_seed_sequence(root_seed, run_index):
    """``SeedSequence`` of run ``run_index``: child ``run_index`` of ``SeedSequence(root_seed)``;
    the run's streams are its children (:func:`lunarnav.sources.stream_seed`)."""
    return np.random.SeedSequence(int(root_seed), spawn_key=(int(run_index),))


def run_generators(root_seed, run_index):
    """The run's generators, one per error source (:data:`lunarnav.sources.STREAMS` order;
    :func:`lunarnav.sources.stream_generators`)."""
    return stream_generators(root_seed, run_index)


#: The stream of each of the 84 initial draws (:func:`initial_normals`).
_INITIAL_STREAMS = ([STREAM["initial_state"]] * 12 + [STREAM["map_tie"]] * 3 + _param_streams()
                    + [STREAM["map"]] * 3 + [STREAM["gravity"]] * 3)
N_INITIAL_DRAWS = len(_INITIAL_STREAMS)


def initial_normals(rngs):
    """The run's 84 initial standard normals, in the order :func:`truth_of_normals` uses
    them: position/velocity (6), attitude (3), rate (3) from ``initial_state``'s stream,
    the site (3) from ``map_tie``'s, each parameter from its source's, eps_map (3) from
    ``map``'s and eps_grav (3) from ``gravity``'s: each stream's first draws."""
    z = np.empty(N_INITIAL_DRAWS)
    for i, k in enumerate(_INITIAL_STREAMS):
        z[i] = rngs[k].standard_normal()
    return z


def initial_truth(setup, rngs):
    """Draw the initial truth state (85,) from the scenario's truth covariances with the
    run's generators ``rngs`` (:func:`run_generators`): :func:`truth_of_normals` of
    :func:`initial_normals`."""
    return truth_of_normals(setup, initial_normals(rngs))


def truth_of_normals(setup, z):
    """The initial truth state (85,) of the 84 standard normals ``z`` (:func:`initial_normals`
    order): position/velocity (6), attitude (3), rate (3), site (3), parameters (63),
    environment (6), each scaled by its covariance's square root."""
    nominal = setup.nominal
    ini = setup.init
    z = np.asarray(z, dtype=float)
    if z.shape != (N_INITIAL_DRAWS,):
        raise ValueError(f"z must have shape ({N_INITIAL_DRAWS},), got {z.shape}")
    x = np.zeros(TRUTH_FULL["eps_grav"].stop)
    d_rv = ini["L_rv"] @ z[0:6]
    d_att = ini["L_att"] @ z[6:9]
    d_w = ini["L_rate"] @ z[9:12]
    d_site = ini["L_site"] @ z[12:15]
    z_p = z[15:15 + N_PARAM]
    z_e = z[15 + N_PARAM:]
    x[TRUTH_FULL["r_o"]] = nominal.r_site_i[0] + d_site
    x[TRUTH_FULL["r"]] = nominal.r_i[0] + d_rv[:3]
    x[TRUTH_FULL["v"]] = nominal.v_i[0] + d_rv[3:]
    x[TRUTH_FULL["q"]] = quat_mul(quat_from_rotvec(d_att), nominal.q_i_l[0].copy())
    x[TRUTH_FULL["omega"]] = nominal.omega_l[0] + d_w
    x[TRUTH_FULL["params"]] = ini["sig_p"] * z_p
    x[TRUTH_FULL["eps_map"].start:TRUTH_FULL["eps_grav"].stop] = ini["sig_e"] * z_e
    return x


@dataclass(frozen=True, eq=False)
class RunResult:
    """One run: its index, seed, status and the output table (rows x OUTPUT_COLUMNS).

    ``table`` holds the rows recorded up to the failure for a failed run; ``counts``
    (sensors, 2) processed / skipped updates per sensor (flight_sw.schedule order).
    """

    index: int
    root_seed: int
    status: int
    tick: int
    error: str
    table: np.ndarray
    counts: np.ndarray
    #: (n_meas, RESIDUAL_COLUMNS) filter residuals when asked for (:func:`simulate_run`)
    residuals: np.ndarray = None
    #: (2,) ticks whose thrust command was beyond the engine's throttle range: above the
    #: maximum, below the minimum (cut or raised to it with ``vehicle.throttle_saturation``;
    #: zeros: never)
    saturation: np.ndarray = field(default_factory=lambda: np.zeros(2, dtype=np.int64))
    #: (TOUCHDOWN_COLUMNS,) the touchdown record (:func:`touchdown_of`; NaN: none)
    touchdown: np.ndarray = field(default_factory=lambda: np.full(N_TOUCHDOWN_COLUMNS, np.nan))

    @property
    def ok(self):
        return self.status == STATUS_OK

    def frame(self):
        """The table as a pandas DataFrame with a ``run`` column."""
        import pandas as pd  # here: the kernels' modules import without pandas (workers)

        df = pd.DataFrame(self.table, columns=list(OUTPUT_COLUMNS))
        df.insert(0, "run", np.int64(self.index))
        return df


def initial_state(setup, x0):
    """The :class:`RunState` at deorbit of a run whose initial truth is ``x0``."""
    xh = np.array(setup.init["xh0"], dtype=float)
    return RunState(x=np.array(x0, dtype=float), xh=xh, p=np.array(setup.init["p0"], dtype=float),
                    inv_tau=setup.flt.inv_tau.copy(), var_m=setup.flt.var_m.copy(),
                    seg_x=xh.copy(), acc_dv=np.zeros(3), acc_dth=np.zeros(3),
                    w_meas=setup.nom.w_prev[0].copy(),
                    map_sig_t=setup.tru.env_sigma[0:3].copy(),
                    terrain=np.array([setup.tru.terrain_far], dtype=float),
                    counters=np.zeros(6, dtype=np.int64),
                    touchdown=np.full(N_TOUCHDOWN_COLUMNS, np.nan))


def copy_state(state):
    """A deep copy of a :class:`RunState`."""
    return RunState(*(a.copy() for a in state))


@dataclass(eq=False)
class RunPoint:
    """A run stopped at a tick, to be continued (:func:`fly_from`): its state, its
    generators' states (one per stream), the output rows recorded so far and the update
    counts."""

    index: int
    root_seed: int
    status: int
    tick: int
    error: str
    state: RunState
    rng_state: tuple
    table: np.ndarray
    counts: np.ndarray
    residuals: np.ndarray = None

    @property
    def ok(self):
        return self.status == STATUS_OK


def fly_state(setup, state, rngs, n_stop, out, counts, res=None):
    """Fly the kernel of ``setup`` from ``state`` (a :class:`RunState`, changed in place)
    with the run's generators ``rngs`` (:func:`run_generators`) up to tick ``n_stop``, recording into ``out`` (and the
    filter residuals into ``res``, (n_meas, RESIDUAL_COLUMNS), when given) and adding to
    ``counts``; returns ``(status, tick, error text)``, never raises."""
    res = _NO_RESIDUALS if res is None else res
    try:
        status, tick = _run_kernel(setup.nom, setup.sch, setup.tru, setup.flt, setup.geo, state,
                                   rngs, int(n_stop), out, counts, res)
        error = "" if status == STATUS_OK else f"{STATUS_TEXT[status]} at t = {tick * setup.geo.dt:.1f} s"
    except Exception as exc:  # a failed run is recorded, the campaign goes on
        status, tick, error = STATUS_EXCEPTION, -1, f"{type(exc).__name__}: {exc}"
    return int(status), int(tick), error


def simulate_run(setup, run_index, root_seed, residuals=False):
    """Fly run ``run_index`` of the campaign with root seed ``root_seed``.

    Returns a :class:`RunResult`; a NaN, a divergence or an exception inside is
    reported through ``status`` / ``error``, never raised. ``residuals``: also record
    every update's innovation, onboard ``S`` and NIS (``RunResult.residuals``); the run
    is the same either way, bit for bit.
    """
    point = simulate_to(setup, run_index, root_seed, setup.n_run, residuals)
    sat = (point.state.counters[4:6].copy() if point.state is not None
           else np.zeros(2, dtype=np.int64))
    return RunResult(index=point.index, root_seed=point.root_seed, status=point.status,
                     tick=point.tick, error=point.error, table=point.table, counts=point.counts,
                     residuals=point.residuals, saturation=sat,
                     touchdown=touchdown_of(setup, point))


#: Longest extrapolation to touchdown (s) past the nominal's landing; a run that would need
#: more (hovering, climbing) has no touchdown record.
TOUCHDOWN_EXTRAPOLATION_S = 30.0


def touchdown_of(setup, point):
    """The touchdown record (TOUCHDOWN_COLUMNS) of a run stopped at ``point``: the
    kernel's, when the truth crossed the site's sphere; else, for a run flown to the
    nominal's landing and still above the ground and descending there, the touchdown at its
    final surface-relative velocity with its final navigation error (``extrapolated`` 1:
    the nominal ends at landing, so the closed loop cannot be flown further); else NaN."""
    st = point.state
    if st is None or not np.isnan(st.touchdown[0]):
        return np.full(N_TOUCHDOWN_COLUMNS, np.nan) if st is None else st.touchdown.copy()
    out = np.full(N_TOUCHDOWN_COLUMNS, np.nan)
    if not point.ok or point.tick != setup.schedule.n_ticks:
        return out
    x = st.x
    r, v, ro = x[_T_R:_T_R + 3], x[_T_V:_T_V + 3], x[_T_RO:_T_RO + 3]
    up = ro / np.linalg.norm(ro)
    rate = -float(relative_velocity(r, v, OMEGA_MOON) @ up)
    h = float(_site_altitude(x))
    if not rate > 0.0 or h / rate > TOUCHDOWN_EXTRAPOLATION_S:
        return out
    dt = h / rate
    ro_x = ro + np.cross([0.0, 0.0, OMEGA_MOON], ro) * dt
    xh = st.xh.copy()           # the estimate moves with the truth: the error is the final one
    xh[0:3] += ro_x - ro
    xh[3:6] += v * dt
    nom = setup.nom
    touchdown_into(out, point.tick * setup.geo.dt + dt, 1.0, r + v * dt, v.copy(), ro_x,
                   x[_T_Q:_T_Q + 4].copy(), x[_T_W:_T_W + 3].copy(), xh, OMEGA_MOON,
                   lvlh_dcm(nom.r[-1], nom.v[-1]))
    return out


#: The kernel's ``res`` when no residual is recorded.
_NO_RESIDUALS = np.empty((0, N_RESIDUAL_COLUMNS))


def simulate_to(setup, run_index, root_seed, tick, residuals=False):
    """Fly run ``run_index`` from deorbit up to ``tick`` (<= ``setup.n_run``) and return
    the :class:`RunPoint` there; :func:`fly_from` continues it. ``residuals``: record
    the filter residuals (:data:`RESIDUAL_COLUMNS`, one row per scheduled measurement)."""
    tick = int(tick)
    if not 0 <= tick <= setup.n_run:
        raise ValueError(f"tick must lie in [0, {setup.n_run}], got {tick}")
    rngs = run_generators(root_seed, run_index)
    out = np.full((setup.output_ticks.shape[0], N_OUTPUT_COLUMNS), np.nan)
    counts = update_counts()
    res = (np.full((setup.sch.meas_tick.shape[0], N_RESIDUAL_COLUMNS), np.nan) if residuals
           else None)
    try:
        state = initial_state(setup, initial_truth(setup, rngs))
    except Exception as exc:  # noqa: BLE001 - recorded like a failure inside the kernel
        return RunPoint(int(run_index), int(root_seed), STATUS_EXCEPTION, -1,
                        f"{type(exc).__name__}: {exc}", None, None, out, counts, res)
    status, t_end, error = fly_state(setup, state, rngs, tick, out, counts, res)
    return RunPoint(int(run_index), int(root_seed), status, t_end, error, state,
                    generator_states(rngs), out, counts, res)


def fly_from(setup, point, tick=None):
    """Continue the run stopped at ``point`` (a :class:`RunPoint`, left unchanged) with
    the kernel inputs of ``setup`` up to ``tick`` (default ``setup.n_run``).

    ``setup`` may differ from the one ``point`` was flown with only where the run has not
    yet read it: a continued run then equals the run flown in one go with ``setup``, bit
    for bit (the TRN accuracy before the first fix: :func:`prepare`). Returns a
    :class:`RunPoint` whose table holds the rows of both parts.
    """
    tick = setup.n_run if tick is None else int(tick)
    if not point.ok:
        return point
    if not point.state.counters[3] <= tick <= setup.n_run:
        raise ValueError(f"tick must lie in [{point.state.counters[3]}, {setup.n_run}], got {tick}")
    state = copy_state(point.state)
    rngs = generators_of(point.rng_state)
    out = (np.full((setup.output_ticks.shape[0], N_OUTPUT_COLUMNS), np.nan)
           if point.table is None else point.table.copy())
    counts = point.counts.copy()
    res = None if point.residuals is None else point.residuals.copy()
    status, t_end, error = fly_state(setup, state, rngs, tick, out, counts, res)
    return RunPoint(point.index, point.root_seed, status, t_end, error, state,
                    generator_states(rngs), out, counts, res)


def generator_states(rngs):
    """The states of the generators ``rngs`` (a tuple of the PCG64 state dicts, plain data)."""
    return tuple(g.bit_generator.state for g in rngs)


def generators_of(states):
    """Generators in the states ``states`` (:func:`generator_states`), one per stream."""
    if len(states) != len(STREAMS):
        raise ValueError(f"expected {len(STREAMS)} generator states (one per stream), "
                         f"got {len(states)}")
    out = []
    for st in states:
        g = np.random.Generator(np.random.PCG64())
        g.bit_generator.state = st
        out.append(g)
    return tuple(out)


#: Kernel inputs that may differ between runs sharing a prefix: the TRN accuracy, which
#: the kernel reads only at and after ``sch.trn_start_tick`` (:func:`prepare`).
_TRN_FIELDS = {"tru": ("trn_scale", "trnpos_sig", "trnang_sig"),
               "flt": ("trnpos_var", "trnang_var")}


def _differs(a, b):
    a, b = np.asarray(a), np.asarray(b)
    return a.shape != b.shape or not np.array_equal(a, b)


def check_continuation(a, b, tick, since=0):
    """Raise ValueError unless a run flown with setup ``a`` over ticks ``since .. tick``
    may be continued with setup ``b`` as if ``b`` had flown it: every kernel input the
    run reads there is equal in both, except the TRN accuracy (the TRN errors' sigmas,
    noises and filter variances), which the kernel reads from ``sch.trn_start_tick`` on;
    neither setup's ``trn_start_tick`` may fall inside ``[since, tick)``, and ``b``'s
    initial state must equal ``a``'s when ``since`` is 0.
    """
    tick, since = int(tick), int(since)
    bad = []
    for name in ("nom", "geo"):
        for f, x in getattr(a, name)._asdict().items():
            if _differs(x, getattr(getattr(b, name), f)):
                bad.append(f"{name}.{f}")
    for name in ("tru", "flt"):
        for f, x in getattr(a, name)._asdict().items():
            if f in _TRN_FIELDS.get(name, ()):
                continue
            y = getattr(getattr(b, name), f)
            if f == "var_m" and np.size(x) == np.size(y):    # but the TRN variances
                keep = np.ones(np.size(x), dtype=bool)
                keep[_P_TRN0:_P_TRN1] = False
                x, y = np.asarray(x)[keep], np.asarray(y)[keep]
            if _differs(x, y):
                bad.append(f"{name}.{f}")
    sa, sb = a.sch, b.sch
    for f in ("accel_on", "thrusting", "map_near_tick", "terrain_near_tick"):
        if _differs(getattr(sa, f), getattr(sb, f)):
            bad.append(f"sch.{f}")
    if _differs(sa.cov_epoch[:tick + 1], sb.cov_epoch[:tick + 1]):
        bad.append("sch.cov_epoch")
    ma, mb = sa.meas_tick <= tick, sb.meas_tick <= tick
    if _differs(sa.meas_tick[ma], sb.meas_tick[mb]) or \
            _differs(sa.meas_sensor[ma], sb.meas_sensor[mb]):
        bad.append("sch.meas_tick/meas_sensor")
    if _differs(sa.out_tick[sa.out_tick <= tick], sb.out_tick[sb.out_tick <= tick]):
        bad.append("sch.out_tick")
    for who, s in (("a", sa), ("b", sb)):
        if since <= s.trn_start_tick < tick:
            bad.append(f"sch.trn_start_tick of {who} ({s.trn_start_tick}) inside "
                       f"[{since}, {tick})")
    if since == 0:
        for k in ("xh0", "L_rv", "L_att", "L_rate", "L_site", "sig_p", "sig_e"):
            if _differs(a.init[k], b.init[k]):
                bad.append(f"init.{k}")
        keep = np.ones(a.init["p0"].shape[0], dtype=bool)
        keep[_E_P + _P_TRN0:_E_P + _P_TRN1] = False
        if _differs(a.init["p0"][np.ix_(keep, keep)], b.init["p0"][np.ix_(keep, keep)]):
            bad.append("init.p0")
    if bad:
        raise ValueError(f"the run cannot continue from tick {tick} with the other inputs: "
                         f"they differ in {', '.join(bad)}")


def warm_up(scenario="high"):
    """Load the simulator's compiled code into this process (numba's cache), ahead of runs.

    Prepares ``scenario`` (shipped name or path) on its nominal from the on-disk cache
    and flies one 0.1 s tick; the kernel's types do not depend on the scenario, so the
    campaign's runs of any scenario then start without loading. A campaign's fork
    server does this once and its workers fork warm (:mod:`truth_sim.preload`).
    Without a cached nominal only numba itself is started (no trajectory is flown for a
    warm-up). Returns True when the run kernel was loaded; never raises (a failure here
    only means the first run loads the code itself).
    """
    try:
        sc = load_scenario(scenario)
        nominal = cached_nominal(sc)
        if nominal is None:
            rotvec_from_quat(np.array([0.0, 0.0, 0.0, 1.0]))
            return False
        setup = prepare(sc, t_end=sc.simulation.imu_step, nominal=nominal)
        return simulate_run(setup, 0, 0).ok
    except Exception:  # noqa: BLE001 - an optimization only
        return False
