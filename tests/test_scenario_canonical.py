"""Every shipped scenario and a few override cases load to exactly the recorded values.

``tests/data/scenario_canonical.json`` holds, per case, ``dataclasses.asdict`` of the loaded
:class:`~lunarnav.scenario.Scenario` (its raw written values, resolved entries and content
hash included) with every float as ``float.hex``, tuples tagged, and the source path relative
to the shipped-scenario folder. Regenerate it (only when a value is meant to change) with
``python tests/test_scenario_canonical.py``.
"""

import dataclasses
import json
import math
import os
from pathlib import Path

import pytest

from lunarnav.scenario import available_scenarios, load_scenario
from lunarnav_cli._common import apply_sets

DATA = Path(__file__).resolve().parent / "data" / "scenario_canonical.json"

#: name -> (base scenario, overrides through ``with_overrides``, ``--set`` items)
OVERRIDE_CASES = {
    "high+altimeter120": ("high", {"sensors.altimeter.max_altitude_km": 120}, ()),
    "high+trn_III_30s": ("high", {"trn.region": "III", "sensors.trn_angles.enabled": True,
                                  "trn.schedule": "30s"}, ()),
    "high+filter_overrides": ("high", {"filter.overrides": {"sensors.gyro.bias_deg_per_h": 0.04,
                                                            "initial_error.set": "high"},
                                       "filter.noise_scale.velocimeter": 4.0,
                                       "filter.process_noise_scale": 2.0}, ()),
    "low+inf_gravity_distance": ("low", {"environment.gravity.correlation_distance_km": math.inf,
                                         "sources.gyro.scale": 2.0}, ()),
    "low-paper+set": ("low-paper", {}, ("sensors.altimeter.max_altitude_km=2",
                                        'trn.schedule="30s"', "initial_error.set=low")),
}


def _case(name):
    if name in OVERRIDE_CASES:
        base, overrides, sets = OVERRIDE_CASES[name]
        s = load_scenario(base)
        if overrides:
            s = s.with_overrides(overrides)
        return apply_sets(s, list(sets))
    return load_scenario(name)


def canonical(obj):
    """JSON-ready, exact: floats as ``float.hex``, tuples tagged, dicts keep their order."""
    if isinstance(obj, bool) or obj is None or isinstance(obj, (int, str)):
        return obj
    if isinstance(obj, float):
        return "float:" + obj.hex()
    if isinstance(obj, tuple):
        return {"tuple": [canonical(x) for x in obj]}
    if isinstance(obj, list):
        return [canonical(x) for x in obj]
    if isinstance(obj, dict):
        return {"dict": [[k, canonical(v)] for k, v in obj.items()]}
    raise TypeError(f"no canonical form for {type(obj).__name__}")


def dump(scenario):
    """The canonical form of one loaded scenario."""
    d = dataclasses.asdict(scenario)
    d["source_path"] = os.path.basename(d["source_path"])
    for key in ("nominal_file", "nominal_sha256"):  # no case flies a [nominal] file
        if d[key] is None:
            del d[key]
    return canonical(d)


def cases():
    return sorted(available_scenarios()) + sorted(OVERRIDE_CASES)


def test_recorded_cases_cover_every_shipped_scenario():
    recorded = json.loads(DATA.read_text())
    assert sorted(recorded) == sorted(cases())


@pytest.mark.parametrize("name", cases())
def test_loads_to_the_recorded_values(name):
    recorded = json.loads(DATA.read_text())[name]
    assert dump(_case(name)) == recorded


if __name__ == "__main__":
    DATA.write_text("{\n" + ",\n".join(f"{json.dumps(n)}: {json.dumps(dump(_case(n)), separators=(',', ':'))}"
                                       for n in cases()) + "\n}\n")
