"""Every FaultConfig field really impairs the simulated vehicle (for ``fqlsni check``'s tests)."""

from __future__ import annotations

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


def _cfg(faults: FaultConfig, **kw) -> SimConfig:
    base = dict(offboard_port=free_udp_port(), vehicle_port=free_udp_port(), gcs_port=0, pose_port=0,
                faults=faults, preflight_s=TEST_PREFLIGHT_S)
    base.update(kw)
    return SimConfig(**base)


def _client(cfg: SimConfig):
    return mavutil.mavlink_connection(f"udpin:127.0.0.1:{cfg.offboard_port}", source_system=245,
                                      source_component=190)


def _collect(link, wall_s: float) -> list:
    out, end = [], time.monotonic() + wall_s
    while time.monotonic() < end:
        m = link.recv_match(blocking=True, timeout=0.05)
        if m is not None and m.get_type() != "BAD_DATA":
            out.append((time.monotonic(), m))
    return out


def _timesync_rtts(link, n: int, gap_s: float = 0.02) -> tuple[int, list[float]]:
    """Send n TIMESYNC requests; (replies, RTTs in wall seconds)."""
    sent_at, rtts = {}, []
    for i in range(1, n + 1):
        sent_at[i] = time.monotonic()
        link.mav.timesync_send(0, i)
        end = time.monotonic() + gap_s
        while time.monotonic() < end:
            m = link.recv_match(type="TIMESYNC", blocking=True, timeout=0.005)
            if m is not None and m.tc1 != 0 and m.ts1 in sent_at:
                rtts.append(time.monotonic() - sent_at.pop(m.ts1))
    end = time.monotonic() + 1.0
    while time.monotonic() < end:
        m = link.recv_match(type="TIMESYNC", blocking=True, timeout=0.05)
        if m is not None and m.tc1 != 0 and m.ts1 in sent_at:
            rtts.append(time.monotonic() - sent_at.pop(m.ts1))
    return len(rtts), rtts


def test_link_loss_drops_datagrams_in_both_directions():
    cfg = _cfg(FaultConfig(link_loss=0.5), speed=2.0)
    with start_simulator(cfg):
        link = _client(cfg)
        msgs = [m for _, m in _collect(link, 3.0) if m.get_type() == "ATTITUDE"]
        stamps = [m.time_boot_ms for m in msgs]
        expected = (stamps[-1] - stamps[0]) / 20.0 + 1  # 50 Hz default stream
        assert len(msgs) / expected == pytest.approx(0.5, abs=0.1)
        replies, _ = _timesync_rtts(link, 200)
        assert replies / 200 == pytest.approx(0.25, abs=0.1)  # request and reply each lost half the time
        link.close()


def test_link_delay_adds_to_the_round_trip_time():
    cfg = _cfg(FaultConfig(link_delay_ms=100.0), speed=1.0)
    with start_simulator(cfg):
        link = _client(cfg)
        link.wait_heartbeat(timeout=10)
        replies, rtts = _timesync_rtts(link, 20, gap_s=0.05)
        link.close()
    assert replies >= 15
    assert statistics.median(rtts) == pytest.approx(0.200, abs=0.04)


def test_no_heartbeat_silences_heartbeat_but_not_telemetry():
    cfg = _cfg(FaultConfig(no_heartbeat=True), speed=2.0)
    with start_simulator(cfg):
        link = _client(cfg)
        types = {m.get_type() for _, m in _collect(link, 2.5)}
        link.close()
    assert "ATTITUDE" in types and "SYS_STATUS" in types
    assert "HEARTBEAT" not in types


def test_pose_rate_and_param_overrides_take_effect():
    pose_port = free_udp_port()
    cfg = _cfg(FaultConfig(pose_rate_hz=30.0, param_overrides={"COM_OF_LOSS_T": 0.5, "COM_OBL_RC_ACT": 4}),
               speed=2.0, pose_port=pose_port)
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", pose_port))
    rx.settimeout(0.05)
    parser = M.MAVLink(None)
    stamps = []
    with start_simulator(cfg):
        end = time.monotonic() + 2.0
        while time.monotonic() < end:
            try:
                data = rx.recv(2048)
            except socket.timeout:
                continue
            stamps += [m.time_usec for m in parser.parse_buffer(data) or [] if m.get_type() == "ATT_POS_MOCAP"]
        link = _client(cfg)
        link.wait_heartbeat(timeout=10)
        values = {}
        for name in ("COM_OF_LOSS_T", "COM_OBL_RC_ACT"):
            link.mav.param_request_read_send(1, 1, name.encode(), -1)
            m = link.recv_match(type="PARAM_VALUE", blocking=True, timeout=3)
            values[m.param_id] = m
        link.close()
    rx.close()
    rate = (len(stamps) - 1) / ((stamps[-1] - stamps[0]) * 1e-6)
    assert rate == pytest.approx(30.0, rel=0.03)
    assert values["COM_OF_LOSS_T"].param_value == pytest.approx(0.5)
    import struct
    assert struct.unpack("<i", struct.pack("<f", values["COM_OBL_RC_ACT"].param_value))[0] == 4


@pytest.mark.parametrize("bad", [
    dict(pose_rate_hz=0.0), dict(pose_dropout=1.5), dict(link_loss=float("nan")),
    dict(link_delay_ms=-1.0), dict(pose_latency_ms=float("inf")),
    dict(param_overrides={"COM_OF_LOSS_T": float("nan")}), dict(param_overrides={"NO_SUCH_PARAM": 1}),
    dict(param_overrides={"COM_OBL_RC_ACT": 99}),
])
def test_bad_fault_values_are_clear_errors(bad):
    with pytest.raises(ValueError):
        FaultConfig(**bad).validate()
