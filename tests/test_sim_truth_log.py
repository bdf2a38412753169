"""The simulator's truth log: the plant's true state at 50 Hz of simulated time, flushed while
it runs, and the events (arming, mode changes, commands) with their sender."""

from __future__ import annotations

import math
import os
import time

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as M  # noqa: E402

from sim_rig import TEST_PREFLIGHT_S, steps, vehicle  # noqa: E402  (tests/sim_rig.py)
from sim_wire import WireClient  # noqa: E402  (tests/sim_wire.py)
from simulator.launch import FaultConfig, SimConfig, free_udp_port, start_simulator  # noqa: E402
from simulator.truth_log import HEADER, read_events, read_truth  # noqa: E402

pytestmark = pytest.mark.timeout(120)
SPEED = 4.0


def test_truth_log_is_written_while_flying_and_tells_the_true_state(tmp_path):
    truth = str(tmp_path / "truth.csv")
    cfg = SimConfig(speed=SPEED, offboard_port=free_udp_port(), vehicle_port=free_udp_port(), gcs_port=0,
                    pose_port=0, own_position=True, truth_log=truth, preflight_s=TEST_PREFLIGHT_S,
                    faults=FaultConfig(param_overrides={"COM_DISARM_PRFLT": 0.0}))
    with start_simulator(cfg) as sim:
        c = WireClient(sim.vehicle_address, cfg.offboard_port, sysid=245, compid=190)
        c.send(c.heartbeat_msg())
        assert c.wait("LOCAL_POSITION_NED", wall_s=10.0) is not None
        assert c.wait_vehicle_time(2.0)
        # flushed while running: the file is at most ~0.1 s wall behind the vehicle's clock
        c.pump(0.3)
        rows = read_truth(truth)
        assert rows and rows[-1]["t_s"] >= c.vehicle_s - 0.1 * SPEED - 0.1
        assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0) == M.MAV_RESULT_ACCEPTED
        c.pump(0.5)
        t_sp = c.vehicle_s
        c.send(M.MAVLink_set_attitude_target_message(0, 1, 1, 0, [1, 0, 0, 0], 0, 0, 0, 0.1))
        c.pump(0.5)
        assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0.0, 21196.0) == M.MAV_RESULT_ACCEPTED
        c.pump(0.5)
        c.close()
    with open(truth) as f:
        assert f.readline() == HEADER
    rows = read_truth(truth)
    ts = [r["t_s"] for r in rows]
    assert ts[0] == 0.0
    assert all(abs(b - a - 0.02) < 1e-6 for a, b in zip(ts, ts[1:]))  # 50 Hz of simulated time
    ev = read_events(truth)
    arm = [e for e in ev if e["event"] == "arming"]
    disarm = [e for e in ev if e["event"] == "disarming"]
    assert len(arm) == 1 and len(disarm) == 1
    assert arm[0]["sender"] == [245, 190, f"127.0.0.1:{cfg.offboard_port}"]
    t_arm, t_disarm = arm[0]["t_s"], disarm[0]["t_s"]
    before = [r for r in rows if r["t_s"] < t_arm]
    during = [r for r in rows if t_arm + 0.02 <= r["t_s"] < t_disarm]
    after = [r for r in rows if r["t_s"] >= t_disarm + 0.02]
    assert len(before) > 50 and len(during) > 20 and len(after) > 10
    assert all(r["armed"] == 0 for r in before + after) and all(r["armed"] == 1 for r in during)
    for r in before:  # at rest on the ground at the origin, level, in POSCTL
        assert r["on_ground"] == 1 and r["mode"] == "POSCTL"
        assert abs(r["z_m"]) < 1e-6 and abs(r["x_m"]) < 1e-6 and abs(r["vz_m_s"]) < 1e-6
        assert r["qw"] == pytest.approx(1.0, abs=1e-6)
        assert math.isnan(r["last_setpoint_t_s"])
    # the one SET_ATTITUDE_TARGET: its simulated arrival time, in every row after it
    sp = [r["last_setpoint_t_s"] for r in rows if not math.isnan(r["last_setpoint_t_s"])]
    assert sp and len(set(sp)) == 1 and abs(sp[0] - t_sp) < 0.5 * SPEED
    assert any(e["event"] == "command" and e["sender"][:2] == [245, 190] for e in ev)


def test_a_truth_log_that_cannot_be_written_stops_and_says_so_but_the_vehicle_flies_on(tmp_path, capfd):
    v = vehicle(truth_log=str(tmp_path / "t.csv"))

    class Full:
        def write(self, _):
            raise OSError(28, "No space left on device")

        def flush(self):
            raise OSError(28, "No space left on device")

        def close(self):
            pass

    steps(v, 0.2)
    v.truth._csv = Full()
    steps(v, 0.5)
    v.truth.maybe_flush(time.monotonic() + 1.0)
    assert v.truth.write_errors == 1 and v.steps == int(round(0.7 / 0.004))
    assert "No space left on device" in capfd.readouterr().err
    v.close()


def test_a_failsafe_and_the_mode_change_it_causes_are_events_without_a_sender(tmp_path):
    from sim_rig import hover_in_offboard
    truth = str(tmp_path / "t.csv")
    v = vehicle(truth_log=truth)
    box, feed = hover_in_offboard(v)
    steps(v, 0.5, feed)
    steps(v, 1.5)  # no setpoints: COM_OF_LOSS_T (1 s) later the offboard failsafe runs
    v.close()
    ev = read_events(truth)
    fs = [e for e in ev if e["event"] == "failsafe"]
    assert len(fs) == 1 and "offboard signal lost" in fs[0]["detail"] and fs[0]["sender"] is None
    modes = [e["detail"] for e in ev if e["event"] == "mode"]
    assert modes == ["POSCTL -> OFFBOARD", "OFFBOARD -> POSCTL"]
    t_last_sp = max(r["last_setpoint_t_s"] for r in read_truth(truth))
    assert fs[0]["t_s"] == pytest.approx(t_last_sp + 1.0, abs=0.01)
