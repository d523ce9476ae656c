"""Position TRN (paper eqs. 39-40, Table 7): three rows, the position of a mapped landmark
relative to the lander in the TRN frame (m); scale-factor, misalignment and bias error
states per TRN axis."""

from dataclasses import dataclass

from lunarnav.config_fields import (ARCSEC, CHOICE, MOUNT_DOC, PCT, REF, T7, field_, flag_field,
                                    tau_field, vec_field)
from lunarnav.sensors.base import LANDMARK_BELOW, ErrorBlock, Sensor


@dataclass(frozen=True)
class TrnPositionConfig:
    """Position TRN (eqs. 39-40, Table 7). Per-axis values are in TRN-frame axes (x, y, z)."""

    enabled: bool = flag_field("process position-TRN measurements", CHOICE)
    rate: float = field_("hz", "pos", "measurement rate (schedule 'rate' only)", REF)
    mount_rotvec: tuple = vec_field("deg", 3, doc=MOUNT_DOC, src=CHOICE)
    sigma_pos: float = field_("m", "nonneg", "instrument accuracy sigma_pos", T7)
    bias_fractions: tuple = vec_field("", 3, "nonneg", "bias 1-sigma / sigma_pos per TRN axis (x, y, z)",
                                 T7)
    noise_fractions: tuple = vec_field("", 3, "nonneg", "noise 1-sigma / sigma_pos per TRN axis "
                                  "(x, y, z)", T7)
    bias_tau: float = tau_field(T7)
    scale_factor: float = field_("percent", "nonneg", "scale-factor error per axis", T7, valid=PCT)
    scale_factor_tau: float = tau_field(T7)
    misalignment: float = field_("arcsec", "nonneg", "misalignment per axis", T7, valid=ARCSEC)
    misalignment_tau: float = tau_field(T7)

    @property
    def bias_sigma(self):
        """Bias 1-sigma per TRN axis (m)."""
        return tuple(self.sigma_pos * f for f in self.bias_fractions)

    @property
    def noise_sigma(self):
        """Noise 1-sigma per TRN axis (m)."""
        return tuple(self.sigma_pos * f for f in self.noise_fractions)


SENSOR = Sensor(
    config=TrnPositionConfig, name="trn_position", code=3, layout=1, rows=3, unit="m", prefix="trnpos",
    blocks=(ErrorBlock("trnpos_f", 3, "scale_factor", "scale_factor_tau"),
            ErrorBlock("trnpos_eps", 3, "misalignment", "misalignment_tau"),
            ErrorBlock("trnpos_b", 3, "bias_sigma", "bias_tau")),
    source="trn_position", noise_source="trn_position_noise", schedule="trn", mounted=True,
    noise="noise_sigma", budget={"inertial": "map_and_trn", "trn": "trn_instrument"},
    rows_model="lunarnav.models.measurements:trn_position",
    rows_args=lambda c: (c.landmark("trn_position", LANDMARK_BELOW), c.T_s_i,
                         c.mount("trn_position")),
    description="position TRN: landmark position relative to the lander")
