"""Spinning 64-beam LiDARs: the beam tables and the measurement model of the three synthetic domains.

============  ===========================================  ============================================
sensor        geometry                                     measurement
============  ===========================================  ============================================
``hdl64e``    KITTI's HDL-64E S2: upper block 32 lasers    range noise N(0, 2 cm); intensity from the
              +2.0 to -8.33 deg (1/3 deg), lower block 32  surface's reflectivity and incidence, with
              -8.83 to -24.33 deg (1/2 deg), static per-   multiplicative noise, in [0, 1]; random ray
              laser jitter 0.03 deg; 2083 columns; 1.73 m  drop 7 %; detection threshold
``synlidar``  uniform 64 beams +3 to -25 deg, 2880         no noise, no ray drop, no threshold below
              columns (0.125 deg); 1.9 m                   120 m; deterministic per-class intensity
``hdl64-s3d`` STF's HDL-64 S3D elevation table (the        as ``hdl64e`` plus per-laser gain spread;
              calibration's sorted values, re-typed from   intensity stored as 0..255 integers;
              ``shared/reference/weather.md`` 4.3);        the laser ring is written as 5th channel
              2083 columns; 1.75 m
============  ===========================================  ============================================

Detection follows the LISA model (Kilic et al., ``weather.md`` 2.2): a return is seen when its power
``rho cos(theta) / R^2`` is at least ``P_MIN = 0.9 / r_max^2`` with ``r_max = 200 m`` (a 5 %-reflective
surface at normal incidence is lost beyond about 47 m). Weather models reuse the same threshold.

The ring of a point is its laser's index in the table (0 = top beam). The real S3D numbers lasers out of
elevation order; SemanticSTF readers only carry the channel along, so the order is not modelled.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from .. import portable as pm
from ..registry import Registry

#: Detection threshold on ``rho * cos(theta) / R^2`` (LISA: 0.9 / r_max^2, r_max = 200 m).
P_MIN = 0.9 / 200.0**2


def _hdl64e_table() -> tuple[float, ...]:
    upper = [2.0 - k / 3.0 for k in range(32)]
    lower = [-8.83 - 0.5 * k for k in range(32)]
    return tuple(upper + lower)


# HDL-64 S3D sorted elevations (deg), weather.md 4.3 (measured calibration values used as facts).
_S3D = (
    1.87, 1.55, 1.21, 0.87, 0.47, 0.20, -0.11, -0.50, -0.78, -1.15, -1.55, -1.85, -2.18, -2.49, -2.85, -3.17,
    -3.56, -3.90, -4.26, -4.54, -4.87, -5.22, -5.60, -5.91, -6.28, -6.65, -6.98, -7.25, -7.60, -7.98, -8.31, -8.53,
    -8.86, -9.44, -9.84, -10.29, -10.80, -11.42, -11.94, -12.52, -12.92, -13.43, -13.81, -14.53, -15.01, -15.56,
    -15.97, -16.45, -16.90, -17.62, -18.15, -18.73, -18.99, -19.62, -20.04, -20.69, -21.20, -21.79, -22.22, -22.65,
    -23.13, -23.81, -24.27, -24.82,
)  # fmt: skip


@dataclass(frozen=True)
class Sensor:
    """A spinning LiDAR: beam table, resolution, mount and the measurement model."""

    name: str
    elevations_deg: tuple[float, ...]  # one per laser, top to bottom; the ring is the index
    columns: int  # firings per laser per turn
    mount_height: float  # m above the ground
    range_noise: float = 0.0  # std of the range error, m
    ray_drop: float = 0.0  # probability that a detectable return is missing anyway
    detection: bool = True  # apply the P_MIN threshold
    per_class_intensity: bool = False  # intensity = the class's nominal reflectivity (a simulator's)
    intensity_noise: float = 0.0  # sigma of the log-normal multiplicative intensity noise
    elevation_jitter_deg: float = 0.0  # static per-laser calibration error
    azimuth_offset_deg: float = 0.0  # static per-laser azimuth offsets, uniform in +-this
    gain_spread: float = 0.0  # static per-laser gain, uniform in 1 +- this
    intensity_levels: int | None = None  # quantise intensity to k / levels (255 for 8-bit sensors)
    min_range: float = 2.5  # the ego vehicle hides everything closer
    max_range: float = 120.0
    description: str = field(default="", compare=False)

    @property
    def rows(self) -> int:
        return len(self.elevations_deg)

    @cached_property
    def elevations(self) -> np.ndarray:
        """Per-laser elevation (rad), with the sensor's static calibration jitter."""
        rng = np.random.default_rng(zlib.crc32(self.name.encode()))
        el = np.asarray(self.elevations_deg) + rng.normal(0.0, self.elevation_jitter_deg, self.rows)
        return np.radians(el)

    @cached_property
    def laser_gain(self) -> np.ndarray:
        rng = np.random.default_rng(zlib.crc32(self.name.encode()) + 1)
        return 1.0 + rng.uniform(-self.gain_spread, self.gain_spread, self.rows)

    @cached_property
    def directions(self) -> np.ndarray:
        """Unit ray directions, float32 ``(rows, columns, 3)``; column 0 points along +x, azimuth grows CCW."""
        rng = np.random.default_rng(zlib.crc32(self.name.encode()) + 2)
        offsets = np.radians(rng.uniform(-self.azimuth_offset_deg, self.azimuth_offset_deg, self.rows))
        az = 2 * np.pi * np.arange(self.columns) / self.columns + offsets[:, None]
        el = self.elevations[:, None]
        sin_el, cos_el = pm.sincos(el)
        sin_az, cos_az = pm.sincos(az)
        d = np.stack([cos_el * cos_az, cos_el * sin_az, np.broadcast_to(sin_el, az.shape)], -1)
        d = d.astype(np.float32)
        d.flags.writeable = False
        return d

    def intensity(
        self, rho: np.ndarray, cos: np.ndarray, rng_: np.ndarray, ring: np.ndarray, rng: np.random.Generator
    ) -> np.ndarray:
        """Intensity in [0, 1] of returns with reflectivity ``rho``, incidence cosine ``cos`` at range ``rng_``.

        ``i = rho (0.4 + 0.6 cos) g(R) gain_laser LogNormal(0, sigma)``, ``g(R) = 1 + 0.6 exp(-R / 8)``:
        Velodyne remission is roughly range-compensated, brighter at near range (focal boost) and falls
        off more slowly than Lambert's law at grazing incidence.
        """
        if self.per_class_intensity:
            return rho.astype(np.float32)
        i = rho * (0.4 + 0.6 * cos) * (1.0 + 0.6 * pm.exp(-rng_ / 8.0)) * self.laser_gain[ring]
        if self.intensity_noise:
            i = i * rng.lognormal(0.0, self.intensity_noise, i.shape)
        i = np.clip(i, 0.0, 1.0)
        if self.intensity_levels:
            i = np.round(i * self.intensity_levels) / self.intensity_levels
        return i.astype(np.float32)


SENSORS: Registry[Sensor] = Registry.of(
    "sensor",
    (
        Sensor(
            "hdl64e",
            _hdl64e_table(),
            columns=2083,
            mount_height=1.73,
            range_noise=0.02,
            ray_drop=0.07,
            intensity_noise=0.25,
            elevation_jitter_deg=0.03,
            azimuth_offset_deg=0.1,
            description="KITTI-like Velodyne HDL-64E S2",
        ),
        Sensor(
            "synlidar",
            tuple(np.linspace(3.0, -25.0, 64).round(6)),
            columns=2880,
            mount_height=1.9,
            detection=False,
            per_class_intensity=True,
            description="SynLiDAR-like simulated 64-beam sensor",
        ),
        Sensor(
            "hdl64-s3d",
            _S3D,
            columns=2083,
            mount_height=1.75,
            range_noise=0.02,
            ray_drop=0.07,
            intensity_noise=0.25,
            azimuth_offset_deg=0.1,
            gain_spread=0.15,
            intensity_levels=255,
            description="SemanticSTF-like Velodyne HDL-64 S3D",
        ),
    ),
)


get_sensor = SENSORS.get
