"""The MAVLink endpoint of the simulated PX4 vehicle, and the loop that runs it.

Sockets (all UDP, loopback by default, PX4 SITL layout):
- offboard-API link: bound to ``vehicle_port`` (14580), sends to ``offboard_port`` (14540)
  until a client speaks, then to that first client's source address (PX4 latches it);
- GCS link: bound to ``gcs_local_port`` (0: any), sends to ``gcs_port`` (14550), same rule;
- the VICON-style pose stream (``simulator.pose_stream``) to ``pose_port`` (14560).

One loop step is ``CONTROL_DT_S`` (4 ms, 250 Hz) of simulated time: firmware update,
attitude P + rate PID, mixer, then the plant is integrated at 1000 Hz (split at the mocap
capture instants), the estimator propagates, due telemetry is sent. Between steps the loop
waits (select) until the wall clock reaches the next step's time at the speed factor,
handling received datagrams and sending pose frames and delayed packets on time. A late loop
still polls its sockets once per step and never bursts: ``SimClock`` re-anchors pacing 20 ms
behind (the simulation runs slower than asked, and says so).

Every outgoing message is packed through ``simulator.telemetry_guard`` (saturated to its MAVLink
field types, or skipped and counted): telemetry can never stop the vehicle.

Every timestamp sent is simulated time since boot. Malformed, truncated and foreign
packets are counted in ``RxCounters`` and dropped.
"""

from __future__ import annotations

import math
import os
import random
import select
import socket
import sys
import time
from collections import deque
from dataclasses import dataclass, field

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

import numpy as np  # noqa: E402

from simulator.attitude_control import (AttitudeControl, RateControl, TorqueScaling,  # noqa: E402
                                        q_conj, q_from_euler, q_normalise, q_rotate, q_to_euler)
from simulator.clock import SimClock  # noqa: E402
from simulator.estimator import EV_HPOS, EV_VPOS, Estimator, VisionSample  # noqa: E402
from simulator.firmware import (ACCEPTED, DENIED, FAILED, FORCE_DISARM_MAGIC, HOME_AMSL_M,  # noqa: E402
                                SEV_INFO, SEV_WARNING, UNSUPPORTED, AttitudeSetpoint, Firmware,
                                PositionSetpoint)
from simulator.mixer import Mixer  # noqa: E402
from simulator.params import VehicleParams  # noqa: E402
from simulator.plant import Quadrotor  # noqa: E402
from simulator.pose_stream import PoseStream, PoseStreamConfig  # noqa: E402
from simulator.px4_params import ParamError, ParamStore, build_specs  # noqa: E402
from simulator.px4_params import decode_value, encode_value  # noqa: E402
from simulator.telemetry_guard import TxGuardCounters, pack_guarded  # noqa: E402
from sitl_bridge.gc_pacer import GcPacer  # noqa: E402

M = mavlink2
CONTROL_DT_S = 0.004
PHYSICS_RATE_HZ = 1000.0
IDLE_THRUST = 0.05
HOME_LAT_DEG, HOME_LON_DEG = 47.397742, 8.545594  # PX4 SITL's default home
EARTH_R_M = 6378137.0
PX4_VERSION = (1 << 24) | (15 << 16) | (4 << 8) | 255  # v1.15.4 release (FIRMWARE_VERSION_TYPE_OFFICIAL)
CAPABILITIES = (M.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT | M.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
                | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED)

# SET_ATTITUDE_TARGET type_mask bits
ATT_IGNORE_ROLL_RATE, ATT_IGNORE_PITCH_RATE, ATT_IGNORE_YAW_RATE = 1, 2, 4
ATT_IGNORE_THRUST, ATT_IGNORE_ATTITUDE = 64, 128
# SET_POSITION_TARGET_LOCAL_NED type_mask bits
POS_IGNORE_X, POS_IGNORE_Y, POS_IGNORE_Z = 1, 2, 4
POS_IGNORE_VX, POS_IGNORE_VY, POS_IGNORE_VZ = 8, 16, 32
POS_IGNORE_YAW, POS_IGNORE_YAW_RATE = 1024, 2048
# MAV_FRAME_MOCAP_NED (14): removed from common.xml, still sent by older mocap bridges
MAV_FRAME_MOCAP_NED = 14

S = M  # sensor bit names live in the dialect
SENSORS_BASE = (S.MAV_SYS_STATUS_SENSOR_3D_GYRO | S.MAV_SYS_STATUS_SENSOR_3D_ACCEL
                | S.MAV_SYS_STATUS_SENSOR_3D_MAG | S.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
                | S.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | S.MAV_SYS_STATUS_AHRS)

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


@dataclass
class RxCounters:
    """What arrived and what was thrown away, per reason."""

    datagrams: int = 0
    messages: int = 0
    bad_data: int = 0  # bad prefix, CRC, unknown id, undecodable
    truncated: int = 0  # bytes left over at the end of a datagram
    foreign: int = 0  # addressed to another system / component, or our own echo
    dropped_by_fault: int = 0
    rejected_setpoints: int = 0
    mocap_not_fused: int = 0


@dataclass
class VehicleConfig:
    """Everything the vehicle process needs (built by ``simulator.__main__``)."""

    vehicle: VehicleParams = VehicleParams()
    uncertainty: float = 0.0
    wind: str = "none"
    seed: int = 0
    speed: float = 1.0
    sysid: int = 1
    compid: int = 1
    host: str = "127.0.0.1"
    bind_host: str = "127.0.0.1"
    vehicle_port: int = 14580
    offboard_port: int = 14540
    gcs_local_port: int = 0
    gcs_port: int = 14550
    own_position: bool = False
    pose: PoseStreamConfig | None = None  # None: no mocap stream
    link_delay_s: float = 0.0
    link_loss: float = 0.0
    no_heartbeat: bool = False
    param_overrides: dict = field(default_factory=dict)


class Link:
    """One MAVLink channel: a socket, its encoder, its streams and its faults."""

    def __init__(self, name: str, sock: socket.socket, default_remote: tuple, sysid: int,
                 compid: int, streams_hz: dict, now_s: float, guard: TxGuardCounters) -> None:
        self.name = name
        self.guard = guard
        self.sock = sock
        self.default_remote = default_remote
        self.remote = default_remote
        self.mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.parser = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.parser.robust_parsing = True
        self.default_streams = {k: 1.0 / v for k, v in streams_hz.items()}
        self.streams: dict[int, list] = {k: [iv, now_s] for k, iv in self.default_streams.items()}
        self.sent = 0
        self.send_errors = 0
        self.peer_seen = False

    def pack(self, msg) -> bytes | None:
        """The message on the wire (fields saturated if needed); None if unsendable (counted)."""
        buf = pack_guarded(msg, self.mav, self.guard)
        if buf is not None:
            self.mav.seq = (self.mav.seq + 1) % 256
        return buf

    def set_interval(self, msg_id: int, interval_s: float | None, now_s: float) -> None:
        """interval_s: seconds; None: default rate; math.inf: stop."""
        if interval_s is None:
            iv = self.default_streams.get(msg_id)
            if iv is None:
                self.streams.pop(msg_id, None)
            else:
                self.streams[msg_id] = [iv, now_s]
        elif math.isinf(interval_s):
            self.streams.pop(msg_id, None)
        else:
            self.streams[msg_id] = [interval_s, now_s]

    def interval_us(self, msg_id: int) -> int:
        s = self.streams.get(msg_id)
        return -1 if s is None else int(round(s[0] * 1e6))


class SimVehicle:
    """The whole simulated vehicle: plant, firmware, controllers, estimator, MAVLink I/O."""

    def __init__(self, cfg: VehicleConfig) -> None:
        self.cfg = cfg
        self.clock = SimClock(speed=cfg.speed)
        self.rng = random.Random(cfg.seed + 31337)
        nominal = cfg.vehicle.validate()
        self.true_params = nominal.with_bias(cfg.uncertainty) if cfg.uncertainty else nominal
        self.quad = Quadrotor(self.true_params, physics_rate_hz=PHYSICS_RATE_HZ, motor_lag=True)
        self.quad.step(np.zeros(4), CONTROL_DT_S)  # load the compiled physics before we report ready
        self.quad.reset()
        # the firmware's allocation and thrust/torque scaling use the nominal vehicle: it does not
        # know the bias (with_bias changes mass and inertia, not the rotor constants)
        self.mixer = Mixer(nominal)
        self.scaling = TorqueScaling.for_vehicle(nominal)
        self.params = ParamStore(build_specs(hover_thrust_norm=round(nominal.hover_thrust_norm, 4)))
        self.params.set("MAV_SYS_ID", cfg.sysid)
        self.params.apply(cfg.param_overrides)
        self.att_ctrl = AttitudeControl()
        self.rate_ctrl = RateControl()
        self._gains_version = -1
        self.estimator = Estimator(self.params, own_position=cfg.own_position, seed=cfg.seed)
        self.firmware = Firmware(self.params, has_gps=cfg.own_position)
        self.rx = RxCounters()
        self.tx_guard = TxGuardCounters()  # telemetry saturated or skipped (never raised)
        self.nonfinite_commands = 0  # rotor commands with NaN/inf replaced by motors off
        self._wind = _WindSource(cfg.wind, cfg.seed)
        self._rotor_cmd = np.zeros(4)
        self._demand = None
        self._delayed_in: deque = deque()  # (due_s, data, addr, link)
        self._delayed_out: deque = deque()  # (due_s, bytes, addr, link)
        self._mocap_warned = False
        self._boot_unix_usec = int(time.time() * 1e6)
        self._running = True
        self.step_wall_s = 0.0  # accumulated wall time spent computing steps
        self.gc = GcPacer()
        self.steps = 0
        self.links: list[Link] = []
        self.pose: PoseStream | None = None
        self._open_sockets()

    # ------------------------------------------------------------------ sockets
    def _open_sockets(self) -> None:
        cfg = self.cfg
        off = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        off.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        off.bind((cfg.bind_host, cfg.vehicle_port))
        off.setblocking(False)
        self.links.append(Link("offboard", off, (cfg.host, cfg.offboard_port), cfg.sysid, cfg.compid,
                               OFFBOARD_STREAMS_HZ, 0.0, self.tx_guard))
        if cfg.gcs_port:
            gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            gcs.bind((cfg.bind_host, cfg.gcs_local_port))
            gcs.setblocking(False)
            self.links.append(Link("gcs", gcs, (cfg.host, cfg.gcs_port), cfg.sysid, cfg.compid,
                                   GCS_STREAMS_HZ, 0.0, self.tx_guard))
        if cfg.pose is not None:
            self.pose = PoseStream(cfg.pose, seed=cfg.seed)

    def endpoints(self) -> dict:
        """Where everything listens / sends, for the launcher's ready line."""
        out = {"vehicle_port": self.links[0].sock.getsockname()[1],
               "offboard_port": self.cfg.offboard_port,
               "gcs_port": self.cfg.gcs_port,
               "gcs_local_port": self.links[1].sock.getsockname()[1] if len(self.links) > 1 else 0,
               "pose_port": self.cfg.pose.port if self.cfg.pose is not None else 0,
               "sysid": self.cfg.sysid}
        return out

    def close(self) -> None:
        for link in self.links:
            link.sock.close()
        if self.pose is not None:
            self.pose.close()

    def stop(self) -> None:
        self._running = False

    # ------------------------------------------------------------------ transmit
    def _send(self, link: Link, msg) -> None:
        buf = link.pack(msg)
        if buf is None:
            return
        if self.cfg.link_loss and self.rng.random() < self.cfg.link_loss:
            return
        if self.cfg.link_delay_s > 0.0:
            self._delayed_out.append((self.clock.now_s + self.cfg.link_delay_s, buf, link.remote, link))
            return
        self._sendto(link, buf, link.remote)

    @staticmethod
    def _sendto(link: Link, buf: bytes, addr: tuple) -> None:
        try:
            link.sock.sendto(buf, addr)
            link.sent += 1
        except OSError:
            link.send_errors += 1

    def _send_all(self, msg_factory) -> None:
        for link in self.links:
            msg = msg_factory()
            if msg is not None:
                self._send(link, msg)

    def statustext(self, severity: int, text: str) -> None:
        self._send_all(lambda: M.MAVLink_statustext_message(severity, text.encode()[:50]))

    # ------------------------------------------------------------------ message builders
    def _msg(self, msg_id: int):
        """The message msg_id for the current state, or None if it has nothing to say."""
        b = self._builders.get(msg_id)
        if b is None:
            return None
        try:
            return b(self)
        except (ArithmeticError, ValueError, TypeError):  # e.g. int(NaN): never fatal, counted
            self.tx_guard.skipped += 1
            self.tx_guard.note(f"build:{msg_id}")
            return None

    def _heartbeat(self):
        if self.cfg.no_heartbeat:
            return None
        fw = self.firmware
        base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if fw.armed:
            base |= M.MAV_MODE_FLAG_SAFETY_ARMED
        status = M.MAV_STATE_ACTIVE if fw.armed else (
            M.MAV_STATE_STANDBY if self.estimator.est.attitude_valid else M.MAV_STATE_BOOT)
        if fw.armed and fw.descend:
            status = M.MAV_STATE_CRITICAL
        return M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, base,
                                           fw.custom_mode, status, 3)

    def _sys_status(self):
        est = self.estimator.est
        present = SENSORS_BASE | S.MAV_SYS_STATUS_PREARM_CHECK
        ev = int(self.params["EKF2_EV_CTRL"]) & (EV_HPOS | EV_VPOS)
        if ev and not self.cfg.own_position:
            present |= S.MAV_SYS_STATUS_SENSOR_VISION_POSITION
        if self.cfg.own_position:
            present |= S.MAV_SYS_STATUS_SENSOR_GPS
        enabled = present
        health = SENSORS_BASE if est.attitude_valid else SENSORS_BASE & ~S.MAV_SYS_STATUS_AHRS
        if est.vision_fused_recently and est.position_valid:
            health |= S.MAV_SYS_STATUS_SENSOR_VISION_POSITION
        if self.cfg.own_position and est.position_valid:
            health |= S.MAV_SYS_STATUS_SENSOR_GPS
        fw = self.firmware
        if not fw.armed and not fw.requirement_failure(fw.nav, self.clock.now_s, est, for_entry=True) \
                and not fw.descend:
            health |= S.MAV_SYS_STATUS_PREARM_CHECK
        drop = 0
        if self.rx.datagrams:
            drop = int(10000 * (self.rx.bad_data + self.rx.truncated) / max(1, self.rx.datagrams))
        return M.MAVLink_sys_status_message(present, enabled, health, 250, 16200, 500, 100,
                                            min(drop, 10000), self.rx.bad_data & 0xFFFF, 0, 0, 0, 0)

    def _extended_sys_state(self):
        return M.MAVLink_extended_sys_state_message(M.MAV_VTOL_STATE_UNDEFINED,
                                                    int(self.firmware.landed_state))

    def _attitude(self):
        est = self.estimator.est
        r, p, y = q_to_euler(est.q)
        w = est.rates_frd_rad_s
        return M.MAVLink_attitude_message(self.clock.now_ms, r, p, y, w[0], w[1], w[2])

    def _attitude_quaternion(self):
        est = self.estimator.est
        q, w = est.q, est.rates_frd_rad_s
        return M.MAVLink_attitude_quaternion_message(self.clock.now_ms, q[0], q[1], q[2], q[3],
                                                     w[0], w[1], w[2], [0.0, 0.0, 0.0, 0.0])

    def _local_position_ned(self):
        est = self.estimator.est
        if not est.position_valid:
            return None
        p, v = est.pos_ned_m, est.vel_ned_m_s
        return M.MAVLink_local_position_ned_message(self.clock.now_ms, p[0], p[1], p[2], v[0], v[1], v[2])

    def _global(self):
        """(lat_deg, lon_deg, alt_amsl_m, rel_alt_m) of the estimate (flat earth at home)."""
        est = self.estimator.est
        home = self.firmware.home.pos_ned_m if self.firmware.home else (0.0, 0.0, 0.0)
        p = est.pos_ned_m
        lat = HOME_LAT_DEG + math.degrees(p[0] / EARTH_R_M)
        lon = HOME_LON_DEG + math.degrees(p[1] / (EARTH_R_M * math.cos(math.radians(HOME_LAT_DEG))))
        return lat, lon, HOME_AMSL_M - p[2], home[2] - p[2]

    def _global_position_int(self):
        est = self.estimator.est
        if not est.position_valid:
            return None
        lat, lon, alt, rel = self._global()
        v = est.vel_ned_m_s
        hdg = int(math.degrees(est.euler_rad[2]) % 360.0 * 100) % 36000
        return M.MAVLink_global_position_int_message(self.clock.now_ms, int(lat * 1e7), int(lon * 1e7),
                                                     int(alt * 1000), int(rel * 1000), int(v[0] * 100),
                                                     int(v[1] * 100), int(v[2] * 100), hdg)

    def _odometry(self):
        est = self.estimator.est
        if not est.position_valid:
            return None
        p, v, q, w = est.pos_ned_m, est.vel_ned_m_s, est.q, est.rates_frd_rad_s
        # velocity in the child frame (body FRD), as MAVLink ODOMETRY specifies
        vb = q_rotate(q_conj(q), v)
        nan21 = [math.nan] + [0.0] * 20
        return M.MAVLink_odometry_message(self.clock.now_usec, M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_BODY_FRD,
                                          p[0], p[1], p[2], list(q), vb[0], vb[1], vb[2], w[0], w[1], w[2],
                                          nan21, nan21, 0, M.MAV_ESTIMATOR_TYPE_AUTOPILOT, 100)

    def _home_position(self):
        home = self.firmware.home
        if home is None:
            return None
        p = home.pos_ned_m
        lat = HOME_LAT_DEG + math.degrees(p[0] / EARTH_R_M)
        lon = HOME_LON_DEG + math.degrees(p[1] / (EARTH_R_M * math.cos(math.radians(HOME_LAT_DEG))))
        return M.MAVLink_home_position_message(int(lat * 1e7), int(lon * 1e7), int((HOME_AMSL_M - p[2]) * 1000),
                                               p[0], p[1], p[2], [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0,
                                               self.clock.now_usec)

    def _battery_status(self):
        cells = [4050] * 4 + [65535] * 6
        return M.MAVLink_battery_status_message(0, M.MAV_BATTERY_FUNCTION_ALL, M.MAV_BATTERY_TYPE_LIPO,
                                                2500, cells, 500 if self.firmware.armed else 50, -1, -1, 100,
                                                0, M.MAV_BATTERY_CHARGE_STATE_OK, [0, 0, 0, 0], 0, 0)

    def _system_time(self):
        return M.MAVLink_system_time_message(self._boot_unix_usec + self.clock.now_usec, self.clock.now_ms)

    def _vfr_hud(self):
        est = self.estimator.est
        v = est.vel_ned_m_s
        _, _, alt, _ = self._global()
        hdg = int(math.degrees(est.euler_rad[2]) % 360.0)
        thr = int(100 * (self._demand.thrust if self._demand is not None else 0.0))
        return M.MAVLink_vfr_hud_message(0.0, math.hypot(v[0], v[1]), hdg, thr,
                                         alt if est.z_valid else 0.0, -v[2])

    def _altitude(self):
        est = self.estimator.est
        if not est.z_valid:
            return None
        _, _, alt, rel = self._global()
        return M.MAVLink_altitude_message(self.clock.now_usec, alt, alt, -est.pos_ned_m[2], rel, math.nan,
                                          math.nan)

    def _highres_imu(self):
        est = self.estimator.est
        a = est.acc_ned_m_s2
        f = q_rotate(q_conj(est.q), (a[0], a[1], a[2] - self.true_params.g_m_s2))
        w = est.rates_frd_rad_s
        return M.MAVLink_highres_imu_message(self.clock.now_usec, f[0], f[1], f[2], w[0], w[1], w[2],
                                             0.21, 0.0, 0.42, 1013.25 - 0.12 * (-est.pos_ned_m[2]), 0.0,
                                             -est.pos_ned_m[2], 25.0, 0x1FFF, 0)

    def _attitude_target(self):
        d = self._demand
        if d is None or d.kind in ("off", "idle"):
            return None
        mask = ATT_IGNORE_ATTITUDE if d.kind == "rates" else 0
        r = d.rates_rad_s
        return M.MAVLink_attitude_target_message(self.clock.now_ms, mask, list(d.q_d), r[0], r[1], r[2], d.thrust)

    def _autopilot_version(self):
        return M.MAVLink_autopilot_version_message(CAPABILITIES, PX4_VERSION, PX4_VERSION, 0, 0,
                                                   [0] * 8, [0] * 8, [0] * 8, 0x26AC, 0x0011,
                                                   0x53494D0000000000 | self.cfg.sysid, [0] * 18)

    _builders = {
        M.MAVLINK_MSG_ID_HEARTBEAT: _heartbeat,
        M.MAVLINK_MSG_ID_SYS_STATUS: _sys_status,
        M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: _extended_sys_state,
        M.MAVLINK_MSG_ID_ATTITUDE: _attitude,
        M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: _attitude_quaternion,
        M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: _local_position_ned,
        M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: _global_position_int,
        M.MAVLINK_MSG_ID_ODOMETRY: _odometry,
        M.MAVLINK_MSG_ID_HOME_POSITION: _home_position,
        M.MAVLINK_MSG_ID_BATTERY_STATUS: _battery_status,
        M.MAVLINK_MSG_ID_SYSTEM_TIME: _system_time,
        M.MAVLINK_MSG_ID_VFR_HUD: _vfr_hud,
        M.MAVLINK_MSG_ID_ALTITUDE: _altitude,
        M.MAVLINK_MSG_ID_HIGHRES_IMU: _highres_imu,
        M.MAVLINK_MSG_ID_ATTITUDE_TARGET: _attitude_target,
        M.MAVLINK_MSG_ID_AUTOPILOT_VERSION: _autopilot_version,
    }

    # ------------------------------------------------------------------ receive
    def _drain(self, sock: socket.socket, link: Link) -> None:
        while True:
            try:
                data, addr = sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return  # e.g. ICMP port unreachable reported on the socket
            self.rx.datagrams += 1
            if self.cfg.link_loss and self.rng.random() < self.cfg.link_loss:
                self.rx.dropped_by_fault += 1
                continue
            if self.cfg.link_delay_s > 0.0:
                self._delayed_in.append((self.clock.now_s + self.cfg.link_delay_s, data, addr, link))
                continue
            self._datagram(data, addr, link)

    def _datagram(self, data: bytes, addr: tuple, link: Link) -> None:
        p = link.parser
        try:
            msgs = p.parse_buffer(data) or []
        except Exception:  # pymavlink raises assorted errors on hostile input
            msgs = []
            self.rx.bad_data += 1
        if p.buf_len() > 0:
            self.rx.truncated += 1
        p.buf = bytearray()
        p.buf_index = 0
        p.expected_length = mavlink2.HEADER_LEN_V1 + 2
        for m in msgs:
            if m.get_type() == "BAD_DATA":
                self.rx.bad_data += 1
                continue
            self.rx.messages += 1
            try:
                self._handle(m, addr, link)
            except Exception as exc:  # a message that decodes but makes no sense: count, go on
                self.rx.bad_data += 1
                self._log(f"dropped {m.get_type()}: {exc!r}")

    def _log(self, text: str) -> None:
        print(f"[sim t={self.clock.now_s:9.3f}] {text}", file=sys.stderr, flush=True)

    def _for_us(self, target_system: int, target_component: int | None = None) -> bool:
        if target_system not in (0, self.cfg.sysid):
            return False
        return target_component is None or target_component in (0, self.cfg.compid)

    def _handle(self, m, addr: tuple, link: Link) -> None:
        if m.get_srcSystem() == self.cfg.sysid and m.get_srcComponent() == self.cfg.compid:
            self.rx.foreign += 1  # our own packets looped back
            return
        if not link.peer_seen:  # PX4 latches the first client's address and keeps replying there
            link.remote = addr
            link.peer_seen = True
        t = m.get_type()
        h = self._handlers.get(t)
        if h is None:
            return  # heartbeats of other systems, telemetry of companions... nothing to do
        h(self, m, link)

    def _h_command_long(self, m, link: Link) -> None:
        if not self._for_us(m.target_system, m.target_component):
            self.rx.foreign += 1
            return
        params = (m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7)
        self._command(m.command, params, link, m)

    def _h_command_int(self, m, link: Link) -> None:
        if not self._for_us(m.target_system, m.target_component):
            self.rx.foreign += 1
            return
        params = (m.param1, m.param2, m.param3, m.param4, m.x * 1e-7, m.y * 1e-7, m.z)
        self._command(m.command, params, link, m)

    def _ack(self, link: Link, command: int, result: int, m, param2: int = 0) -> None:
        self._send(link, M.MAVLink_command_ack_message(command, result, 0, param2, m.get_srcSystem(),
                                                       m.get_srcComponent()))

    def _command(self, cmd: int, p: tuple, link: Link, m) -> None:
        fw, est, now = self.firmware, self.estimator.est, self.clock.now_s
        result = UNSUPPORTED
        if cmd == M.MAV_CMD_COMPONENT_ARM_DISARM:
            if not math.isfinite(p[0]):
                result = DENIED
            else:
                forced = math.isfinite(p[1]) and int(round(p[1])) == FORCE_DISARM_MAGIC
                result = fw.arm(now, est, p[0] > 0.5, forced=forced)
        elif cmd == M.MAV_CMD_DO_SET_MODE:
            if not all(math.isfinite(x) for x in p[:3]):
                result = DENIED
            elif int(p[0]) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                main, sub = int(p[1]), int(p[2])
                if main != 4:
                    sub = 0
                elif sub == 0:
                    sub = 4  # PX4: AUTO without sub mode means MISSION
                result = fw.set_mode(now, est, (main, sub))
            else:
                result = DENIED
        elif cmd == M.MAV_CMD_NAV_TAKEOFF:
            result = fw.takeoff(now, est, p[6])
        elif cmd == M.MAV_CMD_NAV_LAND:
            result = fw.land(now, est)
        elif cmd == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            result = fw.set_mode(now, est, (4, 5))
        elif cmd == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            result = self._set_interval(link, p[0], p[1])
        elif cmd == M.MAV_CMD_GET_MESSAGE_INTERVAL:
            if math.isfinite(p[0]) and int(p[0]) in self._builders:
                self._send(link, M.MAVLink_message_interval_message(int(p[0]), link.interval_us(int(p[0]))))
                result = ACCEPTED
            else:
                result = DENIED
        elif cmd == M.MAV_CMD_REQUEST_MESSAGE:
            result = self._request_message(link, p[0], m)
            if result == ACCEPTED:
                self._ack(link, cmd, result, m)  # ack first, then the message (PX4 order)
                msg = self._msg(int(p[0]))
                if msg is not None:
                    self._send(link, msg)
                return
        elif cmd == M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self._ack(link, cmd, ACCEPTED, m)
            self._send(link, self._autopilot_version())
            return
        elif cmd == M.MAV_CMD_PREFLIGHT_CALIBRATION or cmd == M.MAV_CMD_DO_REPOSITION:
            result = UNSUPPORTED
        self._ack(link, cmd, result, m)
        self._flush_firmware()

    def _set_interval(self, link: Link, msg_id: float, interval_us: float) -> int:
        if not (math.isfinite(msg_id) and math.isfinite(interval_us)):
            return DENIED
        mid = int(msg_id)
        if mid not in self._builders or mid == M.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return DENIED
        iv = int(interval_us)
        if iv == -1:
            link.set_interval(mid, math.inf, self.clock.now_s)
        elif iv == 0:
            link.set_interval(mid, None, self.clock.now_s)
        elif iv > 0:
            link.set_interval(mid, iv * 1e-6, self.clock.now_s)
        else:
            return DENIED
        return ACCEPTED

    def _request_message(self, link: Link, msg_id: float, m) -> int:
        if not math.isfinite(msg_id):
            return DENIED
        mid = int(msg_id)
        if mid not in self._builders:
            return UNSUPPORTED
        if self._msg(mid) is None:
            return FAILED if mid != M.MAVLINK_MSG_ID_HEARTBEAT else DENIED
        return ACCEPTED

    def _h_set_attitude_target(self, m, link: Link) -> None:
        if not self._for_us(m.target_system, m.target_component):
            self.rx.foreign += 1
            return
        mask = m.type_mask
        if mask & ATT_IGNORE_THRUST:
            return  # no thrust: not an offboard setpoint PX4 accepts for attitude/rate control
        q = None if mask & ATT_IGNORE_ATTITUDE else tuple(float(c) for c in m.q)
        rates = (0.0 if mask & ATT_IGNORE_ROLL_RATE else float(m.body_roll_rate),
                 0.0 if mask & ATT_IGNORE_PITCH_RATE else float(m.body_pitch_rate),
                 0.0 if mask & ATT_IGNORE_YAW_RATE else float(m.body_yaw_rate))
        if q is None and (mask & 7) == 7:
            return  # neither attitude nor any rate: nothing to control
        ok = self.firmware.on_attitude_setpoint(AttitudeSetpoint(self.clock.now_s, q, rates, float(m.thrust)))
        if not ok:
            self.rx.rejected_setpoints += 1

    def _h_set_position_target_local_ned(self, m, link: Link) -> None:
        if not self._for_us(m.target_system, m.target_component):
            self.rx.foreign += 1
            return
        if m.coordinate_frame != M.MAV_FRAME_LOCAL_NED:
            self.rx.rejected_setpoints += 1
            return
        mask = m.type_mask
        pos = tuple(None if mask & b else float(v) for b, v in
                    ((POS_IGNORE_X, m.x), (POS_IGNORE_Y, m.y), (POS_IGNORE_Z, m.z)))
        vel = tuple(None if mask & b else float(v) for b, v in
                    ((POS_IGNORE_VX, m.vx), (POS_IGNORE_VY, m.vy), (POS_IGNORE_VZ, m.vz)))
        pos = None if all(c is None for c in pos) else pos
        vel = None if all(c is None for c in vel) else vel
        sp = PositionSetpoint(self.clock.now_s, pos, vel,
                              None if mask & POS_IGNORE_YAW else float(m.yaw),
                              None if mask & POS_IGNORE_YAW_RATE else float(m.yaw_rate))
        if not self.firmware.on_position_setpoint(sp):
            self.rx.rejected_setpoints += 1

    def _vision(self, sample: VisionSample) -> None:
        self.estimator.on_vision(self.clock.now_s, sample)

    def _h_vision_position_estimate(self, m, link: Link) -> None:
        q = q_from_euler(m.roll, m.pitch, m.yaw) if all(math.isfinite(c) for c in (m.roll, m.pitch, m.yaw)) \
            else None
        self._vision(VisionSample((m.x, m.y, m.z), q))

    def _h_odometry(self, m, link: Link) -> None:
        est_type = getattr(m, "estimator_type", 0)
        if est_type == M.MAV_ESTIMATOR_TYPE_MOCAP or m.frame_id == MAV_FRAME_MOCAP_NED:
            self._mocap_not_fused("ODOMETRY (MOCAP)")
            return
        if est_type not in (M.MAV_ESTIMATOR_TYPE_UNKNOWN, M.MAV_ESTIMATOR_TYPE_VISION, M.MAV_ESTIMATOR_TYPE_VIO):
            return  # PX4 ignores other estimator types for EV
        if m.frame_id not in (M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_LOCAL_FRD):
            self.rx.rejected_setpoints += 1
            return
        vel = None
        if m.child_frame_id in (M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_LOCAL_FRD):
            vel = (m.vx, m.vy, m.vz)
        elif m.child_frame_id == M.MAV_FRAME_BODY_FRD and all(math.isfinite(c) for c in m.q):
            try:
                vel = q_rotate(q_normalise(tuple(m.q)), (m.vx, m.vy, m.vz))
            except ValueError:
                vel = None
        quality = getattr(m, "quality", 0)  # -1 failed, 0 unknown, 1..100
        if quality < 0:
            self.estimator.stats.rejected_quality += 1
            return
        self._vision(VisionSample((m.x, m.y, m.z), tuple(m.q), vel, quality))

    def _h_att_pos_mocap(self, m, link: Link) -> None:
        self._mocap_not_fused("ATT_POS_MOCAP")

    def _mocap_not_fused(self, what: str) -> None:
        self.rx.mocap_not_fused += 1
        if not self._mocap_warned:
            self._mocap_warned = True
            self.statustext(SEV_WARNING, f"{what} received: not fused by EKF2, send VISION")

    def _h_param_request_list(self, m, link: Link) -> None:
        if not self._for_us(m.target_system, m.target_component):
            self.rx.foreign += 1
            return
        for i in range(len(self.params)):
            self._send_param(link, i)

    def _h_param_request_read(self, m, link: Link) -> None:
        if not self._for_us(m.target_system, m.target_component):
            self.rx.foreign += 1
            return
        if m.param_index >= 0:
            if m.param_index < len(self.params):
                self._send_param(link, m.param_index)
            return
        name = _param_name(m.param_id)
        if name in self.params.index_of:
            self._send_param(link, self.params.index_of[name])

    def _h_param_set(self, m, link: Link) -> None:
        if not self._for_us(m.target_system, m.target_component):
            self.rx.foreign += 1
            return
        name = _param_name(m.param_id)
        spec = self.params.by_name.get(name)
        if spec is None:
            self.statustext(SEV_WARNING, f"param set: unknown {name[:30]}")
            return
        try:
            self.params.set(name, decode_value(spec, m.param_value, m.param_type))
            self._apply_param(name)
        except (ParamError, ValueError) as exc:
            self.statustext(SEV_WARNING, str(exc)[:50])
        self._send_param(link, self.params.index_of[name])  # the value now in force

    def _apply_param(self, name: str) -> None:
        if name == "MAV_SYS_ID":
            self.statustext(SEV_INFO, "MAV_SYS_ID takes effect after reboot")

    def _send_param(self, link: Link, index: int) -> None:
        spec = self.params.specs[index]
        wire = encode_value(spec, self.params[spec.name])
        self._send(link, M.MAVLink_param_value_message(spec.name.encode(), wire, spec.kind,
                                                       len(self.params), index))

    def _h_timesync(self, m, link: Link) -> None:
        if m.tc1 == 0:
            self._send(link, M.MAVLink_timesync_message(self.clock.now_usec * 1000, m.ts1))

    def _h_heartbeat(self, m, link: Link) -> None:
        return

    _handlers = {
        "COMMAND_LONG": _h_command_long,
        "COMMAND_INT": _h_command_int,
        "SET_ATTITUDE_TARGET": _h_set_attitude_target,
        "SET_POSITION_TARGET_LOCAL_NED": _h_set_position_target_local_ned,
        "VISION_POSITION_ESTIMATE": _h_vision_position_estimate,
        "ODOMETRY": _h_odometry,
        "ATT_POS_MOCAP": _h_att_pos_mocap,
        "PARAM_REQUEST_LIST": _h_param_request_list,
        "PARAM_REQUEST_READ": _h_param_request_read,
        "PARAM_SET": _h_param_set,
        "TIMESYNC": _h_timesync,
        "HEARTBEAT": _h_heartbeat,
    }

    # ------------------------------------------------------------------ control + physics
    def _refresh_gains(self) -> None:
        p = self.params
        if p.version == self._gains_version:
            return
        self._gains_version = p.version
        self.att_ctrl.set_gains((p["MC_ROLL_P"], p["MC_PITCH_P"], p["MC_YAW_P"]), p["MC_YAW_WEIGHT"],
                                (math.radians(p["MC_ROLLRATE_MAX"]), math.radians(p["MC_PITCHRATE_MAX"]),
                                 math.radians(p["MC_YAWRATE_MAX"])))
        self.rate_ctrl.set_gains(
            (p["MC_ROLLRATE_P"], p["MC_PITCHRATE_P"], p["MC_YAWRATE_P"]),
            (p["MC_ROLLRATE_I"], p["MC_PITCHRATE_I"], p["MC_YAWRATE_I"]),
            (p["MC_ROLLRATE_D"], p["MC_PITCHRATE_D"], p["MC_YAWRATE_D"]),
            (p["MC_ROLLRATE_K"], p["MC_PITCHRATE_K"], p["MC_YAWRATE_K"]),
            (p["MC_RR_INT_LIM"], p["MC_PR_INT_LIM"], p["MC_YR_INT_LIM"]))

    def _flush_firmware(self) -> None:
        fw = self.firmware
        for sev, text in fw.outbox:
            self.statustext(sev, text)
        fw.outbox.clear()
        if fw.mode_changed:
            fw.mode_changed = False
            self._send_all(self._heartbeat)

    def step(self) -> None:
        """One control period: firmware, attitude/rate loops, mixer, physics, estimate."""
        now = self.clock.now_s
        est = self.estimator.est
        self._refresh_gains()
        d = self.firmware.update(now, est, CONTROL_DT_S)
        self._demand = d
        if d.kind == "off":
            self._rotor_cmd[:] = 0.0
            self.rate_ctrl.reset_integral()
        elif d.kind == "idle":
            self.rate_ctrl.reset_integral()
            w = self.mixer.rotor_speeds_for(self.scaling.wrench(IDLE_THRUST, (0.0, 0.0, 0.0)))
            self._rotor_cmd[:] = w
        else:
            if d.kind == "attitude":
                rate_sp = self.att_ctrl.update(est.q, d.q_d, d.yaw_rate_ff_rad_s)
            else:
                rate_sp = d.rates_rad_s
            landed = self.firmware.landed and d.thrust < 0.5 * self.params["MPC_THR_HOVER"]
            torque = self.rate_ctrl.update(est.rates_frd_rad_s, rate_sp, CONTROL_DT_S, landed)
            self._rotor_cmd[:] = self.mixer.rotor_speeds_for(self.scaling.wrench(d.thrust, torque))
        if not np.isfinite(self._rotor_cmd).all():  # never let NaN/inf reach the plant
            self.nonfinite_commands += 1
            self._rotor_cmd[:] = 0.0
            self.rate_ctrl.reset_integral()
        self._flush_firmware()
        # physics, split at mocap capture instants (1 ms grid)
        t_end = round(now + CONTROL_DT_S, 6)
        t = now
        wind = self._wind.at(now)
        while self.pose is not None and self.pose.next_capture_s() <= t_end + 1e-9:
            tc = self.pose.next_capture_s()
            if tc > t + 1e-9:
                self.quad.step(self._rotor_cmd, round(tc - t, 6), wind)
                t = tc
            x = self.quad._x.tolist()
            self.pose.capture(tc, x[0:3], x[6:10])
        if t_end > t + 1e-9:
            self.quad.step(self._rotor_cmd, round(t_end - t, 6), wind)
        self.clock.advance_to(t_end)
        x = self.quad._x.tolist()
        self.estimator.update(t_end, CONTROL_DT_S, x[0:3], x[3:6], x[6:10], x[10:13],
                              self.quad._acc.tolist(), self.quad.on_ground)
        self._telemetry()
        self.steps += 1

    def _telemetry(self) -> None:
        now = self.clock.now_s
        for link in self.links:
            for mid, entry in link.streams.items():
                if now + 1e-9 >= entry[1]:
                    iv = entry[0]
                    entry[1] += iv
                    if entry[1] < now - iv:  # fell behind (e.g. after a rate change): resync
                        entry[1] = now + iv
                    msg = self._msg(mid)
                    if msg is not None:
                        self._send(link, msg)

    # ------------------------------------------------------------------ main loop
    def _io_until(self, wall_deadline: float) -> None:
        socks = [lk.sock for lk in self.links]
        by_sock = {lk.sock: lk for lk in self.links}
        while True:
            now_wall = time.monotonic()
            # what else is due before the deadline: pose frames, delayed packets
            nxt = wall_deadline
            if self.pose is not None and self.pose.pending:
                self.pose.deliver_due(self._sim_time_at(now_wall))
                nxt = min(nxt, self._wall_of(self.pose.next_delivery_s()))
            if self._delayed_in or self._delayed_out:
                self._flush_delayed(self._sim_time_at(now_wall))
                if self._delayed_in:
                    nxt = min(nxt, self._wall_of(self._delayed_in[0][0]))
                if self._delayed_out:
                    nxt = min(nxt, self._wall_of(self._delayed_out[0][0]))
            # always poll at least once per step, even when late: a loop that is behind must
            # still hear its links (otherwise it flies stale setpoints until it catches up)
            timeout = max(0.0, nxt - now_wall)
            try:
                ready, _, _ = select.select(socks, [], [], timeout)
            except InterruptedError:
                ready = []
            for s in ready:
                self._drain(s, by_sock[s])
            if time.monotonic() >= wall_deadline:
                return

    def _sim_time_at(self, wall: float) -> float:
        """Simulated time corresponding to a wall time (capped at the current step)."""
        return min(self.clock.now_s, self.clock.now_s - (self.clock.wall_deadline() - wall) * self.clock.speed)

    def _wall_of(self, sim_s: float) -> float:
        return self.clock.wall_deadline() + (sim_s - self.clock.now_s) / self.clock.speed

    def _flush_delayed(self, sim_now: float) -> None:
        while self._delayed_out and self._delayed_out[0][0] <= sim_now + 1e-9:
            _, buf, addr, link = self._delayed_out.popleft()
            self._sendto(link, buf, addr)
        while self._delayed_in and self._delayed_in[0][0] <= sim_now + 1e-9:
            _, data, addr, link = self._delayed_in.popleft()
            self._datagram(data, addr, link)

    def stats(self) -> dict:
        """The statistics line printed at exit (FQLSNI_SIM_STATS): steps, pacing, traffic."""
        clock = self.clock
        return {"sim_time_s": round(clock.now_s, 3), "steps": self.steps,
                "step_wall_us": round(1e6 * self.step_wall_s / max(1, self.steps), 1),
                "speed": clock.speed, "achieved_speed": round(clock.achieved_speed(time.monotonic()), 3),
                "pacing_slips": clock.slips, "behind_sim_s": round(clock.behind_sim_s, 3),
                "rx": vars(self.rx), "tx_guard": vars(self.tx_guard),
                "nonfinite_commands": self.nonfinite_commands,
                "sent": {lk.name: lk.sent for lk in self.links},
                "pose_sent": self.pose.sent if self.pose else 0,
                "estimator": vars(self.estimator.stats), "firmware": vars(self.firmware.counters),
                "gc_collections": list(self.gc.collections),
                "gc_pause_max_ms": round(max(self.gc.pause_ms, default=0.0), 3)}

    def run(self, duration_s: float | None = None, on_ready=None, should_stop=None) -> None:
        """Run until stop(), duration_s of simulated time, or should_stop() (polled every ~0.25 s wall)."""
        self.clock = SimClock(speed=self.cfg.speed)
        self.estimator.update(0.0, CONTROL_DT_S, self.quad._x[0:3], self.quad._x[3:6], self.quad._x[6:10],
                              self.quad._x[10:13], self.quad._acc, True)
        self._send_all(self._heartbeat)
        if on_ready is not None:
            on_ready(self)
        next_poll = time.monotonic() + 0.25
        with self.gc:  # cyclic GC only right after the step's output is out (sitl_bridge.gc_pacer)
            while self._running and (duration_s is None or self.clock.now_s < duration_s):
                t0 = time.monotonic()
                if should_stop is not None and t0 >= next_poll:
                    next_poll = t0 + 0.25
                    if should_stop():
                        break
                self.step()
                t1 = time.monotonic()
                self.step_wall_s += t1 - t0
                self.clock.check_lag(t1)
                report = self.clock.speed_report(t1)
                if report is not None:
                    self._log(report.text())
                self.gc.collect_if_due()  # in the step's slack, before waiting for its wall time
                self._io_until(self.clock.wall_deadline())
                if self.pose is not None:
                    self.pose.deliver_due(self.clock.now_s)
                self._flush_delayed(self.clock.now_s)


class _WindSource:
    """Wind (NED m/s) per control step, sampled from simulator.wind in blocks (cheap per step)."""

    BLOCK_S = 2.0

    def __init__(self, model: str, seed: int) -> None:
        self.model = model
        self._zero = np.zeros(3)
        self._field = None
        if model != "none":
            from simulator.wind import DrydenConfig, GustConfig, WindConfig, WindField, wind_preset
            cfg = WindConfig(gust=GustConfig(), dryden=DrydenConfig()) if model == "both" else wind_preset(model)
            self._field = WindField(cfg, dt_s=0.01, seed=seed)
        self._t0 = -1.0
        self._block = None

    def at(self, t_s: float):
        if self._field is None:
            return self._zero
        if self._block is None or not (self._t0 <= t_s < self._t0 + self.BLOCK_S - CONTROL_DT_S / 2):
            self._t0 = t_s
            ts = t_s + np.arange(int(round(self.BLOCK_S / CONTROL_DT_S))) * CONTROL_DT_S
            self._block = self._field.sample(ts)
        i = min(int(round((t_s - self._t0) / CONTROL_DT_S)), len(self._block) - 1)
        return self._block[i]


def _param_name(raw) -> str:
    if isinstance(raw, (bytes, bytearray)):
        raw = raw.decode("ascii", errors="replace")
    return str(raw).split("\x00", 1)[0].strip()
