"""The firmware state machine on its own: PX4 v1.15 rules for arming, modes, offboard, failsafes."""

from __future__ import annotations

import math

import pytest

from simulator.boot import BootModel
from simulator.estimator import Estimate
from simulator.firmware import (ACCEPTED, DENIED, LAND, LOITER, OFFBOARD, POSCTL, TEMPORARILY_REJECTED,
                                AttitudeSetpoint, Firmware, LandedState, PositionSetpoint)
from simulator.px4_params import ParamStore, build_specs
from sitl_bridge.px4_modes import MainMode


def est(position=True, z=True, on_ground=True, tilt_rad=0.0, t=5.0) -> Estimate:
    q = (math.cos(tilt_rad / 2), math.sin(tilt_rad / 2), 0.0, 0.0)
    return Estimate(t_s=t, q=q, attitude_valid=True, xy_valid=position, z_valid=z, on_ground=on_ground)


def make(**params) -> Firmware:
    store = ParamStore(build_specs(0.454))
    store.apply(params)
    return Firmware(store)


def sp(t: float, thrust: float = 0.3) -> AttitudeSetpoint:
    return AttitudeSetpoint(t, (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), thrust)


def run(fw: Firmware, e: Estimate, t0: float, t1: float, stream: bool = False, dt: float = 0.004):
    t = t0
    while t < t1:
        if stream and round(t / dt) % 10 == 0:
            fw.on_attitude_setpoint(sp(t))
        fw.update(t, e, dt)
        t += dt
    return t


def armed_in_offboard(**params) -> tuple[Firmware, Estimate]:
    fw, e = make(**params), est()
    assert fw.set_mode(5.0, e, LOITER) == ACCEPTED
    assert fw.arm(5.0, e, True) == ACCEPTED
    fw.on_attitude_setpoint(sp(5.0))
    assert fw.set_mode(5.01, e, OFFBOARD) == ACCEPTED
    run(fw, e, 5.01, 6.0, stream=True)
    assert fw.nav == OFFBOARD
    return fw, e


def test_offboard_needs_a_setpoint_younger_than_com_of_loss_t_when_armed():
    fw, e = make(), est()
    fw.set_mode(5.0, e, LOITER)
    fw.arm(5.0, e, True)
    assert fw.set_mode(5.0, e, OFFBOARD) == TEMPORARILY_REJECTED
    assert fw.nav == LOITER and any("not possible" in t for _, t in fw.outbox)
    fw.on_attitude_setpoint(sp(5.1))
    assert fw.set_mode(6.15, e, OFFBOARD) == TEMPORARILY_REJECTED  # 1.05 s old: too old
    fw2, e2 = make(), est()
    fw2.set_mode(5.0, e2, LOITER)
    fw2.arm(5.0, e2, True)
    fw2.on_attitude_setpoint(sp(5.1))
    assert fw2.set_mode(5.5, e2, OFFBOARD) == ACCEPTED
    assert fw2.custom_mode == 0x00060000 and fw2.mode_changed


def test_offboard_is_accepted_disarmed_without_a_stream_but_arming_is_refused():
    fw, e = make(), est()
    assert fw.set_mode(5.0, e, OFFBOARD) == ACCEPTED
    assert fw.arm(5.0, e, True) == TEMPORARILY_REJECTED
    assert not fw.armed and any("Arming denied" in t for _, t in fw.outbox)
    fw.on_attitude_setpoint(sp(5.2))
    assert fw.arm(5.3, e, True) == ACCEPTED


@pytest.mark.parametrize("loss_t", [0.5, 1.0, 3.0])
def test_stream_loss_triggers_the_failsafe_after_com_of_loss_t(loss_t):
    fw, e = armed_in_offboard(COM_OF_LOSS_T=loss_t)
    last = 5.99  # the stream in armed_in_offboard ends before t = 6.0
    t = run(fw, e, 6.0, last + loss_t - 0.05)
    assert fw.nav == OFFBOARD
    run(fw, e, t, last + loss_t + 0.05)
    assert fw.nav == POSCTL and fw.counters.failsafes == 1


@pytest.mark.parametrize("action,mode,armed", [
    (0, (MainMode.POSCTL, 0), True), (1, (MainMode.ALTCTL, 0), True), (2, (MainMode.STABILIZED, 0), True),
    (3, (MainMode.AUTO, 5), True), (4, (MainMode.AUTO, 6), True), (5, (MainMode.AUTO, 3), True),
    (6, None, False), (7, None, False),
])
def test_com_obl_rc_act_selects_the_failsafe_action(action, mode, armed):
    fw, e = armed_in_offboard(COM_OBL_RC_ACT=action)
    run(fw, e, 6.0, 7.2)
    assert fw.armed == armed
    if mode is not None:
        assert fw.nav == mode


def test_failsafe_falls_back_when_the_action_cannot_run():
    fw, e = armed_in_offboard(COM_OBL_RC_ACT=0)  # position mode wanted...
    no_pos = est(position=False, z=True)
    run(fw, no_pos, 6.0, 7.2)  # ...but no position: PX4 falls back to altitude mode
    assert fw.nav == (MainMode.ALTCTL, 0)
    fw, e = armed_in_offboard(COM_OBL_RC_ACT=5)
    run(fw, est(position=False, z=False), 6.0, 7.2)  # nothing: descend, reported as AUTO.LAND
    assert fw.descend and fw.custom_mode == 0x06040000


def test_arming_checks_refuse_with_a_reason():
    fw = make()
    assert fw.arm(5.0, est(tilt_rad=math.radians(60)), True) == TEMPORARILY_REJECTED
    assert "tilted" in fw.outbox[-1][1]
    e = est()
    e.attitude_valid = False
    assert fw.arm(0.5, e, True) == TEMPORARILY_REJECTED
    fw.set_mode(5.0, est(), LAND)
    assert fw.arm(5.0, est(), True) == TEMPORARILY_REJECTED  # LAND prevents arming
    fw.set_mode(5.0, est(), POSCTL)
    assert fw.arm(5.0, est(position=False), True) == TEMPORARILY_REJECTED
    assert make(COM_ARM_WO_GPS=0).arm(5.0, est(), True) == TEMPORARILY_REJECTED
    assert fw.arm(5.0, est(), True) == ACCEPTED and fw.armed


def test_unusable_setpoints_are_rejected_and_do_not_feed_the_stream():
    fw, e = make(), est()
    fw.set_mode(5.0, e, LOITER)
    fw.arm(5.0, e, True)
    assert not fw.on_attitude_setpoint(AttitudeSetpoint(5.0, (math.nan, 0, 0, 0), (0, 0, 0), 0.5))
    assert not fw.on_attitude_setpoint(AttitudeSetpoint(5.0, (0, 0, 0, 0), (0, 0, 0), 0.5))
    assert not fw.on_attitude_setpoint(AttitudeSetpoint(5.0, None, (0, math.inf, 0), 0.5))
    assert not fw.on_position_setpoint(PositionSetpoint(5.0, (0, math.nan, -1), None, None, None))
    assert fw.counters.rejected_setpoints == 4
    assert fw.set_mode(5.1, e, OFFBOARD) == TEMPORARILY_REJECTED
    ok = AttitudeSetpoint(5.2, (2.0, 0, 0, 0), (0, 0, 0), 7.0)
    assert fw.on_attitude_setpoint(ok)
    assert ok.q == (1.0, 0.0, 0.0, 0.0) and ok.thrust == 1.0  # normalised, clamped


def test_position_setpoints_need_a_valid_position_for_offboard():
    fw = make()
    fw.set_mode(5.0, est(), LOITER)
    fw.arm(5.0, est(), True)
    fw.on_position_setpoint(PositionSetpoint(5.0, (0.0, 0.0, -1.0), None, 0.0, None))
    assert fw.set_mode(5.1, est(position=False), OFFBOARD) == TEMPORARILY_REJECTED
    assert fw.set_mode(5.1, est(), OFFBOARD) == ACCEPTED


def test_thrust_above_the_minimum_is_a_take_off_and_disarm_then_needs_force():
    fw, e = armed_in_offboard()  # thrust 0.3 from the first setpoint: PX4 says "Takeoff detected"
    assert fw.took_off and not fw.landed and fw.landed_state == LandedState.IN_AIR
    assert any(t == "Takeoff detected\t" for _, t in fw.outbox)
    assert fw.arm(6.0, e, False) == TEMPORARILY_REJECTED and fw.armed
    assert fw.outbox[-1] == (2, "Disarming denied: not landed\t")
    assert fw.arm(6.0, e, False, forced=True) == ACCEPTED and not fw.armed


def _stream(fw, e, t0, t1, thrust, dt=0.004):
    t = t0
    while t < t1:
        fw.on_attitude_setpoint(sp(t, thrust))
        fw.update(t, e, dt)
        t += dt
    return t


def test_landing_is_declared_lndmc_trig_time_after_the_thrust_drops_then_auto_disarm():
    fw, e = armed_in_offboard(LNDMC_TRIG_TIME=1.0, COM_DISARM_LAND=2.0)
    t = _stream(fw, e, 6.0, 6.95, 0.0)  # on the ground, idle thrust: the three stages take 1 s
    assert not fw.landed
    t = _stream(fw, e, t, 7.05, 0.0)
    assert fw.landed and fw.landed_state == LandedState.ON_GROUND
    assert any(txt == "Landing detected\t" for _, txt in fw.outbox)
    t = _stream(fw, e, t, 8.95, 0.0)
    assert fw.armed  # COM_DISARM_LAND not over yet
    _stream(fw, e, t, 9.1, 0.0)
    assert not fw.armed and fw.outbox[-1][1] == "Disarmed by landing\t"


def test_no_landing_while_thrust_stays_above_the_minimum_or_the_vehicle_moves():
    fw, e = armed_in_offboard()
    _stream(fw, e, 6.0, 9.0, 0.2)  # 0.2 > MPC_MANTHR_MIN + 0.01: PX4 is not landed
    assert not fw.landed
    moving = est()
    moving.vel_ned_m_s = (0.0, 0.0, 0.5)  # sinking at 0.5 m/s > LNDMC_Z_VEL_MAX
    _stream(fw, moving, 9.0, 12.0, 0.0)
    assert not fw.landed and fw.armed


def test_auto_land_cuts_thrust_on_ground_contact_and_disarms():
    fw, e = make(), est()
    fw.set_mode(5.0, e, LOITER)
    fw.arm(5.0, e, True)
    air = est(z=True)
    air.pos_ned_m = (0.0, 0.0, -3.0)
    fw.on_attitude_setpoint(sp(5.0, 0.5))
    fw.set_mode(5.0, air, OFFBOARD)
    _stream(fw, air, 5.0, 6.0, 0.5)  # flying (attitude setpoints skip PX4's takeoff ramp)
    assert not fw.landed
    assert fw.land(6.0, air) == ACCEPTED
    fw.update(6.0, air, 0.004)
    assert fw.landed_state == LandedState.LANDING
    run(fw, est(), 6.004, 12.0)  # on the ground, not moving: the descent's thrust winds down
    assert not fw.armed and fw.outbox[-1][1] == "Disarmed by landing\t"


def test_position_modes_keep_idle_thrust_on_the_ground_until_asked_to_climb():
    fw, e = make(COM_SPOOLUP_TIME=1.0, MPC_TKO_RAMP_T=3.0), est()
    fw.set_mode(5.0, e, LOITER)
    fw.arm(5.0, e, True)
    assert fw.update(5.5, e, 0.004).kind == "idle"  # hold on the ground: stays landed
    run(fw, e, 5.5, 8.0)
    assert fw.landed and fw.update(8.0, e, 0.004).kind == "idle"
    assert fw.takeoff(8.0, e, float("nan")) == ACCEPTED
    d1 = fw.update(8.1, e, 0.004)
    run(fw, e, 8.1, 9.6)
    d2 = fw.update(9.6, e, 0.004)
    assert d1.kind == d2.kind == "attitude" and 0.0 < d1.thrust < d2.thrust  # the takeoff ramp
    assert not fw.landed and fw.landed_state == LandedState.TAKEOFF


def test_preflight_refuses_arming_with_px4s_health_text_then_accepts():
    store = ParamStore(build_specs(0.454))
    fw, e = Firmware(store, boot=BootModel(preflight_s=3.0)), est(t=2.9)
    fw.set_mode(1.0, e, LOITER)
    assert fw.arming_failure(2.9, e) and fw.arm(2.9, e, True) == TEMPORARILY_REJECTED
    assert fw.outbox[-1] == (2, "Arming denied: Resolve system health failures first\t")
    assert fw.arming_failure(3.0, e) == "" and fw.arm(3.0, e, True) == ACCEPTED


def test_auto_preflight_disarm_follows_com_disarm_prflt():
    fw, e = make(COM_DISARM_PRFLT=3.0), est()
    fw.set_mode(5.0, e, LOITER)
    fw.arm(5.0, e, True)
    run(fw, e, 5.0, 7.9)
    assert fw.armed
    run(fw, e, 7.9, 8.1)
    assert not fw.armed


def test_takeoff_altitude_is_at_least_mis_takeoff_alt():
    fw, e = make(MIS_TAKEOFF_ALT=1.5), est()
    fw.arm(5.0, e, True)
    assert fw.takeoff(5.0, e, 488.0 + 0.5) == ACCEPTED  # asked 0.5 m above home
    assert fw._takeoff_target_d == pytest.approx(-1.5)
    assert any("minimum takeoff altitude" in t for _, t in fw.outbox)
    fw2 = make()
    fw2.arm(5.0, e, True)
    fw2.takeoff(5.0, e, 488.0 + 4.0)
    assert fw2._takeoff_target_d == pytest.approx(-4.0)


def test_unsupported_mode_numbers_are_denied():
    fw = make()
    assert fw.set_mode(5.0, est(), (MainMode.RATTITUDE, 0)) == DENIED
    assert fw.set_mode(5.0, est(), (42, 0)) == DENIED
