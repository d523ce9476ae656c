"""Angles TRN (paper eqs. 36-38, Table 7): two rows, the focal-plane coordinates of a mapped
landmark (rad); a misalignment (angle-bias) error state per axis."""

from dataclasses import dataclass

from lunarnav.config_fields import (CHOICE, MOUNT_DOC, REF, T7, field_, flag_field, tau_field,
                                    vec_field)
from lunarnav.sensors.base import LANDMARK_BORESIGHT, ErrorBlock, Sensor


@dataclass(frozen=True)
class TrnAnglesConfig:
    """Angles TRN (eqs. 36-38, Table 7): bias on the 3 misalignment states, noise per coordinate."""

    enabled: bool = flag_field("process angles-TRN measurements", CHOICE)
    rate: float = field_("hz", "pos", "measurement rate (schedule 'rate' only)", REF)
    mount_rotvec: tuple = vec_field("deg", 3, doc=MOUNT_DOC, src=CHOICE)
    sigma_ang: float = field_("arcsec", "nonneg", "angle bias (misalignment states) and noise "
                              "sigma_ang", T7)
    sigma_fraction: float = field_("", "nonneg", "angle bias and noise 1-sigma / sigma_ang", T7)
    bias_tau: float = tau_field(T7)

    @property
    def sigma(self):
        """Angle bias and focal-plane noise 1-sigma (rad)."""
        return self.sigma_ang * self.sigma_fraction


SENSOR = Sensor(
    config=TrnAnglesConfig, name="trn_angles", code=4, layout=2, rows=2, unit="rad", prefix="trnang",
    blocks=(ErrorBlock("trnang_eps", 3, "sigma", "bias_tau"),),
    source="trn_angles", noise_source="trn_angles_noise", schedule="trn", mounted=True,
    noise="sigma", budget={"inertial": "map_and_trn", "trn": "trn_instrument"},
    rows_model="lunarnav.models.measurements:trn_angles",
    rows_args=lambda c: (c.landmark("trn_angles", LANDMARK_BORESIGHT), c.T_s_i,
                         c.mount("trn_angles")),
    description="angles TRN: focal-plane coordinates of a landmark")
