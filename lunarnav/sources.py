"""The named error sources: LinCov's budget and the Monte Carlo's random streams.

:data:`SOURCES` names every error source of the models (the initial-covariance blocks,
Markov blocks and their driving noise, white-noise inputs and measurement noises, in
the state names of :mod:`lunarnav.states`); :data:`GROUPS` gathers them into the budget
groups of the paper's figures. LinCov's error budget carries one covariance per source
(:mod:`lincov.engine`).

The Monte Carlo draws each source's random numbers from a stream of its own
(:func:`stream_seed`): the stream of source ``s`` in run ``k`` of a campaign with root
seed ``root`` is ``SeedSequence(root, spawn_key=(k, stream_key(s)))``, with
:func:`stream_key` a fixed function of the source's *name*. So a source's draws depend on
the seed, the run and that source alone: adding a sensor, disabling one or skipping its
updates leaves every other source's draws bit for bit the same, and two sensor
configurations flown with one seed share their common random numbers.
"""

import hashlib

import numpy as np

from lunarnav import sensors

#: Error sources of the budget: initial-covariance blocks (truth layout), Markov blocks with
#: driving noise, dense noise inputs, measurement-noise sensors, and reset ownership. The
#: sensors' sources (their error states, then their noise, in code order) come from their
#: declarations (:mod:`lunarnav.sensors`).
SOURCES = {
    "initial_state": dict(init=("r", "v", "theta", "omega")),
    "map_tie": dict(init=("r_o",)),
    "gravity": dict(init=("eps_grav",), markov=("eps_grav",)),
    "map": dict(init=("eps_map",), markov=("eps_map",), resets=("map",)),
    "nongrav": dict(noise=("nongrav",)),
    "attitude_disturbance": dict(noise=("angular",)),
    "actuators": dict(init=("thrust", "torque"), markov=("thrust", "torque"),
                      noise=("thrust", "torque")),
    "accel": dict(init=("accel",), markov=("accel",)),
    "accel_noise": dict(noise=("accel",)),
    "gyro": dict(init=("gyro",), markov=("gyro",)),
    "gyro_noise": dict(noise=("gyro",)),
}
for _s in sensors.SENSORS:
    SOURCES[_s.source] = dict(init=(_s.prefix,), markov=(_s.prefix,),
                              **({"resets": _s.resets} if _s.resets else {}))
    SOURCES[_s.noise_source] = dict(sensors=(_s.name,))


def _sensor_sources(breakdown, group):
    return tuple(x for s in sensors.SENSORS if s.budget[breakdown] == group
                 for x in (s.source, s.noise_source))


_IMU = ("accel", "accel_noise", "gyro", "gyro_noise")

#: Budget groups of the paper's figures (Figs. 3-6 and A1-A10) in terms of SOURCES.
GROUPS = {
    "inertial": {
        "gravity": ("gravity",),
        "nongrav": ("nongrav", "attitude_disturbance", "actuators"),
        "initial_state": ("initial_state",),
        "instruments": _IMU + _sensor_sources("inertial", "instruments"),
        "map_and_trn": ("map", "map_tie") + _sensor_sources("inertial", "map_and_trn"),
    },
    "trn": {
        "map": ("map",),
        "map_tie": ("map_tie",),
        "inertial_instruments": _IMU + _sensor_sources("trn", "inertial_instruments"),
        "trn_instrument": _sensor_sources("trn", "trn_instrument"),
        "other": ("initial_state", "gravity", "nongrav", "attitude_disturbance", "actuators"),
    },
}

#: Parameter group (:data:`lunarnav.states.PARAM_GROUPS`) -> the source of its states.
PARAM_SOURCE = ({"accel": "accel", "gyro": "gyro"} | {s.prefix: s.source for s in sensors.LAYOUT_ORDER}
                | {"thrust": "actuators", "torque": "actuators"})

#: Sensor (:data:`flight_sw.schedule.SENSORS`) -> the source of its error parameters.
SENSOR_SOURCE = {s.name: s.source for s in sensors.SENSORS}

#: Sensor -> the source of its measurement noise (the ``sensors`` entries of SOURCES).
SENSOR_NOISE = {s.name: s.noise_source for s in sensors.SENSORS}

#: The Monte Carlo's random streams, one per source, in this order (:func:`stream_seeds`).
STREAMS = tuple(SOURCES)
STREAM = {name: k for k, name in enumerate(STREAMS)}


def stream_key(name):
    """The fixed spawn-key entry of source ``name``'s stream: the first 4 bytes of the
    sha256 of the name (so it depends on the name alone, never on a position)."""
    return int.from_bytes(hashlib.sha256(name.encode()).digest()[:4], "big")


assert len({stream_key(s) for s in STREAMS}) == len(STREAMS)
assert set(SENSOR_NOISE) == set(SENSOR_SOURCE)


def stream_seed(root_seed, run_index, name):
    """``SeedSequence`` of source ``name``'s stream in run ``run_index`` of the campaign with
    root seed ``root_seed``: ``SeedSequence(root_seed, spawn_key=(run_index, stream_key(name)))``,
    that is child ``stream_key(name)`` of the run's ``SeedSequence(root_seed,
    spawn_key=(run_index,))``."""
    if name not in STREAM:
        raise ValueError(f"unknown error source {name!r}; known: {', '.join(STREAMS)}")
    return np.random.SeedSequence(int(root_seed), spawn_key=(int(run_index), stream_key(name)))


def stream_generators(root_seed, run_index):
    """The run's generators (PCG64), one per source in :data:`STREAMS` order."""
    return tuple(np.random.Generator(np.random.PCG64(stream_seed(root_seed, run_index, s)))
                 for s in STREAMS)
