"""The sensor declarations (lunarnav.sensors) and the tables derived from them."""

import dataclasses

import numpy as np
import pytest

from flight_sw import schedule
from lunarnav import model_arrays, provenance, sensors, sources, states
from lunarnav.models import measurements as meas
from lunarnav.scenario import ScenarioError, load_scenario
from lunarnav.scenario.schema import FilterNoiseScale, SensorsConfig, SourcesConfig
from lunarnav.sensors import ErrorBlock, Sensor

PAPER = ("star_camera", "altimeter", "velocimeter", "trn_position", "trn_angles")


def test_the_paper_sensors_are_declared_and_found():
    assert tuple(s.name for s in sensors.SENSORS) == PAPER
    assert [s.code for s in sensors.SENSORS] == list(range(len(PAPER)))
    # paper Table 1: velocimeter, position TRN, angles TRN, star camera, altimeter blocks
    assert [s.prefix for s in sensors.LAYOUT_ORDER] == ["vel", "trnpos", "trnang", "starcam",
                                                       "alt"]


def test_the_shared_tables_follow_from_the_declarations():
    assert schedule.SENSORS == tuple(s.name for s in sensors.SENSORS)
    assert schedule.MEAS_DIM == (3, 1, 3, 3, 2)
    assert schedule.MAX_ROWS == 3
    for s in sensors.SENSORS:
        assert schedule.SENSORS[s.code] == s.name
        assert states.PARAM_GROUPS[s.prefix] == s.block_names
        assert sum(states.TRUTH.index(b).size for b in s.block_names) \
            == sum(b.size for b in s.blocks)
        assert sources.SOURCES[s.source]["init"] == (s.prefix,)
        assert sources.SOURCES[s.noise_source] == {"sensors": (s.name,)}
        assert sources.SENSOR_SOURCE[s.name] == s.source
        assert sources.PARAM_SOURCE[s.prefix] == s.source
        for breakdown, group in s.budget.items():
            assert s.source in sources.GROUPS[breakdown][group]
            assert s.noise_source in sources.GROUPS[breakdown][group]
        assert (s.name in model_arrays.MOUNTED_SENSORS) == s.mounted
    assert states.N_PARAM == 63 and states.TRUTH.size == 84
    # every source sits in exactly one group of each breakdown
    for groups in sources.GROUPS.values():
        members = [x for g in groups.values() for x in g]
        assert sorted(members) == sorted(sources.SOURCES)


def test_the_scenario_reads_each_sensor_s_sigmas_noise_and_mount_from_its_declaration():
    sc = load_scenario("high")
    sigma, tau = sc.param_sigma_tau()
    for s in sensors.SENSORS:
        cfg = getattr(sc.sensors, s.name)
        for b in s.blocks:
            k = states.param_offset(b.name)
            np.testing.assert_array_equal(sigma[k:k + b.size],
                                          np.broadcast_to(getattr(cfg, b.sigma), (b.size,)))
            if b.tau is None:
                assert np.all(np.isnan(tau[k:k + b.size]))
            else:
                assert np.all(tau[k:k + b.size] == getattr(cfg, b.tau))
        if s.noise is None:
            with pytest.raises(ValueError, match="pass altitude="):
                sc.measurement_noise(s.name)
            assert sc.measurement_noise(s.name, altitude=1e3).shape == (s.rows,)
        else:
            assert sc.measurement_noise(s.name).shape == (s.rows,)
        if s.mounted:
            assert sc.mount_dcm(s.name).shape == (3, 3)
        else:
            with pytest.raises(ValueError, match="has no sensor frame"):
                sc.mount_dcm(s.name)
    with pytest.raises(ValueError, match="unknown sensor 'lidar'; known: star_camera, altimeter"):
        sc.measurement_noise("lidar")


def test_each_declared_rows_function_is_the_engines_one():
    truth, nav = sensors.declared("altimeter").rows_functions()
    assert truth is meas.altimeter_truth_rows and nav is meas.altimeter_nav_rows
    for s in sensors.SENSORS:
        t, n = s.rows_functions()
        assert callable(t) and callable(n)


@dataclasses.dataclass(frozen=True)
class _LidarConfig:
    enabled: bool
    rate: float
    min_altitude: float
    max_altitude: float
    mount_rotvec: tuple
    scale_factor: float
    tau: float
    noise: float


@dataclasses.dataclass(frozen=True)
class _NoMount:
    enabled: bool
    rate: float
    min_altitude: float
    max_altitude: float
    scale_factor: float
    tau: float
    noise: float


def _lidar(**kw):
    base = dict(config=_LidarConfig, name="lidar", code=5, layout=5, rows=3, unit="m",
                prefix="lidar", blocks=(ErrorBlock("lidar_f", 3, "scale_factor", "tau"),),
                source="lidar", noise_source="lidar_noise", schedule="altitude_band",
                mounted=True, noise="noise",
                budget={"inertial": "instruments", "trn": "inertial_instruments"},
                rows_model="x:y", rows_args=lambda c: (c.mount("lidar"), c.omega))
    base.update(kw)
    return Sensor(**base)


@pytest.mark.parametrize("kw, message", [
    (dict(schedule="hourly"), "schedule 'hourly' is not one of periodic"),
    (dict(rows=0), "rows must be at least 1"),
    (dict(blocks=(ErrorBlock("beam_f", 3, "s", "t"),)), "must start with its prefix 'lidar'"),
    (dict(blocks=(ErrorBlock("lidar_f", 2, "s", "t"),)), "has 2 components"),
    (dict(budget={"inertial": "instruments"}), "budget must name a group for each of"),
    (dict(budget={"inertial": "gravity", "trn": "trn_instrument"}),
     "budget group 'gravity' of 'inertial' is not one of instruments, map_and_trn"),
    (dict(config=dict), "config must be the dataclass of its scenario section"),
    (dict(rows_args=None), "rows_args must be a function of a rows context"),
    (dict(config=_NoMount), r"its section \(_NoMount\) lacks mount_rotvec"),
    (dict(noise="noise_m_per_s"), r"lacks noise_m_per_s"),
])
def test_a_malformed_declaration_is_refused_naming_the_sensor_and_field(kw, message):
    with pytest.raises(ValueError, match=message) as err:
        _lidar(**kw)
    assert "sensor 'lidar'" in str(err.value)


def test_the_set_of_sensors_is_checked_as_a_whole():
    assert sensors.check(list(sensors.SENSORS) + [_lidar()])[-1].name == "lidar"
    with pytest.raises(ValueError, match=r"sensor codes must be 0\.\.5, once each"):
        sensors.check(list(sensors.SENSORS) + [_lidar(code=7)])
    with pytest.raises(ValueError, match=r"sensor layouts must be 0\.\.5"):
        sensors.check(list(sensors.SENSORS) + [_lidar(layout=2)])
    with pytest.raises(ValueError, match="two sensors declare the source 'starcam'"):
        sensors.check(list(sensors.SENSORS) + [_lidar(source="starcam")])
    alt = dataclasses.replace(sensors.declared("altimeter"), code=5, layout=5)
    with pytest.raises(ValueError, match="two sensors declare the name 'altimeter'"):
        sensors.check(list(sensors.SENSORS) + [alt])


def test_a_new_sensor_module_is_part_of_every_kernel_s_code_identity(tmp_path):
    """The package finds its modules at import: the cache key of a kernel that reaches the
    layout must cover every module in the folder, the one just added included."""
    root = provenance.module_files()
    reach = provenance.reachable_modules("lunarnav.states", root)
    assert {f"lunarnav.sensors.{n}" for n in PAPER} <= reach
    assert "lunarnav.sensors.base" in reach
    # a module added to the folder is reached too (a copy of the package, one module more)
    pkg = tmp_path / "lunarnav" / "sensors"
    pkg.mkdir(parents=True)
    (tmp_path / "lunarnav" / "__init__.py").write_text("")
    init = sensors.__file__
    (pkg / "__init__.py").write_text(open(init, encoding="utf-8").read())
    (pkg / "lidar.py").write_text("SENSOR = None\n")
    modules = {"lunarnav": str(tmp_path / "lunarnav" / "__init__.py"),
               "lunarnav.sensors": str(pkg / "__init__.py"),
               "lunarnav.sensors.lidar": str(pkg / "lidar.py")}
    assert "lunarnav.sensors.lidar" in provenance.imported_modules(
        "lunarnav.sensors", modules["lunarnav.sensors"], modules)


def test_the_scenario_schema_takes_each_sensor_s_section_from_its_module():
    sections = {f.name: f.type for f in dataclasses.fields(SensorsConfig)}
    assert list(sections) == ["accelerometer", "gyro"] + list(PAPER)
    for s in sensors.SENSORS:
        assert sections[s.name] is s.config
        assert s.config.__module__ == f"lunarnav.sensors.{s.name}"
    assert [f.name for f in dataclasses.fields(FilterNoiseScale)] == list(PAPER)
    switches = [f.name for f in dataclasses.fields(SourcesConfig)]
    assert all(s.source in switches for s in sensors.SENSORS)
    assert sorted(switches) == sorted(n for n in sources.SOURCES if not n.endswith("_noise"))


def test_a_sensor_s_own_consistency_check_names_its_key():
    with pytest.raises(ScenarioError, match=r"sensors\.altimeter\.noise_m: expected 3 values"):
        load_scenario("high").with_overrides({"sensors.altimeter.noise_m": [1.0, 2.0]})
