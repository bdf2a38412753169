"""What PX4 v1.15.4 does while it boots, asserted through a plain pymavlink client.

Against our simulator each test boots a fresh one; against an external PX4
(FQLSNI_PX4_URL) only within BOOT_TEST_MAX_AGE_S of its boot (``NO_WAIT_READY=1`` start.sh,
then the suite at once), otherwise skipped. Measured on SIH: arming refused for ~36 s with
"Arming denied: Resolve system health failures first" (to a ground station only), no
ATTITUDE until ~34 s, then HEARTBEAT STANDBY and the SYS_STATUS pre-arm bit.
"""

from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import common as M

pytestmark = pytest.mark.timeout(150)

HEALTH_DENIAL = "Arming denied: Resolve system health failures first"


def test_arming_during_preflight_is_refused_with_px4s_reason_told_to_a_ground_station_only(booting_px4):
    c = booting_px4
    c.pump(0.3)
    assert c.system_status() == M.MAV_STATE_UNINIT and not c.prearm_ok(), "not in its preflight period"
    assert c.set_mode("AUTO.LOITER").result == M.MAV_RESULT_ACCEPTED  # mode changes are fine meanwhile
    n0 = len(c.statustext_chunks)
    assert c.arm().result == M.MAV_RESULT_TEMPORARILY_REJECTED
    c.wait_vehicle_time(1.0)
    assert len(c.statustext_chunks) == n0, "STATUSTEXT sent to a client that is not a ground station"
    c.hb_type = M.MAV_TYPE_GCS  # PX4 sends STATUSTEXT only where a GCS heartbeat was heard (2.5 s)
    c._last_own_hb = 0.0
    assert c.arm().result == M.MAV_RESULT_TEMPORARILY_REJECTED
    assert c.pump(3.0, lambda: any(t.rstrip("\t\x00") == HEALTH_DENIAL for t in c.statustexts)), c.statustexts
    assert not c.armed()
    first = next(i for i, m in enumerate(c.statustext_chunks) if m.text.startswith("Arming denied"))
    head, tail = c.statustext_chunks[first], c.statustext_chunks[first + 1]
    assert head.severity == tail.severity == M.MAV_SEVERITY_CRITICAL
    assert (head.text, head.chunk_seq) == (HEALTH_DENIAL[:50], 0)  # PX4 chunks texts over 50 characters
    assert (tail.id, tail.chunk_seq) == (head.id, 1) and tail.text.startswith(HEALTH_DENIAL[50:])


def test_no_attitude_until_the_estimate_is_ready_then_standby_prearm_and_arming(booting_px4):
    c = booting_px4
    assert c.set_mode("AUTO.LOITER").result == M.MAV_RESULT_ACCEPTED
    c.pump(0.3)
    t_connect = c.vehicle_s
    # from boot: local position (valid or not, MAVLink does not say), landed state, health
    for name in ("LOCAL_POSITION_NED", "EXTENDED_SYS_STATE", "SYS_STATUS", "HEARTBEAT"):
        assert name in c.latest, name
    assert c.landed_state() == M.MAV_LANDED_STATE_ON_GROUND
    assert "ATTITUDE" not in c.latest and c.system_status() == M.MAV_STATE_UNINIT and not c.prearm_ok()
    waited = c.wait_ready()
    assert waited > 0.0
    t_att = c.first_seen["ATTITUDE"]
    t_standby = next(vs for _, vs, hb in c.heartbeats if hb.system_status == M.MAV_STATE_STANDBY)
    assert t_connect < t_att <= t_standby + 0.05  # the attitude estimate comes before readiness
    for name in ("ATTITUDE_QUATERNION", "GLOBAL_POSITION_INT"):  # neither before the attitude
        assert c.first_seen.get(name, t_att) >= t_att - 0.1, (name, c.first_seen.get(name), t_att)
    assert c.arm().result == M.MAV_RESULT_ACCEPTED
    assert c.wait_armed(True, 3.0)
    assert c.arm(False).result == M.MAV_RESULT_ACCEPTED  # still landed: disarm at once
    assert c.wait_armed(False, 3.0)

