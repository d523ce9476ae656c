"""Truth models: what the universe does (paper Sec. II, eqs. 7-29).

Dynamics of the landing site and the lander, thruster and torque actuators and the
strap-down IMU, each as a numba kernel with its analytic partials beside it. The
first-order Markov processes of the parameters and environment states live in
lunarnav.models.markov (shared with the flight software); the measurement models
(eqs. 30-40) in lunarnav.models.measurements.

Importing this package compiles nothing; kernels compile (or load from the numba
cache) on first call.
"""

import lunarnav  # noqa: F401  first: numba's cache is keyed by the code identity (lunarnav.provenance)

from truth_sim.actuators import (
    thrust_accel_i,
    thrust_accel_l,
    thrust_accel_partials,
    torque_l,
    torque_partials,
)
from truth_sim.dynamics import (
    attitude_error_rate_partials,
    rotational_accel,
    rotational_accel_partials,
    site_rate,
    site_rate_partials,
    translational_accel,
    translational_accel_partials,
    truth_derivative,
    truth_rk4_step,
)
from truth_sim.imu import (
    accel_output,
    accel_output_partials,
    gyro_output,
    gyro_output_partials,
    imu_increments_into,
)

__all__ = [
    "accel_output",
    "accel_output_partials",
    "attitude_error_rate_partials",
    "gyro_output",
    "gyro_output_partials",
    "imu_increments_into",
    "rotational_accel",
    "rotational_accel_partials",
    "site_rate",
    "site_rate_partials",
    "thrust_accel_i",
    "thrust_accel_l",
    "thrust_accel_partials",
    "torque_l",
    "torque_partials",
    "translational_accel",
    "translational_accel_partials",
    "truth_derivative",
    "truth_rk4_step",
]
