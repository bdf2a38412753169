"""The telemetry streams: one builder per message, the default rates per link, the scheduler.

As PX4's ``mavlink/streams/*``: a builder turns the vehicle's current state into one
message (or None when the uORB topic behind it is not published, e.g. ATTITUDE before the
attitude estimate is valid); ``TelemetryStreams.send_due`` sends, on every control step,
each stream of each link whose interval has elapsed (simulated time). Send conditions of
PX4 v1.15.4 (docs/simulator.md, "Boot"): ATTITUDE / ATTITUDE_QUATERNION only with a valid
attitude (EKF2 publishes ``vehicle_attitude`` then), GLOBAL_POSITION_INT only with a valid
position; LOCAL_POSITION_NED and ODOMETRY always (EKF2 publishes its local position on every
update, valid or not: MAVLink carries no validity, SYS_STATUS and the pre-arm bit do);
HEARTBEAT ``system_status`` UNINIT until the arming checks pass, then STANDBY (ACTIVE /
CRITICAL armed); SYS_STATUS PREARM_CHECK in the health field only. Every time stamp is simulated time since
boot; frames NED / FRD as MAVLink defines them. A builder that fails on a diverged state is
skipped and counted (``tx_guard``), never fatal.
"""

from __future__ import annotations

import math
import os
from typing import TYPE_CHECKING

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as M  # noqa: E402

from simulator.attitude_control import q_conj, q_rotate, q_to_euler  # noqa: E402
from simulator.estimator import EV_HPOS, EV_VPOS  # noqa: E402
from simulator.firmware import HOME_AMSL_M  # noqa: E402

if TYPE_CHECKING:
    from simulator.vehicle import SimVehicle

HOME_LAT_DEG, HOME_LON_DEG = 47.397742, 8.545594  # PX4 SITL's default home
EARTH_R_M = 6378137.0
PX4_VERSION = (1 << 24) | (15 << 16) | (4 << 8) | 255  # v1.15.4 release (FIRMWARE_VERSION_TYPE_OFFICIAL)
CAPABILITIES = (M.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT | M.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
                | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED)
# SET_ATTITUDE_TARGET type_mask bit (shared with the receiver)
ATT_IGNORE_ATTITUDE = 128

SENSORS_BASE = (M.MAV_SYS_STATUS_SENSOR_3D_GYRO | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL
                | M.MAV_SYS_STATUS_SENSOR_3D_MAG | M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
                | M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | M.MAV_SYS_STATUS_AHRS)

# default stream rates (Hz) of the offboard-API link (PX4 "onboard" style) and the GCS link
OFFBOARD_STREAMS_HZ = {
    M.MAVLINK_MSG_ID_HEARTBEAT: 1.0, M.MAVLINK_MSG_ID_SYS_STATUS: 2.0,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 5.0, M.MAVLINK_MSG_ID_ATTITUDE: 50.0,
    M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 50.0, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 30.0,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 10.0, M.MAVLINK_MSG_ID_ODOMETRY: 30.0,
    M.MAVLINK_MSG_ID_HOME_POSITION: 0.5, M.MAVLINK_MSG_ID_BATTERY_STATUS: 1.0,
    M.MAVLINK_MSG_ID_SYSTEM_TIME: 1.0, M.MAVLINK_MSG_ID_VFR_HUD: 4.0,
    M.MAVLINK_MSG_ID_ALTITUDE: 10.0, M.MAVLINK_MSG_ID_HIGHRES_IMU: 10.0,
    M.MAVLINK_MSG_ID_ATTITUDE_TARGET: 10.0,
}
GCS_STREAMS_HZ = {
    M.MAVLINK_MSG_ID_HEARTBEAT: 1.0, M.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0, M.MAVLINK_MSG_ID_ATTITUDE: 20.0,
    M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 10.0, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 10.0,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 5.0, M.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
    M.MAVLINK_MSG_ID_BATTERY_STATUS: 0.5, M.MAVLINK_MSG_ID_SYSTEM_TIME: 1.0,
    M.MAVLINK_MSG_ID_VFR_HUD: 4.0, M.MAVLINK_MSG_ID_ALTITUDE: 1.0,
}


class TelemetryStreams:
    """Message builders over the vehicle's state, and the per-link stream scheduler."""

    def __init__(self, vehicle: "SimVehicle") -> None:
        self.v = vehicle
        self._builders = {
            M.MAVLINK_MSG_ID_HEARTBEAT: self.heartbeat,
            M.MAVLINK_MSG_ID_SYS_STATUS: self._sys_status,
            M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: self._extended_sys_state,
            M.MAVLINK_MSG_ID_ATTITUDE: self._attitude,
            M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: self._attitude_quaternion,
            M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: self._local_position_ned,
            M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: self._global_position_int,
            M.MAVLINK_MSG_ID_ODOMETRY: self._odometry,
            M.MAVLINK_MSG_ID_HOME_POSITION: self._home_position,
            M.MAVLINK_MSG_ID_BATTERY_STATUS: self._battery_status,
            M.MAVLINK_MSG_ID_SYSTEM_TIME: self._system_time,
            M.MAVLINK_MSG_ID_VFR_HUD: self._vfr_hud,
            M.MAVLINK_MSG_ID_ALTITUDE: self._altitude,
            M.MAVLINK_MSG_ID_HIGHRES_IMU: self._highres_imu,
            M.MAVLINK_MSG_ID_ATTITUDE_TARGET: self._attitude_target,
            M.MAVLINK_MSG_ID_AUTOPILOT_VERSION: self.autopilot_version,
        }

    def has(self, msg_id: int) -> bool:
        """Whether msg_id is a message the vehicle can send."""
        return msg_id in self._builders

    def build(self, msg_id: int):
        """The message msg_id for the current state, or None if it has nothing to say."""
        b = self._builders.get(msg_id)
        if b is None:
            return None
        try:
            return b()
        except (ArithmeticError, ValueError, TypeError):  # e.g. int(NaN): never fatal, counted
            self.v.tx_guard.skipped += 1
            self.v.tx_guard.note(f"build:{msg_id}")
            return None

    def send_due(self) -> None:
        """Send every stream of every link whose interval has elapsed."""
        v = self.v
        now = v.clock.now_s
        send = v.linkset.send
        for link in v.links:
            for mid, entry in link.streams.items():
                if now + 1e-9 >= entry[1]:
                    iv = entry[0]
                    entry[1] += iv
                    if entry[1] < now - iv:  # fell behind (e.g. after a rate change): resync
                        entry[1] = now + iv
                    msg = self.build(mid)
                    if msg is not None:
                        send(link, msg)

    # ------------------------------------------------------------------ builders
    def heartbeat(self):
        v = self.v
        if v.cfg.no_heartbeat:
            return None
        fw = v.firmware
        base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if fw.armed:
            base |= M.MAV_MODE_FLAG_SAFETY_ARMED
        # HEARTBEAT.hpp: armed -> ACTIVE (CRITICAL in a failsafe); disarmed -> STANDBY once the
        # pre-flight checks pass for the current mode, else UNINIT
        if fw.armed:
            status = M.MAV_STATE_CRITICAL if fw.failsafe_active else M.MAV_STATE_ACTIVE
        elif fw.arming_failure(v.clock.now_s, v.estimator.est):
            status = M.MAV_STATE_UNINIT
        else:
            status = M.MAV_STATE_STANDBY
        return M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, base,
                                           fw.custom_mode, status, 3)

    def _sys_status(self):
        v = self.v
        est = v.estimator.est
        own = v.cfg.own_position
        present = SENSORS_BASE
        ev = int(v.params["EKF2_EV_CTRL"]) & (EV_HPOS | EV_VPOS)
        if ev and not own:
            present |= M.MAV_SYS_STATUS_SENSOR_VISION_POSITION
        if own:
            present |= M.MAV_SYS_STATUS_SENSOR_GPS
        enabled = present
        health = SENSORS_BASE if est.attitude_valid else SENSORS_BASE & ~M.MAV_SYS_STATUS_AHRS
        if est.vision_fused_recently and est.position_valid:
            health |= M.MAV_SYS_STATUS_SENSOR_VISION_POSITION
        if own and est.position_valid:
            health |= M.MAV_SYS_STATUS_SENSOR_GPS
        # SYS_STATUS.hpp: the pre-arm bit in the health field only, set while the current mode
        # can arm (health_report.can_arm_mode_flags), armed or not
        if not v.firmware.arming_failure(v.clock.now_s, est):
            health |= M.MAV_SYS_STATUS_PREARM_CHECK
        rx = v.rx
        drop = 0
        if rx.datagrams:
            drop = int(10000 * (rx.bad_data + rx.truncated) / max(1, rx.datagrams))
        return M.MAVLink_sys_status_message(present, enabled, health, 250, 16200, 500, 100,
                                            min(drop, 10000), rx.bad_data & 0xFFFF, 0, 0, 0, 0)

    def _extended_sys_state(self):
        return M.MAVLink_extended_sys_state_message(M.MAV_VTOL_STATE_UNDEFINED,
                                                    int(self.v.firmware.landed_state))

    def _attitude(self):
        v = self.v
        est = v.estimator.est
        if not est.attitude_valid:
            return None
        r, p, y = q_to_euler(est.q)
        w = est.rates_frd_rad_s
        return M.MAVLink_attitude_message(v.clock.now_ms, r, p, y, w[0], w[1], w[2])

    def _attitude_quaternion(self):
        v = self.v
        est = v.estimator.est
        if not est.attitude_valid:
            return None
        q, w = est.q, est.rates_frd_rad_s
        return M.MAVLink_attitude_quaternion_message(v.clock.now_ms, q[0], q[1], q[2], q[3],
                                                     w[0], w[1], w[2], [0.0, 0.0, 0.0, 0.0])

    def _local_position_ned(self):
        v = self.v
        est = v.estimator.est
        p, vel = est.pos_ned_m, est.vel_ned_m_s
        return M.MAVLink_local_position_ned_message(v.clock.now_ms, p[0], p[1], p[2], vel[0], vel[1], vel[2])

    def _global(self):
        """(lat_deg, lon_deg, alt_amsl_m, rel_alt_m) of the estimate (flat earth at home)."""
        v = self.v
        est = v.estimator.est
        home = v.firmware.home.pos_ned_m if v.firmware.home else (0.0, 0.0, 0.0)
        p = est.pos_ned_m
        lat = HOME_LAT_DEG + math.degrees(p[0] / EARTH_R_M)
        lon = HOME_LON_DEG + math.degrees(p[1] / (EARTH_R_M * math.cos(math.radians(HOME_LAT_DEG))))
        return lat, lon, HOME_AMSL_M - p[2], home[2] - p[2]

    def _global_position_int(self):
        v = self.v
        est = v.estimator.est
        if not est.position_valid:
            return None
        lat, lon, alt, rel = self._global()
        vel = est.vel_ned_m_s
        hdg = int(math.degrees(est.euler_rad[2]) % 360.0 * 100) % 36000
        return M.MAVLink_global_position_int_message(v.clock.now_ms, int(lat * 1e7), int(lon * 1e7),
                                                     int(alt * 1000), int(rel * 1000), int(vel[0] * 100),
                                                     int(vel[1] * 100), int(vel[2] * 100), hdg)

    def _odometry(self):
        v = self.v
        est = v.estimator.est
        p, vel, q, w = est.pos_ned_m, est.vel_ned_m_s, est.q, est.rates_frd_rad_s
        # as PX4's ODOMETRY.hpp from EKF2: velocity in NED (child frame LOCAL_NED), quality 0
        nan21 = [math.nan] + [0.0] * 20
        return M.MAVLink_odometry_message(v.clock.now_usec, M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_LOCAL_NED,
                                          p[0], p[1], p[2], list(q), vel[0], vel[1], vel[2], w[0], w[1], w[2],
                                          nan21, nan21, 0, M.MAV_ESTIMATOR_TYPE_AUTOPILOT, 0)

    def _home_position(self):
        v = self.v
        home = v.firmware.home
        if home is None:
            return None
        p = home.pos_ned_m
        lat = HOME_LAT_DEG + math.degrees(p[0] / EARTH_R_M)
        lon = HOME_LON_DEG + math.degrees(p[1] / (EARTH_R_M * math.cos(math.radians(HOME_LAT_DEG))))
        return M.MAVLink_home_position_message(int(lat * 1e7), int(lon * 1e7), int((HOME_AMSL_M - p[2]) * 1000),
                                               p[0], p[1], p[2], [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0,
                                               v.clock.now_usec)

    def _battery_status(self):
        cells = [4050] * 4 + [65535] * 6
        return M.MAVLink_battery_status_message(0, M.MAV_BATTERY_FUNCTION_ALL, M.MAV_BATTERY_TYPE_LIPO,
                                                2500, cells, 500 if self.v.firmware.armed else 50, -1, -1, 100,
                                                0, M.MAV_BATTERY_CHARGE_STATE_OK, [0, 0, 0, 0], 0, 0)

    def _system_time(self):
        v = self.v
        return M.MAVLink_system_time_message(v.boot_unix_usec + v.clock.now_usec, v.clock.now_ms)

    def _vfr_hud(self):
        v = self.v
        est = v.estimator.est
        vel = est.vel_ned_m_s
        _, _, alt, _ = self._global()
        hdg = int(math.degrees(est.euler_rad[2]) % 360.0)
        thr = int(100 * (v.demand.thrust if v.demand is not None else 0.0))
        return M.MAVLink_vfr_hud_message(0.0, math.hypot(vel[0], vel[1]), hdg, thr,
                                         alt if est.z_valid else 0.0, -vel[2])

    def _altitude(self):
        v = self.v
        est = v.estimator.est
        if not est.z_valid:
            return None
        _, _, alt, rel = self._global()
        return M.MAVLink_altitude_message(v.clock.now_usec, alt, alt, -est.pos_ned_m[2], rel, math.nan,
                                          math.nan)

    def _highres_imu(self):
        v = self.v
        est = v.estimator.est
        a = est.acc_ned_m_s2
        f = q_rotate(q_conj(est.q), (a[0], a[1], a[2] - v.true_params.g_m_s2))
        w = est.rates_frd_rad_s
        return M.MAVLink_highres_imu_message(v.clock.now_usec, f[0], f[1], f[2], w[0], w[1], w[2],
                                             0.21, 0.0, 0.42, 1013.25 - 0.12 * (-est.pos_ned_m[2]), 0.0,
                                             -est.pos_ned_m[2], 25.0, 0x1FFF, 0)

    def _attitude_target(self):
        v = self.v
        d = v.demand
        if d is None or d.kind in ("off", "idle"):
            return None
        mask = ATT_IGNORE_ATTITUDE if d.kind == "rates" else 0
        r = d.rates_rad_s
        return M.MAVLink_attitude_target_message(v.clock.now_ms, mask, list(d.q_d), r[0], r[1], r[2], d.thrust)

    def autopilot_version(self):
        return M.MAVLink_autopilot_version_message(CAPABILITIES, PX4_VERSION, PX4_VERSION, 0, 0,
                                                   [0] * 8, [0] * 8, [0] * 8, 0x26AC, 0x0011,
                                                   0x53494D0000000000 | self.v.cfg.sysid, [0] * 18)
