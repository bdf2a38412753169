"""`fqlsni check` against the real simulator (subprocess, real UDP on free loopback ports):
each injected fault makes its own check FAIL and no unrelated check FAIL; the clean
simulator passes everything.

The machine running these tests is shared (2 cores, several test suites at once; threads
stall for tens of ms), so the bounds that measure this computer's scheduling in wall-clock
time (RTT tail, pose age tail, compute and loop jitter) are relaxed in `CI_OVERLAY`; each
stays far inside the fault it must catch (RTT 300 ms, age 200 ms), and the medians and
every vehicle-clock measurement keep the packaged thresholds. The compute checks' own
fault (an overloaded loop) is proven in test_readiness_compute.py.
"""

from __future__ import annotations

import math
import random
import re
import socket
import threading
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink

from offboard.readiness.result import Status
from offboard.readiness.runner import CheckConfig, run_check
from offboard.readiness.simulated import simulated_vehicle
from offboard.readiness.thresholds import load_thresholds

launch = pytest.importorskip("simulator.launch")
FaultConfig = launch.FaultConfig

CI_OVERLAY = """
[link]
connect_timeout_s = 3.0
[ready]
wait_s = 5.0
[timesync]
rtt_p99_warn_ms = 100.0
rtt_p99_fail_ms = 250.0
jitter_warn_ms = 100.0
jitter_fail_ms = 250.0
[pose]
age_warn_ms = 40.0
age_fail_ms = 100.0
[compute]
samples = 300
loop_duration_s = 0.5
compute_p99_fail_ms = 9.0
loop_jitter_fail_ms = 50.0
missed_fail_fraction = 0.5
"""
DURATION_S = 2.0
PREFLIGHT_S = 0.5  # the simulator's PX4-like boot, short: the check waits through it

# fault -> (checks that must FAIL, checks that may also FAIL because the fault really
# reaches them, with the reason)
CASES = {
    # 20 Hz where 100 Hz is configured: four of five promised samples never come
    "pose_rate_20hz": (FaultConfig(pose_rate_hz=20.0), {"pose.rate", "pose.dropouts"}, set()),
    "pose_latency_200ms": (FaultConfig(pose_latency_ms=200.0), {"pose.age"}, set()),
    "pose_dropout_30pct": (FaultConfig(pose_dropout=0.3), {"pose.dropouts"},
                           {"pose.gaps"}),  # a run of dropped frames is a gap
    "link_loss_20pct": (FaultConfig(link_loss=0.2), {"link.packet_loss"},
                        # lost HEARTBEATs lower the measured heartbeat rate, as they must, and
                        # a 2 Hz stream counted over a few seconds can lose half its messages
                        {"link.heartbeat_rate", "link.heartbeat_gap", "telemetry.SYS_STATUS",
                         "telemetry.EXTENDED_SYS_STATE"}),
    "link_delay_150ms": (FaultConfig(link_delay_ms=150.0),
                         {"timesync.rtt_p50", "timesync.rtt_p99"}, set()),
    # two parameter faults on one vehicle: each fails its own check, nothing else fails
    "com_of_loss_t_0+com_obl_rc_act_disarm": (
        FaultConfig(param_overrides={"COM_OF_LOSS_T": 0.0, "COM_OBL_RC_ACT": 7}),
        {"params.COM_OF_LOSS_T", "params.COM_OBL_RC_ACT"}, set()),
    # no fused position: POSCTL cannot arm, so the vehicle never gets ready (exit 3), and the
    # measurements taken anyway say why
    "ekf2_ev_ctrl_0": (FaultConfig(param_overrides={"EKF2_EV_CTRL": 0}),
                       {"params.EKF2_EV_CTRL", "vehicle.ready"},
                       # the unfused estimate of a vehicle resting where its estimate began may
                       # sit on the pose (as PX4 sends LOCAL_POSITION_NED from boot) or be absent
                       {"telemetry.LOCAL_POSITION_NED", "estimator.follows_pose"}),
}


@pytest.fixture(scope="module")
def thresholds(tmp_path_factory):
    f = tmp_path_factory.mktemp("readiness") / "ci.toml"
    f.write_text(CI_OVERLAY)
    return load_thresholds(f)


def run_against(faults, thresholds, arm_test=False, junk_to_pose_port=False):
    with simulated_vehicle(speed=1.0, faults=faults, preflight_s=PREFLIGHT_S) as sim:
        stop = threading.Event()
        if junk_to_pose_port:
            threading.Thread(target=send_junk, args=(sim.config.pose_port, stop), daemon=True).start()
        try:
            result = run_check(CheckConfig(sim.offboard_url, "mocap", sim.pose_url, DURATION_S,
                                           arm_test, thresholds))
        finally:
            stop.set()
    return result


def send_junk(port, stop):
    """Random bytes, truncated and corrupted MAVLink, and ATT_POS_MOCAP with a NaN
    position, 50 per second, to the port where the pose stream arrives."""
    rng = random.Random(7)
    mav = mavlink.MAVLink(None, 200, 1)
    good = mav.att_pos_mocap_encode(1, [1, 0, 0, 0], 0, 0, 0).pack(mav)
    nan = mav.att_pos_mocap_encode(2, [1, 0, 0, 0], math.nan, 0, 0).pack(mav)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        while not stop.is_set():
            bad = bytearray(good)
            bad[rng.randrange(len(bad))] ^= 0xFF
            for junk in (rng.randbytes(rng.randrange(1, 300)), good[:rng.randrange(1, len(good))],
                         bytes(bad), nan):
                s.sendto(junk, ("127.0.0.1", port))
            time.sleep(0.08)


def failing(result):
    return {c.name for c in result.checks if c.status is Status.FAIL}


def describe(result):
    return "\n".join(f"{c.status.value} {c.name}: {c.value} ({c.threshold}) {c.detail}"
                     for c in result.checks)


@pytest.mark.timeout(90)
def test_the_clean_simulator_passes_every_check_including_the_arm_test_despite_junk(thresholds):
    result = run_against(FaultConfig(), thresholds, arm_test=True, junk_to_pose_port=True)
    assert failing(result) == set(), describe(result)
    dropouts = [c for c in result.checks if c.name == "pose.dropouts"][0]
    rejected = re.search(r"(\d+) rejected as malformed", dropouts.detail)
    other = re.search(r"(\d+) from other senders dropped", dropouts.detail)
    # the junk (NaN poses, torn frames) was seen and rejected: parsed and refused, or, with the
    # pose source pinned to the simulator's address (issue 10), dropped unparsed
    assert rejected and int(rejected.group(1)) + (int(other.group(1)) if other else 0) > 0
    assert result.exit_code == 0
    names = {c.name for c in result.checks}
    ready = [c for c in result.checks if c.name == "vehicle.ready"][0]
    assert ready.status is Status.PASS and ready.value.startswith("ready after")  # it booted
    assert {"link.heartbeat_rate", "timesync.rtt_p99", "pose.rate", "pose.forward_form",
            "estimator.follows_pose", "params.EKF2_EV_CTRL", "offboard.acceptance",
            "arm.arm_disarm", "compute.loop_jitter"} <= names
    forward = [c for c in result.checks if c.name == "pose.forward_form"][0]
    assert forward.value == "ODOMETRY (VISION, LOCAL_NED)"


@pytest.mark.timeout(90)
@pytest.mark.parametrize("case", list(CASES))
def test_each_fault_fails_its_own_check_and_nothing_unrelated(case, thresholds):
    faults, must, may = CASES[case]
    result = run_against(faults, thresholds)
    got = failing(result)
    assert must <= got, describe(result)
    assert got <= must | may, describe(result)
    assert result.exit_code == (3 if "vehicle.ready" in must else 1)


@pytest.mark.timeout(60)
def test_a_vehicle_without_heartbeat_fails_the_link_check(thresholds):
    result = run_against(FaultConfig(no_heartbeat=True), thresholds)
    assert result.exit_code == 1
    assert {"link.heartbeat_rate", "link.heartbeat_gap", "link.target"} <= failing(result)
    target = [c for c in result.checks if c.name == "link.target"][0]
    assert "no autopilot HEARTBEAT" in target.detail
