"""HIL_SENSOR / HIL_GPS / HIL_STATE_QUATERNION: our encoding, field by field, decoded by pymavlink,
in the units PX4 v1.15.4's simulator_mavlink reads (SimulatorMavlink.cpp; simulator.hil.encode)."""

from __future__ import annotations

import math
import os

os.environ.setdefault("MAVLINK20", "1")
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

from simulator.hil import encode  # noqa: E402
from simulator.hil.encode import HilEncoder, fields_updated  # noqa: E402
from simulator.hil.geo import Home, isa_altitude_m, isa_pressure_pa, isa_temperature_c  # noqa: E402
from simulator.hil.sensors import GpsSample, ImuSample, SensorNoise, SensorSuite  # noqa: E402
from simulator.plant import quat_from_euler  # noqa: E402

QUIET = SensorNoise(accel_std_m_s2=0, accel_bias_std_m_s2=0, gyro_std_rad_s=0, gyro_bias_std_rad_s=0,
                    mag_std_gauss=0, baro_alt_std_m=0, gps_h_std_m=0, gps_v_std_m=0, gps_vel_std_m_s=0)


def decode(enc: HilEncoder, msg):
    """Bytes on the wire, parsed back by a fresh pymavlink parser."""
    out = mavlink2.MAVLink(None).parse_buffer(enc.pack(msg))
    assert len(out) == 1
    return out[0]


def f32(x: float) -> float:
    return float(np.float32(x))


def test_px4_sensor_source_bits():
    # SimulatorMavlink.hpp v1.15.4 enum SensorSource
    assert (encode.ACCEL_BITS, encode.GYRO_BITS, encode.MAG_BITS) == (0b111, 0b111000, 0b111000000)
    assert encode.BARO_BITS == 0b1101000000000  # abs_pressure (bit 9) | pressure_alt (11) | temperature (12)
    assert encode.DIFF_PRESS_BITS == 1 << 10


def test_hil_sensor_field_by_field():
    enc = HilEncoder()
    s = ImuSample(np.array([0.1, -0.2, -9.7]), np.array([0.01, 0.02, -0.03]), np.array([0.21, 0.01, 0.43]),
                  955.5, 488.1, 11.8)
    m = decode(enc, enc.hil_sensor(123_456_789, s))
    assert m.get_type() == "HIL_SENSOR" and m.id == 0  # id 0: the IMU that drives PX4's lockstep clock
    assert m.time_usec == 123_456_789
    for name, v in zip(("xacc", "yacc", "zacc", "xgyro", "ygyro", "zgyro", "xmag", "ymag", "zmag"),
                       [*s.accel_frd_m_s2, *s.gyro_frd_rad_s, *s.mag_frd_gauss]):
        assert getattr(m, name) == f32(v), name
    assert m.abs_pressure == f32(955.5)  # hPa: PX4 multiplies by 100
    assert m.pressure_alt == f32(488.1) and m.temperature == f32(11.8) and m.diff_pressure == 0.0
    assert m.fields_updated == 0b1101111111111 & ~(1 << 10)
    assert m.fields_updated & encode.DIFF_PRESS_BITS == 0


def test_fields_updated_marks_only_new_groups():
    imu = ImuSample(np.zeros(3), np.zeros(3), None, None, None, None)
    assert fields_updated(imu) == 0b111111
    with_mag = ImuSample(np.zeros(3), np.zeros(3), np.ones(3), None, None, None)
    assert fields_updated(with_mag) == 0b111111111
    with_baro = ImuSample(np.zeros(3), np.zeros(3), None, 1000.0, 100.0, 14.0)
    # PX4 reads a group only when all of its bits are set
    assert fields_updated(with_baro) & encode.BARO_BITS == encode.BARO_BITS
    assert fields_updated(with_baro) & encode.MAG_BITS == 0


def test_sensor_truth_at_rest_and_rotated():
    home = Home()
    suite = SensorSuite(home, QUIET, seed=1)
    level = suite.imu(0.0, np.zeros(3), quat_from_euler(0, 0, 0), np.zeros(3), 0.0)
    assert level.accel_frd_m_s2 == pytest.approx([0.0, 0.0, -9.81], abs=1e-12)  # specific force, FRD
    assert level.gyro_frd_rad_s == pytest.approx([0, 0, 0])
    b = home.mag_field_ned_gauss()
    assert level.mag_frd_gauss == pytest.approx(b)
    assert np.linalg.norm(b) == pytest.approx(home.mag_strength_gauss)
    assert math.degrees(math.atan2(b[2], math.hypot(b[0], b[1]))) == pytest.approx(63.15, abs=0.01)
    # yawed 90 deg right: body x points east, so the field's east part is on +x, north on -y
    east = SensorSuite(home, QUIET, seed=1).imu(0.0, np.zeros(3), quat_from_euler(0, 0, math.pi / 2),
                                                np.array([0.1, 0.2, 0.3]), 0.0)
    assert east.mag_frd_gauss == pytest.approx([b[1], -b[0], b[2]], abs=1e-12)
    assert east.gyro_frd_rad_s == pytest.approx([0.1, 0.2, 0.3])
    # 2 m up: ISA pressure at home altitude + 2 m, in hPa
    up = SensorSuite(home, QUIET, seed=1).imu(0.0, np.zeros(3), quat_from_euler(0, 0, 0), np.zeros(3), -2.0)
    assert up.pressure_hpa == pytest.approx(isa_pressure_pa(home.alt_m + 2.0) / 100.0)
    assert up.pressure_alt_m == pytest.approx(home.alt_m + 2.0, abs=1e-6)
    assert up.temperature_c == pytest.approx(isa_temperature_c(home.alt_m + 2.0))


def test_isa_atmosphere():
    assert isa_pressure_pa(0.0) == pytest.approx(101325.0)
    assert isa_pressure_pa(1000.0) == pytest.approx(89874.6, abs=1.0)  # ISA table
    assert isa_altitude_m(isa_pressure_pa(488.0)) == pytest.approx(488.0, abs=1e-6)
    assert isa_temperature_c(0.0) == pytest.approx(15.0)


def test_sensor_rates_and_noise():
    suite = SensorSuite(Home(), SensorNoise(), seed=3)
    samples = [suite.imu(k * 0.004, np.zeros(3), quat_from_euler(0, 0, 0), np.zeros(3), 0.0) for k in range(2500)]
    assert sum(s.mag_frd_gauss is not None for s in samples) == 500  # 50 Hz over 10 s
    assert sum(s.pressure_hpa is not None for s in samples) == 500
    acc = np.array([s.accel_frd_m_s2 for s in samples])
    assert acc.std(axis=0) == pytest.approx([0.06] * 3, rel=0.1)  # white noise
    assert acc.mean(axis=0) - [0, 0, -9.81] == pytest.approx(suite.accel_bias, abs=0.006)  # turn-on bias
    gps = [suite.gps(k * 0.004, np.zeros(3), np.zeros(3)) for k in range(2500)]
    assert sum(g is not None for g in gps) == 100  # 10 Hz


def test_hil_gps_field_by_field():
    home = Home()
    enc = HilEncoder(home)
    lat, lon, alt = home.lat_lon_alt([100.0, -50.0, -3.0])  # 100 m north, 50 m west, 3 m up
    assert (lat - home.lat_deg) * 1e7 == pytest.approx(100.0 / 6378137.0 * 180 / math.pi * 1e7)
    assert alt == pytest.approx(home.alt_m + 3.0)
    m = decode(enc, enc.hil_gps(1_765_800_000_000_000, GpsSample(lat, lon, alt, np.array([0.0, 2.0, -0.5]), 0.3, 0.4)))
    assert m.get_type() == "HIL_GPS" and m.id == 0 and m.fix_type == 3 and m.satellites_visible >= 6
    assert m.time_usec == 1_765_800_000_000_000  # PX4: time_utc_usec, so Unix time
    assert m.lat == round(lat * 1e7) and m.lon == round(lon * 1e7)  # degE7
    assert m.alt == round(alt * 1e3)  # mm
    assert (m.eph, m.epv) == (30, 40)  # cm
    assert (m.vn, m.ve, m.vd, m.vel) == (0, 200, -50, 200)  # cm/s, vel = ground speed
    assert m.cog == 9000  # cdeg: moving east
    slow = decode(enc, enc.hil_gps(1, GpsSample(lat, lon, alt, np.zeros(3), 0.3, 0.4)))
    assert slow.cog == 65535  # unknown course when not moving (PX4: NAN)


def test_hil_state_quaternion_units():
    home = Home()
    enc = HilEncoder(home)
    q = quat_from_euler(0.1, -0.2, 0.3)
    m = decode(enc, enc.hil_state_quaternion(42, [1.0, 2.0, -1.5], [0.5, -0.25, 0.1], q, [0.01, 0.02, 0.03],
                                             [0.0, 0.0, 9.80665], 3.0))
    assert m.time_usec == 42
    assert list(m.attitude_quaternion) == pytest.approx(list(q), abs=1e-7)
    assert (m.rollspeed, m.pitchspeed, m.yawspeed) == (f32(0.01), f32(0.02), f32(0.03))
    lat, lon, alt = home.lat_lon_alt([1.0, 2.0, -1.5])
    assert (m.lat, m.lon, m.alt) == (round(lat * 1e7), round(lon * 1e7), round(alt * 1e3))
    assert (m.vx, m.vy, m.vz) == (50, -25, 10)  # cm/s NED
    assert m.zacc == 1000 and m.xacc == 0  # mG
    assert m.true_airspeed == 300


def test_diverged_plant_never_raises():
    enc = HilEncoder()
    m = decode(enc, enc.hil_gps(0, GpsSample(95.0, 400.0, math.nan, np.array([1e6, -1e6, math.inf]), 1e9, 0.4)))
    assert m.vn == 32767 and m.ve == -32768 and m.vd == 0 and m.alt == 0 and m.eph == 65534
