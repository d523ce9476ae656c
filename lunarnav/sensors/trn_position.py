"""Position TRN (paper eqs. 39-40, Table 7): three rows, the position of a mapped landmark
relative to the lander in the TRN frame (m); scale-factor, misalignment and bias error
states per TRN axis."""

from lunarnav.sensors.base import ErrorBlock, Sensor

SENSOR = Sensor(
    name="trn_position", code=3, layout=1, rows=3, unit="m", prefix="trnpos",
    blocks=(ErrorBlock("trnpos_f", 3, "scale_factor", "scale_factor_tau"),
            ErrorBlock("trnpos_eps", 3, "misalignment", "misalignment_tau"),
            ErrorBlock("trnpos_b", 3, "bias_sigma", "bias_tau")),
    source="trn_position", noise_source="trn_position_noise", schedule="trn", mounted=True,
    noise="noise_sigma", budget={"inertial": "map_and_trn", "trn": "trn_instrument"},
    rows_model="lunarnav.models.measurements:trn_position",
    description="position TRN: landmark position relative to the lander")
