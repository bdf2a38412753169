"""The messages PX4 v1.15.4's ``simulator_mavlink`` reads, in its units (from its source).

SimulatorMavlink.cpp / .hpp at v1.15.4 decide every unit here:

- HIL_SENSOR: ``update_sensors`` takes xacc..zacc (m/s^2) and x/y/zgyro (rad/s) in the body
  frame (FRD) as they are, xmag..zmag in gauss, ``abs_pressure * 100`` (hPa -> Pa),
  ``temperature`` (degC, read only with the baro bits); a group is read only when *all* its
  ``fields_updated`` bits are set (``SensorSource``: ACCEL 0b111, GYRO 0b111000, MAG 0b111000000,
  BARO 0b1101000000000 = abs_pressure | pressure_alt | temperature, DIFF_PRESS 0b10000000000,
  which we never set). ``id`` 0 is the primary IMU: its ``time_usec`` sets PX4's clock
  (``px4_clock_settime``) and releases one lockstep step.
- HIL_GPS: lat/lon degE7, alt mm, eph/epv cm, vel/vn/ve/vd cm/s, cog cdeg (65535 unknown),
  ``time_usec`` becomes ``time_utc_usec`` (so: Unix time), ``satellites_visible``; ``id`` picks
  the GPS instance.
- HIL_STATE_QUATERNION: ground truth only (``*_groundtruth`` topics): q (w, x, y, z, FRD ->
  NED), body rates rad/s, lat/lon degE7, alt mm, vx..vz cm/s NED, x/y/zacc mG (MAVLink's unit;
  PX4 divides by 1000 for its ground-truth ``ax``), airspeeds cm/s.
- HEARTBEAT: PX4 does not read ours; we send it at 1 Hz so a capture shows who we are.
"""

from __future__ import annotations

import math
import os

os.environ.setdefault("MAVLINK20", "1")
import numpy as np  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

from simulator.hil.geo import Home  # noqa: E402
from simulator.hil.sensors import GpsSample, ImuSample  # noqa: E402

# simulator_mavlink's SensorSource (SimulatorMavlink.hpp, v1.15.4)
ACCEL_BITS = 0b111
GYRO_BITS = 0b111000
MAG_BITS = 0b111000000
BARO_BITS = 0b1101000000000
DIFF_PRESS_BITS = 0b10000000000
SIM_SYSID = 1
SIM_COMPID = 200  # not an autopilot component; PX4 ignores who sends
GPS_FIX_3D = 3
GPS_SATELLITES = 12
G_MG = 9.80665 / 1000.0  # m/s^2 per mG


def _i(x: float, lo: int, hi: int) -> int:
    """Round and clamp to an integer field's range (a diverged plant never raises)."""
    if not math.isfinite(x):
        return 0
    return int(min(hi, max(lo, round(x))))


def fields_updated(sample: ImuSample) -> int:
    bits = ACCEL_BITS | GYRO_BITS
    if sample.mag_frd_gauss is not None:
        bits |= MAG_BITS
    if sample.pressure_hpa is not None:
        bits |= BARO_BITS
    return bits


class HilEncoder:
    """Packs the simulator's messages to PX4 (one MAVLink 2 sequence for the TCP link)."""

    def __init__(self, home: Home = Home(), sysid: int = SIM_SYSID, compid: int = SIM_COMPID) -> None:
        self.home = home
        self.mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)

    def pack(self, msg) -> bytes:
        return msg.pack(self.mav)

    def hil_sensor(self, time_usec: int, s: ImuSample):
        a, g = s.accel_frd_m_s2, s.gyro_frd_rad_s
        m = s.mag_frd_gauss if s.mag_frd_gauss is not None else (0.0, 0.0, 0.0)
        return self.mav.hil_sensor_encode(
            time_usec, float(a[0]), float(a[1]), float(a[2]), float(g[0]), float(g[1]), float(g[2]),
            float(m[0]), float(m[1]), float(m[2]),
            s.pressure_hpa if s.pressure_hpa is not None else 0.0, 0.0,
            s.pressure_alt_m if s.pressure_alt_m is not None else 0.0,
            s.temperature_c if s.temperature_c is not None else 0.0, fields_updated(s), 0)

    def hil_gps(self, unix_usec: int, s: GpsSample):
        vn, ve, vd = (float(c) for c in s.vel_ned_m_s)
        ground = math.hypot(vn, ve)
        cog = _i(math.degrees(math.atan2(ve, vn)) % 360.0 * 100.0, 0, 35999) if ground > 0.1 else 65535
        return self.mav.hil_gps_encode(
            unix_usec, GPS_FIX_3D, _i(s.lat_deg * 1e7, -900000000, 900000000),
            _i(s.lon_deg * 1e7, -1800000000, 1800000000), _i(s.alt_m * 1e3, -2**31, 2**31 - 1),
            _i(s.eph_m * 100.0, 0, 65534), _i(s.epv_m * 100.0, 0, 65534), _i(ground * 100.0, 0, 65534),
            _i(vn * 100.0, -32768, 32767), _i(ve * 100.0, -32768, 32767), _i(vd * 100.0, -32768, 32767),
            cog, GPS_SATELLITES, 0, 0)

    def hil_state_quaternion(self, time_usec: int, pos_ned_m, vel_ned_m_s, quat_wxyz, omega_frd_rad_s,
                             acc_ned_m_s2, airspeed_m_s: float):
        lat, lon, alt = self.home.lat_lon_alt(pos_ned_m)
        v, acc, w = np.asarray(vel_ned_m_s, float), np.asarray(acc_ned_m_s2, float), omega_frd_rad_s
        return self.mav.hil_state_quaternion_encode(
            time_usec, [float(c) for c in quat_wxyz], float(w[0]), float(w[1]), float(w[2]),
            _i(lat * 1e7, -900000000, 900000000), _i(lon * 1e7, -1800000000, 1800000000),
            _i(alt * 1e3, -2**31, 2**31 - 1),
            _i(v[0] * 100.0, -32768, 32767), _i(v[1] * 100.0, -32768, 32767), _i(v[2] * 100.0, -32768, 32767),
            _i(airspeed_m_s * 100.0, 0, 65535), _i(airspeed_m_s * 100.0, 0, 65535),
            _i(acc[0] / G_MG, -32768, 32767), _i(acc[1] / G_MG, -32768, 32767), _i(acc[2] / G_MG, -32768, 32767))

    def heartbeat(self):
        return self.mav.heartbeat_encode(mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_INVALID,
                                         0, 0, mavlink2.MAV_STATE_ACTIVE)
