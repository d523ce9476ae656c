"""Each run's deorbit draws: recomputed from the seed, named with units, in the run's record
and in the campaign's dispersions.parquet."""

import json
import os

import numpy as np
import pandas as pd
import pytest

from lunarnav.constants import OMEGA_MOON
from lunarnav.frames import lvlh_dcm, site_dcm
from lunarnav.scenario import load_scenario
from lunarnav.states import TRUTH_FULL
from lunarnav.sources import STREAM
from truth_sim.simulator import OUTPUT_COLUMNS, prepare, run_generators, simulate_to
from validation import campaign as cp
from validation.dispersions import (DRAW_COLUMNS, DRAW_UNITS, draw_sigmas, read_dispersions,
                                    run_draws, value_map)
from validation.executors import SerialExecutor

T_END = 60.0
SEED = 7


@pytest.fixture(scope="module")
def high():
    return load_scenario("high")


@pytest.fixture(scope="module")
def setup(high):
    return prepare(high, t_end=T_END)


@pytest.fixture(scope="module")
def campaign(high, tmp_path_factory):
    out = str(tmp_path_factory.mktemp("disp"))
    cp.run_campaign(high, out, SEED, runs=5, executor=SerialExecutor(), t_end=T_END,
                    progress=False)
    return out


def test_columns_are_named_once_with_their_units():
    names = [n for n, _ in DRAW_COLUMNS]
    assert len(names) == len(set(names)) == 84
    suffix = {"m": "_m", "m/s": "_m_per_s", "m/s^2": "_m_per_s2", "rad": "_rad",
              "rad/s": "_rad_per_s", "N m": "_n_m"}
    for name, unit in DRAW_COLUMNS:
        if unit == "1":
            assert "scale_factor" in name and not name.endswith(tuple(suffix.values())), name
        else:
            assert name.endswith(suffix[unit]), (name, unit)
    assert DRAW_UNITS["accel_bias_x_m_per_s2"] == "m/s^2"
    assert DRAW_UNITS["gyro_bias_z_rad_per_s"] == "rad/s"
    assert DRAW_UNITS["torque_bias_y_n_m"] == "N m"
    assert names[:3] == ["init_pos_downrange_m", "init_pos_crosstrack_m", "init_pos_altitude_m"]
    assert names[-1] == "gravity_error_z_m_per_s2"


@pytest.mark.parametrize("run", [0, 3, 11])
def test_draws_are_what_the_run_flies_bit_for_bit(setup, run):
    d = run_draws(setup, run, SEED)
    point = simulate_to(setup, run, SEED, 0)  # the kernel's state before its first tick
    assert point.ok
    assert np.array_equal(d.x0, point.state.x)
    # the normals are the first draws of their sources' streams: the initial state's 12,
    # the map tie's 3, ..., the gravity error's 3
    g = run_generators(SEED, run)
    assert np.array_equal(d.normals[:12], g[STREAM["initial_state"]].standard_normal(12))
    assert np.array_equal(d.normals[12:15], g[STREAM["map_tie"]].standard_normal(3))
    assert np.array_equal(d.normals[15:24], g[STREAM["accel"]].standard_normal(9))
    assert np.array_equal(d.normals[-3:], g[STREAM["gravity"]].standard_normal(3))
    # and the recorded first output row (t = 0) shows the same dispersion
    row = dict(zip(OUTPUT_COLUMNS, point.table[0]))
    v = d.as_dict()
    for col, name in (("disp_dr", "init_pos_downrange_m"), ("disp_cr", "init_pos_crosstrack_m"),
                      ("disp_alt", "init_pos_altitude_m"),
                      ("disp_vdr", "init_vel_downrange_m_per_s"),
                      ("disp_valt", "init_vel_altitude_m_per_s"),
                      ("disp_att_y", "init_att_y_rad")):
        assert row[col] == pytest.approx(v[name], rel=1e-8, abs=1e-12), col


def test_values_in_their_axes(setup):
    d = run_draws(setup, 5, SEED)
    v, x0, nom = d.as_dict(), d.x0, setup.nominal
    T = lvlh_dcm(nom.r_i[0].copy(), nom.v_i[0].copy())
    pos = [v[f"init_pos_{a}_m"] for a in ("downrange", "crosstrack", "altitude")]
    np.testing.assert_allclose(T.T @ pos, x0[TRUTH_FULL["r"]] - nom.r_i[0], rtol=0, atol=1e-6)
    site = [v[f"site_{a}_m"] for a in ("up", "east", "north")]
    T_i_s = site_dcm(0.0, setup.arrays.site_lat, setup.arrays.site_lon, OMEGA_MOON)
    np.testing.assert_allclose(T_i_s.T @ site, x0[TRUTH_FULL["r_o"]] - nom.r_site_i[0], rtol=0,
                               atol=1e-6)
    # the parameters: exactly the truth's values, the TRN ones scaled to physical units
    sig = setup.arrays.truth.sigma
    z_p = d.normals[15:78]
    assert np.array_equal(d.values[15:78], sig * z_p)
    trn = slice(15 + 9 * 3, 15 + 9 * 3 + 12)  # trnpos f, eps, b, trnang eps
    assert np.array_equal(x0[TRUTH_FULL["params"]][9 * 3:9 * 3 + 12], z_p[27:39])
    assert v["trn_position_bias_x_m"] == d.values[trn][6] != d.normals[trn][6]
    assert np.array_equal(d.values[78:], setup.init["sig_e"] * d.normals[78:])


def test_sigmas_are_the_scenarios(high, setup):
    s = draw_sigmas(setup)
    assert s["site_up_m"] == pytest.approx(high.environment.map_tie.radial)
    assert s["site_east_m"] == pytest.approx(high.environment.map_tie.north_east)
    assert s["accel_bias_x_m_per_s2"] == setup.arrays.truth.sigma[6]
    assert s["init_att_z_rad"] == pytest.approx(high.initial_error.attitude)
    lvlh = np.sqrt(np.diag(high.initial_covariance_lvlh("truth")))
    got = [s[n] for n, _ in DRAW_COLUMNS[:6]]
    np.testing.assert_allclose(got, lvlh, rtol=1e-9)
    # the value map reproduces the values from the normals
    d = run_draws(setup, 2, SEED)
    np.testing.assert_array_equal(value_map(setup) @ d.normals, d.values)


def test_record_and_file_hold_every_runs_draws(setup, campaign):
    summary = json.load(open(os.path.join(campaign, cp.SUMMARY)))
    entry = summary["dispersions"]
    assert entry["file"] == cp.DISPERSIONS and entry["runs"] == 5
    frame = read_dispersions(os.path.join(campaign, cp.DISPERSIONS), entry["sha256"])
    assert list(frame.columns) == ["run", "status"] + [n for n, _ in DRAW_COLUMNS]
    assert frame["run"].tolist() == [0, 1, 2, 3, 4] and (frame["status"] == 0).all()
    assert frame.attrs["units"]["thrust_bias_x_m_per_s2"] == "m/s^2"
    assert frame.attrs["campaign"]["root_seed"] == SEED
    assert frame.attrs["sigmas"] == pytest.approx(draw_sigmas(setup))
    plain = pd.read_parquet(os.path.join(campaign, cp.DISPERSIONS))  # any reader
    pd.testing.assert_frame_equal(plain, frame, check_like=False)
    for k in range(5):
        rec = json.load(open(cp.run_paths(campaign, k)[1]))
        expect = run_draws(setup, k, SEED).as_dict()
        assert rec["draws"] == expect  # JSON floats read back exactly
        assert frame.loc[k, list(expect)].tolist() == list(expect.values())
    # beside the results: one merge on the run
    res = cp.load_results(campaign, ["run", "t", "disp_dr"])
    first = res[res["t"] == 0.0].merge(frame, on="run")
    np.testing.assert_allclose(first["disp_dr"], first["init_pos_downrange_m"], rtol=1e-8)


def test_file_covers_the_runs_stored_before(high, setup, tmp_path):
    out = str(tmp_path)
    cp.run_campaign(high, out, SEED, only=[4], executor=SerialExecutor(), t_end=T_END,
                    progress=False)
    cp.run_campaign(high, out, SEED, only=[1], executor=SerialExecutor(), t_end=T_END,
                    progress=False)
    frame = read_dispersions(os.path.join(out, cp.DISPERSIONS))
    assert frame["run"].tolist() == [1, 4]
    assert frame.loc[1, "gyro_bias_x_rad_per_s"] == run_draws(setup, 4, SEED).as_dict()[
        "gyro_bias_x_rad_per_s"]


def test_damaged_file_is_refused(campaign, tmp_path):
    src = os.path.join(campaign, cp.DISPERSIONS)
    digest = json.load(open(os.path.join(campaign, cp.SUMMARY)))["dispersions"]["sha256"]
    bad = tmp_path / cp.DISPERSIONS
    data = bytearray(open(src, "rb").read())
    data[len(data) // 2] ^= 0xFF
    bad.write_bytes(bytes(data))
    with pytest.raises(cp.CampaignError, match="sha256"):
        read_dispersions(str(bad), digest)


# ---------------------------------------------------------------- what drives the landing error
def _synthetic(n=200, seed=3):
    """Draws of which the second drives the landing error along crosstrack."""
    rng = np.random.default_rng(seed)
    draws = pd.DataFrame({"a_m": rng.standard_normal(n), "b_rad": 1e-4 * rng.standard_normal(n),
                          "off_m": np.zeros(n), "c_m": rng.standard_normal(n)})
    nav = 0.3 * rng.standard_normal((n, 3))
    nav[:, 1] += 2e4 * draws["b_rad"]
    disp = 0.3 * rng.standard_normal((n, 3))
    disp[:, 2] -= 0.8 * draws["c_m"]
    runs = np.arange(n) + 100
    return draws, runs, nav, disp


def test_drivers_rank_the_draws_that_move_the_landing_error():
    from scipy.stats import spearmanr

    from validation.drivers import drivers, noise_level, spearman

    draws, runs, nav, disp = _synthetic()
    d = drivers(draws, runs, nav, disp, units={"a_m": "m", "b_rad": "rad", "c_m": "m"},
                sigmas={"a_m": 1.0, "b_rad": 1e-4, "c_m": 1.0}, top=2, worst=3)
    t = d.table
    assert list(t["parameter"]) == ["b_rad", "c_m"]  # the constant draw is left out
    assert t.loc[0, "axis_nav"] == "crosstrack" and t.loc[0, "rho_nav"] > 0.9
    assert t.loc[1, "axis_disp"] == "altitude" and t.loc[1, "rho_disp"] < -0.8
    assert t.loc[0, "unit"] == "rad" and t.loc[1, "sigma"] == 1.0
    assert d.threshold == noise_level(200) == pytest.approx(2 / np.sqrt(200))
    rho = spearman(draws[["a_m"]], nav[:, :1])[0, 0]
    assert rho == pytest.approx(spearmanr(draws["a_m"], nav[:, 0])[0], rel=1e-12)
    # the worst runs: the largest landing navigation errors, and their draws
    norm = np.linalg.norm(nav, axis=1)
    assert [r for r, _ in d.worst] == list(runs[np.argsort(-norm)[:3]])
    k = int(np.argmax(norm))
    assert t.loc[0, f"run {runs[k]}"] == draws.loc[k, "b_rad"]
    with pytest.raises(ValueError, match="one each per run"):
        drivers(draws, runs[:-1], nav, disp)


def test_drivers_section_states_the_correlation_and_its_noise_level():
    from validation.drivers import drivers, drivers_sections

    draws, runs, nav, disp = _synthetic(n=25)
    items = drivers_sections(drivers(draws, runs, nav, disp), t_landing=600.0)
    assert items[0] == ("h2", "What drives the landing error")
    text = " ".join(str(x) for _, x in items)
    assert "Spearman" in text and "2/sqrt(N) = 0.40" in text and "N = 25" in text
    header, rows = next(x for kind, x in items if kind == "table")
    assert header[:5] == ("rank", "draw", "unit", "rho nav error", "rho dispersion")
    assert len(header) == 6 + 3 and len(rows) == 3  # three varying draws
    assert ("figure", "landing_drivers") in items


@pytest.fixture(scope="module")
def validated(high, tmp_path_factory):
    """A small validation (12 runs over 60 s) with its figures as SVG."""
    from validation.harness import validate

    out = tmp_path_factory.mktemp("validate")
    comp, summary, paths = validate(high, str(out), 12, SEED, executor=SerialExecutor(),
                                    t_end=T_END, progress=False, figure_format="svg")
    return out, comp, paths


def test_validation_writes_the_draws_beside_the_landing_errors(validated, setup):
    from validation.drivers import LANDING_COLUMNS

    out, comp, paths = validated
    assert paths["dispersions.parquet"] == os.path.join(str(out), cp.DISPERSIONS)
    frame = pd.read_parquet(out / cp.DISPERSIONS)
    assert frame["run"].tolist() == list(range(12))
    assert list(frame.columns) == ["run", "status", *(n for n, _ in DRAW_COLUMNS),
                                   *LANDING_COLUMNS]
    import pyarrow.parquet as pq

    units = json.loads(pq.read_schema(out / cp.DISPERSIONS).metadata[b"lunarnav.units"])
    assert units["landing_nav_pos_error_m"] == "m" and units["init_att_x_rad"] == "rad"
    assert frame.loc[9, "site_north_m"] == run_draws(setup, 9, SEED).as_dict()["site_north_m"]
    # the landing errors are the comparison's samples at landing
    res = cp.load_results(str(out / "mc"), ["run", "t", "err_dr", "disp_alt"])
    last = res[res["t"] == comp.checkpoints["landing"].time].set_index("run")
    np.testing.assert_array_equal(frame["landing_nav_pos_downrange_m"], last["err_dr"])
    np.testing.assert_array_equal(frame["landing_disp_pos_altitude_m"], last["disp_alt"])


def test_report_shows_the_drivers_and_embeds_svg_figures(validated):
    import re

    out, _, paths = validated
    md = (out / "report.md").read_text()
    assert "## What drives the landing error" in md
    section = md.split("## What drives the landing error")[1].split("## Plots")[0]
    assert "| rank | draw | unit | rho nav error |" in section
    assert "2/sqrt(N) = 0.58" in section  # N = 12
    assert "(landing_drivers.svg)" in section
    figures = sorted(p.name for p in out.iterdir() if p.suffix in (".png", ".svg", ".pdf"))
    assert figures and all(n.endswith(".svg") for n in figures)
    assert "landing_drivers.svg" in figures and "sigma_ratio.svg" in figures
    assert all((out / n).read_bytes().lstrip().startswith(b"<?xml") for n in figures)
    h = (out / "report.html").read_text()
    srcs = re.findall(r'<img[^>]*\ssrc="([^"]*)"', h)
    assert len(srcs) == len(figures)
    assert all(s.startswith("data:image/svg+xml;base64,") for s in srcs)
    for n in figures:  # each figure named with its extension beside it
        assert f"({n})</figcaption>" in h
    assert h.index("What drives the landing error") < h.index("(landing_drivers.svg)") \
        < h.index("<h2>Plots</h2>")
    assert "href=" not in h and 'src="http' not in h
    assert set(paths) >= set(figures)


def test_drivers_refuse_a_damaged_campaign_file_in_the_report(validated, tmp_path):
    import shutil

    from validation.drivers import landing_drivers

    out, _, _ = validated
    mc = tmp_path / "mc"
    mc.mkdir()
    shutil.copy(out / "mc" / cp.SUMMARY, mc)
    data = bytearray((out / "mc" / cp.DISPERSIONS).read_bytes())
    (mc / cp.DISPERSIONS).write_bytes(bytes(data))
    nav = np.zeros((2, 3))
    sections, figures, path = landing_drivers(str(mc), str(tmp_path), [0, 1], nav, nav)
    assert path == str(tmp_path / cp.DISPERSIONS) and figures
    with pytest.raises(ValueError, match=r"lacks compared runs \[40\]"):
        landing_drivers(str(mc), str(tmp_path), [0, 40], nav, nav)
    data[len(data) // 3] ^= 0x01
    (mc / cp.DISPERSIONS).write_bytes(bytes(data))
    sections, figures, path = landing_drivers(str(mc), str(tmp_path / "x"), [0, 1], nav, nav)
    assert sections[0] == ("h2", "What drives the landing error") and not figures
    assert sections[1][1].startswith("not shown: ") and "sha256" in sections[1][1]
    assert path is None and not (tmp_path / "x").exists()


# ---------------------------------------------------------------- --figure-format
def _figure():
    from matplotlib.figure import Figure

    fig = Figure(figsize=(3, 2))
    fig.add_subplot().plot([0, 1, 3])
    return fig


@pytest.mark.parametrize("fmt, magic", [("png", b"\x89PNG"), ("svg", b"<?xml"),
                                        ("pdf", b"%PDF")])
def test_figures_in_each_format_are_reproducible(fmt, magic, tmp_path):
    from lunarnav.io import figure_bytes, save_figure

    a = figure_bytes(_figure(), fmt)
    assert a.startswith(magic) and a == figure_bytes(_figure(), fmt)  # no date, no chance
    p = save_figure(_figure(), tmp_path / f"f.{fmt}")
    assert p.read_bytes() == a


def test_unknown_figure_format_is_refused(tmp_path):
    from lunarnav.io import figure_bytes, save_figure

    with pytest.raises(ValueError, match="not 'jpg'"):
        save_figure(_figure(), tmp_path / "f.jpg")
    with pytest.raises(ValueError, match="expected one of png, svg, pdf"):
        figure_bytes(_figure(), "eps")
    assert not list(tmp_path.iterdir())


#: every command that writes figures
FIGURE_COMMANDS = [["trajectory"], ["lincov"], ["budget"], ["sweep"], ["validate"],
                   ["study", "error-sources"], ["study", "sensor-config"],
                   ["study", "trn-requirements"], ["study", "trn-check"],
                   ["study", "paper-comparison"]]


@pytest.mark.parametrize("cmd", FIGURE_COMMANDS, ids=" ".join)
def test_every_figure_command_takes_figure_format(cmd, capsys):
    from lunarnav_cli.main import build_parser, parse_args

    parser = build_parser()
    required = {"trn-check": ["--trajectory", "high", "--type", "position", "--region", "V",
                              "--schedule", "start"]}.get(cmd[-1], ["--scenario", "high"])
    argv = cmd + (required if cmd != ["study", "trn-requirements"] else [])
    assert parse_args(parser, argv).figure_format == "png"
    assert parse_args(parser, argv + ["--figure-format", "svg"]).figure_format == "svg"
    with pytest.raises(SystemExit) as exc:
        parse_args(parser, argv + ["--figure-format", "jpg"])
    assert exc.value.code == 2
    assert "--figure-format: invalid choice: 'jpg'" in capsys.readouterr().err


def test_trajectory_writes_its_figure_in_the_chosen_format(tmp_path, capsys):
    from lunarnav_cli.main import main

    assert main(["trajectory", "--scenario", "high", "--figure-format", "pdf",
                 "--out", str(tmp_path)]) == 0
    assert (tmp_path / "altitude_range.pdf").read_bytes().startswith(b"%PDF")
    assert not (tmp_path / "altitude_range.png").exists()
    assert "altitude_range.pdf" in capsys.readouterr().out


def _comparison(n=40, seed=5):
    """A synthetic comparison (LinCov sigmas, Monte Carlo samples drawn from them)."""
    from validation.compare import HEADLINE, build_comparison

    times = np.arange(0.0, 301.0, 10.0)
    cps = {"pdi": 100.0, "braking_end": 200.0, "landing": 300.0}
    rng = np.random.default_rng(seed)
    lc = {name: np.full(times.size, 10.0) for names in HEADLINE.values() for name in names}
    mc = {name: rng.standard_normal((n, times.size)) * s for name, s in lc.items()}
    return build_comparison(mc, lc, times, cps), mc


@pytest.mark.parametrize("fmt, mime, tag", [
    ("svg", "image/svg+xml", "img"),
    pytest.param("pdf", "application/pdf", "object", marks=pytest.mark.slow)])  # CI: slow stage
def test_report_figures_in_the_chosen_format(fmt, mime, tag, tmp_path):
    import re

    from validation.report import write_report

    c, mc = _comparison()
    paths = write_report(c, tmp_path, {"root_seed": 1}, mc_runs_for_plots=mc,
                         figure_format=fmt)
    figures = sorted(p.name for p in tmp_path.iterdir() if p.suffix in (".png", ".svg", ".pdf"))
    assert "sigma_ratio." + fmt in figures and all(n.endswith("." + fmt) for n in figures)
    assert set(figures) <= set(paths)
    md = (tmp_path / "report.md").read_text()
    assert all(f"]({n})" in md for n in figures) and ".png" not in md
    h = (tmp_path / "report.html").read_text()
    attr = "src" if tag == "img" else "data"
    uris = re.findall(rf'<{tag}[^>]*\s{attr}="([^"]*)"', h)
    assert len(uris) == len(figures) and all(u.startswith(f"data:{mime};base64,") for u in uris)
    assert all(f"({n})</figcaption>" in h for n in figures)
    assert "href=" not in h and "image/png" not in h
    with pytest.raises(ValueError, match="figure_format 'jpg'"):
        write_report(c, tmp_path / "bad", {"root_seed": 1}, figure_format="jpg")
    # written again as PNG: the figures of the other format go, nothing else does
    (tmp_path / "notes.svg").write_text("mine")
    write_report(c, tmp_path, {"root_seed": 1}, mc_runs_for_plots=mc)
    again = sorted(p.name for p in tmp_path.iterdir() if p.suffix in (".png", ".svg", ".pdf"))
    assert again == sorted([n[:-3] + "png" for n in figures] + ["notes.svg"])


def test_the_family_level_keeps_chance_drivers_out():
    """With every draw independent of the landing error, a campaign shows a driver (|rho|
    above the family level of its correlations) with probability at most 5 %: measured
    over 300 campaigns of 20 runs, 40 draws and 6 targets, the rate stays within the
    binomial 99 % bound of 5 %; the driver of the synthetic case is shown at 200 runs."""
    from validation.drivers import drivers, family_level, spearman

    rng = np.random.default_rng(11)
    n, p, campaigns = 20, 40, 300
    level = family_level(n, 6 * p)
    hits = 0
    for _ in range(campaigns):
        x = rng.standard_normal((n, p))
        y = rng.standard_normal((n, 6))
        hits += bool(np.any(np.abs(spearman(x, y)) > level))
    assert hits / campaigns <= 0.05 + 2.576 * np.sqrt(0.05 * 0.95 / campaigns)
    draws, runs, nav, disp = _synthetic()
    d = drivers(draws, runs, nav, disp)
    assert d.tests == 6 * 3 and d.table.loc[0, "rho_nav"] > d.shown > d.threshold
