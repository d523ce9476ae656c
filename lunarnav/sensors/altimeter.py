"""Altimeter (paper eqs. 32-33, Table 3): one row, the altitude above the terrain (m); scale
factor, bias and terrain-elevation error states. Its noise depends on the altitude (the
bands of ``noise_band_edges_km``) and its terrain state is correlated by distance, with a
near-site tier (the reset its source owns)."""

from dataclasses import dataclass

import numpy as np

from lunarnav.config_fields import PCT, REF, T3, field_, flag_field, tau_field
from lunarnav.sensors.base import ErrorBlock, Sensor


@dataclass(frozen=True)
class AltimeterConfig:
    """Altimeter (eqs. 32-33, Table 3)."""

    enabled: bool = flag_field("process altimeter measurements", T3)
    rate: float = field_("hz", "pos", "measurement rate", T3)
    min_altitude: float = field_("km", "nonneg", "lowest operating altitude", T3 + ", " + REF)
    max_altitude: float = field_("km", "pos", "highest operating altitude", T3 + ", " + REF)
    bias: float = field_("m", "nonneg", "bias", T3)
    bias_tau: float = tau_field(T3)
    scale_factor: float = field_("percent", "nonneg", "scale-factor error",
                                 T3 + " (\"0.1% ppm\" = 0.1 %)", valid=PCT)
    scale_factor_tau: float = tau_field(T3)
    terrain: float = field_("m", "nonneg", "terrain elevation error beyond terrain_near_range", T3)
    terrain_near: float = field_("m", "nonneg", "terrain elevation error within terrain_near_range",
                                 T3)
    terrain_near_range: float = field_("km", "nonneg", "surface distance to the site of the terrain "
                                       "tier", T3)
    terrain_correlation_distance: float = field_("m", "dist", "terrain error correlation distance",
                                                 T3)
    noise_band_edges: tuple = field_("km", "nonneg", "altitude edges of the noise bands, increasing",
                                     T3, kind="list")
    noise: tuple = field_("m", "nonneg", "noise 1-sigma in each band", T3, kind="list")

    def noise_at(self, altitude):
        """Measurement-noise 1-sigma (m) at ``altitude`` (m); bands are [edge_k, edge_k+1)."""
        edges = self.noise_band_edges
        k = int(np.searchsorted(edges, altitude, side="right")) - 1
        return self.noise[min(max(k, 0), len(self.noise) - 1)]

    def problems(self):
        """``(key, message)`` of the noise bands that contradict each other or the range."""
        edges = self.noise_band_edges
        if any(b <= a for a, b in zip(edges, edges[1:])):
            return [("noise_band_edges_km", "band edges must be strictly increasing")]
        if len(self.noise) != len(edges) - 1:
            return [("noise_m", f"expected {len(edges) - 1} values (one per band of "
                                f"noise_band_edges_km), got {len(self.noise)}")]
        if self.min_altitude < edges[0] or self.max_altitude > edges[-1]:
            return [("noise_band_edges_km",
                     f"bands [{edges[0] / 1e3:g}, {edges[-1] / 1e3:g}] km do not cover the "
                     f"operating range [{self.min_altitude / 1e3:g}, {self.max_altitude / 1e3:g}] km")]
        return []


SENSOR = Sensor(
    config=AltimeterConfig, name="altimeter", code=1, layout=4, rows=1, unit="m", prefix="alt",
    blocks=(ErrorBlock("alt_f", 1, "scale_factor", "scale_factor_tau"),
            ErrorBlock("alt_b", 1, "bias", "bias_tau"),
            ErrorBlock("alt_terrain", 1, "terrain", None)),
    source="altimeter", noise_source="altimeter_noise", schedule="altitude_band",
    mounted=False, noise=None, resets=("terrain",),
    budget={"inertial": "instruments", "trn": "inertial_instruments"},
    rows_model="lunarnav.models.measurements:altimeter", rows_args=lambda c: (0.0, c.rho),
    description="altimeter: altitude above the terrain")
