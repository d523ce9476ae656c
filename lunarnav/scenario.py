"""Scenario files: TOML in the tables' own units -> frozen dataclasses in SI.

A scenario file holds every number of one analysis case, written in the units of the
paper's tables with the unit carried in the key name (``bias_ug = 30``,
``misalignment_arcsec = 20``, ``correlation_distance_km = 400``). Error magnitudes
are 1-sigma unless the key says ``3sigma`` (``north_east_3sigma_m = 100``). The loader
converts every value to SI in one place (:func:`_to_si`, factors from
:data:`lunarnav.constants.UNIT_TO_SI`), validates everything once, and returns a
:class:`Scenario`: one frozen dataclass per subsystem, fields in SI and named without
unit suffix. ``docs/scenarios.md`` lists every key.

Public API::

    load_scenario(name_or_path) -> Scenario
    available_scenarios() -> tuple of shipped names
    Scenario.with_overrides({"sensors.altimeter.max_altitude_km": 120}) -> Scenario
    Scenario.with_sources(only=("gravity",)) / with_sources(without=("map",)) -> Scenario
    Scenario.param_sigma_tau(which="truth"|"filter", speed=None) -> (sigma[63], tau[63])
    Scenario.initial_covariance_lvlh(which) -> (6, 6)
    ... (see the Scenario class for the other kernel-facing arrays)

A file may start from another one: ``base = "high"`` (a shipped name or a path relative
to the file) merges the file's tables over the base's, key by key.
"""

import copy
import difflib
import hashlib
import json
import math
import os
import tomllib
from dataclasses import dataclass, field, fields as dc_fields
from importlib import resources
from pathlib import Path

import numpy as np

from lunarnav import constants
from lunarnav.errors import InputError
from lunarnav.states import N_PARAM, PARAM_BLOCKS, param_offset


class ScenarioError(InputError):
    """A scenario value is missing, unknown, of the wrong type or out of range.

    The message names the field (dotted TOML path) and the problem. When several
    problems are found at once the message holds one line per problem and
    ``errors`` lists them as ``(path, problem)`` pairs.
    """

    def __init__(self, message, errors=()):
        super().__init__(message)
        self.errors = tuple(errors)


# ===================================================================== subsystem dataclasses


@dataclass(frozen=True)
class TrajectoryConfig:
    """Reference-trajectory design (trajectories.md), SI units.

    Guidance-frame 2-vectors are (downrange, up) in a site-centred frame whose x axis
    points downrange (from the site toward where the lander goes) and y axis up.
    """

    name: str                          # "high" or "low"
    orbit_altitude: float              # m, initial circular orbit (100 km)
    perilune_altitude: float           # m, initial guess of the descent-orbit perilune
    site_latitude: float               # rad
    site_longitude: float              # rad
    orbit_inclination: float           # rad, 0 = prograde equatorial
    pdi_range: float                   # m, surface distance to the site at PDI (target)
    pdi_altitude: float                # m, altitude above the mean radius at PDI (target)
    braking_duration: float            # s, PDI -> high gate
    high_gate_range: float             # m, surface distance to the site at high gate
    high_gate_altitude: float          # m
    high_gate_velocity: tuple          # (v_h, v_v) m/s, local horizontal / vertical
    approach_duration: float           # s, high gate -> vertical-descent gate
    vd_gate_altitude: float            # m, altitude of the vertical-descent gate above the site
    vd_gate_velocity: tuple            # (downrange, up) m/s
    vd_gate_acceleration: tuple        # (downrange, up) m/s^2 (approach target acceleration)
    vd_deceleration: float             # m/s^2, constant net deceleration of the final descent
    touchdown_speed: float             # m/s
    open_loop_time: float              # s, last part of each phase flown open loop (2 s)
    trn_region_duration: float         # s, length of each TRN region (60 s)


@dataclass(frozen=True)
class VehicleConfig:
    """Lander vehicle (trajectories.md "Vehicle"; spec.md Altair-class defaults), SI units."""

    isp: float                         # s
    initial_thrust_accel: float        # m/s^2 at PDI with full throttle
    throttle_min: float                # fraction of full thrust
    throttle_max: float                # fraction of full thrust
    initial_mass: float                # kg at deorbit
    inertia: tuple                     # (Ixx, Iyy, Izz) kg m^2, principal, body axes


# ------------------------------------------------------------------ environment
@dataclass(frozen=True)
class GravityErrorConfig:
    """Gravity-model error eps_grav (eq. 13, Table 4): distance-correlated Markov, per axis."""

    compensation: bool                 # True: use the compensated sigma (Apollo-style)
    sigma: float                       # m/s^2, 1-sigma without compensation (20 mGal)
    compensated_sigma: float           # m/s^2, 1-sigma with compensation (2 mGal)
    correlation_distance: float        # m, d in tau = d/|v| (400 km); inf = random constant

    @property
    def effective_sigma(self):
        """1-sigma in use (m/s^2): ``compensated_sigma`` when compensation is on."""
        return self.compensated_sigma if self.compensation else self.sigma


@dataclass(frozen=True)
class NongravConfig:
    """Random non-gravitational acceleration w_a (eq. 14), white, per inertial axis."""

    noise: float                       # m/s/sqrt(s); S_a = noise^2 I (m^2/s^3)


@dataclass(frozen=True)
class AttitudeDisturbanceConfig:
    """Random angular acceleration w_alpha (eq. 15), white, per body axis."""

    noise: float                       # rad/s^2/sqrt(s); S_alpha = noise^2 I (rad^2/s^3)


@dataclass(frozen=True)
class MapTieConfig:
    """Map-tie error: inertial position of the landing site r_o (1-sigma, site axes)."""

    north_east: float                  # m, 1-sigma north and east (100 m 3-sigma)
    radial: float                      # m, 1-sigma up (10 m 3-sigma)


@dataclass(frozen=True)
class MapConfig:
    """Terrain-map error eps_map (3 states, site axes), two tiers (spec.md)."""

    far: float                         # m, 1-sigma per axis beyond tier_radius (300 m 3-sigma)
    near: float                        # m, 1-sigma per axis within tier_radius (30 m 3-sigma)
    tier_radius: float                 # m, distance from the site of the tier change (10 km)
    correlation_distance: float        # m, d in tau = d/|v|; inf = random bias per tier


@dataclass(frozen=True)
class EnvironmentConfig:
    """Environment error models (Table 4, Section VI.A)."""

    gravity: GravityErrorConfig
    nongrav: NongravConfig
    attitude_disturbance: AttitudeDisturbanceConfig
    map_tie: MapTieConfig
    map: MapConfig


# ------------------------------------------------------------------ initial errors
@dataclass(frozen=True)
class InitialErrorSet:
    """Initial position/velocity errors at deorbit, 1-sigma in LVLH (Table 4, Section V)."""

    downrange: float                   # m
    crosstrack: float                  # m
    altitude: float                    # m
    downrange_rate: float              # m/s
    crosstrack_rate: float             # m/s
    altitude_rate: float               # m/s
    corr_downrange_altitude_rate: float  # correlation coefficient (-0.9)
    corr_downrange_rate_altitude: float  # correlation coefficient (-0.9)

    def covariance(self):
        """6x6 covariance (m, m/s) of (downrange, cross, altitude, and their rates)."""
        s = np.array([self.downrange, self.crosstrack, self.altitude,
                      self.downrange_rate, self.crosstrack_rate, self.altitude_rate])
        c = np.eye(6)
        c[0, 5] = c[5, 0] = self.corr_downrange_altitude_rate
        c[3, 2] = c[2, 3] = self.corr_downrange_rate_altitude
        return c * np.outer(s, s)


@dataclass(frozen=True)
class InitialErrorConfig:
    """Initial state errors: the selected LVLH set plus attitude and rate errors."""

    set: str                           # name of the selected set
    attitude: float                    # rad, 1-sigma per body axis
    angular_rate: float                # rad/s, 1-sigma per body axis (truth only)
    sets: tuple                        # ((name, InitialErrorSet), ...) sorted by name

    @property
    def selected(self):
        """The :class:`InitialErrorSet` named by ``set``."""
        return dict(self.sets)[self.set]


# ------------------------------------------------------------------ sensors
@dataclass(frozen=True)
class StarCameraConfig:
    """Star camera (eqs. 30-31, Table 2)."""

    enabled: bool
    rate: float                        # Hz
    mount_rotvec: tuple                # rad, T_l^sc = dcm_from_rotvec(mount_rotvec)
    misalignment: float                # rad, 1-sigma per axis
    misalignment_tau: float            # s (inf: random constant)
    noise: float                       # rad, 1-sigma per axis


@dataclass(frozen=True)
class AccelerometerConfig:
    """Accelerometers (eqs. 24, 26, 28, Table 2)."""

    enabled: bool
    use_in_coast: bool                 # False: coast propagates with the gravity model alone
    bias: float                        # m/s^2
    bias_tau: float                    # s
    scale_factor: float                # 1
    scale_factor_tau: float            # s
    misalignment: float                # rad
    misalignment_tau: float            # s
    random_walk: float                 # m/s/sqrt(s); S_eta_accel = random_walk^2 I


@dataclass(frozen=True)
class GyroConfig:
    """Gyros (eqs. 25, 27, 29, Table 2)."""

    enabled: bool
    bias: float                        # rad/s
    bias_tau: float                    # s
    scale_factor: float                # 1
    scale_factor_tau: float            # s
    misalignment: float                # rad
    misalignment_tau: float            # s
    angle_random_walk: float           # rad/sqrt(s); S_eta_gyro = angle_random_walk^2 I


@dataclass(frozen=True)
class AltimeterConfig:
    """Altimeter (eqs. 32-33, Table 3)."""

    enabled: bool
    rate: float                        # Hz
    min_altitude: float                # m, operating range
    max_altitude: float                # m
    bias: float                        # m
    bias_tau: float                    # s
    scale_factor: float                # 1
    scale_factor_tau: float            # s
    terrain: float                     # m, terrain elevation error 1-sigma beyond terrain_near_range
    terrain_near: float                # m, 1-sigma within terrain_near_range of the site
    terrain_near_range: float          # m, surface distance to the site
    terrain_correlation_distance: float  # m, tau = d/|v|
    noise_band_edges: tuple            # m, altitudes of the noise-band edges, increasing
    noise: tuple                       # m, 1-sigma noise in each band (len(edges) - 1)

    def noise_at(self, altitude):
        """Measurement-noise 1-sigma (m) at ``altitude`` (m); bands are [edge_k, edge_k+1)."""
        edges = self.noise_band_edges
        k = int(np.searchsorted(edges, altitude, side="right")) - 1
        return self.noise[min(max(k, 0), len(self.noise) - 1)]


@dataclass(frozen=True)
class VelocimeterConfig:
    """Velocimeter (eqs. 34-35, Table 3)."""

    enabled: bool
    rate: float                        # Hz
    min_altitude: float                # m
    max_altitude: float                # m
    mount_rotvec: tuple                # rad, T_l^vel = dcm_from_rotvec(mount_rotvec)
    bias: float                        # m/s
    bias_tau: float                    # s
    scale_factor: float                # 1
    scale_factor_tau: float            # s
    misalignment: float                # rad
    misalignment_tau: float            # s
    noise: float                       # m/s, 1-sigma per axis


@dataclass(frozen=True)
class TrnPositionConfig:
    """Position TRN (eqs. 39-40, Table 7). Per-axis values are in TRN-frame axes (x, y, z)."""

    enabled: bool
    rate: float                        # Hz (schedule "rate" only)
    mount_rotvec: tuple                # rad, T_l^trn = dcm_from_rotvec(mount_rotvec)
    sigma_pos: float                   # m, the instrument accuracy sigma_pos of Table 7
    bias_fractions: tuple              # bias 1-sigma per TRN axis / sigma_pos
    noise_fractions: tuple             # noise 1-sigma per TRN axis / sigma_pos
    bias_tau: float                    # s
    scale_factor: float                # 1
    scale_factor_tau: float            # s
    misalignment: float                # rad
    misalignment_tau: float            # s

    @property
    def bias_sigma(self):
        """Bias 1-sigma per TRN axis (m)."""
        return tuple(self.sigma_pos * f for f in self.bias_fractions)

    @property
    def noise_sigma(self):
        """Noise 1-sigma per TRN axis (m)."""
        return tuple(self.sigma_pos * f for f in self.noise_fractions)


@dataclass(frozen=True)
class TrnAnglesConfig:
    """Angles TRN (eqs. 36-38, Table 7): bias on the 3 misalignment states, noise per coordinate."""

    enabled: bool
    rate: float                        # Hz (schedule "rate" only)
    mount_rotvec: tuple                # rad, T_l^trn = dcm_from_rotvec(mount_rotvec)
    sigma_ang: float                   # rad, the instrument accuracy sigma_ang of Table 7
    sigma_fraction: float              # angle bias and focal-plane noise 1-sigma / sigma_ang
    bias_tau: float                    # s

    @property
    def sigma(self):
        """Angle bias and focal-plane noise 1-sigma (rad)."""
        return self.sigma_ang * self.sigma_fraction


@dataclass(frozen=True)
class SensorsConfig:
    """All sensors."""

    star_camera: StarCameraConfig
    accelerometer: AccelerometerConfig
    gyro: GyroConfig
    altimeter: AltimeterConfig
    velocimeter: VelocimeterConfig
    trn_position: TrnPositionConfig
    trn_angles: TrnAnglesConfig


# ------------------------------------------------------------------ TRN operation
TRN_REGIONS = ("I", "II", "III", "IV", "V")
TRN_SCHEDULES = ("start", "30s", "10s", "rate")


@dataclass(frozen=True)
class TrnWindows:
    """TRN operating windows, (start, end) s after PDI (Table 8 via trajectories.md)."""

    I: tuple
    II: tuple
    III: tuple
    IV: tuple
    V: tuple


@dataclass(frozen=True)
class TrnTable8:
    """The paper's Table 8 altitude and range intervals (m), for reference and tests."""

    I_altitude: tuple
    I_range: tuple
    II_altitude: tuple
    II_range: tuple
    III_altitude: tuple
    III_range: tuple
    IV_altitude: tuple
    IV_range: tuple
    V_altitude: tuple
    V_range: tuple


@dataclass(frozen=True)
class TrnConfig:
    """TRN operating region and measurement schedule (Section VI.B, Table 8)."""

    region: str                        # "none" or one of TRN_REGIONS
    schedule: str                      # one of TRN_SCHEDULES
    windows: TrnWindows
    table8: TrnTable8

    def window(self, region=None):
        """(start, end) s after PDI of ``region`` (default: the selected one)."""
        region = self.region if region is None else region
        if region not in TRN_REGIONS:
            raise ScenarioError(f"trn.region: no window for region {region!r}")
        return getattr(self.windows, region)

    def measurement_times(self, region=None, schedule=None, rate=None):
        """TRN measurement times (s after PDI) in the half-open window [start, end).

        ``start``: one at the window start; ``30s`` / ``10s``: every 30 / 10 s;
        ``rate``: every ``1/rate`` s (``rate`` in Hz, the TRN sensor's). Region ``none``
        gives no times.
        """
        region = self.region if region is None else region
        schedule = self.schedule if schedule is None else schedule
        if region == "none":
            return np.zeros(0)
        t0, t1 = self.window(region)
        if schedule == "start":
            return np.array([t0])
        if schedule == "rate":
            if rate is None:
                raise ScenarioError("trn.schedule: schedule 'rate' needs the TRN sensor's rate")
            step = 1.0 / rate
        else:
            step = {"30s": 30.0, "10s": 10.0}[schedule]
        n = int(math.floor((t1 - t0) / step - 1e-9)) + 1
        return t0 + step * np.arange(n)


# ------------------------------------------------------------------ actuators
@dataclass(frozen=True)
class ActuatorConfig:
    """Thrust (eq. 20) or torque (eq. 21) error model: f, eps, b per axis and white noise.

    Thrust: bias in m/s^2, noise in m/s/sqrt(s). Torque: bias in N m, noise in N m sqrt(s).
    """

    scale_factor: float                # 1
    scale_factor_tau: float            # s
    misalignment: float                # rad
    misalignment_tau: float            # s
    bias: float                        # m/s^2 (thrust) or N m (torque)
    bias_tau: float                    # s
    noise: float                       # sqrt of the spectral density S_w (eqs. 22-23) per axis


@dataclass(frozen=True)
class ActuatorsConfig:
    """Thrust and torque actuators."""

    thrust: ActuatorConfig
    torque: ActuatorConfig


# ------------------------------------------------------------------ control, filter, sources
@dataclass(frozen=True)
class ControlConfig:
    """PD control bandwidths (eqs. 63-64, spec.md); gains follow from them."""

    translational_natural_frequency: float  # rad/s
    translational_damping: float            # 1
    attitude_natural_frequency: float       # rad/s
    attitude_damping: float                 # 1

    @property
    def K_r(self):
        """Position gain (1/s^2): wn^2."""
        return self.translational_natural_frequency ** 2

    @property
    def K_v(self):
        """Velocity gain (1/s): 2 zeta wn."""
        return 2.0 * self.translational_damping * self.translational_natural_frequency

    def attitude_gains(self, inertia):
        """(K_theta, K_omega) 3x3 (N m/rad, N m s/rad) for principal ``inertia`` (kg m^2)."""
        i_l = np.diag(np.asarray(inertia, dtype=float))
        wn = self.attitude_natural_frequency
        return i_l * wn ** 2, i_l * (2.0 * self.attitude_damping * wn)


@dataclass(frozen=True)
class FilterNoiseScale:
    """Factors on the filter's measurement-noise variance R, per sensor (tuning)."""

    star_camera: float
    altimeter: float
    velocimeter: float
    trn_position: float
    trn_angles: float


@dataclass(frozen=True)
class ModelSet:
    """One copy of the error models: the truth's or the flight software's."""

    environment: EnvironmentConfig
    initial_error: InitialErrorConfig
    sensors: SensorsConfig
    actuators: ActuatorsConfig


@dataclass(frozen=True)
class FilterConfig:
    """The flight software's copy of the error models and its tuning knobs.

    ``models`` equals the truth models with ``overrides`` (dotted keys, written units)
    applied. ``process_noise_scale`` multiplies the filter's continuous process-noise
    densities (S_a and the IMU noise densities); ``noise_scale`` multiplies R.
    ``follow_sources``: when True the ``[sources]`` switches and scales also apply to
    the filter's copy; by default they act on the truth only (fixed gains).
    """

    process_noise_scale: float
    follow_sources: bool
    noise_scale: FilterNoiseScale
    overrides: tuple                   # ((dotted key, value as written), ...) sorted
    models: ModelSet = None


@dataclass(frozen=True)
class SourceSwitch:
    """Switch and scale of one error source; ``scale`` multiplies its 1-sigma values."""

    enabled: bool
    scale: float

    @property
    def factor(self):
        """Factor on the source's 1-sigma values and noise amplitudes (0 when disabled)."""
        return self.scale if self.enabled else 0.0


SOURCE_NAMES = ("initial_state", "gravity", "nongrav", "accel", "gyro", "starcam", "altimeter",
                "velocimeter", "trn_position", "trn_angles", "map", "map_tie", "actuators",
                "attitude_disturbance")


@dataclass(frozen=True)
class SourcesConfig:
    """Per-source switches for error budgets (each a :class:`SourceSwitch`)."""

    initial_state: SourceSwitch
    gravity: SourceSwitch
    nongrav: SourceSwitch
    accel: SourceSwitch
    gyro: SourceSwitch
    starcam: SourceSwitch
    altimeter: SourceSwitch
    velocimeter: SourceSwitch
    trn_position: SourceSwitch
    trn_angles: SourceSwitch
    map: SourceSwitch
    map_tie: SourceSwitch
    actuators: SourceSwitch
    attitude_disturbance: SourceSwitch


@dataclass(frozen=True)
class SimulationConfig:
    """Time steps (s). The IMU step is an integer multiple of the dynamics step; sensor
    periods and the output interval are integer multiples of the IMU step."""

    dynamics_step: float               # s, truth-dynamics integration step
    imu_step: float                    # s, IMU sampling / navigation and control step
    output_interval: float             # s, interval of recorded outputs


# ===================================================================== units

#: Key suffix -> (unit as written, key of constants.UNIT_TO_SI giving the factor, SI unit).
#: Factors come only from UNIT_TO_SI. "rad_per_s2_per_rts" and "n_m_rts" take the factor
#: of their non-sqrt(s) part (rad is dimensionless, sqrt(s) is already SI).
UNIT_SUFFIXES = {
    "m": ("m", "m", "m"),
    "km": ("km", "km", "m"),
    "s": ("s", "s", "s"),
    "m_per_s": ("m/s", "m/s", "m/s"),
    "m_per_s2": ("m/s^2", "m/s2", "m/s^2"),
    "mm_per_s_per_rts": ("mm/s/sqrt(s)", "mm/s/rts", "m/s/sqrt(s)"),
    "m_per_s_per_rts": ("m/s/sqrt(s)", "m/s/rts", "m/s/sqrt(s)"),
    "deg": ("deg", "deg", "rad"),
    "arcsec": ("arcsec", "arcsec", "rad"),
    "deg_per_h": ("deg/h", "deg/h", "rad/s"),
    "deg_per_rts": ("deg/sqrt(s)", "deg/rts", "rad/sqrt(s)"),
    "rad_per_s": ("rad/s", "rad/s", "rad/s"),
    "rad_per_s2_per_rts": ("rad/s^2/sqrt(s)", "1/s2", "rad/s^2/sqrt(s)"),
    "ppm": ("ppm", "ppm", "1"),
    "percent": ("%", "percent", "1"),
    "ug": ("ug", "ug", "m/s^2"),
    "mgal": ("mGal", "mgal", "m/s^2"),
    "kg": ("kg", "kg", "kg"),
    "kg_m2": ("kg m^2", "kg*m2", "kg*m^2"),
    "n_m": ("N m", "N*m", "N*m"),
    "n_m_rts": ("N m sqrt(s)", "N*m", "N*m*sqrt(s)"),
    "hz": ("Hz", "Hz", "Hz"),
}
_SUFFIXES_LONGEST_FIRST = sorted(UNIT_SUFFIXES, key=len, reverse=True)


def _to_si(value, suffix, three_sigma=False):
    """The one conversion to SI: ``value`` written with key suffix ``suffix``.

    ``three_sigma``: the value is written as 3-sigma and is returned as 1-sigma.
    """
    if not suffix:
        factor = 1.0
    else:
        factor = constants.UNIT_TO_SI[UNIT_SUFFIXES[suffix][1]]
    if three_sigma:
        factor /= 3.0
    return value * factor


def _split_suffix(key):
    """(base, suffix) of a key, suffix '' when the key has no known unit suffix."""
    for suf in _SUFFIXES_LONGEST_FIRST:
        if key.endswith("_" + suf) and len(key) > len(suf) + 1:
            return key[: -len(suf) - 1], suf
    return key, ""


# ===================================================================== schema


@dataclass(frozen=True)
class _Field:
    name: str            # SI field name (dataclass attribute)
    unit: str            # key suffix, '' when unitless
    check: object        # 'any', 'pos', 'nonneg', 'tau', 'dist', 'corr', 'frac', 'unit', ('range', lo, hi)
    doc: str = ""
    src: str = ""
    kind: str = "float"  # 'float', 'vec' (n floats), 'list' (>= 1 floats), 'bool', 'str', 'enum'
    n: int = 0
    choices: tuple = ()
    sigma3: bool = False

    @property
    def key(self):
        parts = [self.name]
        if self.sigma3:
            parts.append("3sigma")
        if self.unit:
            parts.append(self.unit)
        return "_".join(parts)


@dataclass(frozen=True)
class _Table:
    cls: object
    fields: tuple
    subtables: tuple = ()   # ((name, _Table or _MapOf), ...)
    doc: str = ""


@dataclass(frozen=True)
class _MapOf:
    """A table of user-named sub-tables, each following ``table``."""

    table: _Table
    doc: str = ""


def _f(name, unit, check="nonneg", doc="", src="", **kw):
    return _Field(name, unit, check, doc, src, **kw)


def _flag(name, doc, src=""):
    return _Field(name, "", "any", doc, src, kind="bool")


def _tau(name, doc="time constant; inf = random constant", src=""):
    return _Field(name, "s", "tau", doc, src)


def _vec(name, unit, n, check="any", doc="", src=""):
    return _Field(name, unit, check, doc, src, kind="vec", n=n)


_T2 = "Table 2"
_T3 = "Table 3"
_T4 = "Table 4"
_T7 = "Table 7, spec.md"
_TR = "trajectories.md"
_SPEC = "spec.md"
_CHOICE = "project choice"

_TRAJECTORY = _Table(TrajectoryConfig, (
    _Field("name", "", "any", "trajectory design name", _TR, kind="str"),
    _f("orbit_altitude", "km", "pos", "initial circular orbit altitude", _TR),
    _f("perilune_altitude", "km", "pos", "initial guess of the descent-orbit perilune altitude", _TR),
    _f("site_latitude", "deg", ("range", -90.0, 90.0), "landing-site latitude", _TR),
    _f("site_longitude", "deg", ("range", -360.0, 360.0), "landing-site longitude", _TR),
    _f("orbit_inclination", "deg", ("range", 0.0, 180.0), "orbit inclination, 0 = prograde equatorial", _TR),
    _f("pdi_range", "km", "pos", "surface distance to the site at PDI (target)", _TR),
    _f("pdi_altitude", "km", "pos", "altitude at PDI (target)", _TR),
    _f("braking_duration", "s", "pos", "braking phase duration, PDI to high gate", _TR),
    _f("high_gate_range", "km", "nonneg", "surface distance to the site at high gate", _TR),
    _f("high_gate_altitude", "km", "pos", "altitude at high gate", _TR),
    _vec("high_gate_velocity", "m_per_s", 2, doc="high-gate velocity (horizontal, vertical)", src=_TR),
    _f("approach_duration", "s", "pos", "approach phase duration, high gate to vertical-descent gate", _TR),
    _f("vd_gate_altitude", "m", "pos", "vertical-descent gate altitude above the site", _TR),
    _vec("vd_gate_velocity", "m_per_s", 2, doc="velocity at the vertical-descent gate (downrange, up)", src=_TR),
    _vec("vd_gate_acceleration", "m_per_s2", 2,
         doc="approach target acceleration at the gate (downrange, up)", src=_TR),
    _f("vd_deceleration", "m_per_s2", "pos", "net deceleration of the final vertical descent", _TR),
    _f("touchdown_speed", "m_per_s", "pos", "touchdown speed", _TR),
    _f("open_loop_time", "s", "nonneg", "last part of each guided phase flown open loop", _TR),
    _f("trn_region_duration", "s", "pos", "length of each TRN operating region", "Section VI.B"),
), doc="reference-trajectory design")

_VEHICLE = _Table(VehicleConfig, (
    _f("isp", "s", "pos", "specific impulse of the descent engine", _TR),
    _f("initial_thrust_accel", "m_per_s2", "pos", "full-throttle thrust acceleration at PDI", _TR),
    _f("throttle_min", "", "unit", "minimum throttle (fraction of full thrust)", _TR),
    _f("throttle_max", "", "frac", "maximum throttle (fraction of full thrust)", _TR),
    _f("initial_mass", "kg", "pos", "mass at deorbit (Altair-class)", _CHOICE),
    _vec("inertia", "kg_m2", 3, "pos", "principal inertia (Ixx, Iyy, Izz), body axes (Altair-class)", _CHOICE),
), doc="lander vehicle")

_ENVIRONMENT = _Table(EnvironmentConfig, (), (
    ("gravity", _Table(GravityErrorConfig, (
        _flag("compensation", "use the compensated gravity-error sigma", _T4),
        _f("sigma", "mgal", "nonneg", "gravity error 1-sigma per axis, uncompensated", _T4),
        _f("compensated_sigma", "mgal", "nonneg", "gravity error 1-sigma per axis, compensated", _T4),
        _f("correlation_distance", "km", "dist", "correlation distance (tau = d/|v|)", _T4 + ", spec.md"),
    ), doc="gravity-model error eps_grav")),
    ("nongrav", _Table(NongravConfig, (
        _f("noise", "mm_per_s_per_rts", "nonneg",
           "random non-gravitational acceleration amplitude per axis (S_a = noise^2)", _T4),
    ), doc="random non-gravitational acceleration w_a")),
    ("attitude_disturbance", _Table(AttitudeDisturbanceConfig, (
        _f("noise", "rad_per_s2_per_rts", "nonneg",
           "random angular acceleration amplitude per axis (S_alpha = noise^2)", _CHOICE),
    ), doc="random angular acceleration w_alpha")),
    ("map_tie", _Table(MapTieConfig, (
        _f("north_east", "m", "nonneg", "landing-site position error, north and east", "Section VI.A",
           sigma3=True),
        _f("radial", "m", "nonneg", "landing-site position error, radial", "Section VI.A", sigma3=True),
    ), doc="map-tie error (landing-site inertial position r_o)")),
    ("map", _Table(MapConfig, (
        _f("far", "m", "nonneg", "terrain-map error per axis beyond the tier radius", "Section VI.A",
           sigma3=True),
        _f("near", "m", "nonneg", "terrain-map error per axis within the tier radius", "Section VI.A",
           sigma3=True),
        _f("tier_radius", "km", "pos", "distance from the site where the map tier changes", "Section VI.A"),
        _f("correlation_distance", "km", "dist", "terrain-map error correlation distance", _SPEC),
    ), doc="terrain-map error eps_map")),
), doc="environment error models")

_INITIAL_SET = _Table(InitialErrorSet, (
    _f("downrange", "m", "pos", "downrange position error", _T4),
    _f("crosstrack", "m", "pos", "cross-track position error", _T4),
    _f("altitude", "m", "pos", "altitude error", _T4),
    _f("downrange_rate", "m_per_s", "pos", "downrange velocity error", _T4),
    _f("crosstrack_rate", "m_per_s", "pos", "cross-track velocity error", _T4),
    _f("altitude_rate", "m_per_s", "pos", "altitude-rate error", _T4),
    _f("corr_downrange_altitude_rate", "", "corr", "correlation downrange ~ altitude rate", _T4),
    _f("corr_downrange_rate_altitude", "", "corr", "correlation downrange rate ~ altitude", _T4),
), doc="one set of initial LVLH errors (1-sigma)")

_INITIAL_ERROR = _Table(InitialErrorConfig, (
    _Field("set", "", "any", "name of the initial-error set in use", _T4, kind="str"),
    _f("attitude", "arcsec", "nonneg", "initial attitude error 1-sigma per body axis", _CHOICE),
    _f("angular_rate", "rad_per_s", "nonneg", "initial angular-rate dispersion 1-sigma per axis", _CHOICE),
), (("sets", _MapOf(_INITIAL_SET, doc="named initial-error sets")),),
    doc="initial state errors at deorbit")

_MOUNT_DOC = "mounting rotation vector: T_l^sensor = dcm_from_rotvec(rad)"

_STAR_CAMERA = _Table(StarCameraConfig, (
    _flag("enabled", "process star-camera measurements", _T2),
    _f("rate", "hz", "pos", "measurement rate", _T2),
    _vec("mount_rotvec", "deg", 3, doc=_MOUNT_DOC, src=_CHOICE),
    _f("misalignment", "arcsec", "nonneg", "misalignment per axis", _T2),
    _tau("misalignment_tau", src=_T2),
    _f("noise", "arcsec", "nonneg", "measurement noise per axis", _T2),
), doc="star camera")

_ACCELEROMETER = _Table(AccelerometerConfig, (
    _flag("enabled", "IMU accelerometers (must be true: model replacement)", _T2),
    _flag("use_in_coast", "use accelerometer data in coast", _T2 + ", spec.md"),
    _f("bias", "ug", "nonneg", "bias per axis", _T2),
    _tau("bias_tau", src=_T2),
    _f("scale_factor", "ppm", "nonneg", "scale-factor error per axis", _T2),
    _tau("scale_factor_tau", src=_T2),
    _f("misalignment", "arcsec", "nonneg", "misalignment per axis", _T2),
    _tau("misalignment_tau", src=_T2),
    _f("random_walk", "m_per_s_per_rts", "nonneg", "velocity random walk per axis", _T2),
), doc="accelerometers")

_GYRO = _Table(GyroConfig, (
    _flag("enabled", "IMU gyros (must be true: model replacement)", _T2),
    _f("bias", "deg_per_h", "nonneg", "bias per axis", _T2),
    _tau("bias_tau", src=_T2),
    _f("scale_factor", "ppm", "nonneg", "scale-factor error per axis", _T2),
    _tau("scale_factor_tau", src=_T2),
    _f("misalignment", "arcsec", "nonneg", "misalignment per axis", _T2),
    _tau("misalignment_tau", src=_T2),
    _f("angle_random_walk", "deg_per_rts", "nonneg", "angle random walk per axis", _T2),
), doc="gyros")

_ALTIMETER = _Table(AltimeterConfig, (
    _flag("enabled", "process altimeter measurements", _T3),
    _f("rate", "hz", "pos", "measurement rate", _T3),
    _f("min_altitude", "km", "nonneg", "lowest operating altitude", _T3 + ", spec.md"),
    _f("max_altitude", "km", "pos", "highest operating altitude", _T3 + ", spec.md"),
    _f("bias", "m", "nonneg", "bias", _T3),
    _tau("bias_tau", src=_T3),
    _f("scale_factor", "percent", "nonneg", "scale-factor error", _T3 + " (\"0.1% ppm\" = 0.1 %)"),
    _tau("scale_factor_tau", src=_T3),
    _f("terrain", "m", "nonneg", "terrain elevation error beyond terrain_near_range", _T3),
    _f("terrain_near", "m", "nonneg", "terrain elevation error within terrain_near_range", _T3),
    _f("terrain_near_range", "km", "nonneg", "surface distance to the site of the terrain tier", _T3),
    _f("terrain_correlation_distance", "m", "dist", "terrain error correlation distance", _T3),
    _Field("noise_band_edges", "km", "nonneg", "altitude edges of the noise bands, increasing",
           _T3, kind="list"),
    _Field("noise", "m", "nonneg", "noise 1-sigma in each band", _T3, kind="list"),
), doc="altimeter")

_VELOCIMETER = _Table(VelocimeterConfig, (
    _flag("enabled", "process velocimeter measurements", _T3),
    _f("rate", "hz", "pos", "measurement rate", _T3),
    _f("min_altitude", "km", "nonneg", "lowest operating altitude", _T3 + ", spec.md"),
    _f("max_altitude", "km", "pos", "highest operating altitude", _T3 + ", spec.md"),
    _vec("mount_rotvec", "deg", 3, doc=_MOUNT_DOC, src=_CHOICE),
    _f("bias", "m_per_s", "nonneg", "bias per axis", _T3),
    _tau("bias_tau", src=_T3),
    _f("scale_factor", "percent", "nonneg", "scale-factor error per axis", _T3),
    _tau("scale_factor_tau", src=_T3),
    _f("misalignment", "arcsec", "nonneg", "misalignment per axis", _T3),
    _tau("misalignment_tau", src=_T3),
    _f("noise", "m_per_s", "nonneg", "measurement noise per axis", _T3),
), doc="velocimeter")

_TRN_POSITION = _Table(TrnPositionConfig, (
    _flag("enabled", "process position-TRN measurements", _CHOICE),
    _f("rate", "hz", "pos", "measurement rate (schedule 'rate' only)", _SPEC),
    _vec("mount_rotvec", "deg", 3, doc=_MOUNT_DOC, src=_CHOICE),
    _f("sigma_pos", "m", "nonneg", "instrument accuracy sigma_pos", _T7),
    _vec("bias_fractions", "", 3, "nonneg", "bias 1-sigma / sigma_pos per TRN axis (x, y, z)", _T7),
    _vec("noise_fractions", "", 3, "nonneg", "noise 1-sigma / sigma_pos per TRN axis (x, y, z)", _T7),
    _tau("bias_tau", src=_T7),
    _f("scale_factor", "percent", "nonneg", "scale-factor error per axis", _T7),
    _tau("scale_factor_tau", src=_T7),
    _f("misalignment", "arcsec", "nonneg", "misalignment per axis", _T7),
    _tau("misalignment_tau", src=_T7),
), doc="position TRN")

_TRN_ANGLES = _Table(TrnAnglesConfig, (
    _flag("enabled", "process angles-TRN measurements", _CHOICE),
    _f("rate", "hz", "pos", "measurement rate (schedule 'rate' only)", _SPEC),
    _vec("mount_rotvec", "deg", 3, doc=_MOUNT_DOC, src=_CHOICE),
    _f("sigma_ang", "arcsec", "nonneg", "angle bias (misalignment states) and noise sigma_ang", _T7),
    _f("sigma_fraction", "", "nonneg", "angle bias and noise 1-sigma / sigma_ang", _T7),
    _tau("bias_tau", src=_T7),
), doc="angles TRN")

_SENSORS = _Table(SensorsConfig, (), (
    ("star_camera", _STAR_CAMERA),
    ("accelerometer", _ACCELEROMETER),
    ("gyro", _GYRO),
    ("altimeter", _ALTIMETER),
    ("velocimeter", _VELOCIMETER),
    ("trn_position", _TRN_POSITION),
    ("trn_angles", _TRN_ANGLES),
), doc="sensors")

_TRN = _Table(TrnConfig, (
    _Field("region", "", "any", "TRN operating region", "Table 8", kind="enum",
           choices=("none",) + TRN_REGIONS),
    _Field("schedule", "", "any", "TRN measurement schedule", "Section VI.B", kind="enum",
           choices=TRN_SCHEDULES),
), (
    ("windows", _Table(TrnWindows, tuple(
        _vec(r, "s", 2, doc=f"region {r} window, s after PDI", src=_TR) for r in TRN_REGIONS),
        doc="TRN windows (s after PDI)")),
    ("table8", _Table(TrnTable8, tuple(
        _vec(f"{r}_{q}", "km", 2, "nonneg", doc=f"Table 8 region {r} {q} interval", src="Table 8")
        for r in TRN_REGIONS for q in ("altitude", "range")),
        doc="the paper's Table 8 (reference)")),
), doc="TRN operation")


def _actuator(bias_unit, noise_unit, what):
    return _Table(ActuatorConfig, (
        _f("scale_factor", "percent", "nonneg", f"{what} scale-factor error per axis", _SPEC),
        _tau("scale_factor_tau", src=_SPEC),
        _f("misalignment", "deg", "nonneg", f"{what} misalignment per axis", _SPEC),
        _tau("misalignment_tau", src=_SPEC),
        _f("bias", bias_unit, "nonneg", f"{what} bias per axis", _SPEC if what == "thrust" else _CHOICE),
        _tau("bias_tau", src=_SPEC),
        _f("noise", noise_unit, "nonneg", f"{what} white actuation noise amplitude per axis", _CHOICE),
    ), doc=f"{what} actuator errors")


_ACTUATORS = _Table(ActuatorsConfig, (), (
    ("thrust", _actuator("m_per_s2", "m_per_s_per_rts", "thrust")),
    ("torque", _actuator("n_m", "n_m_rts", "torque")),
), doc="actuators")

_CONTROL = _Table(ControlConfig, (
    _f("translational_natural_frequency", "rad_per_s", "pos", "translational loop natural frequency", _SPEC),
    _f("translational_damping", "", "pos", "translational loop damping ratio", _SPEC),
    _f("attitude_natural_frequency", "rad_per_s", "pos", "attitude loop natural frequency", _SPEC),
    _f("attitude_damping", "", "pos", "attitude loop damping ratio", _SPEC),
), doc="control bandwidths")

_FILTER_SENSORS = ("star_camera", "altimeter", "velocimeter", "trn_position", "trn_angles")

_FILTER = _Table(None, (
    _f("process_noise_scale", "", "nonneg", "factor on the filter's process-noise densities", _CHOICE),
    _flag("follow_sources", "apply [sources] to the filter's copy too", _CHOICE),
), (
    ("noise_scale", _Table(FilterNoiseScale, tuple(
        _f(s, "", "pos", f"factor on the filter's {s} noise variance R", _CHOICE) for s in _FILTER_SENSORS),
        doc="measurement-noise variance factors")),
), doc="flight-software error models and tuning")

_SOURCE = _Table(SourceSwitch, (
    _flag("enabled", "source on/off", _CHOICE),
    _f("scale", "", "nonneg", "factor on the source's 1-sigma values", _CHOICE),
))
_SOURCES = _Table(SourcesConfig, (), tuple((s, _SOURCE) for s in SOURCE_NAMES), doc="error sources")

_SIMULATION = _Table(SimulationConfig, (
    _f("dynamics_step", "s", "pos", "truth-dynamics integration step", _CHOICE),
    _f("imu_step", "s", "pos", "IMU sampling, navigation and control step", _CHOICE),
    _f("output_interval", "s", "pos", "interval of recorded outputs", _CHOICE),
), doc="time steps")

#: Sections that make up one copy of the error models (truth, or the filter's).
_MODEL_SECTIONS = ("environment", "initial_error", "sensors", "actuators")

_TOP = _Table(None, (
    _Field("name", "", "any", "scenario name", _CHOICE, kind="str"),
    _Field("description", "", "any", "one-line description", _CHOICE, kind="str"),
), (
    ("trajectory", _TRAJECTORY),
    ("vehicle", _VEHICLE),
    ("environment", _ENVIRONMENT),
    ("initial_error", _INITIAL_ERROR),
    ("sensors", _SENSORS),
    ("trn", _TRN),
    ("actuators", _ACTUATORS),
    ("control", _CONTROL),
    ("filter", _FILTER),
    ("sources", _SOURCES),
    ("simulation", _SIMULATION),
))

#: Keys that configure how a sensor operates, not its error model (not overridable in [filter.overrides]).
_OPERATION_KEYS = ("enabled", "use_in_coast", "rate_hz", "min_altitude_km", "max_altitude_km")


def schema_rows():
    """Every key of a scenario file: list of dicts (path, kind, unit, si_unit, check, doc, src).

    ``<set>`` stands for the name of an initial-error set. Used by docs and tests.
    """
    rows = []

    def walk(spec, path):
        for f in spec.fields:
            written, _, si = UNIT_SUFFIXES.get(f.unit, ("1", "", "1"))
            rows.append(dict(path=_join(path, f.key), kind=f.kind, n=f.n, unit=written if f.unit else "1",
                             si_unit=si if f.unit else "1", check=f.check, choices=f.choices,
                             doc=f.doc, src=f.src, sigma3=f.sigma3))
        for name, sub in spec.subtables:
            if isinstance(sub, _MapOf):
                walk(sub.table, _join(path, name) + ".<set>")
            else:
                walk(sub, _join(path, name))

    walk(_TOP, "")
    rows.append(dict(path="filter.overrides", kind="table", n=0, unit="as written", si_unit="-",
                     check="any", choices=(), doc="dotted keys overriding the filter's copy", src=_CHOICE,
                     sigma3=False))
    return rows


# ===================================================================== parsing


def _join(path, key):
    return f"{path}.{key}" if path else key


class _Collector:
    """Errors found while resolving, as (path, problem)."""

    def __init__(self, prefix=""):
        self.items = []
        self.prefix = prefix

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
    """Written value -> (SI value, written value) or None after recording an error."""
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
    if not _check_number(v, f.check, path, err):
        return None
    return _to_si(float(v), f.unit, f.sigma3), v


def _unknown_key_message(key, spec):
    """Problem text for an unknown key, with a suggestion."""
    base, suffix = _split_suffix(key)
    for f in spec.fields:
        if base not in (f.name, f.name + "_3sigma"):
            continue
        if suffix == f.unit:
            level = "3-sigma" if f.sigma3 else "1-sigma"
            return f"unknown key: {f.name} is written as a {level} value; use {f.key}"
        want = UNIT_SUFFIXES[f.unit][0] if f.unit else "no unit"
        got = UNIT_SUFFIXES[suffix][0] if suffix else "no unit"
        return (f"unknown key (unit mix-up?): written in {got}, but {f.name} is expected in "
                f"{want}; use {f.key}")
    known = [f.key for f in spec.fields] + [n for n, _ in spec.subtables]
    close = difflib.get_close_matches(key, known, n=3, cutoff=0.6)
    hint = f"; did you mean {' or '.join(close)}?" if close else ""
    return f"unknown key{hint} (known keys: {', '.join(known)})"


def _parse_table(raw, spec, path, err, entries, si_path=None):
    """Resolve one table; returns the built object (or dict when spec.cls is None) or None."""
    si_path = path if si_path is None else si_path
    if not isinstance(raw, dict):
        err.add(path or "<top>", f"expected a table, got {type(raw).__name__} {_fmt(raw)}")
        return None
    n_err = len(err.items)
    keys = {f.key: f for f in spec.fields}
    subs = dict(spec.subtables)
    extra = ("base",) if spec is _TOP else ()
    if spec is _FILTER:
        extra = ("overrides",)
    mixups = set()
    for key in raw:
        if key in keys or key in subs or key in extra:
            continue
        msg = _unknown_key_message(key, spec)
        err.add(_join(path, key), msg)
        base, _ = _split_suffix(key)
        mixups.add(base)
        mixups.add(base.replace("_3sigma", ""))
    values = {}
    for f in spec.fields:
        kpath = _join(path, f.key)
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
        si_unit = UNIT_SUFFIXES[f.unit][2] if f.unit else ("1" if f.kind in ("float", "vec", "list") else "-")
        w_unit = UNIT_SUFFIXES[f.unit][0] if f.unit else ""
        entries.append((_join(si_path, f.name), si, si_unit, kpath, written, w_unit, f.sigma3))
    for name, sub in spec.subtables:
        spath = _join(path, name)
        if name not in raw:
            err.add(spath, f"missing table [{spath}]")
            continue
        if isinstance(sub, _MapOf):
            if not isinstance(raw[name], dict) or not raw[name]:
                err.add(spath, "expected a table of named sub-tables")
                continue
            items = []
            for sname in sorted(raw[name]):
                obj = _parse_table(raw[name][sname], sub.table, _join(spath, sname), err, entries)
                items.append((sname, obj))
            values[name] = tuple(items)
        else:
            values[name] = _parse_table(raw[name], sub, spath, err, entries)
    if len(err.items) > n_err:
        return None
    if spec.cls is None:
        return values
    return spec.cls(**values)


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
    for sname in ("altimeter", "velocimeter"):
        s = getattr(sen, sname)
        if s.min_altitude >= s.max_altitude:
            err.add(f"sensors.{sname}.max_altitude_km",
                    f"operating range is empty: min {s.min_altitude / 1e3:g} km >= max "
                    f"{s.max_altitude / 1e3:g} km")
    alt = sen.altimeter
    edges = alt.noise_band_edges
    if any(b <= a for a, b in zip(edges, edges[1:])):
        err.add("sensors.altimeter.noise_band_edges_km", "band edges must be strictly increasing")
    elif len(alt.noise) != len(edges) - 1:
        err.add("sensors.altimeter.noise_m", f"expected {len(edges) - 1} values (one per band of "
                                             f"noise_band_edges_km), got {len(alt.noise)}")
    elif alt.min_altitude < edges[0] or alt.max_altitude > edges[-1]:
        err.add("sensors.altimeter.noise_band_edges_km",
                f"bands [{edges[0] / 1e3:g}, {edges[-1] / 1e3:g}] km do not cover the operating range "
                f"[{alt.min_altitude / 1e3:g}, {alt.max_altitude / 1e3:g}] km")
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
    for sname in ("star_camera", "altimeter", "velocimeter", "trn_position", "trn_angles"):
        s = getattr(sen, sname)
        if s.enabled and not _multiple(1.0 / s.rate, sim.imu_step):
            err.add(f"sensors.{sname}.rate_hz", f"the period 1/rate_hz = {1.0 / s.rate:g} s must be an "
                                                f"integer multiple of simulation.imu_step_s")
    if trn.schedule in ("30s", "10s") and not _multiple(float(trn.schedule[:-1]), sim.imu_step):
        err.add("trn.schedule", "the schedule interval must be an integer multiple of simulation.imu_step_s")


# ===================================================================== loading


def _shipped_dir():
    return resources.files("lunarnav") / "scenarios"


def available_scenarios():
    """Names of the scenarios shipped with the package (sorted)."""
    return tuple(sorted(p.name[:-5] for p in _shipped_dir().iterdir() if p.name.endswith(".toml")))


def _locate(name_or_path, relative_to=None):
    """Path of a shipped scenario name or of a file; raises ScenarioError."""
    s = os.fspath(name_or_path)
    looks_like_path = s.endswith(".toml") or os.sep in s or "/" in s
    if looks_like_path:
        p = Path(s)
        if not p.is_absolute() and relative_to is not None:
            p = Path(relative_to) / p
        if not p.is_file():
            raise ScenarioError(f"{s}: no such scenario file")
        return p
    shipped = _shipped_dir() / f"{s}.toml"
    if not shipped.is_file():
        raise ScenarioError(f"{s}: unknown scenario; shipped scenarios: {', '.join(available_scenarios())}"
                            " (or give a path to a .toml file)")
    return Path(str(shipped))


def _read_raw(path, chain=()):
    """Raw TOML dict of ``path`` with its ``base`` chain merged in."""
    path = Path(path).resolve()
    if path in chain:
        raise ScenarioError(f"base: circular base chain: {' -> '.join(str(p) for p in chain + (path,))}")
    try:
        with open(path, "rb") as fh:
            raw = tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{path}: TOML syntax error: {exc}") from None
    base = raw.pop("base", None)
    if base is None:
        return raw
    if not isinstance(base, str):
        raise ScenarioError(f"base: expected a scenario name or path, got {_fmt(base)}")
    parent = _read_raw(_locate(base, relative_to=path.parent), chain + (path,))
    return _deep_merge(parent, raw)


def load_scenario(name_or_path):
    """Load and validate a scenario: a shipped name (``"high"``) or a path to a TOML file.

    Raises :class:`ScenarioError` (message starting with the dotted field path) on any
    invalid content, before anything is computed.
    """
    if isinstance(name_or_path, Scenario):
        return name_or_path
    path = _locate(name_or_path)
    return _build(_read_raw(path), str(path))


def _canonical(obj):
    """JSON-ready copy: tuples -> lists, non-finite floats -> strings."""
    if isinstance(obj, dict):
        return {k: _canonical(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_canonical(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return str(obj)
    return obj


def _nest(entries):
    out = {}
    for si_path, si, *_ in entries:
        node = out
        parts = si_path.split(".")
        for p in parts[:-1]:
            node = node.setdefault(p, {})
        node[parts[-1]] = si
    return out


def _filter_models(raw, truth_values, overrides):
    """Resolve the filter's copy of the model sections: truth with ``overrides`` applied."""
    if not overrides:
        return ModelSet(**{s: truth_values[s] for s in _MODEL_SECTIONS}), []
    err = _Collector(prefix="filter.overrides.")
    raw2 = {s: copy.deepcopy(raw[s]) for s in _MODEL_SECTIONS}
    for key, value in overrides:
        head = key.split(".")[0]
        leaf = key.split(".")[-1]
        if head not in _MODEL_SECTIONS:
            err.add(key, f"only error-model sections can be overridden ({', '.join(_MODEL_SECTIONS)})")
            continue
        if leaf in _OPERATION_KEYS:
            err.add(key, "not an error-model parameter; the filter processes the measurements the "
                         "sensors provide")
            continue
        try:
            _set_dotted(raw2, key, list(value) if isinstance(value, tuple) else value,
                        err_path="filter.overrides." + key)
        except ScenarioError as exc:
            err.add(key, str(exc).split(": ", 1)[-1])
    err.raise_if_any()
    entries = []
    values = {}
    for s in _MODEL_SECTIONS:
        values[s] = _parse_table(raw2[s], dict(_TOP.subtables)[s], s, err, entries)
    err.raise_if_any()
    _check_models(values, err)
    err.raise_if_any()
    written = {key for key, _ in overrides}
    return ModelSet(**values), [e for e in entries if e[3] in written]


def _build(raw, source_path=None):
    """Validate a raw (written-units) dict and build the Scenario."""
    raw = copy.deepcopy(raw)
    raw.pop("base", None)
    err = _Collector()
    entries = []
    values = _parse_table(raw, _TOP, "", err, entries)
    # filter.overrides is free-form: check its shape here
    overrides = ()
    filt_raw = raw.get("filter", {}) if isinstance(raw.get("filter"), dict) else {}
    ov = filt_raw.get("overrides", {})
    if not isinstance(ov, dict):
        err.add("filter.overrides", "expected a table of dotted keys")
    else:
        flat = []

        def flatten(d, prefix):
            for k, x in d.items():
                if isinstance(x, dict):
                    flatten(x, prefix + k + ".")
                else:
                    flat.append((prefix + k, tuple(x) if isinstance(x, list) else x))

        flatten(ov, "")
        overrides = tuple(sorted(flat))
    err.raise_if_any()
    _check_top(values, err)
    err.raise_if_any()
    models, ov_entries = _filter_models(raw, values, overrides)
    f = values["filter"]
    filt = FilterConfig(process_noise_scale=f["process_noise_scale"], follow_sources=f["follow_sources"],
                        noise_scale=f["noise_scale"], overrides=overrides, models=models)
    for si_path, si, si_unit, kpath, written, w_unit, s3 in ov_entries:
        entries.append(("filter.overrides." + si_path, si, si_unit, "filter.overrides." + kpath,
                        written, w_unit, s3))
    content = _canonical(_nest(entries))
    digest = hashlib.sha256(json.dumps(content, sort_keys=True, separators=(",", ":"))
                            .encode()).hexdigest()
    return Scenario(
        name=values["name"], description=values["description"], trajectory=values["trajectory"],
        vehicle=values["vehicle"], environment=values["environment"],
        initial_error=values["initial_error"], sensors=values["sensors"], trn=values["trn"],
        actuators=values["actuators"], control=values["control"], filter=filt,
        sources=values["sources"], simulation=values["simulation"], source_path=source_path,
        content_hash=digest, _raw=raw, _entries=tuple(entries))


# ===================================================================== TOML writer


def _toml_value(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def _toml_key(k):
    return k if k.replace("_", "").replace("-", "").isalnum() and k.isascii() else json.dumps(k)


def _dump_toml(raw):
    lines = []

    def table(d, path):
        scalars = [(k, v) for k, v in d.items() if not isinstance(v, dict)]
        subs = [(k, v) for k, v in d.items() if isinstance(v, dict)]
        if path and (scalars or not subs):
            lines.append("")
            lines.append("[" + ".".join(_toml_key(p) for p in path) + "]")
        for k, v in scalars:
            lines.append(f"{_toml_key(k)} = {_toml_value(v)}")
        for k, v in subs:
            table(v, path + [k])

    table(raw, [])
    return "\n".join(lines).lstrip("\n") + "\n"


# ===================================================================== the Scenario


_PARAM_SOURCE = {
    "accel": "accel", "gyro": "gyro", "vel": "velocimeter", "trnpos": "trn_position",
    "trnang": "trn_angles", "starcam": "starcam", "alt": "altimeter", "thrust": "actuators",
    "torque": "actuators",
}

_SENSOR_SOURCE = {"star_camera": "starcam", "altimeter": "altimeter", "velocimeter": "velocimeter",
                  "trn_position": "trn_position", "trn_angles": "trn_angles"}


@dataclass(frozen=True)
class Scenario:
    """A validated scenario, every value in SI.

    Build it with :func:`load_scenario`. ``content_hash`` is the sha256 of the canonical
    resolved content (the JSON of ``to_dict()`` without ``source_path``), for manifests.
    Methods returning arrays take ``which="truth"`` (the truth models with ``[sources]``
    applied) or ``which="filter"`` (the flight software's copy, see :class:`FilterConfig`).
    """

    name: str
    description: str
    trajectory: TrajectoryConfig
    vehicle: VehicleConfig
    environment: EnvironmentConfig
    initial_error: InitialErrorConfig
    sensors: SensorsConfig
    trn: TrnConfig
    actuators: ActuatorsConfig
    control: ControlConfig
    filter: FilterConfig
    sources: SourcesConfig
    simulation: SimulationConfig
    source_path: str = field(default=None, compare=False)
    content_hash: str = ""
    _raw: dict = field(default=None, compare=False, repr=False, hash=False)
    _entries: tuple = field(default=(), compare=False, repr=False, hash=False)

    # ------------------------------------------------------------ derived scenarios
    def with_overrides(self, overrides):
        """A new validated Scenario with dotted keys replaced, values in the file's units.

        >>> s.with_overrides({"sensors.altimeter.max_altitude_km": 120.0})
        """
        raw = copy.deepcopy(self._raw)
        for key, value in dict(overrides).items():
            if not isinstance(key, str):
                raise ScenarioError(f"{key!r}: override keys are dotted strings")
            _set_dotted(raw, key, value)
        return _build(raw, self.source_path)

    def with_sources(self, only=None, without=None):
        """Switch error sources: ``only`` keeps just those on; ``without`` turns those off."""
        if (only is None) == (without is None):
            raise ScenarioError("sources: give exactly one of only= or without=")
        sel = only if only is not None else without
        chosen = (sel,) if isinstance(sel, str) else tuple(sel)
        for s in chosen:
            if s not in SOURCE_NAMES:
                raise ScenarioError(f"sources.{s}: unknown source; known: {', '.join(SOURCE_NAMES)}")
        if only is not None:
            ov = {f"sources.{s}.enabled": s in chosen for s in SOURCE_NAMES}
        else:
            ov = {f"sources.{s}.enabled": False for s in chosen}
        return self.with_overrides(ov)

    # ------------------------------------------------------------ model copies
    def models(self, which="truth"):
        """The :class:`ModelSet` of the truth or of the flight software."""
        if which == "truth":
            return ModelSet(self.environment, self.initial_error, self.sensors, self.actuators)
        if which == "filter":
            return self.filter.models
        raise ValueError(f"which must be 'truth' or 'filter', got {which!r}")

    def source_factor(self, source, which="truth"):
        """Factor on the 1-sigma values of ``source`` (0 when disabled) for ``which``."""
        if source not in SOURCE_NAMES:
            raise ValueError(f"unknown source {source!r}")
        if which == "filter" and not self.filter.follow_sources:
            return 1.0
        self.models(which)  # validates ``which``
        return getattr(self.sources, source).factor

    # ------------------------------------------------------------ kernel arrays
    def param_sigma_tau(self, which="truth", speed=None):
        """Steady-state 1-sigma and time constant of the 63 parameter states.

        Returns ``(sigma, tau)``, float64 arrays of shape (63,) in the order of
        ``lunarnav.states.PARAM_BLOCKS`` (SI; tau in s, inf = random constant), with the
        source switches and scales applied. The altimeter terrain state is correlated by
        distance: its tau is ``terrain_correlation_distance / speed`` when ``speed``
        (m/s, surface-relative) is given, else NaN; its sigma is the far-tier value (see
        :meth:`terrain_sigma`).
        """
        m = self.models(which)
        s = m.sensors
        a = m.actuators
        per = {
            "accel_f": (s.accelerometer.scale_factor, s.accelerometer.scale_factor_tau),
            "accel_eps": (s.accelerometer.misalignment, s.accelerometer.misalignment_tau),
            "accel_b": (s.accelerometer.bias, s.accelerometer.bias_tau),
            "gyro_f": (s.gyro.scale_factor, s.gyro.scale_factor_tau),
            "gyro_eps": (s.gyro.misalignment, s.gyro.misalignment_tau),
            "gyro_b": (s.gyro.bias, s.gyro.bias_tau),
            "vel_f": (s.velocimeter.scale_factor, s.velocimeter.scale_factor_tau),
            "vel_eps": (s.velocimeter.misalignment, s.velocimeter.misalignment_tau),
            "vel_b": (s.velocimeter.bias, s.velocimeter.bias_tau),
            "trnpos_f": (s.trn_position.scale_factor, s.trn_position.scale_factor_tau),
            "trnpos_eps": (s.trn_position.misalignment, s.trn_position.misalignment_tau),
            "trnpos_b": (s.trn_position.bias_sigma, s.trn_position.bias_tau),
            "trnang_eps": (s.trn_angles.sigma, s.trn_angles.bias_tau),
            "starcam_eps": (s.star_camera.misalignment, s.star_camera.misalignment_tau),
            "alt_f": (s.altimeter.scale_factor, s.altimeter.scale_factor_tau),
            "alt_b": (s.altimeter.bias, s.altimeter.bias_tau),
            "alt_terrain": (s.altimeter.terrain, math.nan),
            "thrust_f": (a.thrust.scale_factor, a.thrust.scale_factor_tau),
            "thrust_eps": (a.thrust.misalignment, a.thrust.misalignment_tau),
            "thrust_b": (a.thrust.bias, a.thrust.bias_tau),
            "torque_f": (a.torque.scale_factor, a.torque.scale_factor_tau),
            "torque_eps": (a.torque.misalignment, a.torque.misalignment_tau),
            "torque_b": (a.torque.bias, a.torque.bias_tau),
        }
        if speed is not None:
            d = s.altimeter.terrain_correlation_distance
            per["alt_terrain"] = (s.altimeter.terrain, d / speed if speed > 0 else math.inf)
        sigma = np.empty(N_PARAM)
        tau = np.empty(N_PARAM)
        for block, n in PARAM_BLOCKS:
            sg, tu = per[block]
            k = param_offset(block)
            factor = self.source_factor(_PARAM_SOURCE[block.split("_")[0]], which)
            sigma[k:k + n] = np.asarray(sg, dtype=float) * factor
            tau[k:k + n] = tu
        return sigma, tau

    def env_sigma_distance(self, which="truth"):
        """1-sigma and correlation distance of the 6 environment states (eps_map, eps_grav).

        Returns ``(sigma, d)``, arrays (6,) in m and m/s^2 (sigma) and m (d, inf allowed);
        eps_map sigma is the far tier (:meth:`map_sigma` gives the tier at a distance).
        """
        env = self.models(which).environment
        sigma = np.empty(6)
        sigma[:3] = env.map.far * self.source_factor("map", which)
        sigma[3:] = env.gravity.effective_sigma * self.source_factor("gravity", which)
        d = np.empty(6)
        d[:3] = env.map.correlation_distance
        d[3:] = env.gravity.correlation_distance
        return sigma, d

    def map_sigma(self, distance_to_site, which="truth"):
        """Terrain-map error 1-sigma per axis (m) for landmarks ``distance_to_site`` (m) away."""
        env = self.models(which).environment
        s = env.map.near if distance_to_site <= env.map.tier_radius else env.map.far
        return s * self.source_factor("map", which)

    def terrain_sigma(self, site_range, which="truth"):
        """Altimeter terrain elevation error 1-sigma (m) at surface distance ``site_range`` (m)."""
        alt = self.models(which).sensors.altimeter
        s = alt.terrain_near if site_range <= alt.terrain_near_range else alt.terrain
        return s * self.source_factor("altimeter", which)

    def initial_covariance_lvlh(self, which="truth"):
        """6x6 initial position/velocity covariance in LVLH (downrange, cross, altitude; m, m/s)."""
        ie = self.models(which).initial_error
        return ie.selected.covariance() * self.source_factor("initial_state", which) ** 2

    def initial_attitude_covariance(self, which="truth"):
        """3x3 initial attitude-error covariance (rad^2, body axes)."""
        ie = self.models(which).initial_error
        return np.eye(3) * (ie.attitude * self.source_factor("initial_state", which)) ** 2

    def initial_rate_covariance(self):
        """3x3 initial angular-rate dispersion covariance (rad^2/s^2, body axes; truth only)."""
        return np.eye(3) * (self.initial_error.angular_rate * self.source_factor("initial_state")) ** 2

    def map_tie_covariance_site(self, which="truth"):
        """3x3 covariance (m^2) of the landing-site position in site axes (up, east, north)."""
        mt = self.models(which).environment.map_tie
        k = self.source_factor("map_tie", which)
        return np.diag([mt.radial ** 2, mt.north_east ** 2, mt.north_east ** 2]) * k ** 2

    def process_noise_psd(self, which="truth"):
        """Continuous white-noise spectral densities per axis (SI), as a dict of floats.

        Keys: ``nongrav`` (S_a, m^2/s^3), ``angular`` (S_alpha, rad^2/s^3), ``accel`` (S_eta_accel,
        m^2/s^3), ``gyro`` (S_eta_gyro, rad^2/s), ``thrust`` (m^2/s^3), ``torque`` (N^2 m^2 s).
        For the filter, ``process_noise_scale`` multiplies nongrav, accel and gyro.
        """
        m = self.models(which)
        f = lambda s: self.source_factor(s, which) ** 2  # noqa: E731
        out = {
            "nongrav": m.environment.nongrav.noise ** 2 * f("nongrav"),
            "angular": m.environment.attitude_disturbance.noise ** 2 * f("attitude_disturbance"),
            "accel": m.sensors.accelerometer.random_walk ** 2 * f("accel"),
            "gyro": m.sensors.gyro.angle_random_walk ** 2 * f("gyro"),
            "thrust": m.actuators.thrust.noise ** 2 * f("actuators"),
            "torque": m.actuators.torque.noise ** 2 * f("actuators"),
        }
        if which == "filter":
            for k in ("nongrav", "accel", "gyro"):
                out[k] *= self.filter.process_noise_scale
        return out

    def measurement_noise(self, sensor, which="truth", altitude=None):
        """Measurement-noise 1-sigma array for ``sensor`` (SI).

        star_camera (3,) rad; altimeter (1,) m at ``altitude`` (m, required); velocimeter (3,)
        m/s; trn_position (3,) m per TRN axis; trn_angles (2,) focal-plane units (rad).
        For the filter, the sigmas include sqrt(noise_scale).
        """
        s = self.models(which).sensors
        if sensor == "star_camera":
            sig = np.full(3, s.star_camera.noise)
        elif sensor == "altimeter":
            if altitude is None:
                raise ValueError("altimeter noise depends on the altitude: pass altitude=")
            sig = np.array([s.altimeter.noise_at(altitude)])
        elif sensor == "velocimeter":
            sig = np.full(3, s.velocimeter.noise)
        elif sensor == "trn_position":
            sig = np.array(s.trn_position.noise_sigma)
        elif sensor == "trn_angles":
            sig = np.full(2, s.trn_angles.sigma)
        else:
            raise ValueError(f"unknown sensor {sensor!r}; known: {', '.join(_SENSOR_SOURCE)}")
        sig = sig * self.source_factor(_SENSOR_SOURCE[sensor], which)
        if which == "filter":
            sig = sig * math.sqrt(getattr(self.filter.noise_scale, sensor))
        return sig

    def altimeter_noise_table(self, which="truth"):
        """(edges (n+1,), sigma (n,)) float64 arrays of the altimeter noise bands (m)."""
        alt = self.models(which).sensors.altimeter
        k = self.source_factor("altimeter", which)
        sig = np.array(alt.noise) * k
        if which == "filter":
            sig = sig * math.sqrt(self.filter.noise_scale.altimeter)
        return np.array(alt.noise_band_edges), sig

    def mount_dcm(self, sensor, which="truth"):
        """Nominal mounting DCM T_l^sensor (3x3) of star_camera, velocimeter, trn_position, trn_angles."""
        from lunarnav.rotations import dcm_from_rotvec

        if sensor not in ("star_camera", "velocimeter", "trn_position", "trn_angles"):
            raise ValueError(f"{sensor!r} has no sensor frame")
        rotvec = getattr(self.models(which).sensors, sensor).mount_rotvec
        return dcm_from_rotvec(np.array(rotvec, dtype=float))

    def control_gains(self):
        """Controller gains: dict K_r (1/s^2), K_v (1/s), K_theta, K_omega (3x3, from the inertia)."""
        k_theta, k_omega = self.control.attitude_gains(self.vehicle.inertia)
        return {"K_r": self.control.K_r, "K_v": self.control.K_v, "K_theta": k_theta, "K_omega": k_omega}

    # ------------------------------------------------------------ views
    def to_dict(self):
        """The resolved content in SI as a JSON-ready nested dict (non-finite floats as "inf")."""
        return _canonical(_nest(self._entries))

    def table_rows(self):
        """Rows (SI path, SI value, SI unit, written key, written value, written unit, 3-sigma)."""
        return list(self._entries)

    def to_toml(self):
        """The scenario as TOML text in its written units (loads back to an equal Scenario)."""
        return _dump_toml(self._raw)
