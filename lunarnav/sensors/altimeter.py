"""Altimeter (paper eqs. 32-33, Table 3): one row, the altitude above the terrain (m); scale
factor, bias and terrain-elevation error states. Its noise depends on the altitude (the
bands of ``noise_band_edges_km``) and its terrain state is correlated by distance, with a
near-site tier (the reset its source owns)."""

from lunarnav.sensors.base import ErrorBlock, Sensor

SENSOR = Sensor(
    name="altimeter", code=1, layout=4, rows=1, unit="m", prefix="alt",
    blocks=(ErrorBlock("alt_f", 1, "scale_factor", "scale_factor_tau"),
            ErrorBlock("alt_b", 1, "bias", "bias_tau"),
            ErrorBlock("alt_terrain", 1, "terrain", None)),
    source="altimeter", noise_source="altimeter_noise", schedule="altitude_band",
    mounted=False, noise=None, resets=("terrain",),
    budget={"inertial": "instruments", "trn": "inertial_instruments"},
    rows_model="lunarnav.models.measurements:altimeter",
    description="altimeter: altitude above the terrain")
