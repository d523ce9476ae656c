"""One definition of the truth (84) and navigation (81) error-state layouts.

The 84 truth states and 81 navigation states are *error-state* dimensions (paper
Table 1 and eqs. 1-6, 41-45): attitude counts three states (a small rotation vector),
while the simulators carry a unit quaternion. The full-state arrays used by the
simulators therefore have one more element (85 truth, 82 navigation); both layouts
are defined here.

Truth error state (84)::

    r_o(3) r(3) v(3) theta(3) omega(3) | p_s(45) p_act(18) | eps_map(3) eps_grav(3)

Navigation error state (81): the same without ``omega`` (model replacement).

Parameter order (sensors then actuators, paper eqs. 4-5, 18-19, 24-25; each 9-state
block ordered scale factor f, misalignment eps, bias b)::

    accel(f,eps,b) gyro(f,eps,b) vel(f,eps,b) trnpos(f,eps,b) trnang(eps)
    starcam(eps) alt(f_alt, b_alt, b_terrain) thrust(f,eps,b) torque(f,eps,b)

The sensors' blocks (vel ... alt) are those their declarations name (:mod:`lunarnav.sensors`),
in the order of their ``layout`` positions.
"""

from dataclasses import dataclass

import numpy as np

from lunarnav import sensors

# ---------------------------------------------------------------- parameter blocks
#: (name, components) of the IMU's and the actuators' parameter blocks (the sensors' come
#: from their declarations, :mod:`lunarnav.sensors`, in between).
_IMU_BLOCKS = {
    "accel": (("accel_f", 3), ("accel_eps", 3), ("accel_b", 3)),
    "gyro": (("gyro_f", 3), ("gyro_eps", 3), ("gyro_b", 3)),
}
_ACTUATOR_BLOCKS = {
    "thrust": (("thrust_f", 3), ("thrust_eps", 3), ("thrust_b", 3)),
    "torque": (("torque_f", 3), ("torque_eps", 3), ("torque_b", 3)),
}
_SENSOR_BLOCKS = {s.prefix: tuple((b.name, b.size) for b in s.blocks)
                  for s in sensors.LAYOUT_ORDER}

#: Sensor/actuator groups (Table 1) and the parameter blocks each holds, in layout order.
PARAM_GROUPS = {g: tuple(name for name, _ in blocks)
                for g, blocks in (_IMU_BLOCKS | _SENSOR_BLOCKS | _ACTUATOR_BLOCKS).items()}

#: (name, components) of the 63 sensor and actuator parameter states, in order.
PARAM_BLOCKS = tuple(b for blocks in (_IMU_BLOCKS | _SENSOR_BLOCKS | _ACTUATOR_BLOCKS).values()
                     for b in blocks)

N_PARAM = sum(n for _, n in PARAM_BLOCKS)
assert N_PARAM == 63

_AXES = ("x", "y", "z")


def _build(blocks):
    slices = {}
    names = []
    k = 0
    for name, n in blocks:
        slices[name] = slice(k, k + n)
        if n == 1:
            names.append(name)
        else:
            names.extend(f"{name}_{a}" for a in _AXES[:n])
        k += n
    return slices, tuple(names), k


@dataclass(frozen=True)
class StateLayout:
    """Names and index slices of one error-state vector."""

    name: str
    blocks: tuple
    slices: dict
    names: tuple
    size: int

    def __getitem__(self, block):
        return self.slices[block]

    def index(self, block):
        """Integer indices of a block (or a Table 1 group such as ``"accel"``)."""
        if block in self.slices:
            s = self.slices[block]
            return np.arange(s.start, s.stop)
        if block in PARAM_GROUPS:
            return np.concatenate([self.index(b) for b in PARAM_GROUPS[block]])
        raise KeyError(f"unknown state block {block!r} in the {self.name} layout")


def _layout(name, lander):
    blocks = (("r_o", 3),) + lander + PARAM_BLOCKS + (("eps_map", 3), ("eps_grav", 3))
    slices, names, size = _build(blocks)
    # group slices
    slices = dict(slices)
    first = slices[PARAM_BLOCKS[0][0]].start
    slices["params"] = slice(first, first + N_PARAM)
    slices["eps"] = slice(slices["eps_map"].start, slices["eps_grav"].stop)
    for g, members in PARAM_GROUPS.items():
        slices[g] = slice(slices[members[0]].start, slices[members[-1]].stop)
    return StateLayout(name, blocks, slices, names, size)


#: Truth error-state layout (84): r_o, r, v, theta, omega, params(63), eps_map, eps_grav.
TRUTH = _layout("truth", (("r", 3), ("v", 3), ("theta", 3), ("omega", 3)))
#: Navigation error-state layout (81): as TRUTH without omega.
NAV = _layout("navigation", (("r", 3), ("v", 3), ("theta", 3)))

assert TRUTH.size == 84 and NAV.size == 81

#: Full truth-state array (85): quaternion q_i_l (4) in place of theta.
TRUTH_FULL = {
    "r_o": slice(0, 3), "r": slice(3, 6), "v": slice(6, 9), "q": slice(9, 13),
    "omega": slice(13, 16), "params": slice(16, 79), "eps_map": slice(79, 82),
    "eps_grav": slice(82, 85),
}
N_TRUTH_FULL = 85
#: Full navigation-state array (82): quaternion estimate in place of theta.
NAV_FULL = {
    "r_o": slice(0, 3), "r": slice(3, 6), "v": slice(6, 9), "q": slice(9, 13),
    "params": slice(13, 76), "eps_map": slice(76, 79), "eps_grav": slice(79, 82),
}
N_NAV_FULL = 82

#: Index of each navigation error state in the truth error state (M maps 84 -> 81).
NAV_IN_TRUTH = np.concatenate([TRUTH.index(name) for name, _ in NAV.blocks])


def nav_full_of_truth(x_truth_full):
    """The full navigation state (82, or stacked (..., 82)) holding the truth's full state
    (85): the same values, the body rate dropped (the filter does not estimate it)."""
    x = np.asarray(x_truth_full)
    w = TRUTH_FULL["omega"]
    return np.concatenate([x[..., :w.start], x[..., w.stop:]], axis=-1)


def truth_to_nav_map():
    """The 81x84 matrix M with ``dx_nav = M dx_truth`` (drops omega)."""
    m = np.zeros((NAV.size, TRUTH.size))
    m[np.arange(NAV.size), NAV_IN_TRUTH] = 1.0
    return m


def param_offset(block):
    """Offset of a parameter block inside the 63-element parameter vector."""
    return TRUTH.slices[block].start - TRUTH.slices["params"].start
