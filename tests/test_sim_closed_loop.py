"""The vehicle's control cascade flying the true plant, stepped directly (no pacing, no client).

Parameters change behaviour where they name it: attitude gains, hover thrust, takeoff height.
"""

from __future__ import annotations

import math

import pytest

from sim_rig import hover_in_offboard, steps, vehicle  # tests/sim_rig.py
from simulator.attitude_control import q_from_euler, q_to_euler
from simulator.firmware import LOITER, AttitudeSetpoint
from simulator.launch import FaultConfig
from simulator.vehicle import SimVehicle


def roll_step_time(v: SimVehicle, target_deg: float = 10.0) -> float:
    """Seconds until roll reaches 90 % of a step command."""
    box, feed = hover_in_offboard(v)
    box["q"] = q_from_euler(math.radians(target_deg), 0.0, 0.0)
    t0 = v.clock.now_s
    while v.clock.now_s - t0 < 2.0:
        feed(v)
        v.step()
        roll = math.degrees(q_to_euler(tuple(v.quad._x[6:10].tolist()))[0])
        if roll >= 0.9 * target_deg:
            return v.clock.now_s - t0
    return math.inf


def test_attitude_step_is_tracked_and_mc_roll_p_sets_its_speed():
    v = vehicle()
    t_default = roll_step_time(v)
    steps(v, 0.5, lambda vv: vv.firmware.on_attitude_setpoint(
        AttitudeSetpoint(vv.clock.now_s, q_from_euler(math.radians(10), 0, 0), (0, 0, 0), 0.454)))
    roll = math.degrees(q_to_euler(tuple(v.quad._x[6:10].tolist()))[0])
    assert roll == pytest.approx(10.0, abs=1.0)
    v.close()
    slow = vehicle(faults=FaultConfig(param_overrides={"MC_ROLL_P": 2.0}))
    t_slow = roll_step_time(slow)
    slow.close()
    assert t_default < 0.35
    assert t_slow > 1.5 * t_default


def test_hover_thrust_holds_height_on_the_nominal_vehicle_and_sinks_with_15_percent_bias():
    v = vehicle()
    assert v.params["MPC_THR_HOVER"] == pytest.approx(v.cfg.vehicle.hover_thrust_norm, abs=1e-4)
    box, feed = hover_in_offboard(v)
    steps(v, 1.0, feed)
    assert abs(v.quad._x[5]) < 0.15  # vertical speed, m/s
    v.close()
    heavy = vehicle(uncertainty=0.15)
    box, feed = hover_in_offboard(heavy, thrust=heavy.params["MPC_THR_HOVER"])
    steps(heavy, 1.0, feed)
    assert heavy.quad._x[5] > 0.5  # the true plant is heavier: it sinks (NED down positive)
    heavy.close()


def test_rate_setpoints_are_flown():
    v = vehicle()
    box, feed = hover_in_offboard(v)

    def rates(vv):
        vv.firmware.on_attitude_setpoint(AttitudeSetpoint(vv.clock.now_s, None, (0.0, 0.0, 1.0), 0.454))
    steps(v, 1.0, rates)
    assert v.quad._x[12] == pytest.approx(1.0, abs=0.15)  # yaw rate FRD, rad/s
    v.close()


@pytest.mark.parametrize("alt_m", [1.0, 2.5])
def test_takeoff_climbs_to_mis_takeoff_alt_then_loiters(alt_m):
    v = vehicle(faults=FaultConfig(param_overrides={"MIS_TAKEOFF_ALT": alt_m}))
    steps(v, 1.2)
    e = v.estimator.est
    assert v.firmware.set_mode(v.clock.now_s, e, LOITER) == 0
    assert v.firmware.arm(v.clock.now_s, e, True) == 0
    assert v.firmware.takeoff(v.clock.now_s, e, math.nan) == 0
    steps(v, 8.0)
    assert v.firmware.nav == LOITER
    assert -v.quad._x[2] == pytest.approx(alt_m, abs=0.2)
    assert v.firmware.land(v.clock.now_s, v.estimator.est) == 0
    # descent at MPC_LAND_SPEED, then on the ground the thrust winds down to PX4's land
    # detector thresholds, LNDMC_TRIG_TIME (1 s), COM_DISARM_LAND (2 s): ~5 s from touchdown
    steps(v, 7.0 + alt_m / 0.7)
    assert not v.firmware.armed and v.quad.on_ground
    v.close()


def test_wind_pushes_the_vehicle_it_holds_position_against():
    calm, windy = vehicle(), vehicle(wind="gust")
    for v in (calm, windy):
        steps(v, 1.2)
        e = v.estimator.est
        v.firmware.set_mode(v.clock.now_s, e, LOITER)
        v.firmware.arm(v.clock.now_s, e, True)
        v.firmware.takeoff(v.clock.now_s, e, math.nan)
        steps(v, 10.0)
    dev = [math.hypot(v.quad._x[0], v.quad._x[1]) for v in (calm, windy)]
    assert dev[0] < 0.1 and dev[1] > dev[0] and dev[1] < 2.0
    for v in (calm, windy):
        v.close()
