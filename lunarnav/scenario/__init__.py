"""Scenario files: TOML in the tables' own units -> frozen dataclasses in SI.

A scenario file holds every number of one analysis case, written in the units of the
paper's tables with the unit carried in the key name (``bias_ug = 30``,
``misalignment_arcsec = 20``, ``correlation_distance_km = 400``). Error magnitudes
are 1-sigma unless the key says ``3sigma`` (``north_east_3sigma_m = 100``). The loader
converts every value to SI in one place (:func:`_to_si`, factors from
:data:`lunarnav.constants.UNIT_TO_SI`), validates everything once, and returns a
:class:`Scenario`: one frozen dataclass per subsystem, fields in SI and named without
unit suffix. ``docs/scenarios.md`` lists every key.

Each key is declared once, on its dataclass field (:mod:`.schema`); the parsing
(:mod:`.parse`), the unit conversion (:mod:`.units`), :func:`schema_rows`, the key table
of the docs and the JSON Schema (:mod:`.docs`) are generated from that declaration.
Loading, ``base`` files and the :class:`Scenario` object are in :mod:`.load`.

Public API::

    load_scenario(name_or_path) -> Scenario
    available_scenarios() -> tuple of shipped names
    Scenario.with_overrides({"sensors.altimeter.max_altitude_km": 120}) -> Scenario
    Scenario.with_sources(only=("gravity",)) / with_sources(without=("map",)) -> Scenario
    Scenario.param_sigma_tau(which="truth"|"filter", speed=None) -> (sigma[63], tau[63])
    Scenario.initial_covariance_lvlh(which) -> (6, 6)
    ... (see the Scenario class for the other kernel-facing arrays)
    schema_rows(), scenario_markdown(), scenario_json_schema()

A file may start from another one: ``base = "high"`` (a shipped name or a path relative
to the file) merges the file's tables over the base's, key by key.
"""

from .docs import scenario_json_schema, scenario_markdown, schema_rows
from .load import Scenario, _build, available_scenarios, load_scenario
from .parse import _deep_merge, _set_dotted
from .schema import (SOURCE_NAMES, TRN_REGIONS, TRN_SCHEDULES, AccelerometerConfig, ActuatorConfig,
                     ActuatorsConfig, AttitudeDisturbanceConfig, ControlConfig, EnvironmentConfig,
                     FilterConfig, FilterNoiseScale, GravityErrorConfig, GyroConfig,
                     InitialErrorConfig, InitialErrorSet, MapConfig, MapTieConfig, ModelSet,
                     NongravConfig, ScenarioError, SensorsConfig, SimulationConfig, SourcesConfig,
                     SourceSwitch, ThrustConfig, TorqueConfig, TrajectoryConfig, TrnConfig,
                     TrnTable8, TrnWindows, VehicleConfig)
from .units import UNIT_SUFFIXES, _to_si

__all__ = [
    "load_scenario", "available_scenarios", "Scenario", "ScenarioError", "schema_rows",
    "scenario_markdown", "scenario_json_schema", "SOURCE_NAMES", "TRN_REGIONS",
    "TRN_SCHEDULES", "UNIT_SUFFIXES", "AccelerometerConfig", "ActuatorConfig",
    "ActuatorsConfig", "AttitudeDisturbanceConfig", "ControlConfig",
    "EnvironmentConfig", "FilterConfig", "FilterNoiseScale", "GravityErrorConfig",
    "GyroConfig", "InitialErrorConfig", "InitialErrorSet", "MapConfig", "MapTieConfig",
    "ModelSet", "NongravConfig", "SensorsConfig", "SimulationConfig", "SourcesConfig",
    "SourceSwitch", "ThrustConfig", "TorqueConfig", "TrajectoryConfig",
    "TrnConfig", "TrnTable8", "TrnWindows",
    "VehicleConfig",
    # private helpers that tests and callers of the former single module import from here
    "_build", "_deep_merge", "_set_dotted", "_to_si",
]
