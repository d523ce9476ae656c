"""Flight software of the lander: navigation, star-camera processing, control.

What the lander's computer does (paper Sec. III). It uses the shared models of
``lunarnav`` (frames, rotations, gravity, measurement equations) and never imports the
truth simulator.
"""

import lunarnav  # noqa: F401  first: numba's cache is keyed by the code identity (lunarnav.provenance)

from flight_sw.control import (attitude_command, attitude_command_partials,
                               attitude_error_command, translational_command,
                               translational_command_partials)
from flight_sw.navigation import (check_nav_state, compensate_accel, compensate_accel_partials,
                                  compensate_gyro, compensate_gyro_partials, dense_F,
                                  imu_noise_density, nav_derivative, nav_input_jacobian,
                                  nav_jacobian, process_noise_density, propagate_nav)
from flight_sw.ekf import (altimeter_update, apply_correction, covariance_ticks, ekf_update,
                           initial_covariance, initial_estimate, nav_covariance_blocks,
                           propagate_covariance, starcam_update, trn_angles_update,
                           trn_position_update, velocimeter_update)
from flight_sw.starcam import starcam_derived, starcam_prediction

__all__ = [
    "attitude_command", "attitude_command_partials", "attitude_error_command",
    "translational_command", "translational_command_partials",
    "check_nav_state", "compensate_accel", "compensate_accel_partials", "compensate_gyro",
    "compensate_gyro_partials", "dense_F", "imu_noise_density", "nav_derivative",
    "nav_input_jacobian", "nav_jacobian", "process_noise_density", "propagate_nav",
    "starcam_derived", "starcam_prediction",
    "altimeter_update", "apply_correction", "covariance_ticks", "ekf_update",
    "initial_covariance", "initial_estimate", "nav_covariance_blocks", "propagate_covariance",
    "starcam_update", "trn_angles_update", "trn_position_update", "velocimeter_update",
]
