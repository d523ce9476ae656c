"""A scenario's model parameters as arrays, and its initial covariances, for both engines.

The one place that turns a :class:`lunarnav.scenario.Scenario` into the numbers the
models run on: the Monte Carlo simulator (``truth_sim.simulator.prepare`` packs these
arrays for its kernel), the onboard filter (:func:`flight_sw.ekf.initial_covariance`)
and LinCov (``lincov.model.LinearModel``) read them from here, so a scenario change
(``--set``, source switches, filter model replacement) reaches every engine alike.

Each side of the model replacement has its own :class:`ModelArrays`: ``truth`` (the
world the Monte Carlo flies and LinCov's true dispersions) and ``filter`` (the onboard
copy of the models). All values are SI; parameter arrays follow
:data:`lunarnav.states.PARAM_BLOCKS` (63,), environment arrays ``[eps_map (3), eps_grav
(3)]`` (6,).
"""

from dataclasses import dataclass

import numpy as np

from lunarnav import sensors
from lunarnav.constants import OMEGA_MOON
from lunarnav.frames import lvlh_dcm, site_dcm
from lunarnav.models.markov import reciprocal_rates
from lunarnav.rotations import dcm_to_quat
from lunarnav.states import NAV_IN_TRUTH, TRUTH

#: Sensors with a mounting frame (``Scenario.mount_dcm``).
MOUNTED_SENSORS = tuple(s.name for s in sensors.SENSORS if s.mounted)
#: Sensors whose measurement noise does not depend on the state (the altimeter's does).
FIXED_NOISE_SENSORS = tuple(s.name for s in sensors.SENSORS if s.noise is not None)


@dataclass(frozen=True, eq=False)
class ModelArrays:
    """One side's (``which``: truth or filter) model parameters (SI).

    Attributes
    ----------
    sigma : (63,) steady-state 1-sigma of the parameters (the altimeter terrain state at
        its far tier)
    tau : (63,) time constants (s); ``inf`` for random constants and for the terrain
        state, which is correlated by distance (``terrain_d``)
    rate : (63,) ``1 / tau`` (1/s), 0 where ``tau = inf``
    env_sigma : (6,) 1-sigma of eps_map (far tier, m) and eps_grav (m/s^2)
    env_d : (6,) their correlation distances (m, inf allowed)
    env_rate : (6,) ``1 / env_d`` (1/m), 0 where ``env_d = inf``
    var : (69,) steady-state variances of ``[params, env]`` (``[sigma, env_sigma]^2``)
    psd : dict of white-noise spectral densities per axis
        (``Scenario.process_noise_psd`` keys)
    mounts : dict sensor -> (3, 3) mounting DCM ``T_l^sensor``; q_l_sc (4,) the star
        camera's as a quaternion
    meas_sigma : dict sensor -> measurement-noise 1-sigma array (star_camera (3,),
        velocimeter (3,), trn_position (3,), trn_angles (2,))
    alt_edges : (n+1,) altimeter noise band edges (m); alt_sigma (n,) their 1-sigma (m)
    terrain_d : altimeter terrain correlation distance (m)
    terrain_far, terrain_near : terrain 1-sigma (m) beyond / within the near range
    map_near : map-error 1-sigma (m) of the near-site tier
    """

    which: str
    sigma: np.ndarray
    tau: np.ndarray
    rate: np.ndarray
    env_sigma: np.ndarray
    env_d: np.ndarray
    env_rate: np.ndarray
    var: np.ndarray
    psd: dict
    mounts: dict
    q_l_sc: np.ndarray
    meas_sigma: dict
    alt_edges: np.ndarray
    alt_sigma: np.ndarray
    terrain_d: float
    terrain_far: float
    terrain_near: float
    map_near: float


@dataclass(frozen=True, eq=False)
class ScenarioArrays:
    """Model arrays of both sides plus what both share (vehicle, controller, site).

    ``inertia`` (3, 3) kg m^2 and its inverse; gains ``K_r`` (1/s^2), ``K_v`` (1/s)
    (3, 3) and ``K_theta``, ``K_omega`` (3, 3, eqs. 63-65); site latitude and longitude
    (rad).
    """

    truth: ModelArrays
    filter: ModelArrays
    inertia: np.ndarray
    inertia_inv: np.ndarray
    K_r: np.ndarray
    K_v: np.ndarray
    K_theta: np.ndarray
    K_omega: np.ndarray
    site_lat: float
    site_lon: float

    def side(self, which):
        """The :class:`ModelArrays` of ``which`` ("truth" or "filter")."""
        return {"truth": self.truth, "filter": self.filter}[which]


def _gain_matrix(k):
    k = np.asarray(k, dtype=float)
    return k * np.eye(3) if k.ndim == 0 else k


def model_arrays(scenario, which):
    """The :class:`ModelArrays` of ``which`` ("truth" or "filter") models of ``scenario``."""
    sigma, tau = scenario.param_sigma_tau(which)
    tau = np.where(np.isnan(tau), np.inf, tau)  # the terrain state: correlated by distance
    env_sigma, env_d = scenario.env_sigma_distance(which)
    mounts = {s: scenario.mount_dcm(s, which) for s in MOUNTED_SENSORS}
    edges, alt_sigma = scenario.altimeter_noise_table(which)
    return ModelArrays(
        which=which, sigma=sigma, tau=tau, rate=reciprocal_rates(tau), env_sigma=env_sigma,
        env_d=env_d, env_rate=reciprocal_rates(env_d, "correlation distance"),
        var=np.concatenate([sigma, env_sigma]) ** 2, psd=scenario.process_noise_psd(which),
        mounts=mounts, q_l_sc=dcm_to_quat(mounts["star_camera"]),
        meas_sigma={s: scenario.measurement_noise(s, which) for s in FIXED_NOISE_SENSORS},
        alt_edges=edges, alt_sigma=alt_sigma,
        terrain_d=float(scenario.models(which).sensors.altimeter.terrain_correlation_distance),
        terrain_far=float(scenario.terrain_sigma(np.inf, which)),
        terrain_near=float(scenario.terrain_sigma(0.0, which)),
        map_near=float(scenario.map_sigma(0.0, which)))


def scenario_arrays(scenario):
    """The :class:`ScenarioArrays` of ``scenario`` (both sides, vehicle, gains, site)."""
    inertia = np.diag(np.asarray(scenario.vehicle.inertia, dtype=float))
    gains = scenario.control_gains()
    traj = scenario.trajectory
    return ScenarioArrays(
        truth=model_arrays(scenario, "truth"), filter=model_arrays(scenario, "filter"),
        inertia=inertia, inertia_inv=np.linalg.solve(inertia, np.eye(3)),
        K_r=_gain_matrix(gains["K_r"]), K_v=_gain_matrix(gains["K_v"]),
        K_theta=np.asarray(gains["K_theta"], float), K_omega=np.asarray(gains["K_omega"], float),
        site_lat=float(traj.site_latitude), site_lon=float(traj.site_longitude))


def lvlh_to_inertial_covariance(cov_lvlh, r_i, v_i):
    """Rotate a 6x6 LVLH position/velocity covariance into inertial axes (m, m/s).

    ``r_i``, ``v_i`` (3,) inertial state defining the LVLH frame (:func:`lvlh_dcm`).
    """
    t = lvlh_dcm(np.asarray(r_i, float), np.asarray(v_i, float))
    big = np.zeros((6, 6))
    big[:3, :3] = t.T
    big[3:, 3:] = t.T
    return big @ cov_lvlh @ big.T


def initial_truth_covariance(scenario, nominal, which="truth"):
    """84 x 84 covariance (TRUTH layout) of the state errors at deorbit, ``which`` models.

    Landing site: the map-tie covariance (site axes, up/east/north) rotated to inertial;
    position and velocity: the LVLH covariance (with its correlations) rotated to
    inertial at the nominal's first state; attitude (body axes); angular rate (truth
    only, 0 for the filter, which does not estimate it); parameters at their
    steady-state variances (the terrain state at its far tier), the map error at its far
    tier, the gravity error. Not symmetrized: the rotated blocks are as computed.
    """
    p = np.zeros((TRUTH.size, TRUTH.size))
    traj = scenario.trajectory
    T_i_s = site_dcm(0.0, traj.site_latitude, traj.site_longitude, OMEGA_MOON)
    ro = TRUTH.index("r_o")
    p[np.ix_(ro, ro)] = T_i_s.T @ scenario.map_tie_covariance_site(which) @ T_i_s
    rv = np.concatenate([TRUTH.index("r"), TRUTH.index("v")])
    p[np.ix_(rv, rv)] = lvlh_to_inertial_covariance(scenario.initial_covariance_lvlh(which),
                                                    nominal.r_i[0], nominal.v_i[0])
    th = TRUTH.index("theta")
    p[np.ix_(th, th)] = scenario.initial_attitude_covariance(which)
    if which == "truth":
        om = TRUTH.index("omega")
        p[np.ix_(om, om)] = scenario.initial_rate_covariance()
    pm = np.arange(TRUTH["params"].start, TRUTH.size)
    p[pm, pm] = model_arrays(scenario, which).var
    return p


def initial_nav_covariance(scenario, nominal, which="filter"):
    """81 x 81 covariance (NAV layout) of the navigation errors at deorbit, ``which`` models.

    The rows and columns of :func:`initial_truth_covariance` the navigation state has
    (all but the angular rate): the onboard filter's initial ``P`` for ``which="filter"``.
    """
    return initial_truth_covariance(scenario, nominal, which)[np.ix_(NAV_IN_TRUTH, NAV_IN_TRUTH)]
