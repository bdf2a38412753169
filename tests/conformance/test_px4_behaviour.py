"""What PX4 v1.15 does over MAVLink, asserted through a plain pymavlink client.

Runs against our simulator by default, against any PX4 with FQLSNI_PX4_URL set.
"""

from __future__ import annotations

import struct
import time

import pytest

from px4_client import HASH_CHECK, WALL_SLACK, param_as_number
from pymavlink.dialects.v20 import common as M

pytestmark = pytest.mark.timeout(120)

REFUSED = (M.MAV_RESULT_TEMPORARILY_REJECTED, M.MAV_RESULT_DENIED, M.MAV_RESULT_FAILED)


def test_heartbeat_identifies_a_px4_quadrotor_over_mavlink2(px4):
    n0 = len(px4.heartbeats)
    px4.wait_vehicle_time(3.0)  # PX4 may speak MAVLink 1 until it has heard MAVLink 2 from us
    assert len(px4.heartbeats) - n0 >= 2  # about 1 Hz
    hb = px4.heartbeat
    assert hb.get_srcComponent() == M.MAV_COMP_ID_AUTOPILOT1
    assert hb.autopilot == M.MAV_AUTOPILOT_PX4
    assert hb.type == M.MAV_TYPE_QUADROTOR
    assert hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert hb.custom_mode & 0xFFFF == 0 and (hb.custom_mode >> 16) & 0xFF in range(1, 9)
    assert hb.get_msgbuf()[0] == 0xFD  # MAVLink 2 frame


def _real_params(px4) -> dict:
    return {k: v for k, v in px4.params.items() if k != HASH_CHECK}


def test_param_list_and_set_round_trip(px4):
    px4.conn.mav.param_request_list_send(*px4.target)
    # PX4 has about a thousand parameters and paces the list; ours has about seventy. The
    # count is param_count; PX4's _HASH_CHECK (param_index 65535) comes on top of it.
    px4.pump(60.0, lambda: _real_params(px4) and len(_real_params(px4)) >= next(iter(px4.params.values()))[2])
    count = next(iter(px4.params.values()))[2]
    missing = [i for i in range(count) if i not in {v[3] for v in _real_params(px4).values()}]
    for i in missing:  # UDP may lose a few: fetch them by index, as QGC does
        px4.conn.mav.param_request_read_send(*px4.target, b"", i)
        px4.pump(0.01)
    px4.pump(10.0, lambda: len(_real_params(px4)) >= count)
    assert len(_real_params(px4)) == count
    assert {v[3] for v in _real_params(px4).values()} == set(range(count))
    for name in ("COM_OF_LOSS_T", "COM_OBL_RC_ACT", "COM_RC_IN_MODE", "MPC_THR_HOVER", "MC_ROLL_P",
                 "MC_ROLLRATE_P", "MC_ROLLRATE_I", "MC_ROLLRATE_D", "EKF2_EV_CTRL", "EKF2_HGT_REF",
                 "EKF2_EV_DELAY"):
        assert name in px4.params, name
    assert px4.params["COM_OBL_RC_ACT"][1] == M.MAV_PARAM_TYPE_INT32
    assert px4.params["COM_OF_LOSS_T"][1] == M.MAV_PARAM_TYPE_REAL32

    old = param_as_number(px4.params["COM_OF_LOSS_T"])
    try:
        echo = px4.set_param("COM_OF_LOSS_T", 1.5, M.MAV_PARAM_TYPE_REAL32)
        assert echo is not None and param_as_number(echo) == pytest.approx(1.5)
        assert param_as_number(px4.get_param("COM_OF_LOSS_T")) == pytest.approx(1.5)
    finally:
        px4.set_param("COM_OF_LOSS_T", old, M.MAV_PARAM_TYPE_REAL32)
    old_act = param_as_number(px4.params["COM_OBL_RC_ACT"])
    try:
        echo = px4.set_param("COM_OBL_RC_ACT", 4, M.MAV_PARAM_TYPE_INT32)
        assert echo is not None and param_as_number(echo) == 4
        assert param_as_number(px4.get_param("COM_OBL_RC_ACT")) == 4
    finally:
        px4.set_param("COM_OBL_RC_ACT", old_act, M.MAV_PARAM_TYPE_INT32)


def test_param_list_starts_with_hash_check_outside_param_count(px4):
    """PX4's cache hash comes first, outside the count (a list of param_count + 1 entries).
    Only for a list asked while none is in progress: PX4 paces a list over seconds and a request
    during one restarts it at index 0 without the hash (mavlink_parameters.cpp: "a restart
    should skip the hash check"); an earlier test's list may still be going, so wait for quiet.
    Our simulator sends its list at once and never has one in progress."""
    c = px4
    deadline = time.monotonic() + 60.0
    while time.monotonic() < deadline:  # quiet: no PARAM_VALUE for 1.5 s
        n = len(c.param_order)
        if not c.pump(1.5, lambda: len(c.param_order) > n):
            break
    c.param_order.clear()
    c.params.pop(HASH_CHECK, None)
    c.conn.mav.param_request_list_send(*c.target)

    def ours() -> list[str]:
        return c.param_order[c.param_order.index(HASH_CHECK):] if HASH_CHECK in c.params else []

    assert c.pump(10.0, lambda: len(ours()) >= 3)
    value, ptype, count, index = c.params[HASH_CHECK]
    assert ptype == M.MAV_PARAM_TYPE_UINT32 and index == 65535  # param_index -1 as uint16
    second = c.params[ours()[1]]
    assert second[3] == 0 and second[2] == count  # real parameters: 0..count-1, same count
    c.params.pop(HASH_CHECK)
    c.conn.mav.param_request_read_send(*c.target, HASH_CHECK.encode(), -1)
    assert c.pump(3.0, lambda: HASH_CHECK in c.params)
    again = c.params[HASH_CHECK]
    assert again[1] == ptype and struct.pack("<f", again[0]) == struct.pack("<f", value)  # same hash


@pytest.mark.parametrize("msg_id,name,rate_hz", [
    (M.MAVLINK_MSG_ID_ATTITUDE, "ATTITUDE", 40.0),
    (M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, "ATTITUDE_QUATERNION", 25.0),
])
def test_message_interval_is_honoured_within_10_percent(px4, msg_id, name, rate_hz):
    ack = px4.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / rate_hz)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    try:
        px4.wait_vehicle_time(0.5)
        px4.received.clear()
        px4.record_types = {name}
        px4.wait_vehicle_time(4.0)
        px4.record_types = set()
        stamps = sorted({m.time_boot_ms for _, m in px4.received})
        assert len(stamps) > 10
        measured = (len(stamps) - 1) / ((stamps[-1] - stamps[0]) * 1e-3)
        assert measured == pytest.approx(rate_hz, rel=0.10)
    finally:
        px4.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 0)


def test_mode_changes_are_acked_and_shown_in_the_next_heartbeat(px4):
    for name in ("AUTO.LOITER", "POSCTL", "AUTO.LOITER"):
        ack = px4.set_mode(name)
        assert ack.result == M.MAV_RESULT_ACCEPTED, name
        assert px4.wait_mode(name, 1.5 + WALL_SLACK), f"heartbeat never showed {name}"


def test_offboard_is_accepted_disarmed_but_arming_needs_the_stream(px4):
    assert not px4.armed()
    ack = px4.set_mode("OFFBOARD")
    assert ack.result == M.MAV_RESULT_ACCEPTED
    assert px4.wait_mode("OFFBOARD", 1.5 + WALL_SLACK)
    assert px4.heartbeat.custom_mode == 0x00060000
    ack = px4.arm()
    assert ack.result in REFUSED
    px4.wait_vehicle_time(1.0)
    assert not px4.armed()
    assert px4.set_mode("AUTO.LOITER").result == M.MAV_RESULT_ACCEPTED


def test_offboard_is_temporarily_rejected_when_armed_without_a_stream(px4):
    assert px4.set_mode("AUTO.LOITER").result == M.MAV_RESULT_ACCEPTED
    assert px4.arm().result == M.MAV_RESULT_ACCEPTED
    try:
        assert px4.wait_armed(True, 1.5 + WALL_SLACK)
        ack = px4.set_mode("OFFBOARD")
        assert ack.result == M.MAV_RESULT_TEMPORARILY_REJECTED
        px4.wait_vehicle_time(1.2)
        assert px4.mode() == "AUTO.LOITER"
    finally:
        px4.arm(False)
    assert px4.wait_armed(False, 2.0 + WALL_SLACK)


def _param_or(px4, name: str, default: float) -> float:
    entry = px4.get_param(name)
    return default if entry is None else param_as_number(entry)


def test_offboard_with_stream_then_failsafe_after_com_of_loss_t(px4):
    loss_t = param_as_number(px4.get_param("COM_OF_LOSS_T"))
    action = int(param_as_number(px4.get_param("COM_OBL_RC_ACT")))
    trig_s = _param_or(px4, "LNDMC_TRIG_TIME", 1.0)  # land detector: three stages of a third each
    disarm_land_s = _param_or(px4, "COM_DISARM_LAND", 2.0)
    px4.stream_attitude(20.0, thrust=0.2)  # level, too little thrust to lift off
    px4.wait_vehicle_time(1.5)
    ack = px4.set_mode("OFFBOARD")
    assert ack.result == M.MAV_RESULT_ACCEPTED
    assert px4.wait_mode("OFFBOARD", 1.5 + WALL_SLACK)
    assert px4.heartbeat.custom_mode == 0x00060000
    assert px4.arm().result == M.MAV_RESULT_ACCEPTED  # arming in OFFBOARD with a stream is fine
    try:
        assert px4.wait_armed(True, 1.5 + WALL_SLACK)
        px4.wait_vehicle_time(1.0)
        assert px4.mode() == "OFFBOARD"
        px4.stream_attitude(None)
        t_last = px4.last_setpoint_vehicle_s
        assert px4.pump(10.0 * (loss_t + 2.0), lambda: px4.mode() != "OFFBOARD"), "no failsafe"
        t_mode = px4.heartbeats[-1][1]
        delay = t_mode - t_last
        # PX4 v1.15.4 SITL: POSCTL about 1.7 s after the last setpoint with COM_OF_LOSS_T = 1
        assert loss_t - 0.1 <= delay <= loss_t + 1.5, delay
        expected = {0: "POSCTL", 1: "ALTCTL", 3: "AUTO.RTL", 4: "AUTO.LAND", 5: "AUTO.LOITER"}
        if action in expected:
            assert px4.mode() == expected[action]
        # On the ground the failsafe mode cuts the thrust, the land detector says landed (PX4
        # SITL: 0.7 s after the failsafe), then the commander disarms COM_DISARM_LAND later.
        land_bound_s = 2.0 * trig_s + 2.0  # vehicle seconds after the mode change
        landed = px4.pump(3.0 * land_bound_s + 5.0, lambda: px4.landed_state() == M.MAV_LANDED_STATE_ON_GROUND
                          or px4.vehicle_s > t_mode + land_bound_s)
        assert landed and px4.landed_state() == M.MAV_LANDED_STATE_ON_GROUND, \
            f"not landed {land_bound_s:g} s after the failsafe (landed_state {px4.landed_state()})"
        t_landed = px4.vehicle_s
        if disarm_land_s > 0:
            bound = disarm_land_s + 1.5
            assert px4.pump(3.0 * bound + 5.0, lambda: not px4.armed() or px4.vehicle_s > t_landed + bound), \
                "no telemetry"
            assert not px4.armed(), f"not disarmed {bound:g} s after landing (COM_DISARM_LAND {disarm_land_s:g})"
        else:
            assert px4.arm(False).result == M.MAV_RESULT_ACCEPTED  # landed: a plain disarm is taken
    finally:
        px4.stream_attitude(None)
        if px4.armed():
            px4.arm(False)
    assert px4.wait_armed(False, 3.0 + WALL_SLACK)


def test_takeoff_goes_to_loiter_and_land_disarms_on_touchdown(px4):
    assert px4.set_mode("AUTO.LOITER").result == M.MAV_RESULT_ACCEPTED
    assert px4.arm().result == M.MAV_RESULT_ACCEPTED
    ack = px4.command(M.MAV_CMD_NAV_TAKEOFF, -1, 0, 0, float("nan"), float("nan"), float("nan"),
                      float("nan"))
    assert ack.result == M.MAV_RESULT_ACCEPTED
    seen = set()

    def note():
        seen.add(px4.heartbeat.custom_mode)
        return px4.heartbeat.custom_mode == 0x03040000 and 0x02040000 in seen

    assert px4.pump(60.0, note), f"modes seen: {[hex(m) for m in seen]}"
    assert 0x02040000 in seen  # AUTO.TAKEOFF on the way
    px4.wait_vehicle_time(1.0)
    ack = px4.command(M.MAV_CMD_NAV_LAND, 0, 0, 0, float("nan"), float("nan"), float("nan"), float("nan"))
    assert ack.result == M.MAV_RESULT_ACCEPTED
    assert px4.wait_mode("AUTO.LAND", 1.5 + WALL_SLACK)
    assert px4.heartbeat.custom_mode == 0x06040000
    assert px4.wait_armed(False, 90.0), "not disarmed after landing"


def test_unknown_command_is_answered_unsupported(px4):
    ack = px4.command(31999, 1, 2, 3)
    assert ack.result == M.MAV_RESULT_UNSUPPORTED


def test_timesync_is_answered_with_the_request_stamp(px4):
    stamp = 123456789
    got = []
    px4.record_types = {"TIMESYNC"}
    px4.conn.mav.timesync_send(0, stamp)
    px4.pump(3.0, lambda: any(m.ts1 == stamp and m.tc1 != 0 for _, m in px4.received))
    got = [m for _, m in px4.received if m.ts1 == stamp and m.tc1 != 0]
    assert got, "no TIMESYNC reply"
    assert got[0].tc1 > 0


def test_request_message_autopilot_version(px4):
    px4.record_types = {"AUTOPILOT_VERSION"}
    ack = px4.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    assert px4.pump(3.0, lambda: px4.received)
    av = px4.received[0][1]
    assert av.capabilities & M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert av.capabilities & M.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
