"""Star camera (paper eqs. 30-31, Table 2): the attitude of the camera frame, three rows of
the small rotation between the measured and predicted camera attitude (rad); a
misalignment error state per axis."""

from lunarnav.sensors.base import ErrorBlock, Sensor

SENSOR = Sensor(
    name="star_camera", code=0, layout=3, rows=3, unit="rad", prefix="starcam",
    blocks=(ErrorBlock("starcam_eps", 3, "misalignment", "misalignment_tau"),),
    source="starcam", noise_source="starcam_noise", schedule="periodic", mounted=True,
    noise="noise", budget={"inertial": "instruments", "trn": "inertial_instruments"},
    rows_model="lunarnav.models.measurements:starcam",
    description="star camera: attitude of the camera frame")
