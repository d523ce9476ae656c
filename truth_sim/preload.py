"""Imported once by a campaign's fork server: the simulator's compiled code is loaded
(:func:`truth_sim.simulator.warm_up`) before the workers fork, so each starts warm.

Importing it anywhere else costs that load once (about 0.5 s with numba's cache warm).
"""

from truth_sim.simulator import warm_up

#: whether the run kernel was loaded at import
KERNEL_LOADED = warm_up()
