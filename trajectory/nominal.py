"""The nominal (reference) trajectory record shared by the flight software and LinCov.

Data only: the record is produced by ``trajectory.design.build_nominal`` and read by
the controller (eqs. 63-65 track it), the simulators and LinCov. This module never
imports ``truth_sim``.

Arrays are on a uniform time grid ``t`` (s from the start of the deorbit burn), one
row per integration step (0.1 s by default). Row ``k`` holds the state at ``t[k]``
and the thrust acceleration applied over ``[t[k], t[k+1])`` (held constant over the
step); the last row repeats the last thrust command. Frames: ``i`` Moon-centred
inertial, ``l`` lander body; quaternions scalar last (:mod:`lunarnav.rotations`).
"""

import dataclasses
import io
import json
import os
from dataclasses import dataclass, field

import numpy as np
from numba import njit

from lunarnav.constants import GM_MOON, J2_MOON, OMEGA_MOON, R_J2_MOON, RHO_MOON
from lunarnav.frames import site_positions
from lunarnav.io import NPZ_ERRORS, atomic_write_text, float_csv_text, npz_meta
from lunarnav.models.gravity import gravity_accel
from lunarnav.scenario import TrajectoryConfig, VehicleConfig

#: Steps per second of the master clock (integer step counter).
STEPS_PER_S = 10
#: Integration and record step (s); every event falls on this grid.
DT = 1.0 / STEPS_PER_S

#: Order of the TRN operating regions (Table 8): I ends at landing, V is before PDI.
TRN_REGION_NAMES = ("I", "II", "III", "IV", "V")

#: Event names, in time order.
EVENT_NAMES = ("deorbit", "deorbit_end", "pdi", "braking_end", "vertical_descent", "landing")

_VECTORS = (("r_i", "xyz"), ("v_i", "xyz"), ("a_thrust_i", "xyz"), ("q_i_l", "xyzw"),
            ("omega_l", "xyz"), ("r_site_i", "xyz"))
_SCALARS = ("mass", "throttle")
_CSV_MAGIC = "# lunarnav nominal trajectory v1"
#: ``format`` and ``version`` of the plain-data (``.npz``, no pickle) nominal record
#: (:meth:`NominalTrajectory.to_npz_bytes`); a record of another version is refused.
NPZ_FORMAT = "lunarnav.nominal"
NPZ_VERSION = 1


def trn_regions_from_events(events, duration):
    """TRN operating regions (Table 8) as ``{name: (start_s, end_s)}``.

    Region I is the last ``duration`` seconds before landing, each next region
    ``duration`` earlier (II, III, IV); region V is the ``duration`` before PDI.
    """
    land = float(events["landing"])
    out = {}
    for k, name in enumerate(TRN_REGION_NAMES[:4]):
        out[name] = (land - (k + 1) * duration, land - k * duration)
    pdi = float(events["pdi"])
    out["V"] = (pdi - duration, pdi)
    return out


@njit(cache=True)
def gravity_many(r_i, mu, j2, r_ref):
    """Point-mass + J2 gravity (m/s^2) at each row of ``r_i`` (n, 3), inertial."""
    n = r_i.shape[0]
    out = np.empty((n, 3))
    for k in range(n):
        out[k] = gravity_accel(r_i[k], mu, j2, r_ref)
    return out


@dataclass(frozen=True)
class NominalState:
    """The nominal interpolated at one time (or an array of times, leading axis)."""

    t: np.ndarray
    r_i: np.ndarray
    v_i: np.ndarray
    a_thrust_i: np.ndarray
    q_i_l: np.ndarray
    omega_l: np.ndarray
    mass: np.ndarray
    throttle: np.ndarray
    r_site_i: np.ndarray


@dataclass(frozen=True, eq=False)
class NominalTrajectory:
    """Nominal trajectory record (SI units, read-only arrays).

    Attributes
    ----------
    t : (n,) s from deorbit start, uniform step
    r_i, v_i : (n, 3) inertial position (m) and velocity (m/s)
    a_thrust_i : (n, 3) thrust (non-gravitational) acceleration, inertial (m/s^2)
    q_i_l : (n, 4) attitude quaternion of the body relative to inertial, scalar last
    omega_l : (n, 3) body rate relative to inertial, body axes (rad/s)
    mass : (n,) kg; throttle : (n,) fraction of full thrust (0 in coast)
    r_site_i : (n, 3) landing-site inertial position (m)
    events : {name: s} with the names of :data:`EVENT_NAMES`
    trn_regions : {"I".."V": (start_s, end_s)}
    config : the TrajectoryConfig it was flown from; vehicle : the VehicleConfig
    info : figures of the design (delta-v, throttle, slews ...), JSON-serialisable
    """

    t: np.ndarray
    r_i: np.ndarray
    v_i: np.ndarray
    a_thrust_i: np.ndarray
    q_i_l: np.ndarray
    omega_l: np.ndarray
    mass: np.ndarray
    throttle: np.ndarray
    r_site_i: np.ndarray
    events: dict
    trn_regions: dict
    config: object
    vehicle: object = None
    info: dict = field(default_factory=dict)

    def __post_init__(self):
        n = None
        for name, comps in _VECTORS:
            arr = np.array(getattr(self, name), dtype=np.float64)
            if arr.ndim != 2 or arr.shape[1] != len(comps):
                raise ValueError(f"NominalTrajectory.{name} must have shape (n, {len(comps)})")
            n = arr.shape[0] if n is None else n
            if arr.shape[0] != n:
                raise ValueError(f"NominalTrajectory.{name} has {arr.shape[0]} rows, expected {n}")
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        for name in ("t",) + _SCALARS:
            arr = np.array(getattr(self, name), dtype=np.float64).reshape(-1)
            if arr.shape[0] != n:
                raise ValueError(f"NominalTrajectory.{name} has {arr.shape[0]} rows, expected {n}")
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        if n < 2 or np.any(np.diff(self.t) <= 0.0):
            raise ValueError("NominalTrajectory.t must be strictly increasing with >= 2 samples")
        g = gravity_many(self.r_i, GM_MOON, J2_MOON, R_J2_MOON)
        g.setflags(write=False)
        object.__setattr__(self, "_gravity_i", g)

    # ---------------------------------------------------------------- queries
    @property
    def dt(self):
        """Record step (s)."""
        return float(self.t[1] - self.t[0])

    def altitude(self):
        """Altitude above the mean lunar radius (m), shape (n,)."""
        return np.linalg.norm(self.r_i, axis=1) - RHO_MOON

    def range_to_site(self):
        """Surface (great-circle, mean sphere) distance from the sub-lander point to the site (m)."""
        c = np.linalg.norm(np.cross(self.r_i, self.r_site_i), axis=1)
        d = np.sum(self.r_i * self.r_site_i, axis=1)
        return RHO_MOON * np.arctan2(c, d)

    def velocity_relative(self):
        """Velocity relative to the rotating Moon, inertial components (m/s), shape (n, 3)."""
        w = np.array([0.0, 0.0, OMEGA_MOON])
        return self.v_i - np.cross(w, self.r_i)

    def torque_feedforward(self, inertia):
        """Nominal torque per record step (N m, body): ``I dw/dt + w x I w``, shape (n, 3).

        Row ``k`` is the torque held over ``[t[k], t[k+1])``: the rate change over the step
        and the mean rate of the step. The attitude controller adds it to eq. 64 (the
        nominal attitude is then an equilibrium of the closed loop).
        """
        inertia = np.asarray(inertia, dtype=float)
        w = self.omega_l
        dw = np.zeros_like(w)
        dw[:-1] = (w[1:] - w[:-1]) / self.dt
        wm = w.copy()
        wm[:-1] = 0.5 * (w[1:] + w[:-1])
        return dw @ inertia.T + np.cross(wm, wm @ inertia.T)

    def index(self, t):
        """Index of the last sample at or before ``t`` (s)."""
        return int(np.searchsorted(self.t, t, side="right") - 1)

    def state_at(self, t):
        """Interpolate the nominal at ``t`` (s; scalar or array).

        Cubic Hermite for r (derivative v) and v (derivative gravity + the thrust
        applied over the interval), normalized linear for the quaternion, linear for
        the thrust acceleration, body rate, mass and throttle; the site position is
        evaluated exactly. Raises ValueError outside ``[t[0], t[-1]]``.
        """
        tt = np.atleast_1d(np.asarray(t, dtype=np.float64))
        eps = 1e-9 * max(1.0, abs(self.t[-1]))
        if np.any(tt < self.t[0] - eps) or np.any(tt > self.t[-1] + eps):
            raise ValueError(f"time outside the nominal [{self.t[0]}, {self.t[-1]}] s")
        tt = np.clip(tt, self.t[0], self.t[-1])
        k = np.clip(np.searchsorted(self.t, tt, side="right") - 1, 0, len(self.t) - 2)
        h = self.t[k + 1] - self.t[k]
        u = ((tt - self.t[k]) / h)[:, None]
        hh = h[:, None]
        h00 = 2 * u ** 3 - 3 * u ** 2 + 1
        h10 = u ** 3 - 2 * u ** 2 + u
        h01 = -2 * u ** 3 + 3 * u ** 2
        h11 = u ** 3 - u ** 2
        r0, r1 = self.r_i[k], self.r_i[k + 1]
        v0, v1 = self.v_i[k], self.v_i[k + 1]
        a_thr = self.a_thrust_i[k]
        acc0 = self._gravity_i[k] + a_thr
        acc1 = self._gravity_i[k + 1] + a_thr
        r = h00 * r0 + h10 * hh * v0 + h01 * r1 + h11 * hh * v1
        v = h00 * v0 + h10 * hh * acc0 + h01 * v1 + h11 * hh * acc1

        def lin(x):
            x0, x1 = x[k], x[k + 1]
            uu = u if x0.ndim == 2 else u[:, 0]
            return x0 + uu * (x1 - x0)

        q0, q1 = self.q_i_l[k], self.q_i_l[k + 1]
        sgn = np.where(np.sum(q0 * q1, axis=1) < 0.0, -1.0, 1.0)[:, None]
        q = q0 + u * (sgn * q1 - q0)
        q /= np.linalg.norm(q, axis=1)[:, None]
        cfg = self.config
        r_site = site_positions(tt, cfg.site_latitude, cfg.site_longitude, RHO_MOON, OMEGA_MOON)
        out = NominalState(t=tt, r_i=r, v_i=v, a_thrust_i=lin(self.a_thrust_i), q_i_l=q,
                           omega_l=lin(self.omega_l), mass=lin(self.mass),
                           throttle=lin(self.throttle), r_site_i=r_site)
        if np.ndim(t) == 0:
            out = NominalState(**{f.name: getattr(out, f.name)[0]
                                  for f in dataclasses.fields(NominalState)})
        return out

    # ---------------------------------------------------------------- tables and files
    def to_frame(self):
        """pandas DataFrame: one row per sample; columns ``t``, ``r_i_x`` ... ``q_i_l_w``,
        ``mass``, ``throttle``, plus ``altitude`` and ``range`` (m)."""
        import pandas as pd  # here: the kernels' modules import without pandas (workers)

        cols = {"t": self.t}
        for name, comps in _VECTORS:
            arr = getattr(self, name)
            for j, c in enumerate(comps):
                cols[f"{name}_{c}"] = arr[:, j]
        for name in _SCALARS:
            cols[name] = getattr(self, name)
        cols["altitude"] = self.altitude()
        cols["range"] = self.range_to_site()
        return pd.DataFrame(cols)

    def _metadata(self):
        return {
            "events": self.events,
            "trn_regions": {k: list(v) for k, v in self.trn_regions.items()},
            "config_type": type(self.config).__name__,
            "config": dataclasses.asdict(self.config),
            "vehicle": None if self.vehicle is None else dataclasses.asdict(self.vehicle),
            "info": self.info,
        }

    def to_csv(self, path):
        """Write the record to ``path`` (CSV; metadata as JSON in leading ``#`` lines).

        Atomic: written to a temporary file in the same directory, then renamed.
        Floats are written exactly (:func:`lunarnav.io.float_csv_text`).
        """
        path = os.fspath(path)
        os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
        head = [_CSV_MAGIC] + [f"# {key}: {json.dumps(val, sort_keys=True)}"
                               for key, val in self._metadata().items()]
        atomic_write_text(path, "\n".join(head) + "\n" + float_csv_text(self.to_frame()))

    def to_npz_bytes(self):
        """The record as ``.npz`` bytes: plain float64 arrays and a JSON string of the
        metadata with :data:`NPZ_FORMAT` / :data:`NPZ_VERSION` (no object arrays: it
        reads back with ``allow_pickle=False``, :meth:`from_npz`)."""

        meta = dict(self._metadata(), format=NPZ_FORMAT, version=NPZ_VERSION)
        arrays = {name: getattr(self, name) for name in ("t", *(v for v, _ in _VECTORS),
                                                         *_SCALARS)}
        buf = io.BytesIO()
        np.savez(buf, meta=np.array(json.dumps(meta, sort_keys=True)), **arrays)
        return buf.getvalue()

    @classmethod
    def from_npz(cls, source, name=None):
        """Read a record written by :meth:`to_npz_bytes` (``source``: a path or the bytes;
        ``name`` names it in errors). Never unpickles: a file that is not such a record
        (a pickle included) raises ValueError naming it."""

        label = name or (os.fspath(source) if not isinstance(source, bytes) else "nominal")
        if isinstance(source, bytes):
            source = io.BytesIO(source)
        try:
            with np.load(source, allow_pickle=False) as z:
                meta = npz_meta(z, NPZ_FORMAT, NPZ_VERSION, "nominal record")
                arrays = {k: np.array(z[k]) for k in ("t", *(v for v, _ in _VECTORS),
                                                      *_SCALARS)}
        except NPZ_ERRORS as exc:
            raise ValueError(f"{label}: not a readable lunarnav nominal record ({exc})") from None
        return cls._from_parts(arrays, meta)

    @classmethod
    def _from_parts(cls, arrays, meta):
        config = _dataclass_from_dict(TrajectoryConfig, meta["config"])
        vehicle = (None if meta.get("vehicle") is None
                   else _dataclass_from_dict(VehicleConfig, meta["vehicle"]))
        return cls(events={k: float(v) for k, v in meta["events"].items()},
                   trn_regions={k: tuple(v) for k, v in meta["trn_regions"].items()},
                   config=config, vehicle=vehicle, info=meta.get("info", {}), **arrays)

    @classmethod
    def from_csv(cls, path):
        """Read a record written by :meth:`to_csv`."""
        import pandas as pd  # here: as above

        meta = {}
        with open(path) as fh:
            first = fh.readline().rstrip("\n")
            if first != _CSV_MAGIC:
                raise ValueError(f"{path}: not a lunarnav nominal trajectory file")
            for line in fh:
                if not line.startswith("# "):
                    break
                key, _, val = line[2:].partition(": ")
                meta[key] = json.loads(val)
        df = pd.read_csv(path, comment="#")
        arrays = {"t": df["t"].to_numpy()}
        for name, comps in _VECTORS:
            arrays[name] = df[[f"{name}_{c}" for c in comps]].to_numpy()
        for name in _SCALARS:
            arrays[name] = df[name].to_numpy()
        return cls._from_parts(arrays, meta)


def _dataclass_from_dict(kind, data):
    """Rebuild a frozen config dataclass from its JSON dict (lists back to tuples)."""
    names = {f.name for f in dataclasses.fields(kind)}
    kw = {k: (tuple(v) if isinstance(v, list) else v) for k, v in data.items() if k in names}
    return kind(**kw)
