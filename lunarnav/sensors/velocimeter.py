"""Velocimeter (paper eqs. 34-35, Table 3): three rows, the surface-relative velocity in the
velocimeter frame (m/s); scale-factor, misalignment and bias error states per axis."""

from lunarnav.sensors.base import ErrorBlock, Sensor

SENSOR = Sensor(
    name="velocimeter", code=2, layout=0, rows=3, unit="m/s", prefix="vel",
    blocks=(ErrorBlock("vel_f", 3, "scale_factor", "scale_factor_tau"),
            ErrorBlock("vel_eps", 3, "misalignment", "misalignment_tau"),
            ErrorBlock("vel_b", 3, "bias", "bias_tau")),
    source="velocimeter", noise_source="velocimeter_noise", schedule="altitude_band",
    mounted=True, noise="noise", budget={"inertial": "instruments", "trn": "inertial_instruments"},
    rows_model="lunarnav.models.measurements:velocimeter",
    description="velocimeter: surface-relative velocity")
