"""TRN requirement study (Section VI): shortcut = full run, root finding, feasibility, outputs."""

import json
import math

import numpy as np
import pytest

from flight_sw.schedule import TRN_ANGLES, TRN_POSITION, build_schedule
from lincov.engine import run_lincov
from lincov.trn_study import (PERFECT_FRACTION, REGIONS, SCHEDULES, Cell, StudyResult,
                              TrajectoryStudy, TrnStudyError, cell_scenario,
                              run_study, write_outputs)
from lunarnav_cli.main import build_parser
from lunarnav.constants import RHO_MOON
from lunarnav.models import measurements as meas
from lunarnav.scenario import load_scenario
from trajectory.design import build_nominal

REQ = 100.0


@pytest.fixture(scope="module")
def study():
    """High trajectory, regions I and III (the map tier switch falls inside region III)."""
    return TrajectoryStudy("high", regions=("I", "III"), budget=True)


@pytest.fixture(scope="module")
def solved(study):
    return study.solve("position", "I", "10s")


def _full_landing_error(study, type_, region, schedule, sigma):
    sc = cell_scenario(Cell("high", type_, region, schedule), sigma)
    res = run_lincov(sc, nominal=study.nominal)
    return float(res.rss3("nav_error", "rel")[-1])


# ---------------------------------------------------------------- the shared-state shortcut
@pytest.mark.parametrize("type_, region, schedule, sigma", [
    ("position", "III", "10s", 7.0),        # tail crosses the map tier switch (reset)
    ("angles", "I", "30s", 3.0e-4),
])
def test_shortcut_equals_full_run(study, type_, region, schedule, sigma):
    short = study.landing_error(type_, region, schedule, sigma)
    full = _full_landing_error(study, type_, region, schedule, sigma)
    assert abs(short - full) <= 1e-9 * full, (short, full)


def test_cell_schedule_equals_build_schedule(study):
    for type_, region, schedule in (("position", "III", "30s"), ("angles", "I", "start")):
        sc = cell_scenario(Cell("high", type_, region, schedule), 5.0)
        ref = build_schedule(sc, study.nominal)
        got = study.plan(type_, region, schedule).schedule
        np.testing.assert_array_equal(got.meas_tick, ref.meas_tick)
        np.testing.assert_array_equal(got.meas_sensor, ref.meas_sensor)
        code = TRN_POSITION if type_ == "position" else TRN_ANGLES
        n_trn = {"start": 1, "30s": 2, "10s": 6}[schedule]
        assert got.count(code) == n_trn


def test_shared_state_has_uncoupled_trn_blocks(study):
    """The premise of the shortcut: before its region the TRN states couple to nothing."""
    plan = study.plan("position", "III", "10s")
    _, c, p_hat, _ = study._states[plan.t0]
    for type_ in ("position", "angles"):
        idx = study._param_index(type_)
        ts = study.model.truth_in_struct[15 + idx]
        ns = study.model.nav_in_struct[12 + idx]
        off = np.delete(c[ts], ts, axis=1)
        assert np.max(np.abs(off)) == 0.0
        assert np.max(np.abs(c[ns])) == 0.0
        assert np.max(np.abs(np.delete(p_hat[12 + idx], 12 + idx, axis=1))) == 0.0
        sig, _ = study.prefix_scenario.param_sigma_tau("truth")
        np.testing.assert_allclose(np.diag(c)[ts], sig[idx] ** 2, rtol=1e-12)   # steady state


# ---------------------------------------------------------------- the solver
def test_solver_meets_requirement_within_tolerance(study, solved):
    assert solved.feasible
    assert solved.required_sigma > 0
    # independent full LinCov run of the cell's scenario at the required accuracy
    full = _full_landing_error(study, "position", "I", "10s", solved.required_sigma)
    assert abs(full / REQ - 1.0) <= 0.005, full
    # the root is bracketed within 0.5 % in sigma
    lo = study.landing_error("position", "I", "10s", solved.required_sigma * 0.995)
    hi = study.landing_error("position", "I", "10s", solved.required_sigma * 1.005)
    assert lo < REQ < hi, (lo, hi)


def test_line_of_sight_uncertainty_of_the_fixes(study):
    """One phi per angles fix of the cell (none for position TRN), in time order; the
    first fix meets the largest prior line-of-sight uncertainty."""
    assert study.los_uncertainty("position", "I", "10s", 20.0) == []
    los = study.los_uncertainty("angles", "I", "10s", 2e-3)
    plan = study.plan("angles", "I", "10s")
    sched = plan.schedule
    n_fix = int(np.sum((sched.meas_sensor == TRN_ANGLES) & (sched.meas_tick > plan.t0)))
    assert len(los) == n_fix == 6
    t = [x for x, _ in los]
    assert t == sorted(t) and all(p > 0 for _, p in los)
    assert los[1][1] < los[0][1]
    # a finer instrument leaves a smaller uncertainty at the later fixes
    fine = study.los_uncertainty("angles", "I", "10s", 2e-4)
    assert fine[0][1] == pytest.approx(los[0][1], rel=0.05)
    assert all(f < c for (_, f), (_, c) in zip(fine[1:], los[1:]))


def test_solver_angles_and_perfect_limit(study):
    res = study.solve("angles", "III", "30s")
    assert res.feasible
    assert abs(res.landing_error_m / REQ - 1.0) <= 0.005
    assert res.landing_error_perfect_m < REQ
    # the tiny sigma standing for a perfect instrument is on the sigma -> 0 plateau
    scale = study.working_sigma["angles"]
    l_a = study.landing_error("angles", "III", "30s", PERFECT_FRACTION * scale)
    l_b = study.landing_error("angles", "III", "30s", 1e-2 * PERFECT_FRACTION * scale)
    assert l_a == pytest.approx(res.landing_error_perfect_m, rel=1e-12)
    assert abs(l_a - l_b) <= 1e-6 * l_a


@pytest.mark.parametrize("type_, region, schedule, scale", [
    ("position", "III", "30s", 1.0),
    ("angles", "I", "10s", 1e-4),
])
def test_landing_error_monotone_in_sigma(study, type_, region, schedule, scale):
    sig = scale * np.array([0.1, 0.3, 1.0, 3.0, 10.0, 30.0])
    vals = [study.landing_error(type_, region, schedule, s) for s in sig]
    assert np.all(np.diff(vals) > 0.0), vals


def test_more_measurements_relax_the_requirement(study):
    """Schedules are nested (start c 30 s c 10 s) and the filter is optimal."""
    res = [study.solve("position", "I", s) for s in SCHEDULES]
    perfect = [r.landing_error_perfect_m for r in res]
    assert perfect[0] >= perfect[1] >= perfect[2]
    sig = [r.required_sigma for r in res]
    assert sig[0] < sig[1] < sig[2], sig


def test_infeasible_case_reports_cannot_meet(study, solved):
    req = 0.9 * solved.landing_error_perfect_m            # below what a perfect TRN reaches
    res = study.solve("position", "I", "10s", requirement_m=req)
    assert not res.feasible
    assert res.required_sigma is None
    assert res.landing_error_perfect_m == pytest.approx(solved.landing_error_perfect_m, rel=1e-12)
    assert res.landing_error_perfect_m > req
    assert res.label().startswith("cannot meet")
    rec = res.to_json()
    assert rec["feasible"] is False and rec["required_sigma"] is None
    with pytest.raises(TrnStudyError, match="cannot meet"):
        cell_scenario(res)


def test_map_far_tier_makes_region_iii_single_fix_infeasible(study):
    """A single fix at the region III start sees far-tier landmarks (300 m 3-sigma)."""
    res = study.solve("position", "III", "start")
    assert not res.feasible
    assert res.landing_error_perfect_m > 2.0 * REQ


# ---------------------------------------------------------------- bad requests
@pytest.mark.parametrize("call, match", [
    (lambda s: s.landing_error("position", "VI", "10s", 5.0), "region.*'VI'"),
    (lambda s: s.solve("position", "VI", "10s"), "region.*'VI'"),
    (lambda s: s.landing_error("position", "I", "10s", -1.0), "positive"),
    (lambda s: s.landing_error("position", "I", "10s", 0.0), "positive"),
    (lambda s: s.landing_error("angles", "I", "10s", float("nan")), "positive"),
    (lambda s: s.landing_error("sonar", "I", "10s", 1.0), "type.*'sonar'"),
    (lambda s: s.landing_error("position", "I", "5s", 1.0), "schedule.*'5s'"),
    (lambda s: s.landing_error("position", "IV", "10s", 1.0), "not prepared"),
    (lambda s: s.solve("position", "I", "10s", requirement_m=-100.0), "requirement_m"),
    (lambda s: cell_scenario(Cell("high", "position", "I", "10s"), -2.0), "positive"),
    (lambda s: cell_scenario(Cell("high", "position", "I", "10s")), "sigma"),
    (lambda s: Cell("high", "position", "0", "10s"), "region"),
    (lambda s: run_study(regions=("I", "VII")), "region.*'VII'"),
])
def test_bad_requests_refused(study, call, match):
    with pytest.raises(TrnStudyError, match=match):
        call(study)


def test_errors_are_value_errors():
    assert issubclass(TrnStudyError, ValueError)      # the CLI reports ValueError cleanly


# ---------------------------------------------------------------- geometry
@pytest.mark.parametrize("name", ["high", "low"])
def test_angles_boresight_hits_surface_in_every_region(name):
    sc = load_scenario(name)
    nom = build_nominal(sc)
    t_lm = sc.mount_dcm("trn_angles")
    for region in REGIONS:
        times = nom.events["pdi"] + sc.trn.measurement_times(region, "10s")
        st = nom.state_at(times)
        for k in range(times.size):
            dr = meas.trn_landmark(st.r_i[k], st.r_site_i[k], st.q_i_l[k], t_lm,
                                   meas.LANDMARK_BORESIGHT, RHO_MOON)
            assert np.all(np.isfinite(dr)), (name, region, times[k])
            rng = np.linalg.norm(st.r_site_i[k] + dr - st.r_i[k])
            alt = np.linalg.norm(st.r_i[k]) - RHO_MOON
            assert alt < rng < 2.0 * alt          # 45 deg boresight: 1.0-1.5 x altitude


# ---------------------------------------------------------------- budgets and outputs
def test_budget_adds_up_and_matches_solver(study, solved):
    frame = study.budget(solved)
    for g in ("map", "map_tie", "inertial_instruments", "trn_instrument", "other"):
        assert g in frame
    np.testing.assert_allclose(frame["rss"], frame["total"], rtol=1e-8)
    assert frame["total"].iloc[-1] == pytest.approx(solved.landing_error_m, rel=1e-9)
    before = ~frame["trn_window"].to_numpy() & (frame["t"].to_numpy()
                                                < frame["t"][frame["trn_window"]].min())
    assert before.any()
    assert np.max(frame["trn_instrument"].to_numpy()[before]) == 0.0
    assert frame["trn_instrument"].iloc[-1] > 0.0
    assert np.all(np.diff(frame["t"]) > 0)


def test_cell_scenario_carries_required_sigma(solved):
    sc = cell_scenario(solved)
    assert sc.sensors.trn_position.enabled and not sc.sensors.trn_angles.enabled
    assert sc.trn.region == "I" and sc.trn.schedule == "10s"
    assert sc.sensors.trn_position.sigma_pos == pytest.approx(solved.required_sigma, rel=1e-12)
    assert sc.models("filter").sensors.trn_position.sigma_pos == \
        pytest.approx(solved.required_sigma, rel=1e-12)
    sa = cell_scenario(Cell("low", "angles", "II", "30s"), 2e-4)
    assert sa.sensors.trn_angles.sigma_ang == pytest.approx(2e-4, rel=1e-12)
    assert sa.trn.region == "II" and not sa.sensors.trn_position.enabled


def test_write_outputs(study, solved, tmp_path):
    other = study.solve("angles", "I", "start")
    infeasible = study.solve("position", "III", "start")
    st = StudyResult(results=[solved, infeasible, other], requirement_m=REQ,
                     budgets={("high", "position", "I"): study.budget(solved)})
    paths = write_outputs(st, tmp_path)
    names = {p.split("/")[-1] for p in paths}
    for n in ("trn_position_high.csv", "trn_angles_high.csv", "trn_requirements.md",
              "trn_requirements.png", "trn_cells.csv", "trn_cells.json",
              "budget_high_position_I_10s.csv", "budget_high_position_I_10s.png"):
        assert n in names, n
    data = json.loads((tmp_path / "trn_cells.json").read_text())
    keys = {"trajectory", "type", "region", "schedule", "feasible", "required_sigma",
            "landing_error_perfect_m"}
    assert [set(c) for c in data["cells"]] == [keys] * 3
    assert data["cells"][1]["required_sigma"] is None
    md = (tmp_path / "trn_requirements.md").read_text()
    assert "cannot meet" in md and "every 10 s" in md


def test_cli_registers_and_runs(tmp_path, capsys):
    parser = build_parser()
    args = parser.parse_args(["study", "trn-requirements", "--out", str(tmp_path), "--json",
                              "--trajectories", "high", "--types", "position", "--regions", "I",
                              "--schedules", "start,10s", "--no-plots"])
    assert args.func(args) == 0
    out = json.loads(capsys.readouterr().out)
    cells = out["cells"]
    assert [(c["region"], c["schedule"]) for c in cells] == [("I", "start"), ("I", "10s")]
    assert all(c["feasible"] and c["required_sigma"] > 0 for c in cells)
    assert (tmp_path / "budget_high_position_I_10s.csv").exists()
    bad = parser.parse_args(["study", "trn-requirements", "--out", str(tmp_path), "--regions", "IX"])
    with pytest.raises(TrnStudyError, match="region"):
        bad.func(bad)


# ---------------------------------------------------------------- the whole study
@pytest.mark.slow
def test_full_study():
    st = run_study(budgets=False)
    assert len(st.results) == 60
    for r in st.results:
        if r.feasible:
            assert abs(r.landing_error_m / REQ - 1.0) <= 0.005, r.cell
            assert r.landing_error_perfect_m < REQ
        else:
            assert r.landing_error_perfect_m >= REQ
            assert math.isfinite(r.landing_error_perfect_m)
    for tr in ("high", "low"):
        for typ in ("position", "angles"):
            for reg in REGIONS:
                p = [st.cell(tr, typ, reg, s).landing_error_perfect_m for s in SCHEDULES]
                assert p[0] >= p[1] * (1 - 1e-9) and p[1] >= p[2] * (1 - 1e-9), (tr, typ, reg, p)


@pytest.mark.slow
def test_monte_carlo_spot_check_of_a_feasible_cell(tmp_path):
    """One feasible cell (high, position TRN, region I, every 10 s) flown by the Monte Carlo
    at its required accuracy: landing relative error within 10 % of 100 m 3-sigma."""
    from lincov.trn_study import TrajectoryStudy, cell_scenario
    from lunarnav.scenario import load_scenario
    from validation.executors import LocalProcessExecutor
    from validation.harness import validate

    study = TrajectoryStudy(load_scenario("high"), regions=("I",), budget=False)
    res = study.solve("position", "I", "10s")
    with LocalProcessExecutor(2, preload=("truth_sim.simulator", "validation.campaign")) as ex:
        comp, _, _ = validate(cell_scenario(res), tmp_path, 500, 21, executor=ex, progress=False)
    t = comp.table
    land = t[np.isclose(t["time"], comp.checkpoints["landing"].time)].set_index("output")
    rel = [f"rel_pos_{a}" for a in ("downrange", "crosstrack", "altitude")]
    mc3 = 3.0 * np.sqrt(np.sum(land.loc[rel, "sigma_mc"] ** 2))
    assert abs(mc3 - 100.0) <= 10.0
