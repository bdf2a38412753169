"""Real PX4 v1.15.4 SITL on our physics (``fqlsni sim --px4``), the vision-only lab set-up on the
``disturbed`` wind and bias. Skipped unless FQLSNI_PX4_SITL names a PX4 build (OUT_DIR of
../shared/px4-sitl/build.sh); FQLSNI_PX4_LOCK names the machine's PX4 lock file (held for the
session, ~3 min). One PX4 boot: check, square, paper, then the lockstep figures of the whole run."""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import pytest

PX4_OUT = os.environ.get("FQLSNI_PX4_SITL")
pytestmark = pytest.mark.skipif(not PX4_OUT, reason="FQLSNI_PX4_SITL (a PX4 SITL build directory) not set")
sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "benchmarks"))

STEP_MS = 4


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    from px4_hil_session import HilSession, px4_lock
    out = tmp_path_factory.mktemp("px4_hil")
    with px4_lock(os.environ.get("FQLSNI_PX4_LOCK")):
        s = HilSession(PX4_OUT, ["--wind", "all", "--uncertainty", "0.15", "--px4-gps", "none", "--speed", "1"],
                       out).start()
        s.out = out
        s.results = {}
        try:
            yield s
        finally:
            s.stop()


def test_px4_boots_on_our_physics_and_check_has_no_fail(session):
    from px4_hil_session import check
    rc, res = check(session.out / "check.json")
    by = {r["name"]: r for r in res}
    assert by["vehicle.ready"]["status"] == "PASS"  # EKF2 ready on vision: pre-arm bit, HEARTBEAT STANDBY
    # vision fused: EKF2's position within 0.2 m of the mocap's (measured 0.007..0.085 m p95 at rest)
    assert by["estimator.follows_pose"]["status"] in ("PASS", "WARN"), by["estimator.follows_pose"]
    assert by["params.EKF2_EV_CTRL"]["status"] == "PASS" and by["params.EKF2_HGT_REF"]["status"] == "PASS"
    fails = [r["name"] for r in res if r["status"] == "FAIL"]
    assert fails == [], fails  # link.packet_loss used to FAIL on ids pymavlink cannot decode (6 %, none lost)


@pytest.mark.parametrize("mission", ["square", "paper"])
def test_flight_completes_on_disturbed(session, mission):
    from px4_hil_session import fly
    session.px4("commander", "mode", "auto:loiter")  # a previous flight leaves PX4 in OFFBOARD
    time.sleep(2.0)
    r = fly(mission, session.out / mission)
    assert r["status"] == "completed" and r["exit"] == 0, r.get("verdict")
    m = r["metrics"]  # paper prescribes roll/pitch, so x/y wander (0.41/0.26 m on SIH without wind)
    xy_max = {"square": 0.3, "paper": 1.5}[mission]
    assert max(m["x"]["rmse"], m["y"]["rmse"]) < xy_max and m["z"]["rmse"] < 0.1


def test_lockstep_held_over_the_whole_run(session):
    st = session.stop()
    ls = st["lockstep"]
    assert ls["time_mismatch_max_us"] == 0  # every step's controls were PX4's for exactly that time
    assert ls["locked_steps"] >= ls["steps"] - 100 and ls["stalls_reported"] == 0
    clock = st["px4_clock"]  # PX4's SYSTEM_TIME vs the HIL_SENSOR time we had sent when it arrived
    assert clock["samples"] > 100 and 0 <= clock["lag_ms_min"] and clock["lag_ms_p99"] <= STEP_MS
    assert clock["lag_ms_max"] <= 3 * STEP_MS
    assert 0.9 <= st["speed_achieved"] <= 1.05
