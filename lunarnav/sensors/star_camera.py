"""Star camera (paper eqs. 30-31, Table 2): the attitude of the camera frame, three rows of
the small rotation between the measured and predicted camera attitude (rad); a
misalignment error state per axis."""

from dataclasses import dataclass

from lunarnav.config_fields import (ARCSEC, CHOICE, MOUNT_DOC, T2, field_, flag_field, tau_field,
                                    vec_field)
from lunarnav.sensors.base import ErrorBlock, Sensor


@dataclass(frozen=True)
class StarCameraConfig:
    """Star camera (eqs. 30-31, Table 2)."""

    enabled: bool = flag_field("process star-camera measurements", T2)
    rate: float = field_("hz", "pos", "measurement rate", T2)
    mount_rotvec: tuple = vec_field("deg", 3, doc=MOUNT_DOC, src=CHOICE)
    misalignment: float = field_("arcsec", "nonneg", "misalignment per axis", T2, valid=ARCSEC)
    misalignment_tau: float = tau_field(T2)
    noise: float = field_("arcsec", "nonneg", "measurement noise per axis", T2)


SENSOR = Sensor(
    config=StarCameraConfig, name="star_camera", code=0, layout=3, rows=3, unit="rad", prefix="starcam",
    blocks=(ErrorBlock("starcam_eps", 3, "misalignment", "misalignment_tau"),),
    source="starcam", noise_source="starcam_noise", schedule="periodic", mounted=True,
    noise="noise", budget={"inertial": "instruments", "trn": "inertial_instruments"},
    rows_model="lunarnav.models.measurements:starcam", rows_args=lambda c: (c.q_l_sc,),
    quat_out=True,
    description="star camera: attitude of the camera frame")
