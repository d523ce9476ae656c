"""Unit suffixes of scenario keys and the one conversion to SI."""

from lunarnav import constants

#: Key suffix -> (unit as written, key of constants.UNIT_TO_SI giving the factor, SI unit).
#: Factors come only from UNIT_TO_SI. "rad_per_s2_per_rts" and "n_m_rts" take the factor
#: of their non-sqrt(s) part (rad is dimensionless, sqrt(s) is already SI).
UNIT_SUFFIXES = {
    "m": ("m", "m", "m"),
    "km": ("km", "km", "m"),
    "s": ("s", "s", "s"),
    "m_per_s": ("m/s", "m/s", "m/s"),
    "m_per_s2": ("m/s^2", "m/s2", "m/s^2"),
    "mm_per_s_per_rts": ("mm/s/sqrt(s)", "mm/s/rts", "m/s/sqrt(s)"),
    "m_per_s_per_rts": ("m/s/sqrt(s)", "m/s/rts", "m/s/sqrt(s)"),
    "deg": ("deg", "deg", "rad"),
    "arcsec": ("arcsec", "arcsec", "rad"),
    "deg_per_h": ("deg/h", "deg/h", "rad/s"),
    "deg_per_rts": ("deg/sqrt(s)", "deg/rts", "rad/sqrt(s)"),
    "rad_per_s": ("rad/s", "rad/s", "rad/s"),
    "rad_per_s2_per_rts": ("rad/s^2/sqrt(s)", "1/s2", "rad/s^2/sqrt(s)"),
    "ppm": ("ppm", "ppm", "1"),
    "percent": ("%", "percent", "1"),
    "ug": ("ug", "ug", "m/s^2"),
    "mgal": ("mGal", "mgal", "m/s^2"),
    "kg": ("kg", "kg", "kg"),
    "kg_m2": ("kg m^2", "kg*m2", "kg*m^2"),
    "n_m": ("N m", "N*m", "N*m"),
    "n_m_rts": ("N m sqrt(s)", "N*m", "N*m*sqrt(s)"),
    "hz": ("Hz", "Hz", "Hz"),
}
_SUFFIXES_LONGEST_FIRST = sorted(UNIT_SUFFIXES, key=len, reverse=True)


def _to_si(value, suffix, three_sigma=False):
    """The one conversion to SI: ``value`` written with key suffix ``suffix``.

    ``three_sigma``: the value is written as 3-sigma and is returned as 1-sigma.
    """
    if not suffix:
        factor = 1.0
    else:
        factor = constants.UNIT_TO_SI[UNIT_SUFFIXES[suffix][1]]
    if three_sigma:
        factor /= 3.0
    return value * factor


def _split_suffix(key):
    """(base, suffix) of a key, suffix '' when the key has no known unit suffix."""
    for suf in _SUFFIXES_LONGEST_FIRST:
        if key.endswith("_" + suf) and len(key) > len(suf) + 1:
            return key[: -len(suf) - 1], suf
    return key, ""


def written_unit(suffix):
    """The unit of ``suffix`` as written (``"1"`` for a unitless number)."""
    return UNIT_SUFFIXES[suffix][0] if suffix else "1"


def si_unit(suffix):
    """The SI unit of ``suffix`` (``"1"`` for a unitless number)."""
    return UNIT_SUFFIXES[suffix][2] if suffix else "1"
