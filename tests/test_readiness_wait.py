"""`fqlsni check` waits for a vehicle that is still booting: the wait over real UDP/MAVLink
against a scripted PX4-like boot, the ``vehicle.ready`` verdict and the progress line."""

from __future__ import annotations

import io
import socket
import threading
import time

import pytest
from pymavlink.dialects.v20 import common as M

from offboard.readiness.result import Status
from offboard.readiness.vehicle_wait import (ProgressLine, WaitOutcome, evaluate_ready,
                                             wait_until_ready)
from sitl_bridge import px4_modes
from sitl_bridge.connection import connect
from sitl_bridge.vehicle_readiness import Readiness


class BootingVehicle:
    """Sends what PX4 v1.15.4 SIH sends while booting (HEARTBEAT UNINIT, SYS_STATUS without
    the pre-arm bit, ESTIMATOR_STATUS without attitude, no ATTITUDE) for ``boot_s``, then
    what it sends once ready; 20 Hz, to a link on ``port``."""

    def __init__(self, port: int, boot_s: float, offboard: bool = False):
        self.port, self.boot_s = port, boot_s
        # PX4 left in OFFBOARD after a disarm: not ready to arm there until the mode changes
        self.custom_mode = px4_modes.custom_mode_of("OFFBOARD") if offboard else 0
        self.modes_asked: list[str] = []
        self.mav = M.MAVLink(None, 1, 1)
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()

    def _run(self) -> None:
        t0 = time.monotonic()
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.setblocking(False)
            while not self._stop.is_set():
                self._answer(s)
                ready = time.monotonic() - t0 >= self.boot_s and not px4_modes.is_offboard(self.custom_mode)
                msgs = [M.MAVLink_heartbeat_message(
                            M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, 29, self.custom_mode,
                            M.MAV_STATE_STANDBY if ready else M.MAV_STATE_UNINIT, 3),
                        M.MAVLink_sys_status_message(0, 0, 0x3220803F if ready else 0x2220803F, 0,
                                                     16200, 0, 100, 0, 0, 0, 0, 0, 0),
                        M.MAVLink_estimator_status_message(0, 0x37F if ready else 0xE4,
                                                           0, 0, 0, 0, 0, 0, 0, 0),
                        M.MAVLink_extended_sys_state_message(0, M.MAV_LANDED_STATE_ON_GROUND)]
                if ready:
                    msgs.append(M.MAVLink_attitude_message(0, 0, 0, 0, 0, 0, 0))
                for m in msgs:
                    s.sendto(m.pack(self.mav), ("127.0.0.1", self.port))
                self._stop.wait(0.05)

    def _answer(self, s: socket.socket) -> None:
        """DO_SET_MODE: take the mode, ack it."""
        parser = M.MAVLink(None, 1, 1)
        while True:
            try:
                data, addr = s.recvfrom(65535)
            except BlockingIOError:
                return
            for m in parser.parse_buffer(data) or []:
                if m.get_type() == "COMMAND_LONG" and m.command == M.MAV_CMD_DO_SET_MODE:
                    self.custom_mode = px4_modes.encode(int(m.param2), int(m.param3))
                    self.modes_asked.append(px4_modes.name_of(self.custom_mode))
                    ack = M.MAVLink_command_ack_message(m.command, M.MAV_RESULT_ACCEPTED, 0, 0, 0, 0)
                    s.sendto(ack.pack(self.mav), addr)

    def close(self) -> None:
        self._stop.set()
        self._t.join(1.0)


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def booting():
    def start(boot_s, offboard=False, vehicle_too=False):
        port = free_port()
        link = connect(f"udpin://127.0.0.1:{port}", wait_heartbeat_s=None, heartbeat_rate_hz=0)
        vehicle = BootingVehicle(port, boot_s, offboard)
        link.wait_heartbeat(5.0)
        made.append((link, vehicle))
        return (link, vehicle) if vehicle_too else link
    made = []
    yield start
    for link, vehicle in made:
        vehicle.close()
        link.close()


@pytest.mark.timeout(20)
def test_the_wait_ends_when_the_vehicle_is_ready_and_shows_what_it_waited_for(booting):
    link = booting(1.5)
    out = io.StringIO()
    progress = ProgressLine(out)
    got = wait_until_ready(link, 10.0, 0.05, progress)
    progress.done(got)
    assert got.readiness.ready and 1.0 < got.waited_s < 5.0
    lines = out.getvalue().splitlines()
    # not a terminal: one line per change of what is awaited, then the outcome
    assert "pre-flight checks (HEARTBEAT system_status UNINIT)" in lines[0]
    assert any("pre-arm checks" in x and "vehicle says: estimator: no attitude" in x for x in lines)
    assert lines[-1].startswith("fqlsni check: ready to arm after")
    assert len(lines) <= 5  # (the first line may come before SYS_STATUS did)
    c = evaluate_ready(got)
    assert c.status is Status.PASS and c.value.startswith("ready after") and "on_ground" in c.detail


@pytest.mark.timeout(20)
def test_a_vehicle_never_ready_fails_naming_what_was_missing_and_why(booting):
    link = booting(60.0)
    got = wait_until_ready(link, 1.0, 0.05)
    assert got.timed_out and got.waited_s >= 1.0
    c = evaluate_ready(got)
    assert c.status is Status.FAIL and c.value == f"not ready after {got.waited_s:.1f} s"
    assert "pre-arm checks (SYS_STATUS PREARM_CHECK bit clear)" in c.detail
    assert "ESTIMATOR_STATUS flags 0x00e4" in c.detail
    assert "within 1 s" in c.threshold


@pytest.mark.timeout(20)
def test_a_vehicle_left_disarmed_in_offboard_is_moved_to_loiter_and_then_ready(booting):
    """PX4 after a flight: booted, disarmed, still in OFFBOARD, so not ready to arm. Without
    leaving the mode the wait times out; with it (the default) the vehicle is ready at once."""
    link, vehicle = booting(0.0, offboard=True, vehicle_too=True)
    stuck = wait_until_ready(link, 1.0, 0.05, leave_offboard=False)
    assert stuck.timed_out and not vehicle.modes_asked
    got = wait_until_ready(link, 10.0, 0.05)
    assert got.readiness.ready and got.left_offboard and got.waited_s < 3.0
    assert vehicle.modes_asked == ["AUTO.LOITER"]
    c = evaluate_ready(got)
    assert c.status is Status.PASS and "AUTO.LOITER asked first" in c.detail


def test_readiness_to_arm_does_not_apply_to_an_armed_vehicle():
    r = Readiness(False, ("pre-arm checks",), "", "in_air")
    c = evaluate_ready(WaitOutcome(r, 0.0, 90.0, armed=True))
    assert c.status is Status.NA and "armed" in c.detail and "in_air" in c.detail
    assert not WaitOutcome(r, 0.0, 90.0, armed=True).timed_out


def test_the_progress_line_rewrites_itself_on_a_terminal():
    class Tty(io.StringIO):
        def isatty(self):
            return True
    out = Tty()
    p = ProgressLine(out)
    r = Readiness(False, ("a HEARTBEAT",))
    p(r, 1.0, 90.0)
    p(r, 2.0, 90.0)
    p.done(WaitOutcome(Readiness(True, ()), 2.5, 90.0, False))
    text = out.getvalue()
    assert text.count("\n") == 1 and text.count("\r") == 3 and "2 s of 90 s" in text
