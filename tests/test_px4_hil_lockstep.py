"""Lockstep with a PX4-side client over a real TCP socket, real MAVLink bytes (tests/px4_hil_fake.py):
PX4's clock follows HIL_SENSOR, one plant step per HIL_ACTUATOR_CONTROLS, stalls end the run."""

from __future__ import annotations

import os
import socket
import threading
import time

os.environ.setdefault("MAVLINK20", "1")
import pytest  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

from px4_hil_fake import FakePX4  # noqa: E402
from simulator.hil.lockstep import LockstepConfig, LockstepServer, parse_tcp_url  # noqa: E402
from simulator.hil.loop import STEP_S, HilConfig, HilSimulator  # noqa: E402
from simulator.launch import free_udp_port  # noqa: E402
from simulator.params import PAPER_VEHICLE  # noqa: E402
from simulator.pose_stream import PoseStreamConfig  # noqa: E402

STEP_US = int(STEP_S * 1e6)


def make(duration_s=1.0, speed=0.0, pose_port=0, lockstep=LockstepConfig(stall_s=0.2, abort_s=0.6,
                                                                            connect_timeout_s=5.0), **kw):
    cfg = HilConfig(url="tcp://127.0.0.1:0", speed=speed, duration_s=duration_s, param_url=None,
                    pose=PoseStreamConfig(port=pose_port) if pose_port else None, lockstep=lockstep, **kw)
    logs: list[str] = []
    return HilSimulator(cfg, logs.append), logs


def unlocked_steps(st) -> int:
    """Steps sent before the lock: up to the first controls, and the one that saw them."""
    return round(st.first_lock_sim_s / STEP_S) + 1


def run_with(sim, fake, timeout_s=15.0):
    result = {}
    t = threading.Thread(target=lambda: result.setdefault("code", sim.run()), daemon=True)
    t.start()
    fake.start()
    t.join(timeout_s)
    fake.stop()
    assert not t.is_alive(), "the simulator hung"
    return result["code"]


def test_px4_clock_follows_hil_sensor_and_each_step_waits_for_its_controls():
    pose_port = free_udp_port()
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", pose_port))
    rx.settimeout(0.0)
    sim, logs = make(duration_s=1.0, pose_port=pose_port, uncertainty=0.15)
    hover = PAPER_VEHICLE.hover_thrust_norm
    fake = FakePX4(sim.server.port, controls=[hover * 1.4] * 4)  # climbs: the controls reach the rotors
    assert run_with(sim, fake) == 0
    st = sim.server.stats
    times = fake.sensor_times
    assert len(times) == st.steps == 250
    assert all(b - a == STEP_US for a, b in zip(times, times[1:]))  # PX4's clock: one step per HIL_SENSOR
    assert times[0] == sim.epoch_usec  # PX4's clock is the host's monotonic base (us) at our t = 0
    assert abs(sim.epoch_usec / 1e6 - time.monotonic()) < 30.0
    assert st.first_lock_sim_s >= 3 * STEP_S  # no controls while "booting", then locked
    assert st.locked_steps == 250 - unlocked_steps(st) and st.time_mismatch_max_us == 0
    assert st.stalls_reported == 0
    assert sim.quad._x[2] < -0.05  # it climbed: 1.4 x the nominal hover on the +15 % heavier plant
    assert sim.state_period_s == pytest.approx(0.005)  # PX4 asked HIL_STATE_QUATERNION at 200 Hz
    assert len(fake.of_type("HIL_STATE_QUATERNION")) == pytest.approx(200, abs=5)  # 50 Hz until asked
    assert len(fake.of_type("HIL_GPS")) == 10 and len(fake.of_type("HEARTBEAT")) == 1
    mocap = []
    while True:
        try:
            data = rx.recv(65536)
        except BlockingIOError:
            break
        mocap += [m for m in mavlink2.MAVLink(None).parse_buffer(data) or [] if m.get_type() == "ATT_POS_MOCAP"]
    rx.close()
    assert len(mocap) == pytest.approx(99, abs=2)  # 100 Hz, the last ones still in their 10 ms latency
    assert {m.time_usec - sim.epoch_usec for m in mocap[:3]} == {0, 10_000, 20_000}  # PX4's clock
    assert any("first HIL_ACTUATOR_CONTROLS" in s for s in logs)


def test_stale_controls_are_dropped_and_the_lock_does_not_shift():
    sim, _ = make(duration_s=0.4)
    fake = FakePX4(sim.server.port, controls=[0.3] * 4, duplicate_every=5)
    assert run_with(sim, fake) == 0
    st = sim.server.stats
    assert st.stale_dropped >= 15 and st.time_mismatch_max_us == 0
    assert st.locked_steps == st.steps - unlocked_steps(st)


def test_px4_stall_is_reported_then_ends_the_run():
    sim, logs = make(duration_s=None)
    fake = FakePX4(sim.server.port, controls=[0.3] * 4, stall_after=50)
    t0 = time.monotonic()
    assert run_with(sim, fake) == 3
    assert time.monotonic() - t0 < 5.0
    assert sim.server.stats.stalls_reported >= 2  # at 0.2 s and 0.4 s, then the end at 0.6 s
    assert "PX4 stalled" in sim.ended and any("PX4 side stalled" in s for s in logs)
    assert sim.k == 50  # the plant never ran a step without PX4's controls once locked


def test_timed_plant_events_fire_in_simulated_time():
    from simulator.events import PlantEvent
    sim, logs = make(duration_s=0.4, events=(PlantEvent(0.2, "rotor", rotor=1, efficiency=0.5),
                                             PlantEvent(0.3, "payload", mass_fraction=0.4)))
    assert run_with(sim, FakePX4(sim.server.port, controls=[0.3] * 4)) == 0
    assert sim.quad.rotor_efficiency == (0.5, 1.0, 1.0, 1.0)
    assert sim.quad.params.mass_kg == pytest.approx(PAPER_VEHICLE.mass_kg * 1.4)
    assert [t for t, _ in sim.fired_events] == [0.2, 0.3]
    assert any("plant event" in s for s in logs)


def test_px4_disconnect_ends_the_run_cleanly():
    sim, _ = make(duration_s=None)
    fake = FakePX4(sim.server.port, close_after=30)
    assert run_with(sim, fake) == 0
    assert "closed" in sim.ended


def test_no_px4_is_a_bounded_wait():
    sim, _ = make(lockstep=LockstepConfig(connect_timeout_s=0.3))
    t0 = time.monotonic()
    assert sim.run() == 3 and "did not connect" in sim.ended
    assert time.monotonic() - t0 < 3.0


def test_our_side_stall_is_measured_and_reported():
    logs: list[str] = []
    srv = LockstepServer("tcp://127.0.0.1:0", LockstepConfig(stall_s=0.05, abort_s=1.0), logs.append)
    srv.note_sensor_sent(True)
    time.sleep(0.08)
    srv.note_sensor_sent(True)
    srv.close()
    assert srv.stats.our_gap_max_s >= 0.08 and srv.stats.stalls_reported == 1
    assert "simulator side stalled" in logs[0]


def test_speed_factor_paces_the_locked_run():
    sim, _ = make(duration_s=0.5, speed=2.0)
    fake = FakePX4(sim.server.port, controls=[0.3] * 4)
    t0 = time.monotonic()
    assert run_with(sim, fake) == 0
    wall = time.monotonic() - t0
    assert 0.2 <= wall <= 1.5  # 0.5 s simulated at x2 (and x1 before the lock)
    assert sim.stats()["speed_achieved"] == pytest.approx(2.0, rel=0.2)


def test_url_forms():
    assert parse_tcp_url("tcp://127.0.0.1:4560") == ("127.0.0.1", 4560)
    assert parse_tcp_url(":4561") == ("127.0.0.1", 4561) and parse_tcp_url("4562") == ("127.0.0.1", 4562)
    with pytest.raises(ValueError, match="tcp://HOST:PORT"):
        parse_tcp_url("udp://127.0.0.1:4560")


def test_fqlsni_sim_px4_command_line():
    import json
    import subprocess
    import sys
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    cmd = [sys.executable, "-m", "simulator", "--px4", f"tcp://127.0.0.1:{port}", "--speed", "0", "--duration-s", "0.5",
           "--px4-params", "none", "--pose-port", "0", "--wind", "steady", "--event", "0.2:rotor:rotor=2,efficiency=0.8"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stdout.readline().startswith("FQLSNI_SIM_READY")
    fake = FakePX4(port, controls=[0.3] * 4)
    fake.start()
    out, err = proc.communicate(timeout=30)
    fake.stop()
    assert proc.returncode == 0, err
    stats = json.loads(out.split("FQLSNI_SIM_STATS", 1)[1])
    assert stats["steps"] == 125 and stats["lockstep"]["time_mismatch_max_us"] == 0
    assert stats["events"] == [[0.2, "rotor 2 at 80 % thrust and drag torque"]]
    assert "duration 0.5 s reached" in stats["ended"] and "px4_params" not in stats
