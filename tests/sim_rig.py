"""Test helper: a simulated vehicle stepped directly (no pacing, no client), shared by the
simulator's closed-loop and robustness tests."""

from __future__ import annotations

from simulator.__main__ import vehicle_config
from simulator.firmware import OFFBOARD, AttitudeSetpoint
from simulator.launch import FaultConfig, SimConfig, free_udp_port
from simulator.plant import PlantState
from simulator.vehicle import CONTROL_DT_S, SimVehicle


# the boot's preflight period of the tests' vehicles (simulated s): short, so no test waits long
TEST_PREFLIGHT_S = 1.0


def vehicle(speed: float = 1000.0, offboard_port: int | None = None, faults: FaultConfig = FaultConfig(),
            **kw) -> SimVehicle:
    """A vehicle with its own position estimate, only the offboard link open."""
    kw.setdefault("preflight_s", TEST_PREFLIGHT_S)
    cfg = SimConfig(speed=speed, offboard_port=offboard_port or free_udp_port(), vehicle_port=0, gcs_port=0,
                    pose_port=0, own_position=True, faults=faults, **kw)
    return SimVehicle(vehicle_config(cfg))


def steps(v: SimVehicle, seconds: float, each=None) -> None:
    for _ in range(int(round(seconds / CONTROL_DT_S))):
        if each is not None:
            each(v)
        v.step()


def hover_in_offboard(v: SimVehicle, q=(1.0, 0.0, 0.0, 0.0), thrust=None):
    """After the estimator is up, put the true vehicle at 3 m, arm in OFFBOARD, stream (q, thrust).
    Returns (box, feed): change box["q"] / box["thrust"], call feed(v) before each step."""
    thrust = v.params["MPC_THR_HOVER"] if thrust is None else thrust
    box = {"q": q, "thrust": thrust}

    def feed(vv):
        vv.firmware.on_attitude_setpoint(AttitudeSetpoint(vv.clock.now_s, box["q"], (0.0, 0.0, 0.0),
                                                          box["thrust"]))
    steps(v, 1.2, feed)  # estimator up, preflight over (TEST_PREFLIGHT_S), on the ground
    v.quad.reset(PlantState.hovering(v.true_params, altitude_m=3.0))
    v.step()
    e = v.estimator.est
    assert v.firmware.set_mode(v.clock.now_s, e, OFFBOARD) == 0
    assert v.firmware.arm(v.clock.now_s, e, True, forced=True) == 0
    return box, feed
