"""A full, commented scenario file to start from, and the differences between two scenarios.

:func:`scenario_template` writes every key of a scenario in its written units, each under a
comment giving its meaning, unit, allowed values and source (the text of the JSON Schema
descriptions, :mod:`.docs`, from the field declarations of :mod:`.schema`). The file has
no ``base``: it loads as is into a scenario equal to the one it was written from (same
``content_hash``; tests check it for every shipped scenario). ``lunarnav scenario init``
writes it.

:func:`scenario_diff` lists the written keys whose values differ between two scenarios
(``lunarnav scenario diff``).
"""

import math

from .docs import _describe, _written
from .load import Scenario
from lunarnav.config_fields import keys

_RULE = "# " + "-" * 78


def _toml_key(k):
    """A bare TOML key, or a quoted one (the dotted keys of ``filter.overrides``)."""
    return k if k.replace("_", "").replace("-", "").isalnum() and k.isascii() else _written(k)


def _comment(text):
    return [f"# {line}" if line else "#" for line in text.splitlines()]


def _table(cls, raw, path, lines):
    """Append table ``path`` (dataclass ``cls``, written content ``raw``) and its sub-tables."""
    own = [k for k in keys(cls) if k.kind not in ("table", "map", "overrides")]
    if path:
        doc = (cls.__doc__ or "").split("\n\n")[0].split("\n")[0].strip()
        lines += ["", _RULE, f"[{path}]" + (f"  # {doc}" if doc else "")]
    for k in own:
        lines += _comment(_describe(k))
        lines.append(f"{k.key} = {_written(raw[k.key])}")
    for k in keys(cls):
        sub = f"{path}.{k.key}" if path else k.key
        if k.kind == "table":
            _table(k.item, raw[k.key], sub, lines)
        elif k.kind == "map":
            for name, table in raw[k.key].items():
                _table(k.item, table, f"{sub}.{_toml_key(name)}", lines)
        elif k.kind == "overrides":
            lines += ["", _RULE, f"[{sub}]"]
            lines += _comment(_describe(k))
            lines += _comment('e.g. "sensors.gyro.bias_deg_per_h" = 0.03')
            for dotted, value in raw.get(k.key, {}).items():
                lines.append(f"{_toml_key(dotted)} = {_written(value)}")


def scenario_template(scenario):
    """The text of a full scenario file equal to ``scenario``, every key commented.

    Parameters
    ----------
    scenario : Scenario (a ``base`` chain is resolved: the file holds every key)

    Returns
    -------
    str, TOML: each key in the written units of its name (``max_altitude_km = 120.0``),
    under a comment ``meaning [unit (written -> SI); allowed values] (source)``; loading it
    gives a scenario with the same ``content_hash``.
    """
    lines = _comment(
        f"Scenario {scenario.name!r}, every key written out (content sha256 "
        f"{scenario.content_hash[:16]}...).\n"
        "Units are in the key names; error magnitudes are 1-sigma unless the key says "
        "3sigma;\ntau = inf means a random constant. Above each key: its meaning, [unit "
        "(written -> SI); allowed\nvalues] and (source). docs/scenarios.md describes every "
        "key.")
    lines.append("")
    _table(Scenario, scenario._raw, "", lines)
    if scenario.nominal_file is not None:
        lines += [""] + _comment("the nominal trajectory flown instead of one built from "
                                 "[trajectory] (docs/own_lander.md)\nand its sha256, checked "
                                 "when it is read")
        lines += ["[nominal]", f"file = {_written(scenario.nominal_file)}",
                  f"sha256 = {_written(scenario.nominal_sha256)}"]
    return "\n".join(lines) + "\n"


def _equal(a, b):
    """Written values equal as values (``120`` and ``120.0`` are; ``1`` and ``true`` not)."""
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(_equal(x, y) for x, y in zip(a, b))
    if isinstance(a, bool) or isinstance(b, bool):
        return type(a) is type(b) and a == b
    if isinstance(a, (int, float)) and isinstance(b, (int, float)):
        return a == b or (math.isnan(a) and math.isnan(b))
    return type(a) is type(b) and a == b


def scenario_diff(a, b):
    """The written keys whose values differ between scenarios ``a`` and ``b``.

    Returns a list of ``(key, value in a, value in b, unit)``, keys as written in the file
    (``sensors.altimeter.max_altitude_km``), values in the file's own units (None where
    the key exists in one scenario only: a named initial-error set, a filter override),
    in the order of ``a``'s keys then ``b``'s others. The name and description count, and
    so does the nominal trajectory flown (``nominal.sha256``, absent for a built one).
    """
    ra = {r[3]: (r[4], r[5]) for r in a.table_rows()}
    rb = {r[3]: (r[4], r[5]) for r in b.table_rows()}
    for sc, rows in ((a, ra), (b, rb)):  # the nominal flown: its content identifies it
        if sc.nominal_file is not None:
            rows["nominal.sha256"] = (sc.nominal_sha256, "")
    out = []
    for key in list(ra) + [k for k in rb if k not in ra]:
        va, ua = ra.get(key, (None, ""))
        vb, ub = rb.get(key, (None, ""))
        if va is None or vb is None or not _equal(va, vb):
            out.append((key, va, vb, ua or ub))
    return out


def diff_lines(diff):
    """:func:`scenario_diff` as text lines ``key: a -> b`` (``(absent)`` for a missing key)."""
    def text(v):
        return "(absent)" if v is None else _written(list(v) if isinstance(v, tuple) else v)

    return [f"{key}: {text(va)} -> {text(vb)}" for key, va, vb, _ in diff]
