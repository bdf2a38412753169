"""The simulator boots as PX4 v1.15.4 SIH: preflight period, what is sent when, STATUSTEXT
to a ground station only, chunked; `_HASH_CHECK`. In-process vehicle, real MAVLink bytes
over a real UDP socket (tests/sim_rig.py)."""

from __future__ import annotations

import os
import socket
import struct

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as M  # noqa: E402

from sim_rig import steps, vehicle  # noqa: E402
from simulator.__main__ import add_arguments, sim_config_from_args  # noqa: E402
from simulator.boot import BootModel  # noqa: E402
from simulator.launch import SimConfig, free_udp_port  # noqa: E402
from simulator.px4_params import ParamStore, build_specs, param_hash  # noqa: E402
from simulator.statustext import chunks  # noqa: E402

DENIED = "Arming denied: Resolve system health failures first\t"


class Peer:
    """A UDP socket where the vehicle's offboard link sends; frames in via receive_datagram."""

    def __init__(self, preflight_s: float = 3.0) -> None:
        self.port = free_udp_port()
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", self.port))
        self.sock.setblocking(False)
        self.v = vehicle(offboard_port=self.port, preflight_s=preflight_s)
        self.mav = M.MAVLink(None, 245, 190)
        self.parser = M.MAVLink(None)
        self.got: list = []

    def send(self, msg) -> None:
        self.v.receive_datagram(msg.pack(self.mav), ("127.0.0.1", self.port), self.v.links[0])

    def heartbeat(self, mav_type: int) -> None:
        self.send(M.MAVLink_heartbeat_message(mav_type, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 4))

    def arm(self) -> None:
        self.send(M.MAVLink_command_long_message(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0))

    def drain(self) -> list:
        new = []
        while True:
            try:
                data = self.sock.recv(65535)
            except BlockingIOError:
                break
            new += [m for m in self.parser.parse_buffer(data) or [] if m.get_type() != "BAD_DATA"]
        self.got += new
        return new

    def close(self) -> None:
        self.v.close()
        self.sock.close()


@pytest.fixture
def peer():
    p = Peer()
    yield p
    p.close()


def _types(msgs) -> set:
    return {m.get_type() for m in msgs}


def test_preflight_telemetry_then_attitude_then_standby_and_prearm(peer):
    v = peer.v
    steps(v, 0.5)
    early = peer.drain()
    assert {"HEARTBEAT", "SYS_STATUS", "EXTENDED_SYS_STATE", "LOCAL_POSITION_NED", "ODOMETRY"} <= _types(early)
    assert not _types(early) & {"ATTITUDE", "ATTITUDE_QUATERNION", "GLOBAL_POSITION_INT"}
    hb = v.streams.heartbeat()
    ss = v.streams.build(M.MAVLINK_MSG_ID_SYS_STATUS)
    assert hb.system_status == M.MAV_STATE_UNINIT and not ss.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK
    assert not ss.onboard_control_sensors_present & M.MAV_SYS_STATUS_PREARM_CHECK  # health field only, as PX4
    n = len(peer.got)
    steps(v, 1.1, lambda _: peer.drain())  # 1.6 s: attitude valid min(2.5, S/2) = 1.5 s before S = 3 s
    peer.drain()
    assert _types(peer.got[n:]) >= {"ATTITUDE", "ATTITUDE_QUATERNION", "GLOBAL_POSITION_INT"}
    assert v.streams.heartbeat().system_status == M.MAV_STATE_UNINIT
    steps(v, 1.5, lambda _: peer.drain())  # 3.1 s
    ss = v.streams.build(M.MAVLINK_MSG_ID_SYS_STATUS)
    assert v.streams.heartbeat().system_status == M.MAV_STATE_STANDBY
    assert ss.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK


def test_arming_during_preflight_is_refused_with_px4s_text_to_a_ground_station_only(peer):
    v = peer.v
    steps(v, 0.2)
    peer.drain()
    peer.heartbeat(M.MAV_TYPE_ONBOARD_CONTROLLER)
    peer.arm()
    got = peer.drain()
    acks = [m for m in got if m.get_type() == "COMMAND_ACK"]
    assert acks and acks[0].result == M.MAV_RESULT_TEMPORARILY_REJECTED
    assert "STATUSTEXT" not in _types(got)  # PX4 tells a ground station only
    peer.heartbeat(M.MAV_TYPE_GCS)  # the queued text (younger than 5 s) goes out now
    texts = [m for m in peer.drain() if m.get_type() == "STATUSTEXT"]
    denial = [m for m in texts if m.text.startswith("Arming denied")]
    assert denial, [m.text for m in texts]
    first = texts.index(denial[0])
    head, tail = texts[first], texts[first + 1]
    assert head.severity == tail.severity == M.MAV_SEVERITY_CRITICAL
    assert (head.text, head.chunk_seq, tail.text, tail.chunk_seq) == (DENIED[:50], 0, DENIED[50:], 1)
    assert head.id == tail.id
    peer.arm()  # while the GCS is connected: at once, after the ACK, with the next id
    got = peer.drain()
    assert [m.get_type() for m in got][:3] == ["COMMAND_ACK", "STATUSTEXT", "STATUSTEXT"]
    assert got[1].id == head.id + 1
    steps(v, 3.0, lambda _: peer.drain())  # preflight over (3 s); drained so that no datagram is lost
    peer.heartbeat(M.MAV_TYPE_GCS)
    peer.arm()
    got = peer.drain()
    assert [m.result for m in got if m.get_type() == "COMMAND_ACK"] == [M.MAV_RESULT_ACCEPTED]
    assert "Armed by external command\t" in [m.text for m in got if m.get_type() == "STATUSTEXT"]


def test_statustext_waits_at_most_5_s_for_a_ground_station(peer):
    v = peer.v
    steps(v, 0.2)
    peer.arm()
    steps(v, 5.2)  # older than 5 s when the GCS connects: dropped, as PX4's stale rule
    peer.drain()
    peer.heartbeat(M.MAV_TYPE_GCS)
    assert not any(m.get_type() == "STATUSTEXT" and m.text.startswith("Arming denied") for m in peer.drain())
    assert v.texts.stats()["offboard"]["dropped"] >= 1


def test_chunks_follow_px4():
    one = chunks(6, "short", 7)
    assert len(one) == 1 and (one[0].text, one[0].id, one[0].chunk_seq) == ("short", 7, 0)
    exact = chunks(6, "x" * 50, 1)
    assert len(exact) == 1  # exactly 50: one chunk, no padding one
    long = chunks(2, "y" * 120 + "z" * 30, 65536 + 3)
    assert [len(m.text) for m in long] == [50, 50, 26] and {m.id for m in long} == {3}  # 126 characters at most
    assert [m.chunk_seq for m in long] == [0, 1, 2]


def test_param_list_starts_with_hash_check_outside_param_count(peer):
    v = peer.v
    peer.send(M.MAVLink_param_request_list_message(1, 1))
    values = [m for m in peer.drain() if m.get_type() == "PARAM_VALUE"]
    assert len(values) == len(v.params) + 1
    head = values[0]
    assert head.param_id == "_HASH_CHECK" and head.param_index == 65535 and head.param_type == M.MAV_PARAM_TYPE_UINT32
    assert {m.param_count for m in values} == {len(v.params)}
    assert [m.param_index for m in values[1:]] == list(range(len(v.params)))
    assert struct.unpack("<I", struct.pack("<f", head.param_value))[0] == param_hash(v.params)
    peer.send(M.MAVLink_param_request_read_message(1, 1, b"_HASH_CHECK", -1))
    again = [m for m in peer.drain() if m.get_type() == "PARAM_VALUE"]
    assert len(again) == 1 and again[0].param_id == "_HASH_CHECK"
    peer.send(M.MAVLink_param_set_message(1, 1, b"_HASH_CHECK", 0.0, M.MAV_PARAM_TYPE_UINT32))
    assert not [m for m in peer.drain() if m.get_type() in ("STATUSTEXT", "PARAM_VALUE")]  # taken silently


def _crc32part(data: bytes, crc: int) -> int:
    """NuttX/PX4 ``crc32part`` bit by bit: reflected CRC-32, no initial or final inversion."""
    for b in data:
        crc ^= b
        for _ in range(8):
            crc = (crc >> 1) ^ (0xEDB88320 if crc & 1 else 0)
    return crc


def test_param_hash_is_px4s_crc32_over_names_and_values():
    store = ParamStore(build_specs(0.454))
    crc = 0
    for spec in store.specs:
        value = store[spec.name]
        raw = struct.pack("<i", int(value)) if spec.kind == 6 else struct.pack("<f", value)
        crc = _crc32part(spec.name.encode() + raw, crc)
    assert param_hash(store) == crc
    store.set("COM_OF_LOSS_T", 1.5)
    assert param_hash(store) != crc  # a changed value changes the hash


def test_preflight_defaults_and_option():
    import argparse
    p = argparse.ArgumentParser()
    add_arguments(p)
    assert sim_config_from_args(p.parse_args([])).preflight_s == 36.5  # `fqlsni sim`: PX4 SIH as measured
    assert sim_config_from_args(p.parse_args(["--preflight-s", "0.5"])).preflight_s == 0.5
    assert SimConfig().preflight_s == 3.0  # the built-in simulator of `fqlsni fly`
    assert "--preflight-s" in SimConfig(preflight_s=2.0).to_argv()
    for bad in (-1.0, float("nan"), 1e4):
        with pytest.raises(ValueError, match="preflight_s"):
            SimConfig(preflight_s=bad).validate()
    assert BootModel(36.5).attitude_ready_s == 34.0 and BootModel(1.0).attitude_ready_s == 0.5
