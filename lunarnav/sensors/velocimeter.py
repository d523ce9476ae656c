"""Velocimeter (paper eqs. 34-35, Table 3): three rows, the surface-relative velocity in the
velocimeter frame (m/s); scale-factor, misalignment and bias error states per axis."""

from dataclasses import dataclass

from lunarnav.config_fields import (ARCSEC, CHOICE, MOUNT_DOC, PCT, REF, T3, field_, flag_field,
                                    tau_field, vec_field)
from lunarnav.sensors.base import ErrorBlock, Sensor


@dataclass(frozen=True)
class VelocimeterConfig:
    """Velocimeter (eqs. 34-35, Table 3)."""

    enabled: bool = flag_field("process velocimeter measurements", T3)
    rate: float = field_("hz", "pos", "measurement rate", T3)
    min_altitude: float = field_("km", "nonneg", "lowest operating altitude", T3 + ", " + REF)
    max_altitude: float = field_("km", "pos", "highest operating altitude", T3 + ", " + REF)
    mount_rotvec: tuple = vec_field("deg", 3, doc=MOUNT_DOC, src=CHOICE)
    bias: float = field_("m_per_s", "nonneg", "bias per axis", T3)
    bias_tau: float = tau_field(T3)
    scale_factor: float = field_("percent", "nonneg", "scale-factor error per axis", T3, valid=PCT)
    scale_factor_tau: float = tau_field(T3)
    misalignment: float = field_("arcsec", "nonneg", "misalignment per axis", T3, valid=ARCSEC)
    misalignment_tau: float = tau_field(T3)
    noise: float = field_("m_per_s", "nonneg", "measurement noise per axis", T3)


SENSOR = Sensor(
    config=VelocimeterConfig, name="velocimeter", code=2, layout=0, rows=3, unit="m/s", prefix="vel",
    blocks=(ErrorBlock("vel_f", 3, "scale_factor", "scale_factor_tau"),
            ErrorBlock("vel_eps", 3, "misalignment", "misalignment_tau"),
            ErrorBlock("vel_b", 3, "bias", "bias_tau")),
    source="velocimeter", noise_source="velocimeter_noise", schedule="altitude_band",
    mounted=True, noise="noise", budget={"inertial": "instruments", "trn": "inertial_instruments"},
    rows_model="lunarnav.models.measurements:velocimeter",
    rows_args=lambda c: (c.mount("velocimeter"), c.omega),
    description="velocimeter: surface-relative velocity")
