"""Sensor scheduling: which measurement is processed at which tick of the master clock.

The flight software schedules its sensors from the reference timeline: a sensor with an
altitude operating range is used at the ticks where the *nominal* altitude lies inside
that range, the accelerometer while the nominal burns (or always with
``use_in_coast``), TRN measurements at the Table 8 region times of the scenario. The
Monte Carlo and LinCov read the same :class:`Schedule`, so both process exactly the same
measurement sequence. Each sensor declares its rule (:data:`lunarnav.sensors.SCHEDULES`).

The master clock is an integer tick counter of the IMU step (``scenario.simulation.imu_step``):
tick ``k`` is time ``k * step`` (s from the start of the deorbit burn). Measurements
at tick ``k`` are processed after the propagation to ``k``, in the order of
:data:`SENSORS` when several fall on the same tick.
"""

from dataclasses import dataclass, field

import numpy as np

from lunarnav import sensors
from lunarnav.constants import RHO_MOON

#: The declared sensors (:mod:`lunarnav.sensors`), in code order: the processing order
#: within one tick. Their names, rows per measurement and the unit of the rows.
SENSORS = tuple(s.name for s in sensors.SENSORS)
MEAS_DIM = tuple(s.rows for s in sensors.SENSORS)
MEAS_UNIT = tuple(s.unit for s in sensors.SENSORS)
#: The codes of the paper's sensors (measurement events).
STARCAM, ALTIMETER, VELOCIMETER, TRN_POSITION, TRN_ANGLES = (
    sensors.BY_NAME[n].code for n in ("star_camera", "altimeter", "velocimeter", "trn_position",
                                      "trn_angles"))
#: The most rows of any sensor's measurement (the padding of stacked measurements).
MAX_ROWS = max(MEAS_DIM)


def update_counts():
    """A run's (sensors, 2) int64 counts of processed and skipped updates per sensor code
    (the kernels index it by code and numba does not check bounds: sized here, once)."""
    return np.zeros((len(SENSORS), 2), dtype=np.int64)


@dataclass(frozen=True, eq=False)
class Schedule:
    """Measurement and mode timeline on the integer master clock.

    Attributes
    ----------
    step : s, one tick (the IMU / navigation / control step)
    n_ticks : number of IMU intervals from deorbit start (tick 0) to landing (tick n_ticks)
    accel_on : (n_ticks,) bool, accelerometer data used over interval [k, k+1)
    thrusting : (n_ticks,) bool, the nominal thrusts over interval [k, k+1)
    meas_tick : (m,) int64 ticks of the measurement events, non-decreasing
    meas_sensor : (m,) int64 sensor code of each event
    output_ticks : (o,) int64 ticks of the recorded outputs (0 ... n_ticks)
    map_near_tick : first tick at which the nominal range to the site is within the map's
        near-tier radius (the map error switches tier there); -1 if never
    terrain_near_tick : first tick within the altimeter's near-terrain range; -1 if never
    events : {name: tick} of the nominal events
    """

    step: float
    n_ticks: int
    accel_on: np.ndarray
    thrusting: np.ndarray
    meas_tick: np.ndarray
    meas_sensor: np.ndarray
    output_ticks: np.ndarray
    map_near_tick: int
    terrain_near_tick: int
    events: dict = field(default_factory=dict)

    def times(self, ticks):
        """Seconds from deorbit start of integer ``ticks``."""
        return np.asarray(ticks, dtype=np.float64) * self.step

    def count(self, sensor):
        """Number of measurement events of one sensor (code or name)."""
        code = SENSORS.index(sensor) if isinstance(sensor, str) else int(sensor)
        return int(np.count_nonzero(self.meas_sensor == code))


def _ticks(t, step):
    return int(round(float(t) / step))


def _periodic(period_ticks, n_ticks, mask):
    ticks = np.arange(period_ticks, n_ticks + 1, period_ticks, dtype=np.int64)
    return ticks[mask[ticks]]


def _period(rate, step, what):
    p = 1.0 / (rate * step)
    k = int(round(p))
    if k < 1 or abs(p - k) > 1e-6 * p:
        raise ValueError(f"sensors.{what}.rate_hz: period {1.0 / rate} s is not a whole number of "
                         f"IMU steps ({step} s)")
    return k


def build_schedule(scenario, nominal):
    """The :class:`Schedule` of ``scenario`` along ``nominal`` (a NominalTrajectory)."""
    step = float(scenario.simulation.imu_step)
    n_ticks = _ticks(nominal.events["landing"], step)
    t_grid = np.arange(n_ticks + 1) * step
    st = nominal.state_at(np.minimum(t_grid, nominal.t[-1]))
    rn = np.linalg.norm(st.r_i, axis=1)

    altitude = rn - RHO_MOON
    c = np.linalg.norm(np.cross(st.r_i, st.r_site_i), axis=1)
    d = np.sum(st.r_i * st.r_site_i, axis=1)
    site_range = RHO_MOON * np.arctan2(c, d)

    # burn flags over each interval [k, k+1): the nominal throttle at the interval start
    throttle = st.throttle[:-1]
    thrusting = throttle > 0.0
    sens = scenario.sensors
    if sens.accelerometer.use_in_coast:
        accel_on = np.ones(n_ticks, dtype=bool)
    else:
        accel_on = thrusting.copy()
    if not sens.accelerometer.enabled:
        accel_on[:] = False

    ticks, codes = [], []
    every = np.ones(n_ticks + 1, dtype=bool)
    trn = scenario.trn
    t_pdi = float(nominal.events["pdi"])
    for sensor in sensors.SENSORS:
        cfg = getattr(sens, sensor.name)
        if not cfg.enabled:
            continue
        if sensor.schedule == "periodic":
            t = _periodic(_period(cfg.rate, step, sensor.name), n_ticks, every)
        elif sensor.schedule == "altitude_band":
            inside = (altitude >= cfg.min_altitude) & (altitude <= cfg.max_altitude)
            t = _periodic(_period(cfg.rate, step, sensor.name), n_ticks, inside)
        else:  # "trn": the region's measurement times
            if trn.region == "none":
                continue
            rel = trn.measurement_times(rate=cfg.rate)
            t = np.array([_ticks(t_pdi + x, step) for x in rel], dtype=np.int64)
            t = t[(t >= 1) & (t <= n_ticks)]
        ticks.append(t)
        codes.append(np.full(t.size, sensor.code))
    if ticks:
        tick = np.concatenate(ticks)
        code = np.concatenate(codes).astype(np.int64)
        order = np.lexsort((code, tick))
        tick, code = tick[order], code[order]
    else:
        tick = np.zeros(0, dtype=np.int64)
        code = np.zeros(0, dtype=np.int64)

    out_every = int(round(scenario.simulation.output_interval / step))
    output_ticks = np.arange(0, n_ticks + 1, out_every, dtype=np.int64)
    if output_ticks[-1] != n_ticks:
        output_ticks = np.append(output_ticks, n_ticks)

    env = scenario.environment
    near = np.nonzero(site_range <= env.map.tier_radius)[0]
    map_near_tick = int(near[0]) if near.size else -1
    tnear = np.nonzero(site_range <= sens.altimeter.terrain_near_range)[0]
    terrain_near_tick = int(tnear[0]) if tnear.size else -1
    events = {k: _ticks(v, step) for k, v in nominal.events.items()}
    return Schedule(step=step, n_ticks=n_ticks, accel_on=accel_on, thrusting=thrusting,
                    meas_tick=tick, meas_sensor=code, output_ticks=output_ticks,
                    map_near_tick=map_near_tick, terrain_near_tick=terrain_near_tick,
                    events=events)
