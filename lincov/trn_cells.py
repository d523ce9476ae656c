"""Cells of the TRN requirement study: its choices, a cell, a cell's result and scenario.

The definitions shared by the solver (:mod:`lincov.trn_study`, which re-exports the public
names) and its reports (:mod:`lincov.trn_outputs`).
"""

import math
from dataclasses import dataclass

from lincov.engine import GROUPS
from lunarnav.constants import UNIT_TO_SI
from lunarnav.errors import InputError
from lunarnav.scenario import TRN_REGIONS, Scenario, load_scenario

#: Landing relative navigation error requirement (m, 3-sigma), Section VI.
REQUIREMENT_M = 100.0
TRAJECTORIES = ("high", "low")
TRN_TYPES = ("position", "angles")
REGIONS = TRN_REGIONS                       # ("I", "II", "III", "IV", "V")
SCHEDULES = ("start", "30s", "10s")
SCHEDULE_LABELS = {"start": "one at start", "30s": "every 30 s", "10s": "every 10 s"}
#: Unit of the required sigma per TRN type (SI).
SIGMA_UNITS = {"position": "m", "angles": "rad"}
#: A perfect instrument: sigma = PERFECT_FRACTION x the scenario's working sigma.
PERFECT_FRACTION = 1e-6
#: Budget groups of the relative navigation error (Figs. A1-A10), engine names.
BUDGET_GROUPS = GROUPS["trn"]
#: Default relative convergence of the root finding (sigma and landing error).
RTOL = 0.005

SENSOR_NAMES = {"position": "trn_position", "angles": "trn_angles"}
#: Scenario sensor of each TRN type.
SENSOR_NAMES = {"position": "trn_position", "angles": "trn_angles"}
ARCSEC = UNIT_TO_SI["arcsec"]


class TrnStudyError(InputError):
    """A TRN-requirement request is invalid (unknown region, type, negative sigma, ...)."""


def check_choice(what, value, choices):
    if value not in choices:
        raise TrnStudyError(f"{what}: unknown value {value!r}; expected one of "
                            f"{', '.join(map(str, choices))}")


def check_sigma(sigma, what="sigma"):
    try:
        s = float(sigma)
    except (TypeError, ValueError):
        raise TrnStudyError(f"{what}: expected a number, got {sigma!r}") from None
    if not math.isfinite(s) or s <= 0.0:
        raise TrnStudyError(f"{what}: the TRN instrument accuracy must be a finite positive "
                            f"number (SI: m or rad), got {sigma!r}")
    return s


# ===================================================================== cells and results


@dataclass(frozen=True)
class Cell:
    """One cell of the study: trajectory (scenario name), TRN type, region, schedule."""

    trajectory: str
    type: str
    region: str
    schedule: str

    def __post_init__(self):
        if not isinstance(self.trajectory, str) or not self.trajectory:
            raise TrnStudyError(f"trajectory: expected a scenario name, got {self.trajectory!r}")
        check_choice("type", self.type, TRN_TYPES)
        check_choice("region", self.region, REGIONS)
        check_choice("schedule", self.schedule, SCHEDULES)


@dataclass(frozen=True)
class CellResult:
    """Required TRN accuracy of one cell.

    ``required_sigma`` (m or rad, :data:`SIGMA_UNITS`) gives a landing relative error of
    ``requirement_m`` 3-sigma; None when the cell is infeasible ("cannot meet"), in which
    case ``landing_error_perfect_m`` is what a perfect instrument achieves.
    ``landing_error_m`` is the landing error at ``required_sigma`` (or the perfect one).
    ``evaluations``: the (sigma, landing error) pairs the solver tried, in order.
    """

    cell: Cell
    feasible: bool
    required_sigma: float
    landing_error_perfect_m: float
    landing_error_m: float
    sigma_perfect: float
    requirement_m: float
    evaluations: tuple = ()
    runtime_s: float = 0.0

    @property
    def unit(self):
        return SIGMA_UNITS[self.cell.type]

    def to_json(self):
        """The cell as the ``--json`` record."""
        return {"trajectory": self.cell.trajectory, "type": self.cell.type,
                "region": self.cell.region, "schedule": self.cell.schedule,
                "feasible": bool(self.feasible),
                "required_sigma": None if self.required_sigma is None
                or not math.isfinite(self.required_sigma) else float(self.required_sigma),
                "landing_error_perfect_m": float(self.landing_error_perfect_m)}

    def label(self):
        """Grid text: ``3.2 m`` / ``1.2e-04 rad`` or ``cannot meet (123 m)``."""
        if not self.feasible:
            return f"cannot meet ({self.landing_error_perfect_m:.0f} m)"
        if not math.isfinite(self.required_sigma):
            return "any accuracy"
        if self.cell.type == "position":
            return f"{self.required_sigma:.3g} m"
        return f"{self.required_sigma:.3g} rad ({self.required_sigma / ARCSEC:.3g} arcsec)"


# ===================================================================== scenario of a cell


def trn_overrides(type_, region, schedule, sigma):
    """Dotted overrides turning one TRN sensor on with region, schedule and accuracy."""
    other = "angles" if type_ == "position" else "position"
    ov = {f"sensors.{SENSOR_NAMES[type_]}.enabled": True,
          f"sensors.{SENSOR_NAMES[other]}.enabled": False,
          "trn.region": region, "trn.schedule": schedule}
    if sigma is not None:
        if type_ == "position":
            ov["sensors.trn_position.sigma_pos_m"] = float(sigma)
        else:
            ov["sensors.trn_angles.sigma_ang_arcsec"] = float(sigma) / ARCSEC
    return ov


def base_scenario(scenario):
    if isinstance(scenario, Scenario):
        return scenario
    if isinstance(scenario, str):
        return load_scenario(scenario)
    raise TrnStudyError(f"scenario: expected a Scenario or a scenario name, got {scenario!r}")


def cell_scenario(cell, sigma=None, scenario=None):
    """The scenario of one cell with the TRN accuracy ``sigma`` (SI).

    Parameters
    ----------
    cell : :class:`Cell` or :class:`CellResult` (then ``sigma`` defaults to its
        ``required_sigma``)
    sigma : m (position) or rad (angles); required for a :class:`Cell` or an infeasible result
    scenario : the base Scenario (default: ``load_scenario(cell.trajectory)``)

    Returns
    -------
    Scenario with the cell's TRN sensor enabled, its region and schedule selected, the
    other TRN sensor off, and the accuracy set for the truth and the filter alike.
    """
    if isinstance(cell, CellResult):
        if sigma is None:
            if not cell.feasible:
                raise TrnStudyError(f"{cell.cell}: cannot meet the requirement; pass sigma= "
                                    "to build its scenario at another accuracy")
            sigma = cell.required_sigma
        cell = cell.cell
    if not isinstance(cell, Cell):
        raise TrnStudyError(f"cell: expected a Cell or CellResult, got {cell!r}")
    if sigma is None:
        raise TrnStudyError("sigma: a Cell has no accuracy of its own; pass sigma= (m or rad)")
    s = check_sigma(sigma)
    base = base_scenario(scenario if scenario is not None else cell.trajectory)
    return base.with_overrides(trn_overrides(cell.type, cell.region, cell.schedule, s))


def working_sigma(scenario, type_):
    """The scenario's own TRN accuracy (SI), the scale of the search."""
    s = scenario.sensors
    v = s.trn_position.sigma_pos if type_ == "position" else s.trn_angles.sigma_ang
    if v > 0.0:
        return float(v)
    return 10.0 if type_ == "position" else 100.0 * ARCSEC
