"""Each control-authority monitor and the pre-arm offboard-loss rule, produced against the
built-in simulator over real MAVLink (tests/attack_rig.py: simulator + `fqlsni fly`
processes). The verdict, the exit code and the cause must say what happened, and the
vehicle must end on the ground (hold, then land)."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.attack_rig import fly

SQUARE = Path(__file__).resolve().parents[1] / "offboard" / "missions" / "square.toml"


def _mission(tmp_path: Path, limits: str = "", authority: str = "") -> str:
    text = SQUARE.read_text()
    if "tilt_max_deg" in limits:  # replaces the mission's own tilt limit
        text = text.replace("tilt_max_deg = 25\n", "")
    text = text.replace("[limits]\n", "[limits]\n" + limits)
    if authority:
        text = text.replace("[[phase]]", "[authority]\n" + authority + "\n[[phase]]", 1)
    p = tmp_path / "mission.toml"
    p.write_text(text)
    return str(p)


# monitor -> (mission [limits] lines, [authority] lines, simulator parameters)
CASES = {
    # 0.3 thrust cannot lift a vehicle that hovers at 0.45: saturated from the take-off
    "thrust_saturation": ("thrust_max_norm = 0.3\n", "", {}),
    # the same vehicle on the ground, thrust watch off: the reference is 1 m up in hold
    "ground_contact": ("thrust_max_norm = 0.3\n", "thrust_sat_s = 0\n", {}),
    # a 2 deg tilt limit under 1 m minimum-jerk legs in 3 s (up to ~4 deg needed)
    "tilt_saturation": ("tilt_max_deg = 2\n", "tilt_sat_s = 0.5\ntrack_err_s = 0\n", {}),
    # attitude gains zero: PX4's attitude loop does nothing, the tilt never follows its target
    "attitude_not_following": ("", "tilt_sat_s = 0\ntrack_err_s = 0\n", {"MC_ROLL_P": 0.0, "MC_PITCH_P": 0.0}),
    # a 1 deg tilt limit: the legs lag by more than 0.3 m for 1 s
    "tracking_error": ("tilt_max_deg = 1\n", "tilt_sat_s = 0\ntrack_err_m = 0.3\ntrack_err_s = 1.0\n", {}),
}


@pytest.mark.timeout(120)
@pytest.mark.parametrize("monitor", list(CASES))
def test_each_monitor_ends_the_flight_as_lost_control_and_lands(tmp_path, monitor):
    limits, authority, params = CASES[monitor]
    mission = _mission(tmp_path, limits, authority)
    f = fly(tmp_path / "log", mission=mission, faults=params, track_scale="1")
    s = f.summary
    assert f.rc == 5, (s["verdict"], f.out[-1500:])
    assert s["status"] == "lost_control" and s["verdict"]["cause"] == monitor, s["verdict"]
    names = f.names()
    assert "authority_lost" in names
    # hold, then land where it is: the flight ends on the ground, disarmed
    assert "disarmed" in names[names.index("authority_lost"):], names


@pytest.mark.timeout(60)
def test_refuses_to_arm_when_the_vehicle_would_not_land_without_the_agent(tmp_path):
    f = fly(tmp_path / "log", builtin_land=False)  # the simulator's PX4 default: 0 Position
    s = f.summary
    assert f.rc == 6 and s["status"] == "refused", (s["verdict"], f.out[-1500:])
    assert "COM_OBL_RC_ACT = 0" in s["error"] and "--offboard-loss-land" in s["error"]
    assert "armed" not in f.names()


@pytest.mark.timeout(90)
def test_offboard_loss_land_sets_the_parameter_then_flies(tmp_path):
    f = fly(tmp_path / "log", builtin_land=False, fly_args=["--offboard-loss-land"], track_scale="0.2")
    assert f.rc == 0, (f.summary["verdict"], f.out[-1500:])
    ev = {e["event"]: e["detail"] for e in f.events}
    assert "COM_OBL_RC_ACT = 4" in ev["param_set"]
