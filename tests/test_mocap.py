"""Motion-capture pose sources through libmotioncapture (docs/mocap.md): the frame
transform, the library's mock backend through the pose source, rejections at the source and
by the agent's gate, the missing-extra error, `fqlsni check` and `fqlsni mocap` against the
built-in simulator, and a closed-loop hover on the simulator's truth served through the
library's interface in each system's own convention."""

from __future__ import annotations

import json
import math
import sys
import time

import numpy as np
import pytest

from offboard.agent.estimator import StateEstimator
from offboard.agent.mocap_sources import MocapSourceConfig, MotionCaptureSource, open_mocap_source
from offboard.agent.pose_gate import PoseGate
from offboard.cli import main
from offboard.control.translational_fl import quat_angle_rad, quat_from_euler
from offboard.mocap.client import MocapSpec, MocapUnavailable, parse_spec
from offboard.mocap.frames import FrameError, parse_frame
from offboard.readiness.checks_pose import evaluate_frame
from offboard.readiness.result import Status
from tests.mocap_truth import CONVENTIONS

motioncapture = pytest.importorskip("motioncapture", reason="the optional extra fqlsni[mocap] is not installed")

Q45 = quat_from_euler(0.1, -0.2, math.radians(45.0))  # FRD->NED: roll 0.1, pitch -0.2, yaw 45 deg


@pytest.mark.parametrize("convention", sorted(CONVENTIONS))
def test_frame_presets_map_each_convention_back_to_ned_frd(convention):
    pos_ned = (1.0, -2.0, -0.5)
    p_src, q_src = CONVENTIONS[convention](pos_ned, Q45)
    f = parse_frame(convention)
    assert f.position_ned(p_src) == pytest.approx(pos_ned, abs=1e-12)
    assert quat_angle_rad(f.quat_frd_to_ned(q_src), Q45) < 1e-9


def test_frame_spec_yaw_offset_toml_and_mirror():
    f = parse_frame("preset=zup yaw_deg=90 offset_ned_m=1,0,0")
    assert f.position_ned((1.0, 0.0, 0.0)) == pytest.approx((1.0, 1.0, 0.0))  # X forward -> east, +1 m N
    with pytest.raises(FrameError, match="mirrors"):
        parse_frame("world=x,y,-z")
    assert parse_frame(None, "optitrack").name == "yup" and parse_frame(None, "vicon").name == "zup"


def _poses(src, n, timeout_s=2.0):
    out, end = [], time.monotonic() + timeout_s
    while len(out) < n and time.monotonic() < end:
        p = src.receive(0.1)
        if p is not None:
            out.append(p)
    return out


@pytest.mark.parametrize("frame,pos_ned", [("zup", (1.0, -2.0, -3.0)), ("yup", (1.0, 3.0, -2.0))])
def test_mock_backend_through_the_pose_source_gives_ned_and_frd(frame, pos_ned):
    """The library's mock serves one rigid body at (1, 2, 3), rotated 45 deg about its third
    axis: read as Z-up it is 3 m up, yawed -45 deg in NED; read as Y-up it is 2 m up."""
    c, s = math.cos(math.radians(22.5)), math.sin(math.radians(22.5))
    cfg = MocapSourceConfig(frame=frame, options={"rigid_bodies": f"cf1(1,2,3,{c},0,0,{s})"})
    src = open_mocap_source("mock:cf1", None, cfg)
    try:
        t0 = time.monotonic()
        poses = _poses(src, 30)
        rate_hz = (len(poses) - 1) / (time.monotonic() - t0)
    finally:
        src.close()
    assert len(poses) == 30 and rate_hz > 70  # the mock's 100 Hz, less its own sleep overhead
    p = poses[-1]
    assert p.pos_ned_m == pytest.approx(pos_ned, abs=1e-6)
    # the same rotation matrix, R_ned = W R_src W^T, as a quaternion
    want = parse_frame(frame).quat_frd_to_ned((c, 0.0, 0.0, s))
    assert quat_angle_rad(p.quat_wxyz, want) < 1e-6
    if frame == "zup":
        assert quat_angle_rad(p.quat_wxyz, quat_from_euler(0.0, 0.0, math.radians(-45.0))) < 1e-6
    assert all(b.time_usec > a.time_usec for a, b in zip(poses, poses[1:]))
    assert abs(p.time_usec / 1e6 - src.read_wall_s) < 1e-3  # stamped at arrival (local clock)
    assert np.median(src.handover_us) < 5000


class _Scripted:
    """The library's client interface, playing a list of frames (dicts name -> (pos, q))."""

    def __init__(self, frames):
        self.frames, self.i, self._cur = frames, 0, {}

    def waitForNextFrame(self):  # noqa: N802
        time.sleep(0.01 if self.i < len(self.frames) else 5.0)  # then a silent server
        if self.i < len(self.frames):
            self._cur = self.frames[self.i]
            self.i += 1

    @property
    def rigidBodies(self):  # noqa: N802
        class B:
            def __init__(s, name, p, q):
                s.name, s.position = name, np.array(p)
                s.rotation = type("Q", (), dict(w=q[0], x=q[1], y=q[2], z=q[3]))()
        return {k: B(k, *v) for k, v in self._cur.items()}


def test_lost_body_frozen_frame_and_jump_are_rejected_and_counted():
    lvl = (1.0, 0.0, 0.0, 0.0)
    frames = [{"cf": ((0.0, 0.0, 1.0 + 1e-4 * i), lvl)} for i in range(10)]
    frames += [{}] * 3  # occluded: the body is not in the frame
    frames += [{"cf": ((0.0, 0.0, 1.001), lvl)}] * 4  # the system repeats its last value
    frames += [{"cf": ((0.5, 0.0, 1.002 + 1e-4 * i), lvl)} for i in range(3)]  # the marker set jumps 0.5 m
    src = MotionCaptureSource(MocapSpec("vicon", "lab", "cf"), None, MocapSourceConfig(), client=_Scripted(frames))
    gate, est = PoseGate(), StateEstimator()
    try:
        for _ in range(len(frames) + 5):
            p = src.receive(0.05)
            if p is not None and gate.check(p, time.monotonic(), est.state) is None:
                est.update(p)
    finally:
        src.close()
    assert src.rejections["body_lost"] == 3
    assert src.rejections["frozen"] == 3  # the first of the four is new, the other three repeats
    assert gate.counts["position_jump"] == 3 and gate.accepted >= 5


def test_missing_extra_is_a_clear_error(monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "motioncapture", None)  # as if not installed
    with pytest.raises(MocapUnavailable, match=r"fqlsni\[mocap\]"):
        open_mocap_source("vicon:lab:cf", None)
    assert main(["mocap", "--pose", "mock", "--connect", "udpin://127.0.0.1:1", "--duration", "1"]) == 2
    assert "pip install 'fqlsni[mocap]'" in capsys.readouterr().err
    assert parse_spec("vicon:10.0.0.5:801:cf") == MocapSpec("vicon", "10.0.0.5:801", "cf")


def test_frame_check_fails_a_wrong_up_axis_and_warns_a_yaw_offset():
    level = [(1.0, 0.0, 0.0, 0.0)] * 10
    ok = evaluate_frame(level, (0.0, 0.0, 0.0))
    assert [c.status for c in ok] == [Status.PASS, Status.PASS]
    src = parse_frame("world=x,z,-y body=x,-y,-z")  # Y-up world, body axes given Z-up: 90 deg
    wrong = evaluate_frame([src.quat_frd_to_ned((1.0, 0.0, 0.0, 0.0))] * 10, (0.0, 0.0, 0.0))
    assert wrong[0].status is Status.FAIL
    yawed = evaluate_frame([quat_from_euler(0, 0, math.radians(30))] * 10, (0.0, 0.0, 0.0))
    assert yawed[1].status is Status.WARN and yawed[1].value.startswith("30.0")
