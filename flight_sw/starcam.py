"""Star-camera derived measurement (paper eqs. 59-60, B15).

The flight software turns the star-camera quaternion into a three-component small
rotation before the Kalman update:

``(z/2, 1) ~ q~_i^sc (x) q_hat_l^i (x) q-bar_sc^l (x) dq(-eps_hat_sc)`` (eq. 59),

normalized by its scalar part (``z = 2 q_v / q_4``, the exact inverse of
``dq(z) = normalize((z/2, 1))``). With the true attitude ``q = dq(dtheta) (x) q_hat``
and the true misalignment ``eps_sc``, ``z ~ T_l^sc dtheta + (eps_sc - eps_hat_sc) + nu``:
the derived measurement already holds the residual of the current estimate, so its
prediction (eq. 60, ``T_l^sc dtheta_hat + d eps_hat_sc`` in error-state form) is zero
before the update and the sensitivity is B15.
"""

import numpy as np
from numba import njit

from lunarnav.models.measurements import starcam_nav_rows
from lunarnav.rotations import dq_small, quat_conj, quat_mul


@njit(cache=True)
def starcam_derived(q_meas_i_sc, q_hat_i_l, q_l_sc, eps_sc_hat):
    """Derived star-camera measurement ``z`` (eq. 59), rad, (3,).

    Parameters
    ----------
    q_meas_i_sc : (4,) star-camera output ``q~_i^sc``
    q_hat_i_l : (4,) estimated lander attitude
    q_l_sc : (4,) nominal mounting ``q-bar_l^sc``
    eps_sc_hat : (3,) estimated mounting misalignment (rad)

    NaN if the residual rotation reaches 180 deg (scalar part 0).
    """
    e = quat_mul(q_meas_i_sc, quat_conj(q_hat_i_l))
    e = quat_mul(e, quat_conj(q_l_sc))
    e = quat_mul(e, dq_small(-eps_sc_hat))
    z = np.empty(3)
    if e[3] == 0.0:
        z[:] = np.nan
        return z
    for k in range(3):
        z[k] = 2.0 * e[k] / e[3]
    return z


@njit(cache=True)
def starcam_prediction(x_nav_full, q_l_sc):
    """Prediction of :func:`starcam_derived` (eq. 60) and its sensitivity (B15).

    Parameters
    ----------
    x_nav_full : (82,) navigation state (NAV_FULL)
    q_l_sc : (4,) nominal mounting ``q-bar_l^sc``

    Returns
    -------
    z_hat : (3,) zeros (the derived measurement is already a residual)
    H : (3, 81) NAV layout: ``T_hat_l^sc`` on theta and ``~I`` on starcam_eps (the
        exact small-rotation Jacobians at the estimate, shared with the truth model)
    """
    _, h = starcam_nav_rows(x_nav_full, q_l_sc)
    return np.zeros(3), h
