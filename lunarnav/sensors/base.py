"""What a sensor declares: its measurement, error states, noise, schedule, mount and budget.

A sensor is one module of :mod:`lunarnav.sensors` holding ``SENSOR = Sensor(...)``. The
shared tables every engine reads are derived from these declarations (the sensor codes,
row counts and units of :mod:`flight_sw.schedule`, the sensors' parameter blocks of
:mod:`lunarnav.states`, the error sources and budget groups of :mod:`lunarnav.sources`,
the parameter sigmas and time constants, noises and mounts of
:class:`lunarnav.scenario.Scenario`); nothing else names a sensor's blocks or sources.
"""

import importlib
from dataclasses import dataclass, field, fields, is_dataclass

#: ``kind`` of a TRN landmark (:func:`lunarnav.models.measurements.trn_landmark`): the
#: surface point straight below the lander, or where the sensor's boresight meets the surface.
LANDMARK_BELOW = 0
LANDMARK_BORESIGHT = 1

#: How a sensor's measurement events are scheduled (:func:`flight_sw.schedule.build_schedule`).
SCHEDULES = {
    "periodic": "every 1/rate_hz from the start of the deorbit burn",
    "altitude_band": "every 1/rate_hz while the nominal altitude is inside "
                     "[min_altitude_km, max_altitude_km]",
    "trn": "at the TRN measurement times of the selected region (the [trn] table)",
}

#: The budget groups of the paper's figures a sensor's sources can join, per breakdown.
BUDGET_GROUPS = {"inertial": ("instruments", "map_and_trn"),
                 "trn": ("inertial_instruments", "trn_instrument")}


@dataclass(frozen=True)
class ErrorBlock:
    """One block of a sensor's error states (a first-order Markov process per component).

    name : state-block name in :mod:`lunarnav.states` (``<prefix>_<kind>``)
    size : components (1 or 3)
    sigma : field of the sensor's scenario section holding the steady-state 1-sigma (SI)
    tau : field holding the time constant (s); None when the engines set it otherwise (the
        altimeter's terrain state is correlated by distance)
    """

    name: str
    size: int
    sigma: str
    tau: str | None


@dataclass(frozen=True)
class Sensor:
    """A measurement sensor (see the module docstring).

    name : its section under ``[sensors]`` of a scenario file
    code : its processing order among the sensors of one tick (0, 1, ...), the index of its
        counters and of its events in a schedule
    layout : the position of its error blocks among the sensors' in the state layout
    rows, unit : rows of one measurement and their unit
    prefix : the parameter group of its error blocks in the state layout (``"alt"``)
    blocks : its :class:`ErrorBlock` s, in layout order
    source : the error source (budget and random stream) of its error states
    noise_source : the error source of its measurement noise
    resets : the reset sets its source owns (the altimeter's terrain tier change)
    schedule : a key of :data:`SCHEDULES`
    mounted : it has a mounting frame (``mount_rotvec`` in its section)
    noise : field of its section holding the measurement-noise 1-sigma: a number for every
        row or one per row; None when the noise depends on the state (altimeter)
    budget : ``{breakdown: group}``, the group of :data:`BUDGET_GROUPS` its sources join
    rows_model : ``"module:stem"``: ``stem_truth_rows`` and ``stem_nav_rows`` of that
        module give the predicted measurement and its partials (truth and navigation
        layouts, :mod:`lunarnav.models.measurements`)
    rows_args : ``rows_args(ctx) -> tuple``, the arguments after the full state of its
        rows functions, from a context ``ctx`` of one side (truth or filter) at one state:
        ``ctx.mount(name)`` (3, 3) a sensor's mounting DCM ``T_l^sensor``, ``ctx.q_l_sc`` (4,)
        the star camera's as a quaternion, ``ctx.T_s_i`` (3, 3) the site frame's DCM,
        ``ctx.landmark(name, kind)`` (3,) a TRN landmark relative to the site (``kind``
        :data:`LANDMARK_BELOW` or :data:`LANDMARK_BORESIGHT`; NaN or an error where the
        boresight misses the surface, as the context decides), ``ctx.rho`` and ``ctx.omega``
        the Moon's radius (m) and spin (rad/s). LinCov's measurement rows and
        ``lunarnav verify`` both build their arguments with it
    quat_out : its measurement function returns a quaternion (its rows are those of the
        output's small rotation)
    config : the frozen dataclass of its ``[sensors.<name>]`` section, its fields declared with
        :func:`lunarnav.config_fields.field_` (``enabled``, ``rate``, ``mount_rotvec`` when
        mounted, ``min_altitude`` and ``max_altitude`` for an altitude band, and the fields
        its blocks and noise name); a method ``problems()`` may return ``(key, message)``
        pairs of a section whose values contradict each other
    """

    name: str
    code: int
    layout: int
    rows: int
    unit: str
    prefix: str
    blocks: tuple
    source: str
    noise_source: str
    schedule: str
    mounted: bool
    noise: str | None
    budget: dict
    rows_model: str
    rows_args: object = field(compare=False)
    config: type
    quat_out: bool = False
    resets: tuple = ()
    description: str = field(default="", compare=False)

    def __post_init__(self):
        where = f"sensor {self.name!r}"
        if self.schedule not in SCHEDULES:
            raise ValueError(f"{where}: schedule {self.schedule!r} is not one of "
                             f"{', '.join(SCHEDULES)}")
        if self.rows < 1:
            raise ValueError(f"{where}: rows must be at least 1, got {self.rows}")
        for b in self.blocks:
            if not b.name.startswith(self.prefix + "_"):
                raise ValueError(f"{where}: error block {b.name!r} must start with its prefix "
                                 f"{self.prefix!r} and an underscore")
            if b.size not in (1, 3):
                raise ValueError(f"{where}: error block {b.name!r} has {b.size} components "
                                 "(1 or 3)")
        if set(self.budget) != set(BUDGET_GROUPS):
            raise ValueError(f"{where}: budget must name a group for each of "
                             f"{', '.join(BUDGET_GROUPS)}")
        for breakdown, group in self.budget.items():
            if group not in BUDGET_GROUPS[breakdown]:
                raise ValueError(f"{where}: budget group {group!r} of {breakdown!r} is not one "
                                 f"of {', '.join(BUDGET_GROUPS[breakdown])}")
        if not callable(self.rows_args):
            raise ValueError(f"{where}: rows_args must be a function of a rows context")
        if not (isinstance(self.config, type) and is_dataclass(self.config)):
            raise ValueError(f"{where}: config must be the dataclass of its scenario section")
        have = {f.name for f in fields(self.config)} | {
            k for k, v in vars(self.config).items() if isinstance(v, property)}
        need = {"enabled", "rate"} | {b.sigma for b in self.blocks} | {
            b.tau for b in self.blocks if b.tau}
        need |= {"mount_rotvec"} if self.mounted else set()
        need |= {"min_altitude", "max_altitude"} if self.schedule == "altitude_band" else set()
        need |= {self.noise} if self.noise else {"noise_at"}
        have |= {k for k, v in vars(self.config).items() if callable(v)}
        missing = sorted(need - have)
        if missing:
            raise ValueError(f"{where}: its section ({self.config.__name__}) lacks "
                             f"{', '.join(missing)}")

    @property
    def block_names(self):
        """Names of its error blocks."""
        return tuple(b.name for b in self.blocks)

    def rows_functions(self):
        """``(truth_rows, nav_rows)``: the compiled functions giving the predicted measurement
        and its partials in the truth and navigation layouts."""
        module, _, stem = self.rows_model.partition(":")
        mod = importlib.import_module(module)
        return getattr(mod, f"{stem}_truth_rows"), getattr(mod, f"{stem}_nav_rows")
