"""Measurement models (eqs. 30-40): partials, assembled rows, layouts, landmarks."""

import numpy as np
import pytest

from lunarnav.constants import OMEGA_MOON, RHO_MOON
from lunarnav.frames import site_dcm
from lunarnav.models import measurements as ms
from lunarnav.rotations import (attitude_error, dcm_from_rotvec, dcm_to_quat, dq_small, quat_mul,
                                quat_to_dcm)
from lunarnav.states import NAV, NAV_FULL, TRUTH, TRUTH_FULL, truth_to_nav_map

SEEDS = (1, 7, 2024)
REL = 1e-6  # central differences, steps chosen so truncation and round-off are < 1e-8


# ---------------------------------------------------------------- scene builders
def _quat(t):
    return dcm_to_quat(np.ascontiguousarray(t))


def _unit(v):
    return v / np.linalg.norm(v)


def _mount(deg):
    return dcm_from_rotvec(np.radians(np.asarray(deg, dtype=float)))


def make_scene(seed):
    """A lander in braking attitude 1-15 km above a site, with random small errors."""
    rng = np.random.default_rng(seed)
    lat, lon = rng.uniform(-0.5, 0.5, 2)
    t = rng.uniform(0.0, 3000.0)
    T_i_s = site_dcm(t, lat, lon, OMEGA_MOON)
    T_s_i = T_i_s.T.copy()
    up = T_i_s[0]
    r_o = RHO_MOON * up
    east, north = T_i_s[1], T_i_s[2]
    alt = rng.uniform(1.0e3, 15.0e3)
    r = (RHO_MOON + alt) * up + rng.uniform(-8e3, 8e3) * east + rng.uniform(-8e3, 8e3) * north
    up_r = _unit(r)
    dr = _unit(east - np.dot(east, up_r) * up_r)
    v = rng.uniform(50.0, 1700.0) * dr + rng.uniform(-60.0, -5.0) * up_r
    # braking attitude: x_l along (-v + up) thrust, y_l along r x v, z_l = x x y (down)
    x_l = _unit(-v + np.linalg.norm(v) * 0.3 * up_r)
    y_l = _unit(np.cross(r, v))
    y_l = _unit(y_l - np.dot(y_l, x_l) * x_l)
    z_l = np.cross(x_l, y_l)
    T_i_l = np.vstack([x_l, y_l, z_l])
    T_i_l = dcm_from_rotvec(rng.normal(0.0, 0.05, 3)) @ T_i_l
    q = _quat(T_i_l)
    params = np.zeros(63)
    params[:] = rng.normal(0.0, 1e-3, 63)
    truth = np.zeros(85)
    truth[TRUTH_FULL["r_o"]] = r_o + rng.normal(0.0, 30.0, 3)
    truth[TRUTH_FULL["r"]] = r
    truth[TRUTH_FULL["v"]] = v
    truth[TRUTH_FULL["q"]] = q
    truth[TRUTH_FULL["omega"]] = rng.normal(0.0, 0.01, 3)
    truth[TRUTH_FULL["params"]] = params
    truth[TRUTH_FULL["params"]][TRUTH["alt_b"].start - TRUTH["params"].start] = 0.5
    truth[TRUTH_FULL["eps_map"]] = rng.normal(0.0, 100.0, 3)
    truth[TRUTH_FULL["eps_grav"]] = rng.normal(0.0, 2e-4, 3)
    return dict(rng=rng, x=truth, T_s_i=T_s_i, T_l_trn=_mount((0, -45, 0)),
                T_l_vel=_mount((0, -45, 0)), q_l_sc=_quat(_mount((90, 0, 0))),
                h_terrain=rng.uniform(-200.0, 200.0))


def truth_to_nav_full(x):
    return np.concatenate([x[:TRUTH_FULL["omega"].start], x[TRUTH_FULL["omega"].stop:]])


# ---------------------------------------------------------------- finite differences
def _perturb_att(q, k, h):
    e = np.zeros(3)
    e[k] = h
    return quat_mul(dq_small(e), q)


def fd_partial(fun, args, i, h, att=False, quat_out=False):
    """Central difference of fun(*args) wrt args[i] (additive, or dq(.) (x) q)."""
    base = fun(*args)
    cols = []
    n = 3 if att else np.size(args[i])
    for k in range(n):
        outs = []
        for s in (+1.0, -1.0):
            a = list(args)
            if att:
                a[i] = _perturb_att(args[i], k, s * h)
            elif np.ndim(args[i]) == 0:
                a[i] = args[i] + s * h
            else:
                a[i] = args[i].copy()
                a[i][k] += s * h
            y = fun(*a)
            outs.append(attitude_error(y, base) if quat_out else np.atleast_1d(y))
        cols.append((outs[0] - outs[1]) / (2.0 * h))
    return np.array(cols).T


def assert_rel(a, b, rel=REL, atol=0.0, what=""):
    a = np.atleast_2d(a)
    b = np.atleast_2d(b)
    scale = np.linalg.norm(b)
    err = np.linalg.norm(a - b)
    assert err <= rel * scale + atol, f"{what}: |diff|={err:.3e}, |ref|={scale:.3e}"


def _err_step(layout, j):
    name = layout.names[j]
    if name.startswith(("r_o", "r_", "eps_map")):
        return 1.0
    if name.startswith("v_"):
        return 1e-2
    return 1e-6


def fd_rows(fun, x, layout, extra, quat_out=False):
    """Finite-difference H of fun(x_full, *extra)[0] over the error state of ``layout``."""
    th = layout["theta"]
    z0 = fun(x, *extra)[0]
    cols = []
    for j in range(layout.size):
        h = _err_step(layout, j)
        outs = []
        for s in (+1.0, -1.0):
            xp = x.copy()
            if th.start <= j < th.stop:
                xp[th.start:th.start + 4] = _perturb_att(x[th.start:th.start + 4], j - th.start,
                                                         s * h)
            else:
                jf = j if j < th.start else j + 1
                xp[jf] += s * h
            z = fun(xp, *extra)[0]
            outs.append(attitude_error(z, z0) if quat_out else z)
        cols.append((outs[0] - outs[1]) / (2.0 * h))
    return np.array(cols).T


def assert_rows(h, h_fd, layout, what):
    for name, _ in layout.blocks:
        sl = layout[name]
        ref = h[:, sl]
        if np.all(ref == 0.0):
            assert np.max(np.abs(h_fd[:, sl])) <= 1e-9 * max(1.0, np.abs(h).max()), (what, name)
        else:
            assert_rel(h_fd[:, sl], ref, what=f"{what}/{name}")


# ---------------------------------------------------------------- scene-level args
def _args(sc, x=None):
    x = sc["x"] if x is None else x
    F = TRUTH_FULL
    return dict(r=x[F["r"]].copy(), v=x[F["v"]].copy(), q=x[F["q"]].copy(),
                ro=x[F["r_o"]].copy(), em=x[F["eps_map"]].copy())


def _angles_landmark(sc):
    a = _args(sc)
    dr = ms.trn_landmark(a["r"], a["ro"], a["q"], sc["T_l_trn"], ms.LANDMARK_BORESIGHT, RHO_MOON)
    # move the landmark off the boresight so both focal-plane coordinates are nonzero
    return dr + sc["rng"].normal(0.0, 300.0, 3)


def _position_landmark(sc):
    a = _args(sc)
    return ms.trn_landmark(a["r"], a["ro"], a["q"], sc["T_l_trn"], ms.LANDMARK_BELOW, RHO_MOON)


# ---------------------------------------------------------------- partials
@pytest.mark.parametrize("seed", SEEDS)
def test_altimeter_partials(seed):
    sc = make_scene(seed)
    a = _args(sc)
    args = [a["r"], 1e-3, 0.5, 20.0, sc["h_terrain"], RHO_MOON]
    d_r, d_f, d_b, d_bt = ms.altimeter_partials(*args)
    assert_rel(fd_partial(ms.altimeter, args, 0, 1.0), d_r[None, :], what="r")
    for i, d in ((1, d_f), (2, d_b), (3, d_bt)):
        assert_rel(fd_partial(ms.altimeter, args, i, 1e-4), np.array([[d]]), what=str(i))


@pytest.mark.parametrize("seed", SEEDS)
def test_velocimeter_partials(seed):
    sc = make_scene(seed)
    a = _args(sc)
    rng = sc["rng"]
    args = [a["r"], a["v"], a["q"], sc["T_l_vel"], rng.normal(0, 1e-3, 3),
            rng.normal(0, 1e-3, 3), rng.normal(0, 0.1, 3), OMEGA_MOON]
    got = ms.velocimeter_partials(*args)
    specs = [(0, 100.0, False), (1, 1e-2, False), (2, 1e-6, True), (4, 1e-6, False),
             (5, 1e-6, False), (6, 1e-3, False)]
    for (i, h, att), d in zip(specs, got):
        assert_rel(fd_partial(ms.velocimeter, args, i, h, att=att), d, what=f"arg{i}")


def _trn_common(sc, dr):
    a = _args(sc)
    return [a["r"], a["ro"], dr, sc["T_s_i"], a["em"], a["q"], sc["T_l_trn"]]


@pytest.mark.parametrize("seed", SEEDS)
def test_trn_los_and_angles_partials(seed):
    sc = make_scene(seed)
    args = _trn_common(sc, _angles_landmark(sc)) + [sc["rng"].normal(0, 1e-3, 3)]
    specs = [(1, 1.0, False), (0, 1.0, False), (5, 1e-6, True), (7, 1e-6, False),
             (4, 1.0, False)]
    for fun, dfun in ((ms.trn_los, ms.trn_los_partials),
                      (ms.trn_angles, ms.trn_angles_partials)):
        got = dfun(*args)
        for (i, h, att), d in zip(specs, got):
            assert_rel(fd_partial(fun, args, i, h, att=att), d, what=f"{fun.__name__} arg{i}")


@pytest.mark.parametrize("seed", SEEDS)
def test_trn_position_partials(seed):
    sc = make_scene(seed)
    rng = sc["rng"]
    args = _trn_common(sc, _position_landmark(sc)) + [
        rng.normal(0, 1e-3, 3), rng.normal(0, 1e-3, 3), rng.normal(0, 5.0, 3)]
    got = ms.trn_position_partials(*args)
    specs = [(1, 1.0, False), (0, 1.0, False), (5, 1e-6, True), (7, 1e-6, False),
             (8, 1e-6, False), (9, 1e-3, False), (4, 1.0, False)]
    for (i, h, att), d in zip(specs, got):
        assert_rel(fd_partial(ms.trn_position, args, i, h, att=att), d, what=f"arg{i}")


@pytest.mark.parametrize("seed", SEEDS)
def test_starcam_partials(seed):
    sc = make_scene(seed)
    rng = sc["rng"]
    a = _args(sc)
    # misalignment and noise larger than the real 50 arcsec so the exact (Gibbs)
    # Jacobians differ visibly from the identity
    args = [a["q"], sc["q_l_sc"], rng.normal(0, 0.05, 3), rng.normal(0, 0.05, 3)]
    d_th, d_e, d_nu = ms.starcam_quat_partials(*args)
    for i, att, d in ((0, True, d_th), (2, False, d_e), (3, False, d_nu)):
        fd = fd_partial(ms.starcam_quat, args, i, 1e-6, att=att, quat_out=True)
        assert_rel(fd, d, what=f"arg{i}")
    assert np.linalg.norm(d_e - np.eye(3)) > 1e-3  # the test can see the Gibbs terms
    # output rotation wrt attitude is the mounting DCM including eps and nu
    tot = quat_mul(quat_mul(dq_small(args[3]), dq_small(args[2])), args[1])
    np.testing.assert_allclose(d_th, quat_to_dcm(tot), atol=1e-15)


def test_starcam_quat_composition():
    rng = np.random.default_rng(3)
    q = _quat(dcm_from_rotvec(rng.normal(0, 1, 3)))
    q_l_sc = _quat(_mount((90, 0, 0)))
    eps = rng.normal(0, 2.4e-4, 3)
    nu = rng.normal(0, 2.4e-4, 3)
    out = ms.starcam_quat(q, q_l_sc, eps, nu)
    t_expect = (np.eye(3) - _skew(nu)) @ (np.eye(3) - _skew(eps)) @ quat_to_dcm(q_l_sc) \
        @ quat_to_dcm(q)
    np.testing.assert_allclose(quat_to_dcm(out), t_expect, atol=2e-7)  # second-order terms
    assert abs(np.linalg.norm(out) - 1.0) < 1e-15 and out[3] >= 0.0


def _skew(v):
    return np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])


# ---------------------------------------------------------------- assembled rows
ROWS = {
    "starcam": (ms.starcam_truth_rows, ms.starcam_nav_rows,
                lambda sc: (sc["q_l_sc"],), True),
    "altimeter": (ms.altimeter_truth_rows, ms.altimeter_nav_rows,
                  lambda sc: (sc["h_terrain"], RHO_MOON), False),
    "velocimeter": (ms.velocimeter_truth_rows, ms.velocimeter_nav_rows,
                    lambda sc: (sc["T_l_vel"], OMEGA_MOON), False),
    "trn_angles": (ms.trn_angles_truth_rows, ms.trn_angles_nav_rows,
                   lambda sc: (_angles_landmark(sc), sc["T_s_i"], sc["T_l_trn"]), False),
    "trn_position": (ms.trn_position_truth_rows, ms.trn_position_nav_rows,
                     lambda sc: (_position_landmark(sc), sc["T_s_i"], sc["T_l_trn"]), False),
}


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("sensor", sorted(ROWS))
def test_rows_match_finite_differences(sensor, seed):
    sc = make_scene(seed)
    f_truth, f_nav, extra_of, quat_out = ROWS[sensor]
    extra = extra_of(sc)
    x = sc["x"]
    z, h = f_truth(x, *extra)
    assert h.shape == (z.size - (1 if quat_out else 0), TRUTH.size)
    assert_rows(h, fd_rows(f_truth, x, TRUTH, extra, quat_out), TRUTH, sensor + "/truth")
    xn = truth_to_nav_full(x)
    zn, hn = f_nav(xn, *extra)
    assert hn.shape == (h.shape[0], NAV.size)
    assert_rows(hn, fd_rows(f_nav, xn, NAV, extra, quat_out), NAV, sensor + "/nav")
    # the two layouts agree on the shared states and predict the same measurement
    np.testing.assert_array_equal(zn, z)
    np.testing.assert_array_equal(hn, h @ truth_to_nav_map().T)
    assert np.all(h[:, TRUTH["omega"]] == 0.0)


def _zero_errors(x, full):
    x = x.copy()
    x[full["params"]] = 0.0
    x[full["eps_map"]] = 0.0
    return x


def test_rows_reduce_to_appendix_b():
    """At zero sensor errors the rows take the forms of B8, B10, B13, B15, B17."""
    sc = make_scene(11)
    x = _zero_errors(truth_to_nav_full(sc["x"]), NAV_FULL)
    r, v, q = x[NAV_FULL["r"]], x[NAV_FULL["v"]], x[NAV_FULL["q"]]
    ro = x[NAV_FULL["r_o"]]
    T_i_l = quat_to_dcm(q)
    w = np.array([0.0, 0.0, OMEGA_MOON])
    # B8
    _, h = ms.velocimeter_nav_rows(x, sc["T_l_vel"], OMEGA_MOON)
    T_i_vel = sc["T_l_vel"] @ T_i_l
    v_rel = T_i_vel @ (v - np.cross(w, r))
    expect = np.zeros((3, 81))
    expect[:, NAV["r"]] = -T_i_vel @ _skew(w)
    expect[:, NAV["v"]] = T_i_vel
    expect[:, NAV["theta"]] = _skew(v_rel) @ sc["T_l_vel"]
    expect[:, NAV["vel_f"]] = np.diag(v_rel)
    expect[:, NAV["vel_eps"]] = _skew(v_rel)
    expect[:, NAV["vel_b"]] = np.eye(3)
    np.testing.assert_allclose(h, expect, rtol=1e-12, atol=1e-12)
    # B10
    dr = _position_landmark(sc)
    z, h = ms.trn_position_nav_rows(x, dr, sc["T_s_i"], sc["T_l_trn"])
    T_i_trn = sc["T_l_trn"] @ T_i_l
    expect = np.zeros((3, 81))
    expect[:, NAV["r_o"]] = T_i_trn
    expect[:, NAV["r"]] = -T_i_trn
    expect[:, NAV["theta"]] = _skew(z) @ sc["T_l_trn"]
    expect[:, NAV["trnpos_f"]] = np.diag(z)
    expect[:, NAV["trnpos_eps"]] = _skew(z)
    expect[:, NAV["trnpos_b"]] = np.eye(3)
    expect[:, NAV["eps_map"]] = T_i_trn @ sc["T_s_i"]
    np.testing.assert_allclose(h, expect, rtol=1e-12, atol=1e-9)
    # B12-B13
    dr = _angles_landmark(sc)
    z, h = ms.trn_angles_nav_rows(x, dr, sc["T_s_i"], sc["T_l_trn"])
    l = T_i_trn @ (-r + ro + dr)
    j = np.array([[1 / l[2], 0, -l[0] / l[2] ** 2], [0, 1 / l[2], -l[1] / l[2] ** 2]])
    dl = np.zeros((3, 81))
    dl[:, NAV["r_o"]] = T_i_trn
    dl[:, NAV["r"]] = -T_i_trn
    dl[:, NAV["theta"]] = _skew(l) @ sc["T_l_trn"]
    dl[:, NAV["trnang_eps"]] = _skew(l)
    dl[:, NAV["eps_map"]] = T_i_trn @ sc["T_s_i"]
    np.testing.assert_allclose(h, j @ dl, rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(z, l[:2] / l[2], rtol=1e-12)
    # B15
    _, h = ms.starcam_nav_rows(x, sc["q_l_sc"])
    expect = np.zeros((3, 81))
    expect[:, NAV["theta"]] = quat_to_dcm(sc["q_l_sc"])
    expect[:, NAV["starcam_eps"]] = np.eye(3)
    np.testing.assert_allclose(h, expect, atol=1e-15)
    # B17
    z, h = ms.altimeter_nav_rows(x, 0.0, RHO_MOON)
    expect = np.zeros((1, 81))
    expect[0, NAV["r"]] = r / np.linalg.norm(r)
    expect[0, NAV["alt_f"]] = np.linalg.norm(r) - RHO_MOON
    expect[0, NAV["alt_b"]] = 1.0
    expect[0, NAV["alt_terrain"]] = 1.0
    np.testing.assert_allclose(h, expect, rtol=1e-14, atol=1e-14)
    np.testing.assert_allclose(z, [np.linalg.norm(r) - RHO_MOON], rtol=1e-14)


# ---------------------------------------------------------------- landmarks
@pytest.mark.parametrize("seed", SEEDS)
def test_landmark_geometry(seed):
    sc = make_scene(seed)
    a = _args(sc)
    ro = a["ro"]
    dr = ms.trn_landmark(a["r"], ro, a["q"], sc["T_l_trn"], ms.LANDMARK_BORESIGHT, RHO_MOON)
    p = ro + dr
    assert abs(np.linalg.norm(p) - RHO_MOON) < 1e-6
    # on the boresight, in front of the sensor
    u = quat_to_dcm(a["q"]).T @ sc["T_l_trn"][2]
    d = p - a["r"]
    assert np.linalg.norm(np.cross(d, u)) < 1e-6 * np.linalg.norm(d)
    assert np.dot(d, u) > 0.0
    # the nearer of the two intersections
    assert np.linalg.norm(d) < np.linalg.norm(a["r"]) - RHO_MOON + 2 * 20e3
    # focal-plane coordinates of a boresight landmark vanish (no errors)
    x = _zero_errors(sc["x"], TRUTH_FULL)
    z, _ = ms.trn_angles_truth_rows(x, dr, sc["T_s_i"], sc["T_l_trn"])
    np.testing.assert_allclose(z, 0.0, atol=1e-12)
    # below-lander landmark: on the sphere, on the radius through the lander
    dr = ms.trn_landmark(a["r"], ro, a["q"], sc["T_l_trn"], ms.LANDMARK_BELOW, RHO_MOON)
    p = ro + dr
    assert abs(np.linalg.norm(p) - RHO_MOON) < 1e-6
    assert np.linalg.norm(np.cross(p, a["r"])) < 1e-9 * np.linalg.norm(p) * np.linalg.norm(a["r"])


def test_landmark_status_values():
    sc = make_scene(5)
    a = _args(sc)
    # boresight pointing up misses the sphere
    q_up = quat_mul(_quat(dcm_from_rotvec(np.array([0.0, np.pi, 0.0]))), a["q"])
    miss = ms.trn_landmark(a["r"], a["ro"], q_up, sc["T_l_trn"], ms.LANDMARK_BORESIGHT, RHO_MOON)
    assert np.all(np.isnan(miss))
    assert np.all(np.isnan(ms.trn_landmark(a["r"], a["ro"], a["q"], sc["T_l_trn"], 7, RHO_MOON)))
    # a landmark behind the sensor gives NaN angles
    u = quat_to_dcm(a["q"]).T @ sc["T_l_trn"][2]
    dr = a["r"] - 1000.0 * u - a["ro"]
    z = ms.trn_angles(a["r"], a["ro"], dr, sc["T_s_i"], np.zeros(3), a["q"], sc["T_l_trn"],
                      np.zeros(3))
    assert np.all(np.isnan(z))


# ---------------------------------------------------------------- jit == python
def test_jit_matches_py_func():
    sc = make_scene(9)
    rng = sc["rng"]
    a = _args(sc)
    x = sc["x"]
    xn = truth_to_nav_full(x)
    dra = _angles_landmark(sc)
    drp = _position_landmark(sc)
    e3 = lambda s: rng.normal(0, s, 3)  # noqa: E731
    trn = [a["r"], a["ro"], dra, sc["T_s_i"], a["em"], a["q"], sc["T_l_trn"]]
    calls = [
        (ms.starcam_quat, (a["q"], sc["q_l_sc"], e3(1e-3), e3(1e-3))),
        (ms.starcam_quat_partials, (a["q"], sc["q_l_sc"], e3(1e-3), e3(1e-3))),
        (ms.small_rotation_jacobian, (e3(1e-2),)),
        (ms.altimeter, (a["r"], 1e-3, 0.5, 20.0, 10.0, RHO_MOON)),
        (ms.altimeter_partials, (a["r"], 1e-3, 0.5, 20.0, 10.0, RHO_MOON)),
        (ms.velocimeter, (a["r"], a["v"], a["q"], sc["T_l_vel"], e3(1e-3), e3(1e-3), e3(0.1),
                          OMEGA_MOON)),
        (ms.velocimeter_partials, (a["r"], a["v"], a["q"], sc["T_l_vel"], e3(1e-3), e3(1e-3),
                                   e3(0.1), OMEGA_MOON)),
        (ms.trn_los, tuple(trn) + (e3(1e-3),)),
        (ms.trn_los_partials, tuple(trn) + (e3(1e-3),)),
        (ms.trn_angles, tuple(trn) + (e3(1e-3),)),
        (ms.trn_angles_partials, tuple(trn) + (e3(1e-3),)),
        (ms.trn_position, tuple(trn) + (e3(1e-3), e3(1e-3), e3(1.0))),
        (ms.trn_position_partials, tuple(trn) + (e3(1e-3), e3(1e-3), e3(1.0))),
        (ms.trn_landmark, (a["r"], a["ro"], a["q"], sc["T_l_trn"], 0, RHO_MOON)),
        (ms.trn_landmark, (a["r"], a["ro"], a["q"], sc["T_l_trn"], 1, RHO_MOON)),
        (ms.starcam_truth_rows, (x, sc["q_l_sc"])),
        (ms.starcam_nav_rows, (xn, sc["q_l_sc"])),
        (ms.altimeter_truth_rows, (x, 10.0, RHO_MOON)),
        (ms.altimeter_nav_rows, (xn, 10.0, RHO_MOON)),
        (ms.velocimeter_truth_rows, (x, sc["T_l_vel"], OMEGA_MOON)),
        (ms.velocimeter_nav_rows, (xn, sc["T_l_vel"], OMEGA_MOON)),
        (ms.trn_angles_truth_rows, (x, dra, sc["T_s_i"], sc["T_l_trn"])),
        (ms.trn_angles_nav_rows, (xn, dra, sc["T_s_i"], sc["T_l_trn"])),
        (ms.trn_position_truth_rows, (x, drp, sc["T_s_i"], sc["T_l_trn"])),
        (ms.trn_position_nav_rows, (xn, drp, sc["T_s_i"], sc["T_l_trn"])),
    ]
    for fun, args in calls:
        got = fun(*args)
        ref = fun.py_func(*args)
        got = got if isinstance(got, tuple) else (got,)
        ref = ref if isinstance(ref, tuple) else (ref,)
        assert len(got) == len(ref)
        for g, r in zip(got, ref):
            np.testing.assert_allclose(g, r, rtol=0.0, atol=1e-12, err_msg=fun.__name__)
