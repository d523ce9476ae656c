"""What each Monte Carlo run drew at deorbit, named and with units, without flying it.

A run's initial truth (:func:`truth_sim.simulator.initial_truth`) is drawn from the first
84 standard normals of its own generator (child ``index`` of ``SeedSequence(root)``), in
the order position/velocity (6), attitude (3), rate (3), landing site (3), the 63 sensor
and actuator parameters, the 6 environment states. :func:`run_draws` replays exactly those
draws through ``initial_truth`` itself, so the state it returns is, bit for bit, the one
the run starts from, and every value follows from ``(scenario, nominal, run index, root
seed)`` alone.

The values (:data:`DRAW_COLUMNS`, SI, the unit also at the end of each name):

==============================  =========================================================
columns                         what
==============================  =========================================================
``init_pos_*_m``                initial position dispersion, LVLH of the nominal at
                                deorbit (downrange, crosstrack, altitude)
``init_vel_*_m_per_s``          initial velocity dispersion, same axes
``init_att_*_rad``              initial attitude dispersion (rotation vector, body axes)
``init_rate_*_rad_per_s``       initial angular-rate dispersion, body axes
``site_*_m``                    map-tie error of the landing site (up, east, north)
``<sensor>_scale_factor_*``     scale-factor errors (fraction, unit "1")
``<sensor>_misalignment_*_rad`` misalignments (small rotation vectors)
``<sensor>_bias_*_<unit>``      biases (accelerometer and thrust m/s^2, gyro rad/s,
                                velocimeter m/s, position TRN m, torque N m)
``altimeter_*``                 altimeter scale factor, bias and terrain error (far tier)
``map_error_*_m``               terrain-map error, far tier, site axes (up, east, north)
``gravity_error_*_m_per_s2``    gravity-model error, inertial axes
==============================  =========================================================

The parameters and environment states are Markov processes: the values are those at
deorbit (a random constant keeps its value through the flight). The TRN instruments'
errors are the physical values (the truth carries them at unit sigma and scales them where
a TRN measurement reads them). Draws made in flight (every noise sample, the near-site map
tier drawn when the lander crosses into it) are not here: they are not functions of the
seed alone but of the flight.
"""

import io
import json
from dataclasses import dataclass

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from lunarnav.constants import OMEGA_MOON
from lunarnav.frames import lvlh_dcm, site_dcm
from lunarnav.io import atomic_file
from lunarnav.states import PARAM_BLOCKS
from truth_sim.simulator import initial_normals, run_generators, truth_of_normals
from validation.campaign_folder import (PARQUET_OPTIONS, _sha256, _write_parquet_atomic,
                                        verified_bytes)

_LVLH = ("downrange", "crosstrack", "altitude")
_XYZ = ("x", "y", "z")
_UEN = ("up", "east", "north")
#: parameter block prefix -> column prefix
_SENSOR = {"accel": "accel", "gyro": "gyro", "vel": "velocimeter", "trnpos": "trn_position",
           "trnang": "trn_angles", "starcam": "star_camera", "alt": "altimeter",
           "thrust": "thrust", "torque": "torque"}
#: unit of each parameter block (SI)
_PARAM_UNITS = {"accel_f": "1", "accel_eps": "rad", "accel_b": "m/s^2",
                "gyro_f": "1", "gyro_eps": "rad", "gyro_b": "rad/s",
                "vel_f": "1", "vel_eps": "rad", "vel_b": "m/s",
                "trnpos_f": "1", "trnpos_eps": "rad", "trnpos_b": "m",
                "trnang_eps": "rad", "starcam_eps": "rad",
                "alt_f": "1", "alt_b": "m", "alt_terrain": "m",
                "thrust_f": "1", "thrust_eps": "rad", "thrust_b": "m/s^2",
                "torque_f": "1", "torque_eps": "rad", "torque_b": "N m"}
_KIND = {"f": "scale_factor", "eps": "misalignment", "b": "bias", "terrain": "terrain"}
#: unit -> the suffix of a column name ("1": none)
_SUFFIX = {"1": "", "m": "_m", "m/s": "_m_per_s", "m/s^2": "_m_per_s2", "rad": "_rad",
           "rad/s": "_rad_per_s", "N m": "_n_m"}


def _columns():
    cols = []

    def block(prefix, axes, unit):
        cols.extend((f"{prefix}_{a}{_SUFFIX[unit]}", unit) for a in axes)

    block("init_pos", _LVLH, "m")
    block("init_vel", _LVLH, "m/s")
    block("init_att", _XYZ, "rad")
    block("init_rate", _XYZ, "rad/s")
    block("site", _UEN, "m")
    for name, n in PARAM_BLOCKS:
        sensor, kind = name.split("_", 1)
        unit = _PARAM_UNITS[name]
        prefix = f"{_SENSOR[sensor]}_{_KIND[kind]}"
        if n == 1:
            cols.append((prefix + _SUFFIX[unit], unit))
        else:
            block(prefix, _XYZ[:n], unit)
    block("map_error", _UEN, "m")
    block("gravity_error", _XYZ, "m/s^2")
    return tuple(cols)


#: ``(name, unit)`` of every drawn value, in the order of :attr:`RunDraws.values`.
DRAW_COLUMNS = _columns()
#: column name -> SI unit ("1": dimensionless)
DRAW_UNITS = dict(DRAW_COLUMNS)
assert len(DRAW_COLUMNS) == 84  # truth_sim.simulator.N_INITIAL_DRAWS


@dataclass(frozen=True, eq=False)
class RunDraws:
    """The deorbit draws of one run: ``x0`` (85,) the initial truth state the run flies
    from, ``normals`` (84,) the standard normals it was drawn from, ``values`` (84,) the
    named values (:data:`DRAW_COLUMNS`, SI)."""

    index: int
    root_seed: int
    x0: np.ndarray
    normals: np.ndarray
    values: np.ndarray

    def as_dict(self):
        """``{column: value}`` in :data:`DRAW_COLUMNS` order (plain floats)."""
        return {name: float(v) for (name, _), v in zip(DRAW_COLUMNS, self.values)}


def value_map(setup):
    """The (84, 84) matrix taking a run's standard normals (:attr:`RunDraws.normals`) to
    its named values: the square roots of the initial truth covariance blocks
    (``setup.init``) rotated into the columns' axes, the parameters' and environment
    states' 1-sigma on the diagonal."""
    ini, nom = setup.init, setup.nominal
    T = lvlh_dcm(np.ascontiguousarray(nom.r_i[0], dtype=float),
                 np.ascontiguousarray(nom.v_i[0], dtype=float))
    T_i_s = site_dcm(0.0, setup.arrays.site_lat, setup.arrays.site_lon, OMEGA_MOON)
    rv = np.zeros((6, 6))
    rv[:3, :3] = rv[3:, 3:] = T
    blocks = [rv @ ini["L_rv"], ini["L_att"], ini["L_rate"], T_i_s @ ini["L_site"],
              np.diag(setup.arrays.truth.sigma), np.diag(ini["sig_e"])]
    m = np.zeros((len(DRAW_COLUMNS), len(DRAW_COLUMNS)))
    k = 0
    for b in blocks:
        n = b.shape[0]
        m[k:k + n, k:k + n] = b
        k += n
    return m


def draw_sigmas(setup):
    """``{column: 1-sigma}`` of the named values (SI): what the scenario draws them with."""
    m = value_map(setup)
    return {name: float(s) for (name, _), s in zip(DRAW_COLUMNS, np.sqrt(np.sum(m * m, axis=1)))}


def run_draws(setup, run_index, root_seed, values_of=None):
    """The :class:`RunDraws` of run ``run_index`` of the campaign with root seed
    ``root_seed`` on ``setup`` (:func:`truth_sim.simulator.prepare`), recomputed from the
    seed: ``x0`` is the run's initial truth bit for bit. ``values_of``: the
    :func:`value_map` of ``setup`` when already computed (many runs)."""
    z = initial_normals(run_generators(root_seed, run_index))
    x0 = truth_of_normals(setup, z)
    m = value_map(setup) if values_of is None else values_of
    return RunDraws(index=int(run_index), root_seed=int(root_seed), x0=x0, normals=z,
                    values=m @ z)


# ------------------------------------------------------------------------- the table
#: runs per row group of the file (bounded memory whatever the campaign's size)
_CHUNK = 4096


def _metadata(units, sigmas, identity=None):
    """Key-value metadata of a dispersions file: ``lunarnav.units`` ({column: unit}),
    ``lunarnav.sigmas`` ({draw column: 1-sigma}), ``lunarnav.campaign`` (its identity)."""
    meta = {"lunarnav.units": json.dumps(units), "lunarnav.sigmas": json.dumps(sigmas),
            "lunarnav.dispersions": "one row per run: its deorbit draws (SI, the unit also at "
                                    "the end of each name); status 0 for a successful run"}
    if identity is not None:
        meta["lunarnav.campaign"] = json.dumps(identity, sort_keys=True)
    return meta


def draws_rows(setup, runs, root_seed):
    """``(len(runs), 84)`` array of the runs' :attr:`RunDraws.values` (NaN for a run whose
    draws cannot be made: the run failed there too)."""
    m = value_map(setup)
    out = np.full((len(runs), len(DRAW_COLUMNS)), np.nan)
    for k, run in enumerate(runs):
        try:
            out[k] = run_draws(setup, run, root_seed, m).values
        except Exception:  # noqa: BLE001 - recorded like the run's own failure
            continue
    return out


def write_dispersions(path, setup, runs, status, root_seed, identity=None):
    """Write ``path`` (Parquet, atomically, a row group per :data:`_CHUNK` runs): one row
    per run of ``runs`` (index order): ``run``, its ``status`` (array like ``runs``) and
    the 84 draws (:data:`DRAW_COLUMNS`); the units, the draws' 1-sigma and the campaign
    ``identity`` in the key-value metadata (:func:`_metadata`). Returns the file's sha256."""
    runs = np.asarray(runs, dtype=np.int64)
    status = np.asarray(status, dtype=np.int64)
    fields = [pa.field("run", pa.int64()), pa.field("status", pa.int64())]
    fields += [pa.field(name, pa.float64()) for name, _ in DRAW_COLUMNS]
    meta = _metadata({"run": "", "status": "", **DRAW_UNITS}, draw_sigmas(setup), identity)
    schema = pa.schema(fields).with_metadata(meta)
    with atomic_file(path) as tmp:
        with pq.ParquetWriter(tmp, schema, **PARQUET_OPTIONS) as w:
            for a in range(0, max(runs.size, 1), _CHUNK):
                sel = slice(a, a + _CHUNK)
                vals = draws_rows(setup, runs[sel], root_seed)
                cols = [pa.array(runs[sel]), pa.array(status[sel])]
                cols += [pa.array(np.ascontiguousarray(vals[:, j])) for j in range(vals.shape[1])]
                w.write_table(pa.Table.from_arrays(cols, schema=schema))
        digest = _sha256(tmp)
    return digest


def read_dispersions(path, sha256=None):
    """A dispersions file as a pandas DataFrame, checked against ``sha256`` (when given)
    before it is parsed; ``frame.attrs`` holds its ``units``, ``sigmas`` and ``campaign``
    (:func:`_metadata`)."""
    if sha256 is None:
        with open(path, "rb") as fh:
            data = fh.read()
    else:
        data = verified_bytes(path, sha256)
    table = pq.read_table(io.BytesIO(data))
    frame = table.to_pandas()
    meta = table.schema.metadata or {}
    for key in ("units", "sigmas", "campaign"):
        frame.attrs[key] = json.loads(meta.get(f"lunarnav.{key}".encode(), b"{}"))
    return frame


def write_frame(path, frame):
    """Write a dispersions ``frame`` (:func:`read_dispersions`, columns maybe added: their
    units in ``frame.attrs["units"]``) as a dispersions file, atomically; returns its
    sha256."""
    units = {c: frame.attrs["units"][c] for c in frame.columns}  # every column has one
    meta = _metadata(units, frame.attrs.get("sigmas", {}), frame.attrs.get("campaign") or None)
    table = pa.Table.from_pandas(frame, preserve_index=False).replace_schema_metadata(meta)
    return _write_parquet_atomic(table, path)
