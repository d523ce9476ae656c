"""Covariance histories of a LinCov run as an xarray Dataset and a netCDF file.

What the engine keeps at each output time are the 12 x 12 covariances of the stacked
vector (position, velocity, attitude, site-relative position) -- not the 165 x 165
augmented covariance -- for the true navigation error, the truth dispersion and the
onboard (filter) covariance, and, in a budget run, the navigation-error contribution of
each error source. :func:`to_dataset` puts them in one Dataset:

* dims ``time`` (s from deorbit start), ``state`` and ``state_col`` (the same 12 names:
  a netCDF variable cannot use one dimension twice);
* ``nav_error``, ``dispersion``, ``onboard`` (time, state, state_col);
  ``budget_<source>`` for each budget source (navigation-error contribution); with
  ``dispersion_budget=True`` also ``budget_dispersion_<source>``;
* ``t_i_lvlh`` (time, lvlh, inertial): T_i^lvlh of the nominal, to rotate the inertial
  blocks to downrange, cross-track, altitude;
* coordinate ``unit`` along ``state``; attributes: units, frames, scenario name and
  content hash, code identity (``code_hash``, :func:`lunarnav.provenance.code_hash`),
  package version.

The file follows the CF conventions (``Conventions = "CF-1.10"``) as far as they reach:
every variable has a ``long_name``, every numeric one ``units`` (UDUNITS strings), the
global attributes include ``title``, ``source``, ``history`` and ``references``. The time
is an elapsed time, ``units = "s"`` from the start of the deorbit burn (``axis = "T"``): the
models have no calendar epoch, and a ``"seconds since <date>"`` unit would invent one. A
covariance matrix mixes units (m, m/s and rad along ``state``), which one CF ``units``
string cannot express: its ``units`` says ``"mixed"`` and the coordinate ``element_unit``
(state, state_col) gives the UDUNITS unit of each element, ``unit[i] unit[j]``.

Files are netCDF-3 (64-bit offset) written by scipy's netCDF module: no HDF5 library is
needed and float64 values round-trip exactly. :func:`read_covariance` reads one back.
"""

import numpy as np

from lunarnav import __version__
from lunarnav.io import atomic_file
from lunarnav.provenance import code_hash, nominal_provenance

STATE_NAMES = tuple(f"{blk}_{a}" for blk in ("pos", "vel", "att", "rel_pos") for a in "xyz")
STATE_UNITS = ("m",) * 3 + ("m/s",) * 3 + ("rad",) * 3 + ("m",) * 3
#: CF convention version the files follow
CONVENTIONS = "CF-1.10"
_UDUNITS = {"m": {"m": 1}, "m/s": {"m": 1, "s": -1}, "rad": {"rad": 1}}


def element_unit(unit_i, unit_j):
    """UDUNITS string of a covariance element of states in ``unit_i`` and ``unit_j``."""
    powers = {}
    for u in (unit_i, unit_j):
        for base, p in _UDUNITS[u].items():
            powers[base] = powers.get(base, 0) + p
    return " ".join(b if powers[b] == 1 else f"{b}{powers[b]}"
                    for b in ("m", "s", "rad") if powers.get(b))
#: netCDF engine of the written files (see the module docstring)
ENGINE = "scipy"


def to_dataset(res, dispersion_budget=False):
    """The covariance histories of ``res`` (:class:`lincov.engine.LinCovResult`)."""
    import xarray as xr  # here: xarray (and pandas) load only when a result is exported

    dims = ("time", "state", "state_col")
    data = {"nav_error": res.nav_error, "dispersion": res.dispersion, "onboard": res.onboard}
    for src, cov in res.budget.items():
        data[f"budget_{src}"] = cov
    if dispersion_budget:
        for src, cov in res.budget_dispersion.items():
            data[f"budget_dispersion_{src}"] = cov
    what = {"nav_error": "covariance of the true navigation error (estimate - truth)",
            "dispersion": "covariance of the truth dispersion from the nominal",
            "onboard": "onboard (filter) covariance"}
    variables = {}
    for name, cov in data.items():
        if name.startswith("budget_dispersion_"):
            text = f"truth-dispersion contribution of error source {name[18:]}"
        elif name.startswith("budget_"):
            text = f"navigation-error contribution of error source {name[7:]}"
        else:
            text = what[name]
        variables[name] = (dims, np.asarray(cov, dtype=np.float64),
                           {"long_name": text, "units": "mixed",
                            "comment": "element [i, j] in element_unit[i, j]"})
    variables["t_i_lvlh"] = (("time", "lvlh", "inertial"), np.asarray(res.lvlh, dtype=np.float64),
                         {"long_name": "T_i^lvlh of the nominal (rows downrange, crosstrack, "
                                       "altitude)", "units": "1"})
    sc = res.scenario
    code = code_hash()
    attrs = {
        "Conventions": CONVENTIONS,
        "title": f"LinCov covariance histories: {sc.name}",
        "source": f"lunarnav {__version__} LinCov engine",
        "history": f"written by lunarnav {__version__} (code {code})",
        "references": "Geller & Christensen, Linear Covariance Analysis for Powered Lunar "
                      "Descent and Landing, J. Spacecraft and Rockets 46(6), 2009; the "
                      "project's docs/model_reference.md",
        "scenario": sc.name, "scenario_hash": sc.content_hash,
        "nominal": nominal_provenance(sc),
        "code_hash": code,
        "lunarnav_version": __version__,
        "units": "SI: position m, velocity m/s, attitude rad, time s; covariances in the "
                 "squares of the state units",
        "frames": "position, velocity and site-relative position in inertial axes, attitude "
                  "in body axes (small rotation vector); rotate with t_i_lvlh",
        "blocks": "12 x 12 blocks kept by the engine at the output times (not the 165 x 165 "
                  "augmented covariance)",
        "budget_sources": " ".join(res.budget),
    }
    state = {"long_name": "state component (position, velocity, attitude, site-relative "
                          "position; x y z)"}
    coords = {"time": ("time", np.asarray(res.t, dtype=np.float64),
                       {"units": "s", "long_name": "time since the start of the deorbit burn",
                        "axis": "T"}),
              "state": ("state", list(STATE_NAMES), state),
              "state_col": ("state_col", list(STATE_NAMES),
                            {**state, "comment": "the state dimension again, for the columns"}),
              "unit": ("state", list(STATE_UNITS), {"long_name": "unit of the state component"}),
              "element_unit": (("state", "state_col"),
                               [[element_unit(a, b) for b in STATE_UNITS] for a in STATE_UNITS],
                               {"long_name": "UDUNITS unit of a covariance element"}),
              "lvlh": ("lvlh", ["downrange", "crosstrack", "altitude"],
                       {"long_name": "LVLH axis (rows of t_i_lvlh)"}),
              "inertial": ("inertial", ["x", "y", "z"],
                           {"long_name": "inertial axis (columns of t_i_lvlh)"})}
    return xr.Dataset(variables, coords=coords, attrs=attrs)


def write_covariance(res, path, dispersion_budget=False):
    """Write :func:`to_dataset` of ``res`` to ``path`` (netCDF, atomically); returns path."""
    ds = to_dataset(res, dispersion_budget)
    with atomic_file(path) as tmp:
        ds.to_netcdf(tmp, engine=ENGINE, format="NETCDF3_64BIT")
    return path


def read_covariance(path):
    """A covariance file written by :func:`write_covariance`, loaded into memory."""
    import xarray as xr  # here: xarray (and pandas) load only when a result is exported

    with xr.open_dataset(path, engine=ENGINE, decode_timedelta=False) as ds:
        return ds.load()
