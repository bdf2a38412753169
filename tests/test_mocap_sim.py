"""Motion-capture sources against the built-in simulator over real UDP (docs/mocap.md):
`fqlsni check --pose mock` (rate, age, frames), `fqlsni mocap` (the bridge alone, ODOMETRY the
vehicle's estimator follows), and a closed-loop `hover` flown on the simulator's truth served
through libmotioncapture's client interface in Vicon's and OptiTrack's own conventions."""

from __future__ import annotations

import json

import pytest

from offboard.cli import main
from simulator.launch import FaultConfig, SimConfig, free_udp_port, start_simulator

pytest.importorskip("motioncapture", reason="the optional extra fqlsni[mocap] is not installed")


def _sim(speed: float = 1.0, **kw):
    return start_simulator(SimConfig(speed=speed, offboard_port=free_udp_port(), vehicle_port=free_udp_port(),
                                     gcs_port=free_udp_port(), pose_port=free_udp_port(), preflight_s=1.0, **kw))


@pytest.mark.timeout(60)
def test_check_with_the_mock_backend_reports_rate_age_and_frames(tmp_path):
    out = tmp_path / "check.json"
    main(["check", "--pose", "mock", "--duration", "2", "--wait-ready", "20", "--json", str(out)])
    data = json.loads(out.read_text())
    checks = {c["name"]: c for c in (data if isinstance(data, list) else data["checks"])}
    rate_hz = float(checks["pose.rate"]["value"].split()[0])
    age_ms = float(checks["pose.age"]["value"].split()[0])
    assert 80 < rate_hz < 105, checks["pose.rate"]  # the mock's 100 Hz less its sleep overhead
    # the age's p99 is this machine's scheduling (23 ms seen once in CI on a quiet 2-core VM):
    # measured and judged, not a timing target of the test (figures: benchmarks/mocap_latency.py)
    assert checks["pose.age"]["status"] != "FAIL" and 0 <= age_ms < 50, checks["pose.age"]
    assert checks["pose.frame_level"]["status"] == "PASS" and checks["pose.frame_yaw"]["status"] == "PASS"
    assert checks["pose.forward_form"]["status"] == "PASS"


@pytest.mark.timeout(60)
def test_bridge_forwards_odometry_the_vehicle_estimate_follows(capsys):
    from sitl_bridge.connection import connect

    with _sim() as sim:
        rc = main(["mocap", "--pose", "mock:cf", "--connect", sim.offboard_url, "--duration", "2.5",
                   "--mocap-option", "rigid_bodies=cf(1,2,0,1,0,0,0)"])
        with connect(sim.gcs_url, wait_heartbeat_s=5.0) as gcs:
            m = gcs.recv("LOCAL_POSITION_NED", 3.0)
    out = capsys.readouterr().out
    assert rc == 0
    lines = [ln for ln in out.splitlines() if ln.startswith("rate")]
    assert lines and float(lines[-1].split()[1]) > 70, out  # the live line: rate, age, rejected
    assert "age" in lines[-1] and "rejected" in lines[-1]
    assert m is not None and (m.x, m.y) == pytest.approx((1.0, -2.0), abs=0.05)  # Z-up (1, 2) -> NED (1, -2)


@pytest.mark.timeout(90)
@pytest.mark.parametrize("convention,backend", [("zup", "vicon"), ("yup", "optitrack")])
def test_hover_closed_loop_on_truth_through_the_library_interface(tmp_path, convention, backend):
    from offboard.agent import Agent, AgentConfig
    from offboard.agent.mocap_sources import MocapSourceConfig, MotionCaptureSource
    from offboard.commands.fly import BUILTIN_PARAMS
    from offboard.mission import resolve
    from offboard.mocap.client import MocapSpec
    from sitl_bridge.connection import connect
    from tests.mocap_truth import TruthClient

    speed = 3.0
    with _sim(speed, faults=FaultConfig(param_overrides=dict(BUILTIN_PARAMS))) as sim:
        truth = TruthClient(sim.config.pose_port, "quad", convention)
        with connect(sim.offboard_url, wait_heartbeat_s=15.0, heartbeat_rate_hz=2 * speed,
                     timesync_rate_hz=speed) as link:
            src = MotionCaptureSource(MocapSpec(backend, "truth", "quad"), link, MocapSourceConfig(), client=truth)
            try:
                agent = Agent(link, src, resolve("hover").shortened(0.4),
                              AgentConfig(clock_rate=speed, offboard_loss="set_land"), tmp_path)
                summary = agent.run()
            finally:
                src.close()
                truth.close()
    assert summary["status"] == "completed", summary["events"][-5:]
    c = summary["counts"]
    assert c["late_poses"] < 0.1 * c["periods"], c
    assert summary["metrics"]["z"]["rmse"] < 0.05 and summary["metrics"]["x"]["rmse"] < 0.05, summary["metrics"]
