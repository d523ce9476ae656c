"""lunarnav: Monte Carlo and linear covariance analysis of lunar powered descent navigation.

The ``lunarnav`` package holds what truth and flight software share: constants,
frames, quaternion algebra, the state layout, the scenario loader and the model
equations that both sides evaluate (gravity, measurement functions). It never
imports ``truth_sim`` or ``flight_sw`` at import time.

Importing it points numba's compiled-kernel cache at the directory of this code identity
(:mod:`lunarnav.provenance`); the other packages import ``lunarnav`` before numba, so no
kernel is ever loaded that was compiled from other sources.
"""

from lunarnav.provenance import configure_numba_cache as _configure_numba_cache

__version__ = "0.1.0"

_configure_numba_cache()
