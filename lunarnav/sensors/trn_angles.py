"""Angles TRN (paper eqs. 36-38, Table 7): two rows, the focal-plane coordinates of a mapped
landmark (rad); a misalignment (angle-bias) error state per axis."""

from lunarnav.sensors.base import ErrorBlock, Sensor

SENSOR = Sensor(
    name="trn_angles", code=4, layout=2, rows=2, unit="rad", prefix="trnang",
    blocks=(ErrorBlock("trnang_eps", 3, "sigma", "bias_tau"),),
    source="trn_angles", noise_source="trn_angles_noise", schedule="trn", mounted=True,
    noise="sigma", budget={"inertial": "map_and_trn", "trn": "trn_instrument"},
    rows_model="lunarnav.models.measurements:trn_angles",
    description="angles TRN: focal-plane coordinates of a landmark")
