"""lunarnav: Monte Carlo and linear covariance analysis of lunar powered descent navigation.

The ``lunarnav`` package holds what truth and flight software share: constants,
frames, quaternion algebra, the state layout, the scenario loader and the model
equations that both sides evaluate (gravity, measurement functions). It never
imports ``truth_sim`` or ``flight_sw`` at import time.
"""

__version__ = "0.1.0"
