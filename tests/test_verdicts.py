"""Verdicts, control-authority monitors and the pre-arm offboard-loss rule, on their own
(pure logic); tests/test_verdict_flights.py produces each against the built-in simulator."""

from __future__ import annotations

import math

import pytest

from offboard.agent.monitors import AuthorityMonitor, Sample
from offboard.agent.preflight import offboard_loss_outcome
from offboard.agent.verdict import EXIT_CODES, Verdict
from offboard.mission import Authority, Limits

Q0 = (1.0, 0.0, 0.0, 0.0)


def test_exit_codes_one_per_class():
    assert EXIT_CODES == {"completed": 0, "crashed": 1, "bad_input": 2, "link_lost": 3, "failsafe": 4,
                          "lost_control": 5, "refused": 6, "interrupted": 130}
    assert len(set(EXIT_CODES.values())) == len(EXIT_CODES)


def test_first_failure_decides_and_completion_only_without_one():
    v = Verdict()
    assert v.exit_code is None
    assert v.fail("failsafe", "geofence", "x beyond 2 m", 3.0)
    assert not v.fail("lost_control", "tracking_error", "later", 4.0)
    v.complete()
    assert (v.status, v.cause, v.exit_code) == ("failsafe", "geofence", 4)
    ok = Verdict()
    ok.complete()
    assert ok.exit_code == 0


def test_link_loss_overrides_a_pose_loss_failsafe():
    v = Verdict()
    v.fail("failsafe", "pose_lost", "no pose", 1.0)
    assert v.fail("link_lost", "link_lost", "no heartbeat", 3.0)
    assert v.exit_code == 3
    w = Verdict()
    w.fail("failsafe", "geofence", "", 1.0)
    assert not w.fail("link_lost", "link_lost", "", 3.0)
    with pytest.raises(ValueError):
        w.fail("completed", "", "", 0.0)


def _sample(t, **kw):
    d = dict(phase_kind="track", thrust_norm=0.5, tilt_cmd_rad=0.0, quat_meas_wxyz=Q0,
             quat_target_prev_wxyz=Q0, h_m=1.0, ref_h_m=1.0, pos_err_m=0.0)
    d.update(kw)
    return Sample(t, **d)


@pytest.mark.parametrize("name, bad, dur", [
    ("thrust_saturation", dict(thrust_norm=0.9), Authority().thrust_sat_s),
    ("tilt_saturation", dict(tilt_cmd_rad=math.radians(25)), Authority().tilt_sat_s),
    ("attitude_not_following", dict(quat_target_prev_wxyz=(math.cos(0.2), math.sin(0.2), 0, 0)), Authority().att_err_s),
    ("ground_contact", dict(h_m=0.0), Authority().ground_s),
    ("tracking_error", dict(pos_err_m=1.5), Authority().track_err_s),
    # as PX4 reports it (the case of a vehicle sitting on the ground with its estimate at 1 m)
    ("ground_contact", dict(vehicle_on_ground=True), Authority().ground_s),
    ("attitude_not_following", dict(vehicle_att_err_rad=math.radians(24)), Authority().att_err_s),
])
def test_each_monitor_trips_after_its_duration_and_only_then(name, bad, dur):
    m = AuthorityMonitor(Authority(), Limits())
    t = 0.0
    while t < dur - 0.02:
        assert m.update(_sample(t, **bad)) is None
        t += 0.01
    assert m.update(_sample(dur + 0.01, **bad)) == name
    assert m.tripped == name and "for" in m.detail
    assert m.update(_sample(dur + 0.02, **bad)) is None  # once


def test_an_interruption_restarts_the_run_and_zero_disables():
    m = AuthorityMonitor(Authority(), Limits())
    for k in range(150):
        assert m.update(_sample(0.01 * k, thrust_norm=0.9)) is None
    m.update(_sample(1.5, thrust_norm=0.5))  # a good sample ends the run
    for k in range(150):
        assert m.update(_sample(1.51 + 0.01 * k, thrust_norm=0.9)) is None
    off = AuthorityMonitor(Authority(thrust_sat_s=0.0), Limits())
    assert all(off.update(_sample(0.01 * k, thrust_norm=0.9)) is None for k in range(1000))


def test_vehicle_reports_name_themselves_in_the_detail():
    m = AuthorityMonitor(Authority(), Limits())
    for k in range(200):
        m.update(_sample(0.01 * k, vehicle_on_ground=True))
    assert m.tripped == "ground_contact" and "the vehicle reports landed" in m.detail
    m = AuthorityMonitor(Authority(), Limits())
    for k in range(200):
        m.update(_sample(0.01 * k, vehicle_att_err_rad=math.radians(24)))
    assert m.tripped == "attitude_not_following" and "vehicle's attitude 24.0 deg" in m.detail


def test_ground_contact_ignores_takeoff_and_landing():
    m = AuthorityMonitor(Authority(), Limits())
    for kind in ("takeoff", "land"):
        assert all(m.update(_sample(0.01 * k, phase_kind=kind, h_m=0.0)) is None for k in range(400))


def test_a_vehicle_its_land_detector_puts_on_the_ground_is_not_judged_on_its_attitude():
    """Landing on PX4 SIH: the vehicle sat on the ground with its height estimate 0.3-1.3 m
    above the arming height, our tilt targets unfollowable: no attitude_not_following then."""
    tilted = (math.cos(0.2), math.sin(0.2), 0, 0)  # 23 deg from the measured attitude
    m = AuthorityMonitor(Authority(), Limits())
    assert all(m.update(_sample(0.01 * k, phase_kind="land", h_m=0.8, quat_target_prev_wxyz=tilted,
                                vehicle_on_ground=True)) is None for k in range(400))
    # the same in the air trips
    assert any(m.update(_sample(4.0 + 0.01 * k, phase_kind="land", h_m=0.8, quat_target_prev_wxyz=tilted))
               for k in range(400))


@pytest.mark.parametrize("action, own, lands", [
    (0, False, False), (0, True, False), (1, False, False), (2, False, False),
    (3, False, True), (3, True, True), (4, False, True), (4, True, True), (5, False, True), (5, True, False),
    (6, False, False), (7, False, False), (42, False, False)])
def test_offboard_loss_outcome(action, own, lands):
    out = offboard_loss_outcome(action, own)
    assert out.lands is lands and f"COM_OBL_RC_ACT = {action}" in out.text
