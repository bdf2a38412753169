"""Two `fqlsni fly` missions, one after the other, against one running vehicle (the built-in
simulator as a separate process, real UDP): the second must fly too.

PX4 v1.15.4 stays in OFFBOARD after the agent disarms, and a vehicle disarmed in OFFBOARD with
no setpoint stream is not ready to arm (HEARTBEAT UNINIT, no pre-arm bit), so a second flight
that only waited for readiness gave up after --ready-timeout (exit 6; seen on PX4 SITL). The
simulator models that; the agent leaves OFFBOARD (AUTO.LOITER) before it waits."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from simulator.launch import FaultConfig, SimConfig, free_udp_port, start_simulator

SPEED = 3.0
FLY = [sys.executable, "-m", "offboard.cli", "fly"]


@pytest.mark.timeout(150)
def test_a_second_flight_on_the_same_vehicle_flies(tmp_path: Path):
    off, veh, pose = free_udp_port(), free_udp_port(), free_udp_port()
    cfg = SimConfig(speed=SPEED, seed=3, offboard_port=off, vehicle_port=veh, gcs_port=0, pose_port=pose,
                    faults=FaultConfig(param_overrides={"COM_OBL_RC_ACT": 4}))
    env = dict(os.environ, MPLBACKEND="Agg")
    summaries = []
    with start_simulator(cfg) as sim:
        for i in range(2):
            log = tmp_path / f"flight{i}"
            p = subprocess.run(FLY + ["hover", "--connect", f"udpin://127.0.0.1:{off}", "--pose",
                                      f"mocap:udpin://127.0.0.1:{pose}", "--speed", str(SPEED), "--no-live",
                                      "--no-plots", "--ready-timeout", "30", "--log", str(log)],
                               env=env, capture_output=True, text=True, timeout=120)
            s = json.loads((log / "summary.json").read_text())
            assert p.returncode == 0 and s["status"] == "completed", (i, s["verdict"], p.stdout[-1500:])
            summaries.append(s)
        sim.stop()
    first, second = ([e["event"] for e in s["events"]] for s in summaries)
    assert "quirk_offboard_disarmed" not in first  # booted in its default mode
    # the vehicle was left in OFFBOARD by the first flight's disarm: left before waiting
    assert "quirk_offboard_disarmed" in second, second
    assert second.index("quirk_offboard_disarmed") < second.index("armed")
