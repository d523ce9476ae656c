"""The scenario schema as data, as the Markdown key table and as a JSON Schema.

All three are generated from the field declarations of :mod:`lunarnav.scenario.schema`
(the top-level table is :class:`~lunarnav.scenario.load.Scenario`):
:func:`schema_rows` (one dict per key), :func:`scenario_markdown` (the "Every key" table
of ``docs/scenarios.md``, printed by ``lunarnav scenario schema --markdown``) and
:func:`scenario_json_schema` (draft 2020-12, for the file as written, printed by
``lunarnav scenario schema``).
"""

import json

from .load import _MODEL_SECTIONS, _OPERATION_KEYS, Scenario, load_scenario
from lunarnav.config_fields import keys
from .units import si_unit, written_unit

#: What the table of named initial-error sets is called in a key path.
SET_PLACEHOLDER = "<set>"
#: Scenarios whose written values fill the "default" column of the key table.
DEFAULT_SCENARIOS = ("high", "low")

_CHECK_TEXT = {"any": "finite", "pos": "> 0", "nonneg": ">= 0", "tau": "> 0, inf allowed",
               "dist": "> 0, inf allowed", "corr": "[-1, 1]", "frac": "(0, 1]", "unit": "[0, 1]"}


def _join(path, key):
    return f"{path}.{key}" if path else key


def _walk(cls=Scenario, path=""):
    """``(table path, [Key of each value or overrides key])`` of every table, depth first."""
    own = [k for k in keys(cls) if k.kind not in ("table", "map")]
    if own:
        yield path, own
    for k in keys(cls):
        if k.kind == "table":
            yield from _walk(k.item, _join(path, k.key))
        elif k.kind == "map":
            yield from _walk(k.item, _join(_join(path, k.key), SET_PLACEHOLDER))


def schema_rows():
    """Every key of a scenario file: list of dicts (path, kind, n, unit, si_unit, check,
    choices, doc, src, sigma3).

    ``<set>`` stands for the name of an initial-error set; ``filter.overrides`` is a table
    of dotted keys (kind 'table', unit 'as written'). Used by docs and tests.
    """
    rows = []
    for path, ks in _walk():
        for k in ks:
            if k.kind == "overrides":
                unit, si, kind = "as written", "-", "table"
            else:
                unit, si, kind = written_unit(k.unit), si_unit(k.unit), k.kind
            rows.append(dict(path=_join(path, k.key), kind=kind, n=k.n, unit=unit, si_unit=si,
                             check=k.check, choices=k.choices, doc=k.doc, src=k.src,
                             sigma3=k.sigma3))
    return rows


# ===================================================================== text of one key


def _unit_text(k):
    """Unit column: ``km → m``, ``s``, ``1`` (unitless number) or ``-`` (not a number)."""
    if k.kind == "overrides":
        return "as written for that key"
    if k.kind in ("bool", "str", "enum"):
        return "-"
    w, s = written_unit(k.unit), si_unit(k.unit)
    return w if w == s else f"{w} → {s}"


def _check_text(check):
    if isinstance(check, tuple):
        return f"[{check[1]:g}, {check[2]:g}]"
    return _CHECK_TEXT[check]


def _allowed_text(k):
    """Allowed column: the type and the check of one key."""
    if k.kind == "overrides":
        sections = ", ".join(f"`{s}`" for s in _MODEL_SECTIONS)
        refused = ", ".join(f"`{s}`" for s in _OPERATION_KEYS)
        return f"keys of {sections}, as for that key; not {refused}"
    if k.kind == "enum":
        return "one of " + ", ".join(k.choices)
    if k.kind == "vec":
        return f"{k.n} numbers, each {_check_text(k.check)}"
    if k.kind == "list":
        return f"list, each {_check_text(k.check)}"
    text = {"bool": "bool", "str": "string"}.get(k.kind) or _check_text(k.check)
    return text + (f", valid <= {k.valid[0]:g}" if k.valid else "")


def _meaning(k):
    return k.doc + (" (written 3-sigma, stored 1-sigma)" if k.sigma3 else "")


# ===================================================================== Markdown


def _written(v):
    """A value as written in TOML."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_written(x) for x in v) + "]"
    if isinstance(v, dict):
        return "empty" if not v else ", ".join(f"{_written(a)} = {_written(b)}" for a, b in v.items())
    return repr(v)


def _default(raw, path, key):
    """The written value of ``key`` in table ``path`` of one scenario's raw content."""
    parts = path.split(".") if path else []
    if SET_PLACEHOLDER in parts:
        cut = parts.index(SET_PLACEHOLDER)
        sets = _node(raw, parts[:cut])
        rest = ".".join(parts[cut + 1:])
        return "; ".join(f"{name}: {_default(table, rest, key)}" for name, table in sets.items())
    return _written(_node(raw, parts).get(key, {}))


def _node(raw, parts):
    for p in parts:
        raw = raw[p]
    return raw


def _cell(text):
    return str(text).replace("|", "\\|")


def scenario_markdown():
    """The key table of ``docs/scenarios.md``: one section per table of the file."""
    raws = [load_scenario(name)._raw for name in DEFAULT_SCENARIOS]
    head = ("| key | meaning | unit (written → SI) | allowed | default (" + " / ".join(DEFAULT_SCENARIOS)
            + ") | source |\n|---|---|---|---|---|---|")
    out = []
    for path, ks in _walk():
        out += ["", "### Top level" if not path else f"### `[{path}]`", "", head]
        for k in ks:
            values = [_default(raw, path, k.key) for raw in raws]
            default = values[0] if all(v == values[0] for v in values) else " / ".join(values)
            cells = (f"`{_join(path, k.key)}`", _meaning(k), _unit_text(k), _allowed_text(k),
                     default, k.src)
            out.append("| " + " | ".join(_cell(c) for c in cells) + " |")
    return "\n".join(out[1:]) + "\n"


# ===================================================================== JSON Schema


def _describe(k):
    """Meaning, [unit; allowed] and source of one key, for the JSON Schema."""
    unit = _unit_text(k)
    limits = _allowed_text(k) if unit == "-" else f"{unit}; {_allowed_text(k)}"
    return f"{_meaning(k)} [{limits}] ({k.src})"


def _bounds(check):
    """JSON Schema bounds of a number's check (infinities are not JSON: not expressed)."""
    if isinstance(check, tuple):
        return {"minimum": check[1], "maximum": check[2]}
    return {"any": {}, "pos": {"exclusiveMinimum": 0}, "nonneg": {"minimum": 0},
            "tau": {"exclusiveMinimum": 0}, "dist": {"exclusiveMinimum": 0},
            "corr": {"minimum": -1, "maximum": 1}, "frac": {"exclusiveMinimum": 0, "maximum": 1},
            "unit": {"minimum": 0, "maximum": 1}}[check]


def _key_schema(k, defs):
    """The JSON Schema of the value of one key."""
    number = {"type": "number", **_bounds(k.check), **({"maximum": k.valid[0]} if k.valid else {})}
    if k.kind == "table":
        return {"$ref": _table_schema(k.item, defs)}
    if k.kind == "map":
        return {"type": "object", "minProperties": 1, "description": k.doc,
                "additionalProperties": {"$ref": _table_schema(k.item, defs)}}
    if k.kind == "overrides":
        sections = "|".join(_MODEL_SECTIONS)
        return {"type": "object", "description": _describe(k),
                "propertyNames": {"pattern": f"^({sections})(\\.|$)"}}
    schema = {"bool": {"type": "boolean"}, "str": {"type": "string", "pattern": "\\S"},
              "enum": {"enum": list(k.choices)}, "float": number,
              "vec": {"type": "array", "items": number, "minItems": k.n, "maxItems": k.n},
              "list": {"type": "array", "items": number, "minItems": 1}}[k.kind]
    return {**schema, "description": _describe(k)}


def _table_schema(cls, defs):
    """Add the schemas of table ``cls`` (as written, and complete) to ``defs``; its $ref."""
    name = cls.__name__
    if name not in defs:
        defs[name] = {}  # claimed before recursing
        defs[name] = {"type": "object", "description": cls.__doc__.split("\n\n")[0].strip(),
                      "properties": {k.key: _key_schema(k, defs) for k in keys(cls)},
                      "additionalProperties": False}
        defs[name + "-complete"] = _complete(cls)
    return f"#/$defs/{name}"


def _complete(cls):
    """Schema of the keys a file without ``base`` must hold in table ``cls``."""
    subs = {}
    for k in keys(cls):
        if k.kind == "table":
            subs[k.key] = {"$ref": f"#/$defs/{k.item.__name__}-complete"}
        elif k.kind == "map":
            subs[k.key] = {"additionalProperties": {"$ref": f"#/$defs/{k.item.__name__}-complete"}}
    return {"required": [k.key for k in keys(cls) if k.kind != "overrides"], "properties": subs}


def scenario_json_schema():
    """JSON Schema (draft 2020-12) of a scenario file as written: keys with unit suffixes.

    Checks types, vector lengths, enumerations, signs and ranges, and unknown keys; a file
    without ``base`` must hold every key. The loader checks more (NaN, infinities outside
    time constants and distances, cross-field consistency).
    """
    defs = {}
    _table_schema(Scenario, defs)
    top = defs.pop("Scenario")
    base = {"type": "string", "description": "scenario this file is merged over, key by key: a "
                                             "shipped name or a path relative to the file"}
    nominal = {"type": "object", "additionalProperties": False, "required": ["file"],
               "description": "fly an imported or exported nominal trajectory instead of "
                              "building one from [trajectory] (docs/own_lander.md)",
               "properties": {
                   "file": {"type": "string", "description": "nominal file (lunarnav trajectory "
                                                             "import), relative to this file"},
                   "sha256": {"type": "string", "pattern": "^[0-9a-f]{64}$",
                              "description": "sha256 of the file, checked when it is read"}}}
    top["properties"] = {"base": base, "nominal": nominal, **top["properties"]}
    return {"$schema": "https://json-schema.org/draft/2020-12/schema",
            "title": "lunarnav scenario file",
            **top,
            "description": "A scenario file (docs/scenarios.md): every number in the unit its "
                           "key names, error magnitudes 1-sigma unless the key says 3sigma.",
            "if": {"required": ["base"]},
            "else": {"$ref": "#/$defs/Scenario-complete"},
            "$defs": defs}
