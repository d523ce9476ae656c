"""Physical constants of the Moon (SI) and unit conversions.

Every non-SI unit that appears in a scenario file is converted here, once.
"""

import math

#: Gravitational parameter of the Moon, m^3/s^2 (JPL Horizons: 4902.800 km^3/s^2).
GM_MOON = 4.9028e12
#: Unnormalized J2 of the Moon (LP165P: J2 = sqrt(5)*|C20bar|, C20bar = -9.08902e-5).
J2_MOON = 2.0324e-4
#: Reference radius of the J2 coefficient, m (LP165P).
R_J2_MOON = 1738.0e3
#: Mean spherical radius of the Moon, m (altitude reference).
RHO_MOON = 1737.4e3
#: Sidereal rotation rate of the Moon about the inertial z axis, rad/s.
OMEGA_MOON = 2.6617e-6
#: Standard gravity, m/s^2 (for Isp and micro-g conversions).
G0 = 9.80665

# ---------------------------------------------------------------- unit conversions
#: Scale factors from the units written in scenario files to SI.
UNIT_TO_SI = {
    "m": 1.0,
    "km": 1.0e3,
    "s": 1.0,
    "m/s": 1.0,
    "km/s": 1.0e3,
    "m/s2": 1.0,
    "mm/s/rts": 1.0e-3,  # mm/s/sqrt(s) -> m/s/sqrt(s)
    "m/s/rts": 1.0,  # m/s/sqrt(s)
    "rad": 1.0,
    "deg": math.pi / 180.0,
    "arcsec": math.pi / 648000.0,
    "deg/h": math.pi / 180.0 / 3600.0,
    "deg/rts": math.pi / 180.0,  # deg/sqrt(s) -> rad/sqrt(s)
    "rad/s": 1.0,
    "ppm": 1.0e-6,
    "percent": 1.0e-2,
    "ug": 1.0e-6 * G0,  # micro-g -> m/s^2
    "mgal": 1.0e-5,  # mGal -> m/s^2
    "1": 1.0,
    "kg": 1.0,
    "kg*m2": 1.0,
    "N": 1.0,
    "N*m": 1.0,
    "1/s": 1.0,
    "1/s2": 1.0,
    "Hz": 1.0,
}

#: SI unit reported for each input unit (used by ``lunarnav scenario show``).
SI_UNIT = {
    "m": "m", "km": "m", "s": "s", "m/s": "m/s", "km/s": "m/s", "m/s2": "m/s^2",
    "mm/s/rts": "m/s/sqrt(s)", "m/s/rts": "m/s/sqrt(s)", "rad": "rad", "deg": "rad",
    "arcsec": "rad", "deg/h": "rad/s", "deg/rts": "rad/sqrt(s)", "rad/s": "rad/s",
    "ppm": "1", "percent": "1", "ug": "m/s^2", "mgal": "m/s^2", "1": "1", "kg": "kg",
    "kg*m2": "kg*m^2", "N": "N", "N*m": "N*m", "1/s": "1/s", "1/s2": "1/s^2", "Hz": "Hz",
}
