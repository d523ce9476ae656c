"""Loading scenarios: shipped names and files, ``base`` chains, overrides, the Scenario.

:func:`load_scenario` reads a file (merging its ``base`` chain), validates it against the
schema and returns a :class:`Scenario`; :meth:`Scenario.with_overrides` and
:meth:`Scenario.with_sources` derive validated variants from its written values.
"""

import copy
import dataclasses
import hashlib
import json
import math
import os
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np

from lunarnav import sensors
from lunarnav.io import read_toml
from lunarnav.sources import PARAM_SOURCE
from lunarnav.states import N_PARAM, PARAM_BLOCKS, param_offset

from .parse import (_check_models, _check_top, _Collector, _deep_merge, _fmt, _parse_values,
                    _set_dotted)
from .schema import (SOURCE_NAMES, ActuatorsConfig, ControlConfig, EnvironmentConfig, FilterConfig,
                     InitialErrorConfig, ModelSet, ScenarioError, SensorsConfig, SimulationConfig,
                     SourcesConfig, TrajectoryConfig, TrnConfig, VehicleConfig, field_, subtable)

#: Sections that make up one copy of the error models (truth, or the filter's).
_MODEL_SECTIONS = tuple(f.name for f in dataclasses.fields(ModelSet))
#: Keys that configure how a sensor operates, not its error model (not overridable in
#: [filter.overrides]).
_OPERATION_KEYS = ("enabled", "use_in_coast", "rate_hz", "min_altitude_km", "max_altitude_km")
_CHOICE = "project choice"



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
    raw = read_toml(path, ScenarioError)
    base = raw.pop("base", None)
    _resolve_nominal_file(raw, path.parent)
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


#: Keys of the optional ``[nominal]`` table: the file of an imported or exported nominal
#: trajectory (``lunarnav trajectory import``) that the scenario flies instead of building
#: one from ``[trajectory]``, and its sha256 (recorded when the scenario is written).
NOMINAL_KEYS = ("file", "sha256")

_SHA_CACHE = {}


def file_sha256(path):
    """sha256 (hex) of a file's bytes, cached per (path, size, modification time)."""
    st = os.stat(path)
    key = (os.path.abspath(path), st.st_size, st.st_mtime_ns)
    hit = _SHA_CACHE.get(key)
    if hit is None:
        h = hashlib.sha256()
        with open(path, "rb") as fh:
            for block in iter(lambda: fh.read(1 << 20), b""):
                h.update(block)
        hit = _SHA_CACHE[key] = h.hexdigest()
    return hit


def _resolve_nominal_file(raw, folder):
    """Make a relative ``[nominal] file`` absolute, relative to ``folder``."""
    nom = raw.get("nominal")
    if isinstance(nom, dict) and isinstance(nom.get("file"), str) and nom["file"]:
        if not os.path.isabs(nom["file"]):
            nom["file"] = os.path.normpath(os.path.join(os.fspath(folder), nom["file"]))


def _nominal_entry(raw, err):
    """The validated ``[nominal]`` table of ``raw`` as ``(file, sha256)``, or None.

    The file must exist unless its sha256 is recorded (a stored campaign's scenario is
    read where only its own copy of the nominal is at hand); the trajectory modules check
    the recorded sha256 against the file when they load it.
    """
    nom = raw.get("nominal")
    if nom is None:
        return None
    if not isinstance(nom, dict):
        err.add("nominal", f"expected a table with file = \"PATH\", got {_fmt(nom)}")
        return None
    for key in nom:
        if key not in NOMINAL_KEYS:
            err.add(f"nominal.{key}", f"unknown key; [nominal] holds {', '.join(NOMINAL_KEYS)}")
    path, sha = nom.get("file"), nom.get("sha256")
    if not isinstance(path, str) or not path:
        err.add("nominal.file", f"expected the path of a nominal trajectory file, got {_fmt(path)}")
        return None
    if sha is not None and (not isinstance(sha, str) or len(sha) != 64
                            or any(c not in "0123456789abcdef" for c in sha)):
        err.add("nominal.sha256", f"expected 64 lower-case hex digits, got {_fmt(sha)}")
        return None
    if sha is None:
        if not os.path.isfile(path):
            err.add("nominal.file", f"{path}: no such file")
            return None
        sha = file_sha256(path)
    return path, sha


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


def _filter_models(raw, truth_values, overrides, accept_beyond_validity=False):
    """Resolve the filter's copy of the model sections: truth with ``overrides`` applied."""
    if not overrides:
        return ModelSet(**{s: truth_values[s] for s in _MODEL_SECTIONS}), []
    err = _Collector(prefix="filter.overrides.", accept_beyond_validity=accept_beyond_validity)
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
    values = _parse_values(raw2, ModelSet, "", err, entries)
    err.raise_if_any()
    _check_models(values, err)
    err.raise_if_any()
    written = {key for key, _ in overrides}
    return ModelSet(**values), [e for e in entries if e[3] in written]


def _build(raw, source_path=None):
    """Validate a raw (written-units) dict and build the Scenario."""
    raw = copy.deepcopy(raw)
    raw.pop("base", None)
    sim = raw.get("simulation")
    err = _Collector(accept_beyond_validity=isinstance(sim, dict)
                     and sim.get("accept_beyond_validity") is True)
    nominal = _nominal_entry(raw, err)
    entries = []
    values = _parse_values({k: v for k, v in raw.items() if k != "nominal"}, Scenario, "",
                           err, entries)
    err.raise_if_any()
    _check_top(values, err)
    err.raise_if_any()
    models, ov_entries = _filter_models(raw, values, values["filter"].overrides,
                                        values["simulation"].accept_beyond_validity)
    values["filter"] = dataclasses.replace(values["filter"], models=models)
    for si_path, si, si_unit, kpath, written, w_unit, s3 in ov_entries:
        entries.append(("filter.overrides." + si_path, si, si_unit, "filter.overrides." + kpath,
                        written, w_unit, s3))
    content = _canonical(_nest(entries))
    if nominal is not None:
        # the nominal's content, not where it lies, identifies the scenario
        content["nominal"] = {"sha256": nominal[1]}
        raw["nominal"] = {"file": nominal[0], "sha256": nominal[1]}
    digest = hashlib.sha256(json.dumps(content, sort_keys=True, separators=(",", ":"))
                            .encode()).hexdigest()
    return Scenario(**values, source_path=source_path, content_hash=digest,
                    nominal_file=None if nominal is None else nominal[0],
                    nominal_sha256=None if nominal is None else nominal[1], _raw=raw,
                    _entries=tuple(entries))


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


@dataclass(frozen=True)
class Scenario:
    """A validated scenario, every value in SI.

    Build it with :func:`load_scenario`. ``content_hash`` is the sha256 of the canonical
    resolved content (the JSON of ``to_dict()`` without ``source_path``), for manifests.
    Methods returning arrays take ``which="truth"`` (the truth models with ``[sources]``
    applied) or ``which="filter"`` (the flight software's copy, see :class:`FilterConfig`).
    """

    name: str = field_("", "any", "scenario name", _CHOICE, kind="str")
    description: str = field_("", "any", "one-line description", _CHOICE, kind="str")
    trajectory: TrajectoryConfig = subtable()
    vehicle: VehicleConfig = subtable()
    environment: EnvironmentConfig = subtable()
    initial_error: InitialErrorConfig = subtable()
    sensors: SensorsConfig = subtable()
    trn: TrnConfig = subtable()
    actuators: ActuatorsConfig = subtable()
    control: ControlConfig = subtable()
    filter: FilterConfig = subtable()
    sources: SourcesConfig = subtable()
    simulation: SimulationConfig = subtable()
    source_path: str = field(default=None, compare=False)
    content_hash: str = ""
    #: the ``[nominal]`` file this scenario flies (absolute path) and its sha256, or None:
    #: the nominal is then built from ``[trajectory]`` (:func:`trajectory.design.build_nominal`)
    nominal_file: str = None
    nominal_sha256: str = None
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
            if key == "nominal.file" and isinstance(value, str) and value:
                # an override names a file from where the caller stands; a new file has
                # its own sha256
                value = os.path.abspath(value)
                if isinstance(raw.get("nominal"), dict):
                    raw["nominal"].pop("sha256", None)
            _set_dotted(raw, key, value)
        return _build(raw, self.source_path)

    def without_nominal(self):
        """This scenario with its nominal built from ``[trajectory]`` (no ``[nominal]`` file)."""
        if self.nominal_file is None:
            return self
        raw = copy.deepcopy(self._raw)
        raw.pop("nominal", None)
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
            **{b.name: (getattr(getattr(s, d.name), b.sigma),
                        getattr(getattr(s, d.name), b.tau) if b.tau else math.nan)
               for d in sensors.SENSORS for b in d.blocks},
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
            factor = self.source_factor(PARAM_SOURCE[block.split("_")[0]], which)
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
        decl = sensors.declared(sensor)
        cfg = getattr(self.models(which).sensors, sensor)
        if decl.noise is None:  # the altimeter's noise bands
            if altitude is None:
                raise ValueError(f"{sensor} noise depends on the altitude: pass altitude=")
            sig = np.array([cfg.noise_at(altitude)])
        else:
            sig = np.broadcast_to(np.asarray(getattr(cfg, decl.noise), dtype=float),
                                  (decl.rows,)).copy()
        sig = sig * self.source_factor(decl.source, which)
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
        from lunarnav.rotations import dcm_from_rotvec  # here: loading a scenario needs no numba

        if not sensors.declared(sensor).mounted:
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
