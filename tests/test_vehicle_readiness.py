"""sitl_bridge.vehicle_readiness: readiness from PX4's own messages, the vehicle's reason, and
STATUSTEXT chunks joined the way PX4 v1.15.4 sends them (src/modules/mavlink/streams/
STATUSTEXT.hpp), also through a real `Link` over UDP."""

from __future__ import annotations

import socket
import time

import pytest
from pymavlink.dialects.v20 import common as M

from sitl_bridge.connection import connect
from sitl_bridge.vehicle_readiness import (PREARM_BIT, StatusTextAssembler, assess,
                                           estimator_reason, landed_state_name, prearm_reason,
                                           vehicle_reason)

MAV = M.MAVLink(None, 1, 1)
DENIED = "Arming denied: Resolve system health failures first\t"  # 52 characters, as PX4 sends


def px4_chunks(text: str, text_id: int, severity: int = M.MAV_SEVERITY_CRITICAL):
    """STATUSTEXT.hpp's loop: chunks of 50 characters with one id and chunk_seq 0, 1, ...; a
    shorter last chunk is zero padded, a text of exactly k * 50 ends without an extra chunk."""
    out, seq = [], 0
    while text:
        out.append(M.MAVLink_statustext_message(severity, text[:50].encode(), text_id, seq))
        if len(text) <= 50:
            break
        text, seq = text[50:], seq + 1
    return out


def feed(asm: StatusTextAssembler, msgs, now_s: float = 0.0):
    done = []
    for m in msgs:
        done += asm.add(m.severity, m.text, m.id, m.chunk_seq, now_s)
    return done


def test_px4s_52_character_refusal_arrives_in_two_chunks_and_is_joined():
    chunks = px4_chunks(DENIED, 7)
    assert [len(c.text) for c in chunks] == [50, 2]
    assert feed(StatusTextAssembler(), chunks) == [
        (M.MAV_SEVERITY_CRITICAL, "Arming denied: Resolve system health failures first")]


def test_px4s_first_text_has_id_0_and_is_still_joined():
    # PX4 numbers its texts _id++ from 0: the first long text of a link has id 0
    asm = StatusTextAssembler()
    assert feed(asm, px4_chunks(DENIED, 0)) == [(2, DENIED.rstrip())]
    assert not asm.pending


def test_a_text_of_exactly_50_characters_completes_on_the_next_text_or_after_the_flush_time():
    fifty = "x" * 50
    asm = StatusTextAssembler(flush_after_s=0.5)
    assert feed(asm, px4_chunks(fifty, 3), now_s=10.0) == []  # could continue
    assert asm.flush(now_s=10.2) == []
    assert asm.flush(now_s=10.6) == [(2, fifty)]
    # ... or at once when the next text starts
    asm = StatusTextAssembler()
    got = feed(asm, px4_chunks(fifty, 4) + px4_chunks("Takeoff detected", 5))
    assert got == [(2, fifty), (2, "Takeoff detected")]
    hundred = "a" * 50 + "b" * 50  # two full chunks, nothing after them
    asm = StatusTextAssembler()
    assert feed(asm, px4_chunks(hundred, 6), now_s=0.0) == []
    assert asm.flush(now_s=1.0) == [(2, hundred)]


def test_a_lost_first_chunk_does_not_glue_texts_together():
    first, second = px4_chunks(DENIED, 8)
    got = feed(StatusTextAssembler(), [second] + px4_chunks("Disarmed by external command\t", 9))
    assert got == [(2, "t"), (2, "Disarmed by external command")]


def test_an_unchunked_sender_short_texts_complete_at_once():
    asm = StatusTextAssembler()
    assert asm.add(6, "[logger] ./log/x.ulg\t") == [(6, "[logger] ./log/x.ulg")]
    assert asm.add(6, "Ready for takeoff!") == [(6, "Ready for takeoff!")]


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.timeout(20)
def test_a_link_joins_px4_chunks_received_over_udp():
    port = free_port()
    link = connect(f"udpin://127.0.0.1:{port}", wait_heartbeat_s=None, heartbeat_rate_hz=0)
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            def send(msg):
                s.sendto(msg.pack(MAV), ("127.0.0.1", port))
            send(M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, 0, 0,
                                             M.MAV_STATE_UNINIT, 3))
            for m in px4_chunks(DENIED, 0) + px4_chunks("Preflight Fail: vertical velocity "
                                                         "unstable\t", 1):
                send(m)
            deadline = time.monotonic() + 5
            while len(link.statustexts) < 2 and time.monotonic() < deadline:
                time.sleep(0.01)
        texts = [t for _, _, t in link.statustexts]
        assert texts == ["Arming denied: Resolve system health failures first",
                         "Preflight Fail: vertical velocity unstable"]
        assert prearm_reason(link.statustexts) == "Preflight Fail: vertical velocity unstable"
    finally:
        link.close()


# --- assess: PX4 v1.15.4 SIH as measured from boot -------------------------------------
def sys_status(health: int):
    return M.MAVLink_sys_status_message(0, 0, health, 0, 16200, 0, 100, 0, 0, 0, 0, 0, 0)


def estimator(flags: int):
    return M.MAVLink_estimator_status_message(0, flags, 0, 0, 0, 0, 0, 0, 0, 0)


def test_a_booting_px4_is_waiting_for_all_three_with_the_estimators_reason():
    latest = {"SYS_STATUS": sys_status(0x2220803F), "ESTIMATOR_STATUS": estimator(0xE4),
              "EXTENDED_SYS_STATE": M.MAVLink_extended_sys_state_message(0, 1)}
    r = assess(latest, M.MAV_STATE_UNINIT, vehicle_reason(latest, []))
    assert not r.ready and len(r.waiting_for) == 3 and r.landed_state == "on_ground"
    assert r.reason == ("estimator: no attitude, horizontal velocity, horizontal position "
                        "(ESTIMATOR_STATUS flags 0x00e4)")
    assert r.line().startswith("waiting for: pre-flight checks (HEARTBEAT system_status UNINIT)") and "vehicle says: estimator" in r.line()


def test_px4_ready_to_arm():
    latest = {"SYS_STATUS": sys_status(0x3220803F), "ESTIMATOR_STATUS": estimator(0x37F),
              "ATTITUDE": M.MAVLink_attitude_message(0, 0, 0, 0, 0, 0, 0)}
    assert 0x3220803F & PREARM_BIT
    r = assess(latest, M.MAV_STATE_STANDBY, vehicle_reason(latest, []))
    assert r.ready and r.line() == "ready to arm" and r.reason == ""
    assert r.landed_state == "unknown"  # no EXTENDED_SYS_STATE yet


def test_the_reason_prefers_a_prearm_statustext_and_names_estimator_errors():
    texts = [(1.0, 6, "[logger] started"), (2.0, 2, "Preflight Fail: ekf2 missing data"),
             (3.0, 6, "Takeoff detected")]
    latest = {"ESTIMATOR_STATUS": estimator(0x37F | M.ESTIMATOR_GPS_GLITCH)}
    assert vehicle_reason(latest, texts) == "Preflight Fail: ekf2 missing data"
    assert vehicle_reason(latest, []) == "estimator: GPS glitch (ESTIMATOR_STATUS flags 0x077f)"
    assert estimator_reason(None) == "" and estimator_reason(estimator(0x37F)) == ""
    assert assess({}, None).waiting_for[:2] == ("a HEARTBEAT", "SYS_STATUS")
    assert landed_state_name(None) == "unknown" and landed_state_name(9) == "landed_state 9"
