"""The declaration of a scenario key: what a dataclass field of the scenario schema holds.

Every field read from a scenario file carries its key's metadata (:class:`Key`: unit
suffix, check, meaning, source) through :func:`field_`; a sub-table is a field whose type
is another such dataclass (:func:`subtable`). The scenario schema
(:mod:`lunarnav.scenario.schema`) and the sensors' own sections (:mod:`lunarnav.sensors`)
are declared with these; parsing, the conversion to SI, the documentation and the JSON
Schema read them back through :func:`keys`. Nothing here imports the rest of the project.
"""

import functools
from dataclasses import dataclass, field, fields, replace

#: Kinds of a key that hold a table: a sub-table, a table of user-named sub-tables, and the
#: free-form table of the filter's overrides.
TABLE_KINDS = ("table", "map", "overrides")
META = "lunarnav.scenario"


@dataclass(frozen=True)
class Key:
    """What a scenario file holds for one dataclass field.

    ``name`` is the field's name (SI, no suffix); ``unit`` the key's unit suffix ('' when
    unitless). ``kind``: a value ('float', 'vec' of ``n`` floats, 'list' of >= 1 floats,
    'bool', 'str', 'enum' of ``choices``) or one of :data:`TABLE_KINDS`, with ``item`` the
    dataclass of the sub-table (kind 'table') or of each named sub-table (kind 'map').
    ``check`` of a number: 'any' (finite), 'pos' (> 0), 'nonneg' (>= 0), 'tau' and 'dist'
    (> 0, inf allowed), 'corr' ([-1, 1]), 'frac' ((0, 1]), 'unit' ([0, 1]) or
    ``('range', lo, hi)``. ``sigma3``: written as 3-sigma, stored as 1-sigma. ``valid``: for
    a value feeding a small-angle or linearized model, ``(limit, why)``: its magnitude, as
    written, must not exceed ``limit`` (docs/model_reference.md, "Validity ranges").
    """

    unit: str
    check: object
    doc: str
    src: str
    kind: str = "float"
    n: int = 0
    choices: tuple = ()
    sigma3: bool = False
    item: type = None
    name: str = ""
    valid: tuple = ()

    @functools.cached_property
    def key(self):
        """The key as written: ``<name>[_3sigma][_<unit>]``."""
        parts = [self.name]
        if self.sigma3:
            parts.append("3sigma")
        if self.unit:
            parts.append(self.unit)
        return "_".join(parts)


def field_(unit="", check="nonneg", doc="", src="", **kw):
    """A dataclass field read from the scenario file (see :class:`Key` for the arguments)."""
    return field(metadata={META: Key(unit, check, doc, src, **kw)})


@functools.cache
def keys(cls):
    """The :class:`Key` of every field of ``cls`` read from the file, in declaration order."""
    out = []
    for f in fields(cls):
        meta = f.metadata.get(META)
        if meta is not None:
            item = f.type if meta.kind == "table" else meta.item
            out.append(replace(meta, name=f.name, item=item))
    return tuple(out)


def flag_field(doc, src=""):
    return field_("", "any", doc, src, kind="bool")


def tau_field(src, doc="time constant; inf = random constant"):
    return field_("s", "tau", doc, src)


def vec_field(unit, n, check="any", doc="", src=""):
    return field_(unit, check, doc, src, kind="vec", n=n)


def text_field(doc, src):
    return field_("", "any", doc, src, kind="str")


def subtable():
    """A dataclass field holding a sub-table: the dataclass its annotation names."""
    return field_("", "any", kind="table")


T2 = "Table 2"
T3 = "Table 3"
T4 = "Table 4"
REF = "docs/model_reference.md"      # the project's reading of the paper, with its sources
T7 = "Table 7, " + REF
T8 = "Table 8"
CHOICE = "project choice"
MOUNT_DOC = "mounting rotation vector: T_l^sensor = dcm_from_rotvec(rad)"
#: Validity ranges (written units) of values feeding small-angle or linearized models
SMALL = "small-angle rotation vector, 1-sigma at most 0.1 rad"
ARCSEC = (20626.5, SMALL)
DEG = (5.7296, SMALL)
SCALE = "scale factor 1 + f linearized, 1-sigma at most 10 %"
PPM = (1.0e5, SCALE)
PCT = (10.0, SCALE)
POS = (5.0e4, "dispersion linearized about the nominal, 1-sigma at most 50 km")
VEL = (50.0, "dispersion linearized about the nominal, 1-sigma at most 50 m/s")
