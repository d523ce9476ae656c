"""The scenario schema: one frozen dataclass per subsystem, each field declared once.

Every field read from a scenario file carries its key's metadata (:class:`Key`: unit
suffix, check, meaning, source) through :func:`field_`; a sub-table is a field whose type
is another such dataclass (:func:`subtable`); both live in :mod:`lunarnav.config_fields`,
which the sensors' own sections (:mod:`lunarnav.sensors`) use too. Parsing, the conversion to SI, ``schema_rows()``,
the key table of ``docs/scenarios.md`` and the JSON Schema are all generated from these
declarations (:func:`lunarnav.config_fields.keys` walks them). Fields hold SI values and are named without the
unit suffix.
"""

import math
from dataclasses import dataclass, fields, make_dataclass

import numpy as np

from lunarnav import sensors
from lunarnav.config_fields import (ARCSEC, CHOICE, DEG, PCT, POS, PPM, REF, T2, T4, T8, VEL,
                                    field_, flag_field, subtable, tau_field, text_field, vec_field)
from lunarnav.errors import InputError


class ScenarioError(InputError):
    """A scenario value is missing, unknown, of the wrong type or out of range.

    The message names the field (dotted TOML path) and the problem. When several
    problems are found at once the message holds one line per problem and
    ``errors`` lists them as ``(path, problem)`` pairs.
    """

    def __init__(self, message, errors=()):
        super().__init__(message)
        self.errors = tuple(errors)


# ===================================================================== trajectory, vehicle


@dataclass(frozen=True)
class TrajectoryConfig:
    """Reference-trajectory design (docs/model_reference.md, "Reference trajectories"), SI units.

    Guidance-frame 2-vectors are (downrange, up) in a site-centred frame whose x axis
    points downrange (from the site toward where the lander goes) and y axis up.
    """

    name: str = text_field("trajectory design name", REF)
    orbit_altitude: float = field_("km", "pos", "initial circular orbit altitude", REF)
    perilune_altitude: float = field_("km", "pos", "initial guess of the descent-orbit perilune "
                                      "altitude", REF)
    site_latitude: float = field_("deg", ("range", -90.0, 90.0), "landing-site latitude", REF)
    site_longitude: float = field_("deg", ("range", -360.0, 360.0), "landing-site longitude", REF)
    orbit_inclination: float = field_("deg", ("range", 0.0, 180.0),
                                      "orbit inclination, 0 = prograde equatorial", REF)
    pdi_range: float = field_("km", "pos", "surface distance to the site at PDI (target)", REF)
    pdi_altitude: float = field_("km", "pos", "altitude at PDI (target)", REF)
    braking_duration: float = field_("s", "pos", "braking phase duration, PDI to high gate", REF)
    high_gate_range: float = field_("km", "nonneg", "surface distance to the site at high gate", REF)
    high_gate_altitude: float = field_("km", "pos", "altitude at high gate", REF)
    high_gate_velocity: tuple = vec_field("m_per_s", 2, doc="high-gate velocity (horizontal, vertical)",
                                     src=REF)
    approach_duration: float = field_("s", "pos", "approach phase duration, high gate to "
                                      "vertical-descent gate", REF)
    vd_gate_altitude: float = field_("m", "pos", "vertical-descent gate altitude above the site", REF)
    vd_gate_velocity: tuple = vec_field("m_per_s", 2, doc="velocity at the vertical-descent gate "
                                   "(downrange, up)", src=REF)
    vd_gate_acceleration: tuple = vec_field("m_per_s2", 2, doc="approach target acceleration at the gate "
                                       "(downrange, up)", src=REF)
    vd_deceleration: float = field_("m_per_s2", "pos", "net deceleration of the final vertical "
                                    "descent", REF)
    touchdown_speed: float = field_("m_per_s", "pos", "touchdown speed", REF)
    open_loop_time: float = field_("s", "nonneg", "last part of each guided phase flown open loop",
                                   REF)
    trn_region_duration: float = field_("s", "pos", "length of each TRN operating region",
                                        "Section VI.B")


@dataclass(frozen=True)
class VehicleConfig:
    """Lander vehicle (Altair-class defaults, docs/model_reference.md), SI units."""

    isp: float = field_("s", "pos", "specific impulse of the descent engine", REF)
    initial_thrust_accel: float = field_("m_per_s2", "pos", "full-throttle thrust acceleration at "
                                         "PDI", REF)
    throttle_min: float = field_("", "unit", "minimum throttle (fraction of full thrust)", REF)
    throttle_max: float = field_("", "frac", "maximum throttle (fraction of full thrust)", REF)
    initial_mass: float = field_("kg", "pos", "mass at deorbit (Altair-class)", CHOICE)
    inertia: tuple = vec_field("kg_m2", 3, "pos", "principal inertia (Ixx, Iyy, Izz), body axes "
                          "(Altair-class)", CHOICE)
    throttle_saturation: bool = flag_field("the Monte Carlo's engine keeps to the throttle range "
                                      "(a command beyond it is cut to throttle_max or raised to "
                                      "throttle_min); LinCov, linear, cannot", CHOICE)

    def full_thrust(self, mass_pdi):
        """Full engine thrust (N): the full-throttle acceleration at PDI times the mass
        there (the definition of ``initial_thrust_accel_m_per_s2``)."""
        return float(self.initial_thrust_accel) * float(mass_pdi)


# ===================================================================== environment


@dataclass(frozen=True)
class GravityErrorConfig:
    """Gravity-model error eps_grav (eq. 13, Table 4): distance-correlated Markov, per axis."""

    compensation: bool = flag_field("use the compensated gravity-error sigma", T4)
    sigma: float = field_("mgal", "nonneg", "gravity error 1-sigma per axis, uncompensated", T4)
    compensated_sigma: float = field_("mgal", "nonneg", "gravity error 1-sigma per axis, "
                                      "compensated", T4)
    correlation_distance: float = field_("km", "dist", "correlation distance (tau = d/|v|)",
                                         T4 + ", " + REF)

    @property
    def effective_sigma(self):
        """1-sigma in use (m/s^2): ``compensated_sigma`` when compensation is on."""
        return self.compensated_sigma if self.compensation else self.sigma


@dataclass(frozen=True)
class NongravConfig:
    """Random non-gravitational acceleration w_a (eq. 14), white, per inertial axis."""

    noise: float = field_("mm_per_s_per_rts", "nonneg", "random non-gravitational acceleration "
                          "amplitude per axis (S_a = noise^2)", T4)


@dataclass(frozen=True)
class AttitudeDisturbanceConfig:
    """Random angular acceleration w_alpha (eq. 15), white, per body axis."""

    noise: float = field_("rad_per_s2_per_rts", "nonneg", "random angular acceleration amplitude "
                          "per axis (S_alpha = noise^2)", CHOICE)


@dataclass(frozen=True)
class MapTieConfig:
    """Map-tie error: inertial position of the landing site r_o (1-sigma, site axes)."""

    north_east: float = field_("m", "nonneg", "landing-site position error, north and east",
                               "Section VI.A", sigma3=True)
    radial: float = field_("m", "nonneg", "landing-site position error, radial", "Section VI.A",
                           sigma3=True)


@dataclass(frozen=True)
class MapConfig:
    """Terrain-map error eps_map (3 states, site axes), two tiers (docs/model_reference.md)."""

    far: float = field_("m", "nonneg", "terrain-map error per axis beyond the tier radius",
                        "Section VI.A", sigma3=True)
    near: float = field_("m", "nonneg", "terrain-map error per axis within the tier radius",
                         "Section VI.A", sigma3=True)
    tier_radius: float = field_("km", "pos", "distance from the site where the map tier changes",
                                "Section VI.A")
    correlation_distance: float = field_("km", "dist", "terrain-map error correlation distance",
                                         REF)


@dataclass(frozen=True)
class EnvironmentConfig:
    """Environment error models (Table 4, Section VI.A)."""

    gravity: GravityErrorConfig = subtable()
    nongrav: NongravConfig = subtable()
    attitude_disturbance: AttitudeDisturbanceConfig = subtable()
    map_tie: MapTieConfig = subtable()
    map: MapConfig = subtable()


# ===================================================================== initial errors


@dataclass(frozen=True)
class InitialErrorSet:
    """Initial position/velocity errors at deorbit, 1-sigma in LVLH (Table 4, Section V)."""

    downrange: float = field_("m", "pos", "downrange position error", T4, valid=POS)
    crosstrack: float = field_("m", "pos", "cross-track position error", T4, valid=POS)
    altitude: float = field_("m", "pos", "altitude error", T4, valid=POS)
    downrange_rate: float = field_("m_per_s", "pos", "downrange velocity error", T4, valid=VEL)
    crosstrack_rate: float = field_("m_per_s", "pos", "cross-track velocity error", T4, valid=VEL)
    altitude_rate: float = field_("m_per_s", "pos", "altitude-rate error", T4, valid=VEL)
    corr_downrange_altitude_rate: float = field_("", "corr", "correlation downrange ~ altitude rate",
                                                 T4)
    corr_downrange_rate_altitude: float = field_("", "corr", "correlation downrange rate ~ altitude",
                                                 T4)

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
    """Initial state errors: the selected LVLH set plus attitude and rate errors.

    ``sets`` is ``((name, InitialErrorSet), ...)`` sorted by name.
    """

    set: str = text_field("name of the initial-error set in use", T4)
    attitude: float = field_("arcsec", "nonneg", "initial attitude error 1-sigma per body axis",
                             CHOICE, valid=ARCSEC)
    angular_rate: float = field_("rad_per_s", "nonneg", "initial angular-rate dispersion 1-sigma "
                                 "per axis", CHOICE,
                                 valid=(0.1, "attitude dispersion linearized, at most 0.1 rad/s"))
    sets: tuple = field_("", "any", "named initial-error sets", kind="map", item=InitialErrorSet)

    @property
    def selected(self):
        """The :class:`InitialErrorSet` named by ``set``."""
        return dict(self.sets)[self.set]


# ===================================================================== sensors


@dataclass(frozen=True)
class AccelerometerConfig:
    """Accelerometers (eqs. 24, 26, 28, Table 2); S_eta_accel = random_walk^2 I."""

    enabled: bool = flag_field("IMU accelerometers (must be true: model replacement)", T2)
    use_in_coast: bool = flag_field("use accelerometer data in coast", T2 + ", " + REF)
    bias: float = field_("ug", "nonneg", "bias per axis", T2)
    bias_tau: float = tau_field(T2)
    scale_factor: float = field_("ppm", "nonneg", "scale-factor error per axis", T2, valid=PPM)
    scale_factor_tau: float = tau_field(T2)
    misalignment: float = field_("arcsec", "nonneg", "misalignment per axis", T2, valid=ARCSEC)
    misalignment_tau: float = tau_field(T2)
    random_walk: float = field_("m_per_s_per_rts", "nonneg", "velocity random walk per axis", T2)


@dataclass(frozen=True)
class GyroConfig:
    """Gyros (eqs. 25, 27, 29, Table 2); S_eta_gyro = angle_random_walk^2 I."""

    enabled: bool = flag_field("IMU gyros (must be true: model replacement)", T2)
    bias: float = field_("deg_per_h", "nonneg", "bias per axis", T2)
    bias_tau: float = tau_field(T2)
    scale_factor: float = field_("ppm", "nonneg", "scale-factor error per axis", T2, valid=PPM)
    scale_factor_tau: float = tau_field(T2)
    misalignment: float = field_("arcsec", "nonneg", "misalignment per axis", T2, valid=ARCSEC)
    misalignment_tau: float = tau_field(T2)
    angle_random_walk: float = field_("deg_per_rts", "nonneg", "angle random walk per axis", T2)




# ===================================================================== TRN operation

TRN_REGIONS = ("I", "II", "III", "IV", "V")
TRN_SCHEDULES = ("start", "30s", "10s", "rate")


def _window(region):
    return vec_field("s", 2, doc=f"region {region} window, s after PDI", src=REF)


def _interval(region, quantity):
    return vec_field("km", 2, "nonneg", doc=f"Table 8 region {region} {quantity} interval", src=T8)


@dataclass(frozen=True)
class TrnWindows:
    """TRN operating windows, (start, end) s after PDI (Table 8, docs/model_reference.md)."""

    I: tuple = _window("I")
    II: tuple = _window("II")
    III: tuple = _window("III")
    IV: tuple = _window("IV")
    V: tuple = _window("V")


@dataclass(frozen=True)
class TrnTable8:
    """The paper's Table 8 altitude and range intervals (m), for reference and tests."""

    I_altitude: tuple = _interval("I", "altitude")
    I_range: tuple = _interval("I", "range")
    II_altitude: tuple = _interval("II", "altitude")
    II_range: tuple = _interval("II", "range")
    III_altitude: tuple = _interval("III", "altitude")
    III_range: tuple = _interval("III", "range")
    IV_altitude: tuple = _interval("IV", "altitude")
    IV_range: tuple = _interval("IV", "range")
    V_altitude: tuple = _interval("V", "altitude")
    V_range: tuple = _interval("V", "range")


@dataclass(frozen=True)
class TrnConfig:
    """TRN operating region and measurement schedule (Section VI.B, Table 8)."""

    region: str = field_("", "any", "TRN operating region", T8, kind="enum",
                         choices=("none",) + TRN_REGIONS)
    schedule: str = field_("", "any", "TRN measurement schedule", "Section VI.B", kind="enum",
                           choices=TRN_SCHEDULES)
    windows: TrnWindows = subtable()
    table8: TrnTable8 = subtable()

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


# ===================================================================== actuators


@dataclass(frozen=True)
class ActuatorConfig:
    """Thrust (eq. 20) or torque (eq. 21) error model: f, eps, b per axis and white noise.

    The scale factor and misalignment, common to both; :class:`ThrustConfig` and
    :class:`TorqueConfig` add the bias and the noise in their own units.
    """

    scale_factor: float = field_("percent", "nonneg", "scale-factor error per axis", REF, valid=PCT)
    scale_factor_tau: float = tau_field(REF)
    misalignment: float = field_("deg", "nonneg", "misalignment per axis", REF, valid=DEG)
    misalignment_tau: float = tau_field(REF)


@dataclass(frozen=True)
class ThrustConfig(ActuatorConfig):
    """Thrust error model (eq. 20): bias in m/s^2, noise in m/s/sqrt(s) (S_w, eq. 22)."""

    bias: float = field_("m_per_s2", "nonneg", "thrust bias per axis", REF)
    bias_tau: float = tau_field(REF)
    noise: float = field_("m_per_s_per_rts", "nonneg", "thrust white actuation noise amplitude per "
                          "axis", CHOICE)


@dataclass(frozen=True)
class TorqueConfig(ActuatorConfig):
    """Torque error model (eq. 21): bias in N m, noise in N m sqrt(s) (S_w, eq. 23)."""

    bias: float = field_("n_m", "nonneg", "torque bias per axis", CHOICE)
    bias_tau: float = tau_field(REF)
    noise: float = field_("n_m_rts", "nonneg", "torque white actuation noise amplitude per axis",
                          CHOICE)


@dataclass(frozen=True)
class ActuatorsConfig:
    """Thrust and torque actuators."""

    thrust: ThrustConfig = subtable()
    torque: TorqueConfig = subtable()


# ===================================================================== control, filter, sources


@dataclass(frozen=True)
class ControlConfig:
    """PD control bandwidths (eqs. 63-64, docs/model_reference.md); gains follow from them."""

    translational_natural_frequency: float = field_("rad_per_s", "pos", "translational loop natural "
                                                    "frequency", REF)
    translational_damping: float = field_("", "pos", "translational loop damping ratio", REF)
    attitude_natural_frequency: float = field_("rad_per_s", "pos", "attitude loop natural frequency",
                                               REF)
    attitude_damping: float = field_("", "pos", "attitude loop damping ratio", REF)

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


def _noise_scale(sensor):
    return field_("", "pos", f"factor on the filter's {sensor} noise variance R", CHOICE)


def _declared_dataclass(name, doc, specs):
    """A frozen dataclass ``name`` of this module with the fields ``specs`` ((name, type,
    field), ...): a section whose keys follow from the sensor declarations."""
    cls = make_dataclass(name, specs, frozen=True)
    cls.__module__ = __name__
    cls.__doc__ = doc
    return cls


#: All sensors: the IMU's sections, then each declared sensor's (its module's ``config``).
SensorsConfig = _declared_dataclass(
    "SensorsConfig", "All sensors.",
    [("accelerometer", AccelerometerConfig, subtable()), ("gyro", GyroConfig, subtable())]
    + [(d.name, d.config, subtable()) for d in sensors.SENSORS])

#: Factors on the filter's measurement-noise variance R, one per declared sensor.
FilterNoiseScale = _declared_dataclass(
    "FilterNoiseScale", "Factors on the filter's measurement-noise variance R, per sensor (tuning).",
    [(d.name, float, _noise_scale(d.name)) for d in sensors.SENSORS])


@dataclass(frozen=True)
class ModelSet:
    """One copy of the error models: the truth's or the flight software's."""

    environment: EnvironmentConfig = subtable()
    initial_error: InitialErrorConfig = subtable()
    sensors: SensorsConfig = subtable()
    actuators: ActuatorsConfig = subtable()


@dataclass(frozen=True)
class FilterConfig:
    """The flight software's copy of the error models and its tuning knobs.

    ``models`` equals the truth models with ``overrides`` (dotted keys, written units)
    applied. ``process_noise_scale`` multiplies the filter's continuous process-noise
    densities (S_a and the IMU noise densities); ``noise_scale`` multiplies R.
    ``follow_sources``: when True the ``[sources]`` switches and scales also apply to
    the filter's copy; by default they act on the truth only (fixed gains).
    ``overrides`` is ``((dotted key, value as written), ...)`` sorted.
    """

    process_noise_scale: float = field_("", "nonneg", "factor on the filter's process-noise "
                                        "densities", CHOICE)
    follow_sources: bool = flag_field("apply [sources] to the filter's copy too", CHOICE)
    noise_scale: FilterNoiseScale = subtable()
    overrides: tuple = field_("", "any", "dotted keys (quoted) of the error-model sections that "
                              "change the filter's copy of the error models", CHOICE,
                              kind="overrides")
    models: ModelSet = None


@dataclass(frozen=True)
class SourceSwitch:
    """Switch and scale of one error source; ``scale`` multiplies its 1-sigma values."""

    enabled: bool = flag_field("source on/off", CHOICE)
    scale: float = field_("", "nonneg", "factor on the source's 1-sigma values", CHOICE)

    @property
    def factor(self):
        """Factor on the source's 1-sigma values and noise amplitudes (0 when disabled)."""
        return self.scale if self.enabled else 0.0


#: Per-source switches: the sources of the environment and the IMU, each declared sensor's
#: (its error states and its noise together), then the map's, the actuators' and the
#: attitude disturbance.
SourcesConfig = _declared_dataclass(
    "SourcesConfig", "Per-source switches for error budgets (each a :class:`SourceSwitch`).",
    [(n, SourceSwitch, subtable())
     for n in (("initial_state", "gravity", "nongrav", "accel", "gyro")
               + tuple(d.source for d in sensors.SENSORS)
               + ("map", "map_tie", "actuators", "attitude_disturbance"))])


SOURCE_NAMES = tuple(f.name for f in fields(SourcesConfig))


@dataclass(frozen=True)
class SimulationConfig:
    """Time steps (s). The IMU step is an integer multiple of the dynamics step; sensor
    periods and the output interval are integer multiples of the IMU step."""

    dynamics_step: float = field_("s", "pos", "truth-dynamics integration step", CHOICE)
    imu_step: float = field_("s", "pos", "IMU sampling, navigation and control step", CHOICE)
    output_interval: float = field_("s", "pos", "interval of recorded outputs", CHOICE)
    accept_beyond_validity: bool = flag_field("accept values beyond the validity range of a "
                                         "linearized model with a warning (stress tests); "
                                         "false: refuse them", CHOICE)
