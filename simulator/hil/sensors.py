"""Measurement models of the sensors PX4 reads from HIL_SENSOR and HIL_GPS.

Every sensor is truth + a constant turn-on bias + white Gaussian noise (seeded, per axis):

| sensor | frame, unit | truth | white noise std (per sample) | turn-on bias std | rate |
|---|---|---|---|---|---|
| accelerometer | FRD, m/s^2 | specific force R^T (a - g e_D) | 0.06 (0.004 /sqrt(Hz) at 250 Hz) | 0.03 | every step |
| gyroscope | FRD, rad/s | body rates | 0.003 (1.9e-4 /sqrt(Hz)) | 0.003 | every step |
| magnetometer | FRD, gauss | R^T B_NED (``geo.Home``) | 0.002 | 0 (calibrated) | 50 Hz |
| barometer | hPa, degC | ISA pressure at home alt - down | 0.05 m of altitude | 0 | 50 Hz |
| GPS | WGS-84, NED m/s | position, velocity | 0.10 m horizontal, 0.15 m vertical, 0.05 m/s | 0 | 10 Hz |

The defaults are of a small flight controller's MEMS IMU (the noise densities Gazebo
Classic's iris uses) and a good GNSS receiver; ``SensorNoise`` changes them. The models
know nothing of PX4: ``simulator.hil.encode`` packs their output in PX4's units.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from simulator.hil.geo import Home, isa_altitude_m, isa_pressure_pa, isa_temperature_c
from simulator.plant import rotation_from_quat


@dataclass(frozen=True)
class SensorNoise:
    """Noise and bias standard deviations (see the module table) and sensor rates."""

    accel_std_m_s2: float = 0.06
    accel_bias_std_m_s2: float = 0.03
    gyro_std_rad_s: float = 0.003
    gyro_bias_std_rad_s: float = 0.003
    mag_std_gauss: float = 0.002
    baro_alt_std_m: float = 0.05
    gps_h_std_m: float = 0.10
    gps_v_std_m: float = 0.15
    gps_vel_std_m_s: float = 0.05
    mag_rate_hz: float = 50.0
    baro_rate_hz: float = 50.0
    gps_rate_hz: float = 10.0

    def validate(self) -> "SensorNoise":
        for name, v in vars(self).items():
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"sensor noise {name} must be finite and >= 0, got {v!r}")
        for name in ("mag_rate_hz", "baro_rate_hz", "gps_rate_hz"):
            if not 0.0 < getattr(self, name) <= 1000.0:
                raise ValueError(f"{name} must be in (0, 1000] Hz")
        return self


@dataclass(frozen=True)
class ImuSample:
    """One HIL_SENSOR's worth of measurements (None: not updated in this sample)."""

    accel_frd_m_s2: np.ndarray
    gyro_frd_rad_s: np.ndarray
    mag_frd_gauss: np.ndarray | None
    pressure_hpa: float | None
    pressure_alt_m: float | None
    temperature_c: float | None


@dataclass(frozen=True)
class GpsSample:
    lat_deg: float
    lon_deg: float
    alt_m: float
    vel_ned_m_s: np.ndarray
    eph_m: float
    epv_m: float


class Due:
    """Fires at ``rate_hz`` on the simulated clock (the first call fires)."""

    def __init__(self, rate_hz: float) -> None:
        self.period_s = 1.0 / rate_hz
        self.next_s = 0.0

    def __call__(self, t_s: float) -> bool:
        if t_s + 1e-9 < self.next_s:
            return False
        self.next_s = max(self.next_s + self.period_s, t_s + self.period_s * 0.5)
        return True


class SensorSuite:
    """The vehicle's IMU, magnetometer, barometer and GPS on one seeded random stream."""

    def __init__(self, home: Home = Home(), noise: SensorNoise = SensorNoise(), seed: int = 0,
                 g_m_s2: float = 9.81) -> None:
        self.home = home.validate()
        self.noise = noise.validate()
        self.g_m_s2 = g_m_s2
        self.rng = np.random.default_rng(seed + 271828)
        self.accel_bias = self.rng.normal(0.0, noise.accel_bias_std_m_s2, 3)
        self.gyro_bias = self.rng.normal(0.0, noise.gyro_bias_std_rad_s, 3)
        self._b_ned = home.mag_field_ned_gauss()
        self.mag_due, self.baro_due = Due(noise.mag_rate_hz), Due(noise.baro_rate_hz)
        self.gps_due = Due(noise.gps_rate_hz)

    def imu(self, t_s: float, acc_ned_m_s2, quat_wxyz, omega_frd_rad_s, down_m: float) -> ImuSample:
        """The sample at simulated time t_s for the plant's state (NED, FRD)."""
        n, rng = self.noise, self.rng
        r_t = rotation_from_quat(np.asarray(quat_wxyz, dtype=float)).T  # NED -> FRD
        f_ned = np.asarray(acc_ned_m_s2, dtype=float) - np.array([0.0, 0.0, self.g_m_s2])
        accel = r_t @ f_ned + self.accel_bias + rng.normal(0.0, n.accel_std_m_s2, 3)
        gyro = np.asarray(omega_frd_rad_s, dtype=float) + self.gyro_bias + rng.normal(0.0, n.gyro_std_rad_s, 3)
        mag = r_t @ self._b_ned + rng.normal(0.0, n.mag_std_gauss, 3) if self.mag_due(t_s) else None
        p_hpa = alt = temp = None
        if self.baro_due(t_s):
            alt_true = self.home.alt_m - down_m
            p_pa = isa_pressure_pa(alt_true + rng.normal(0.0, n.baro_alt_std_m))
            p_hpa, alt, temp = p_pa * 0.01, isa_altitude_m(p_pa), isa_temperature_c(alt_true)
        return ImuSample(accel, gyro, mag, p_hpa, alt, temp)

    def gps(self, t_s: float, pos_ned_m, vel_ned_m_s) -> GpsSample | None:
        """A GPS fix when one is due at t_s, else None."""
        if not self.gps_due(t_s):
            return None
        n, rng = self.noise, self.rng
        p = np.asarray(pos_ned_m, dtype=float) + rng.normal(0.0, 1.0, 3) * (n.gps_h_std_m, n.gps_h_std_m, n.gps_v_std_m)
        v = np.asarray(vel_ned_m_s, dtype=float) + rng.normal(0.0, n.gps_vel_std_m_s, 3)
        lat, lon, alt = self.home.lat_lon_alt(p)
        # reported accuracy: 3 sigma, never below a receiver's usual floor
        return GpsSample(lat, lon, alt, v, max(0.3, 3 * n.gps_h_std_m), max(0.4, 3 * n.gps_v_std_m))
