"""The mocap stream (rate, noise, latency, dropouts) and EKF2-style vision fusion, over UDP."""

from __future__ import annotations

import math
import os
import socket
import statistics
import time

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as M  # noqa: E402

from sim_rig import TEST_PREFLIGHT_S  # noqa: E402
from simulator.launch import FaultConfig, SimConfig, free_udp_port, start_simulator  # noqa: E402

pytestmark = pytest.mark.timeout(90)


def _cfg(**kw) -> SimConfig:
    base = dict(offboard_port=free_udp_port(), vehicle_port=free_udp_port(), gcs_port=0,
                pose_port=free_udp_port(), preflight_s=TEST_PREFLIGHT_S)
    base.update(kw)
    return SimConfig(**base)


class PoseReceiver:
    """Raw UDP socket on the pose port, parsing ATT_POS_MOCAP with arrival wall times."""

    def __init__(self, port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.settimeout(0.05)
        self.mav = M.MAVLink(None)
        self.frames: list[tuple[float, object]] = []

    def collect(self, wall_s: float, on_frame=None) -> None:
        end = time.monotonic() + wall_s
        while time.monotonic() < end:
            try:
                data = self.sock.recv(4096)
            except socket.timeout:
                continue
            t = time.monotonic()
            for m in self.mav.parse_buffer(data) or []:
                if m.get_type() == "ATT_POS_MOCAP":
                    self.frames.append((t, m))
                    if on_frame is not None:
                        on_frame(m)

    def close(self) -> None:
        self.sock.close()


def test_pose_stream_runs_at_100_hz_in_simulated_time_with_the_configured_noise():
    cfg = _cfg(speed=4.0, pose_position_std_m=0.002, pose_attitude_std_deg=0.5)
    rx = PoseReceiver(cfg.pose_port)
    try:
        with start_simulator(cfg):
            rx.collect(2.5)
    finally:
        rx.close()
    frames = [m for _, m in rx.frames]
    assert len(frames) > 500
    m0 = frames[0]
    assert m0.get_srcSystem() == 200 and m0.get_srcComponent() == 1
    assert math.isnan(m0.covariance[0])
    stamps = [m.time_usec for m in frames]
    assert all(b > a for a, b in zip(stamps, stamps[1:]))  # monotonic
    rate = (len(stamps) - 1) / ((stamps[-1] - stamps[0]) * 1e-6)
    assert rate == pytest.approx(100.0, rel=0.02)
    # vehicle at rest on the ground at the origin: the spread is the configured noise
    xs = [m.x for m in frames[50:]]
    assert statistics.pstdev(xs) == pytest.approx(0.002, rel=0.2)
    assert abs(statistics.fmean(xs)) < 0.001
    q = frames[-1].q
    assert math.isclose(math.sqrt(sum(c * c for c in q)), 1.0, abs_tol=1e-5)


def test_pose_latency_and_dropouts_are_as_configured():
    latency_ms, dropout = 40.0, 0.3
    cfg = _cfg(speed=1.0, faults=FaultConfig(pose_latency_ms=latency_ms, pose_dropout=dropout))
    rx = PoseReceiver(cfg.pose_port)
    try:
        with start_simulator(cfg) as sim:
            # vehicle clock vs wall: TIMESYNC round trips on the offboard link
            link = mavutil.mavlink_connection(f"udpin:127.0.0.1:{cfg.offboard_port}", source_system=245)
            link.wait_heartbeat(timeout=10)
            samples = []  # (rtt, vehicle_s - wall_s)
            for i in range(20):
                t0 = time.monotonic()
                link.mav.timesync_send(0, i + 1)
                r = link.recv_match(type="TIMESYNC", blocking=True, timeout=1)
                t1 = time.monotonic()
                if r is not None and r.ts1 == i + 1:
                    samples.append((t1 - t0, r.tc1 * 1e-9 - (t0 + t1) / 2))
            assert samples, "no TIMESYNC reply"
            rtt, off = min(samples)  # the quickest round trip pins the clock offset best
            assert rtt < 0.05
            rx.collect(3.0)
            link.close()
            assert sim.alive()
    finally:
        rx.close()
    ages_ms = [1e3 * ((t + off) - m.time_usec * 1e-6) for t, m in rx.frames]
    assert statistics.median(ages_ms) == pytest.approx(latency_ms, abs=8.0)
    stamps = [m.time_usec for _, m in rx.frames]
    expected = (stamps[-1] - stamps[0]) / 10_000 + 1
    lost = 1.0 - len(stamps) / expected
    assert lost == pytest.approx(dropout, abs=0.08)


OFFSET_X_M = 1.0  # forwarded poses are moved by this: a fused pose moves the estimate, an unfused one not


class _Shifted:
    """A mocap frame OFFSET_X_M further north (the vehicle sits at the origin)."""

    def __init__(self, m) -> None:
        self.time_usec, self.q, self.x, self.y, self.z = m.time_usec, m.q, m.x + OFFSET_X_M, m.y, m.z


def _fused(lpos) -> bool:
    """Whether the vehicle's LOCAL_POSITION_NED (sent from boot, fused or not) took the pose."""
    return bool(lpos) and abs(lpos[-1].x - OFFSET_X_M) < 0.05


def _forwarding_run(cfg: SimConfig, forward, wall_s: float = 3.0, params: dict | None = None):
    """Forward mocap frames (shifted, _Shifted) with forward(link, msg) as a ground station
    (which hears STATUSTEXT); return (LOCAL_POSITION_NED list, texts, frames)."""
    rx = PoseReceiver(cfg.pose_port)
    lpos, texts = [], []
    try:
        with start_simulator(cfg):
            link = mavutil.mavlink_connection(f"udpin:127.0.0.1:{cfg.offboard_port}", source_system=245,
                                              source_component=190)
            link.wait_heartbeat(timeout=10)
            last_hb = [0.0]

            def on_frame(m):
                if time.monotonic() - last_hb[0] > 0.5:
                    last_hb[0] = time.monotonic()
                    link.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
                forward(link, _Shifted(m))
                while (r := link.recv_match(blocking=False)) is not None:
                    if r.get_type() == "LOCAL_POSITION_NED":
                        lpos.append(r)
                    elif r.get_type() == "STATUSTEXT":
                        texts.append(r.text)
            rx.collect(wall_s, on_frame)
            link.close()
    finally:
        rx.close()
    return lpos, texts, [m for _, m in rx.frames]


def _as_vision(link, m):
    w, x, y, z = m.q
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    link.mav.vision_position_estimate_send(m.time_usec, m.x, m.y, m.z, roll, pitch, yaw)


def _as_odometry(estimator_type, frame):
    def send(link, m):
        nan = [math.nan] + [0.0] * 20
        link.mav.odometry_send(m.time_usec, frame, M.MAV_FRAME_BODY_FRD, m.x, m.y, m.z, list(m.q),
                               math.nan, math.nan, math.nan, math.nan, math.nan, math.nan, nan, nan, 0,
                               estimator_type, 100)
    return send


def test_vision_position_estimate_is_fused_into_local_position():
    lpos, _, frames = _forwarding_run(_cfg(speed=2.0), _as_vision)
    assert len(lpos) > 20, "vehicle never reported a local position"
    last = lpos[-1]
    assert abs(last.x - (frames[-1].x + OFFSET_X_M)) < 0.02 and abs(last.z - frames[-1].z) < 0.02


def test_odometry_vision_is_fused_but_mocap_is_received_and_not_fused():
    lpos, _, _ = _forwarding_run(_cfg(speed=2.0), _as_odometry(M.MAV_ESTIMATOR_TYPE_VISION,
                                                                M.MAV_FRAME_LOCAL_NED))
    assert len(lpos) > 20 and _fused(lpos)
    lpos, texts, frames = _forwarding_run(_cfg(speed=2.0), _as_odometry(M.MAV_ESTIMATOR_TYPE_MOCAP,
                                                                         M.MAV_FRAME_LOCAL_NED))
    assert frames and lpos and not _fused(lpos)
    assert sum("not fused" in t for t in texts) == 1


def test_att_pos_mocap_forwarded_as_is_is_not_fused_and_said_once():
    def raw(link, m):
        link.mav.att_pos_mocap_send(m.time_usec, list(m.q), m.x, m.y, m.z)
    lpos, texts, frames = _forwarding_run(_cfg(speed=2.0), raw)
    assert frames and lpos and not _fused(lpos)
    assert sum("not fused" in t for t in texts) == 1


def test_ekf2_ev_ctrl_zero_disables_vision_fusion():
    cfg = _cfg(speed=2.0, faults=FaultConfig(param_overrides={"EKF2_EV_CTRL": 0}))
    lpos, _, frames = _forwarding_run(cfg, _as_vision)
    assert frames and lpos and not _fused(lpos)


def test_without_pose_or_own_position_the_position_is_invalid_and_arming_in_position_mode_fails():
    cfg = _cfg(speed=4.0, pose_port=0)
    with start_simulator(cfg):
        link = mavutil.mavlink_connection(f"udpin:127.0.0.1:{cfg.offboard_port}", source_system=245,
                                          source_component=190)
        link.wait_heartbeat(timeout=10)
        got = {}
        end = time.monotonic() + 1.5
        while time.monotonic() < end:
            m = link.recv_match(blocking=True, timeout=0.1)
            if m is not None:
                got[m.get_type()] = m
        # LOCAL_POSITION_NED goes out anyway (as PX4's EKF2); no global position, not ready to arm
        assert "ATTITUDE" in got and "LOCAL_POSITION_NED" in got and "GLOBAL_POSITION_INT" not in got
        assert got["HEARTBEAT"].system_status == M.MAV_STATE_UNINIT
        ss = got["SYS_STATUS"]
        assert ss.onboard_control_sensors_present & M.MAV_SYS_STATUS_SENSOR_VISION_POSITION
        assert not ss.onboard_control_sensors_health & M.MAV_SYS_STATUS_SENSOR_VISION_POSITION
        assert not ss.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK
        link.mav.command_long_send(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        ack = link.recv_match(type="COMMAND_ACK", blocking=True, timeout=3)
        assert ack is not None and ack.result == M.MAV_RESULT_TEMPORARILY_REJECTED
        link.close()


def test_pose_stream_saturates_a_diverged_position_instead_of_crashing():
    import socket as _socket

    from pymavlink.dialects.v20 import common as M

    from simulator.pose_stream import PoseStream, PoseStreamConfig

    rx = _socket.socket(_socket.AF_INET, _socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(2.0)
    stream = PoseStream(PoseStreamConfig(port=rx.getsockname()[1]))
    try:
        stream.capture(0.0, (1e39, 0.0, -1.0), (1.0, 0.0, 0.0, 0.0))  # beyond float32
        assert stream.deliver_due(1.0) == 1
        m = M.MAVLink(None, 1, 1).parse_buffer(rx.recv(2048))[0]
        assert m.get_type() == "ATT_POS_MOCAP" and 3e38 < m.x < 3.5e38 and stream.tx_guard.saturated == 1
    finally:
        stream.close()
        rx.close()
