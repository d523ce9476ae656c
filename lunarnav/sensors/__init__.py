"""The measurement sensors, one module each, and the tables derived from their declarations.

Every module of this package other than :mod:`~lunarnav.sensors.base` declares one sensor
(``SENSOR``, a :class:`~lunarnav.sensors.base.Sensor`); the package finds them in its
folder, so a new sensor is a new module here. The tables below (and, from them, the
state layout, the error sources, the schedule and the scenario's sigmas, noises and
mounts) follow from the declarations.
"""
# lunarnav: this package imports every module in its folder (the code identity follows)

import importlib
import pkgutil

from lunarnav.sensors.base import BUDGET_GROUPS, SCHEDULES, ErrorBlock, Sensor

__all__ = ["BUDGET_GROUPS", "SCHEDULES", "ErrorBlock", "Sensor", "SENSORS", "BY_NAME",
           "LAYOUT_ORDER", "declared"]


def _discover():
    found = []
    for info in sorted(pkgutil.iter_modules(__path__), key=lambda m: m.name):
        if info.name == "base" or info.name.startswith("_"):
            continue
        mod = importlib.import_module(f"{__name__}.{info.name}")
        sensor = getattr(mod, "SENSOR", None)
        if not isinstance(sensor, Sensor):
            raise TypeError(f"{mod.__name__} declares no SENSOR (a lunarnav.sensors.Sensor)")
        if sensor.name != info.name:
            raise ValueError(f"{mod.__name__} declares the sensor {sensor.name!r}: a sensor's "
                             "module is named after it")
        found.append(sensor)
    return check(found)


def check(sensors):
    """``sensors`` in code order, after checking that their codes are 0..n-1, their layout
    positions a permutation of them, and their names, prefixes, blocks and sources
    unique."""
    sensors = sorted(sensors, key=lambda s: s.code)
    n = len(sensors)
    for what in ("code", "layout"):
        got = sorted(getattr(s, what) for s in sensors)
        if got != list(range(n)):
            raise ValueError(f"sensor {what}s must be 0..{n - 1}, once each; got {got}")
    for what, values in (("name", [s.name for s in sensors]),
                         ("prefix", [s.prefix for s in sensors]),
                         ("error block", [b for s in sensors for b in s.block_names]),
                         ("source", [x for s in sensors for x in (s.source, s.noise_source)])):
        seen = set()
        for v in values:
            if v in seen:
                raise ValueError(f"two sensors declare the {what} {v!r}")
            seen.add(v)
    return tuple(sensors)


#: The declared sensors, in code order (their processing order within one tick).
SENSORS = _discover()
#: Sensor name -> declaration.
BY_NAME = {s.name: s for s in SENSORS}
#: The sensors in the order of their error blocks in the state layout.
LAYOUT_ORDER = tuple(sorted(SENSORS, key=lambda s: s.layout))


def declared(name):
    """The declaration of sensor ``name`` (a clear error naming the known ones otherwise)."""
    try:
        return BY_NAME[name]
    except KeyError:
        raise ValueError(f"unknown sensor {name!r}; known: {', '.join(BY_NAME)}") from None
