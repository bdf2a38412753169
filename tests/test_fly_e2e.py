"""`fqlsni fly` end to end against the built-in simulator over real UDP (loopback, free
ports): every controller flies `square` (full length) and `paper` (track phases shortened to
30 %) at --speed 3.
Metric ranges are the ones docs/agent.md documents."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from offboard.cli import main

# 3x real time: the agent and the simulator share 2 cores with pytest; at 5x a cold first
# flight on a loaded CI machine was seen to starve the setpoint stream (vehicle failsafe).
SPEED = "3"
# (mission, channel) -> upper bound of RMSE (m or rad), for every controller
RMSE_MAX = {
    "square": {"x": 0.03, "y": 0.03, "z": 0.05, "yaw": 0.1},  # x, y: 0.15 before the feed-forward
    "paper": {"x": 0.8, "y": 0.8, "z": 0.05, "roll": 0.08, "pitch": 0.15, "yaw": 0.2},
}
FLY = [sys.executable, "-m", "offboard.cli", "fly"]


def _fly(log_dir: Path, mission: str, controller: str, *extra: str) -> tuple[int, str]:
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main(["fly", mission, "--controller", controller, "--speed", SPEED, "--no-live", "--no-plots",
                   "--log", str(log_dir), *extra])
    return rc, buf.getvalue()


# `square` at full length, one flight per controller shared by the two tests that read it
_SQUARES: dict[str, tuple[Path, int, str]] = {}


def _square(tmp_path_factory, controller: str) -> tuple[Path, int, str]:
    if controller not in _SQUARES:
        d = tmp_path_factory.mktemp(f"square-{controller}")
        _SQUARES[controller] = (d, *_fly(d, "square", controller))
    return _SQUARES[controller]


def _check_flight(log_dir: Path, rc: int, out: str, mission: str, controller: str,
                  bounds: dict | None = None) -> None:
    s = json.loads((log_dir / "summary.json").read_text())
    assert rc == 0, out
    assert s["status"] == "completed" and s["controller"] == controller
    ev = [e["event"] for e in s["events"]]
    assert ev.index("armed") < ev.index("touchdown") < ev.index("disarmed")
    for ch, bound in (bounds or RMSE_MAX[mission]).items():
        m = s["metrics"][ch]
        assert 0 <= m["rmse"] < bound, (ch, m)
        assert m["so"] >= 0
    header = (log_dir / "flight.csv").read_text().splitlines()[0].split(",")
    for c in ("x", "y", "z", "roll", "pitch", "yaw"):
        assert f"ref_{c}" in header and c in header
    assert s["counts"]["rows"] > 500
    assert s["counts"]["late_poses"] < 0.3 * s["counts"]["periods"]
    # the reference evaluated after the last send is the one used (exact pose clock); a late
    # or skipped pose makes up to two misses (its own period and the next)
    c = s["counts"]
    assert c["refs_ahead"] + 2 * (c["late_poses"] + c["skipped_poses"]) > 0.7 * c["rows"]
    assert "RMSE" in out and "wrote" in out


# `square` with every controller (its flights are shared with the overshoot test); `paper` with
# the paper's learner and the Z-N PID: sni and fuzzy-sni are the same SNI law as fql-sni (fixed
# and fuzzy-scheduled gains), flown in `square` above and over the paper's references offline
@pytest.mark.timeout(90)
@pytest.mark.parametrize("mission,controller", [("square", c) for c in ("fql-sni", "fuzzy-sni", "sni", "pid")]
                         + [("paper", "fql-sni"), ("paper", "pid")])
def test_mission_flies_end_to_end(tmp_path, tmp_path_factory, mission, controller):
    """`square` at full length (shared with the overshoot test), `paper` with its track phases at 30 %."""
    if mission == "square":
        log_dir, rc, out = _square(tmp_path_factory, controller)
    else:
        log_dir, (rc, out) = tmp_path, _fly(tmp_path, mission, controller, "--track-scale", "0.3")
    _check_flight(log_dir, rc, out, mission, controller)


@pytest.mark.timeout(90)
@pytest.mark.parametrize("controller", ["pid", "sni"])
def test_rates_setpoints_fly_square(tmp_path, controller):
    """Body rates + thrust (our attitude channels on the vehicle's rate loop). The Z-N PID used to
    oscillate here until the pose gate lost the track: its integral and the acceleration-bias
    observer integrated the same error twice (the observer is now only for channels without one)."""
    import csv

    rc, out = _fly(tmp_path, "square", controller, "--setpoint", "rates", "--track-scale", "0.3")
    # our attitude channels on the rate loop lag more than the vehicle's attitude loop, and at
    # track scale 0.3 the 1 m legs are tilt-limited: x/y bound 0.09 m (measured on a quiet
    # machine 0.040 m Z-N PID, 0.022 m sni; a loaded CI run measured 0.067 m for the PID)
    _check_flight(tmp_path, rc, out, "square", controller, dict(RMSE_MAX["square"], x=0.09, y=0.09))
    # the 30 % track ends mid-leg and the land phase stops the vehicle from ~1 m/s at the tilt
    # limit (25 deg): without conditional integration (pid.py) the Z-N PID's integrators wound up
    # there and it swung to 45 deg (0.79 rad); with it 0.39 rad, sni 0.28 rad
    rows = list(csv.DictReader((tmp_path / "flight.csv").open()))
    tilt = max(max(abs(float(r["roll"])), abs(float(r["pitch"]))) for r in rows)
    assert tilt < 0.55, tilt
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["setpoint"] == "rates"
    assert (s["accel_bias_ned_m_s2"]["updates"] == 0) == (controller == "pid"), s["accel_bias_ned_m_s2"]


# square at full length (1 m minimum-jerk legs in 3 s): largest x/y overshoot of any leg, per
# controller (docs/agent.md, "Reference feed-forward"). With the reference feed-forward the
# legs are tuned to <= 5 % on the identified model (model 0.6-1 %, flights 0.1-0.2 %; Z-N PID
# 0.8-1.1 %); before it: SNI kinds < 8 %, PID < 15 %.
SQUARE_OVERSHOOT_MAX = {"fql-sni": 0.03, "fuzzy-sni": 0.03, "sni": 0.03, "pid": 0.03}


@pytest.mark.timeout(90)
@pytest.mark.parametrize("controller", ["fql-sni", "fuzzy-sni", "sni", "pid"])
def test_square_position_overshoot_is_bounded(tmp_path_factory, controller):
    import csv

    import numpy as np

    from offboard.metrics import move_overshoot

    log_dir, rc, out = _square(tmp_path_factory, controller)
    assert rc == 0, out
    with open(log_dir / "flight.csv", newline="") as fh:
        rows = [r for r in csv.DictReader(fh) if r["phase"] == "square"]
    worst = {}
    for ch in ("x", "y"):
        ref = np.array([float(r["ref_" + ch]) for r in rows])
        meas = np.array([float(r[ch]) for r in rows])
        legs = move_overshoot(ref, meas)
        assert len(legs) >= 2, legs  # out and back on each axis
        worst[ch] = max(legs)
    assert max(worst.values()) < SQUARE_OVERSHOOT_MAX[controller], worst


@pytest.mark.timeout(60)
def test_no_arguments_flies_the_default_mission(tmp_path):
    env = dict(os.environ, MPLBACKEND="Agg")
    t0 = time.monotonic()
    p = subprocess.run([sys.executable, "-m", "offboard.cli", "fly"], cwd=tmp_path, env=env,
                       capture_output=True, text=True, timeout=55)
    wall = time.monotonic() - t0
    assert p.returncode == 0, p.stdout + p.stderr
    runs = list((tmp_path / "runs").iterdir())
    assert len(runs) == 1
    s = json.loads((runs[0] / "summary.json").read_text())
    assert s["mission"] == "square" and s["status"] == "completed"
    assert {"tracking.png", "setpoints.png", "path.png"} <= {f.name for f in runs[0].iterdir()}
    assert "RMSE" in p.stdout
    print(f"default `fqlsni fly`: {wall:.1f} s wall")


@pytest.mark.timeout(60)
def test_ctrl_c_lands_and_disarms(tmp_path):
    env = dict(os.environ, MPLBACKEND="Agg")
    proc = subprocess.Popen(FLY + ["hover", "--speed", "2", "--no-plots", "--log", str(tmp_path)],
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    events = tmp_path / "events.jsonl"
    deadline = time.monotonic() + 30
    armed_at = None
    while time.monotonic() < deadline and proc.poll() is None:
        if events.exists() and '"armed"' in events.read_text():
            armed_at = armed_at or time.monotonic()
            if time.monotonic() - armed_at > 2.0:  # airborne (takeoff is 3 s simulated)
                break
        time.sleep(0.05)
    assert armed_at is not None, proc.communicate()[0]
    proc.send_signal(signal.SIGINT)
    out, _ = proc.communicate(timeout=40)
    assert proc.returncode == 130, out
    ev = [json.loads(x) for x in events.read_text().splitlines()]
    names = [e["event"] for e in ev]
    assert names.index("interrupt") < names.index("touchdown") < names.index("disarmed")
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["status"] == "interrupted"
    rows = (tmp_path / "flight.csv").read_text().splitlines()
    last_t = float(rows[-1].split(",")[1])
    t_disarm = next(e["t_mission_s"] for e in ev if e["event"] == "disarmed")
    assert t_disarm - last_t < 1.0  # the log reaches the end of the flight


@pytest.mark.timeout(40)
def test_bad_mission_file_is_a_clear_error(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('[mission]\nname = "b"\n[[phase]]\nkind = "takeoff"\nheight_m = -1\nduration_s = 2\n')
    p = subprocess.run(FLY + [str(bad), "--no-live"], capture_output=True, text=True, timeout=30)
    assert p.returncode == 2
    text = " ".join((p.stdout + p.stderr).split())
    assert "bad.toml" in text and "phase[0].height_m" in text and "must be > 0" in text


EXTERNAL = os.environ.get("FQLSNI_PX4_URL") or os.environ.get("FQLSNI_EXTERNAL_URL")


@pytest.mark.external
@pytest.mark.timeout(180)
@pytest.mark.skipif(not EXTERNAL, reason="set FQLSNI_PX4_URL (e.g. udpin://0.0.0.0:14540) to fly PX4 SITL")
def test_external_endpoint_hover(tmp_path):
    """docs/px4_sitl.md: start PX4 SITL (SIH or Gazebo), then FQLSNI_PX4_URL=... pytest -m external."""
    rc = main(["fly", "hover", "--connect", EXTERNAL, "--pose", os.environ.get("FQLSNI_PX4_POSE", "vehicle"),
               "--speed", os.environ.get("FQLSNI_PX4_SPEED", "1"), "--offboard-loss-land",
               "--command-retry", "60", "--no-live", "--no-plots", "--log", str(tmp_path)])
    s = json.loads(Path(tmp_path, "summary.json").read_text())
    assert rc == 0, s["events"]
    assert s["status"] == "completed"
    assert s["metrics"]["z"]["rmse"] < 0.2


@pytest.mark.timeout(60)
def test_hover_thrust_adapts_to_a_heavier_vehicle(tmp_path):
    """The simulated vehicle is 15 % heavier than the controller's model and MPC_THR_HOVER say:
    the in-flight estimate must find the true hover thrust and leave no altitude offset."""
    rc = main(["fly", "hover", "--uncertainty", "0.15", "--speed", SPEED,
               "--no-live", "--no-plots", "--log", str(tmp_path)])
    s = json.loads((tmp_path / "summary.json").read_text())
    assert rc == 0 and s["status"] == "completed"
    h = s["hover_thrust_norm"]
    assert h["final"] == pytest.approx(1.15 * h["initial"], rel=0.04)
    assert s["metrics"]["z"]["so"] < 0.03


@pytest.mark.timeout(90)
def test_vehicle_estimate_as_pose_source_flies_at_the_pose_rate(tmp_path):
    """`--pose vehicle` (PX4 SITL's case: no mocap): the vehicle's ODOMETRY is requested at
    100 Hz, so periods are not flown on predictions (it used to come at its 30 Hz default).
    `--drag-per-s auto` as with --connect: a vehicle that is not PX4 SIH (no SIH airframe, no
    SYS_HITL 2) flies with no drag term, and says so."""
    rc = main(["fly", "hover", "--pose", "vehicle", "--speed", SPEED, "--no-live", "--no-plots",
               "--drag-per-s", "auto", "--log", str(tmp_path)])
    s = json.loads((tmp_path / "summary.json").read_text())
    assert rc == 0 and s["status"] == "completed", s["events"][-5:]
    assert s["drag_per_s"] == {"value": 0.0, "known": False}
    assert any(e["event"] == "param" and "not PX4 SIH" in e["detail"] for e in s["events"]), s["events"][:5]
    c = s["counts"]
    assert c["late_poses"] < 0.05 * c["periods"], c
    assert c["forwarded_poses"] == 0  # the vehicle's own estimate is not sent back to it
    assert s["metrics"]["z"]["rmse"] < 0.03 and s["metrics"]["x"]["rmse"] < 0.03, s["metrics"]


@pytest.mark.timeout(40)
def test_gains_file_option_flies_that_file_and_rejects_a_bad_one(tmp_path):
    """`--gains FILE` (a gains.toml from `fqlsni tune --out`): a missing or broken file is bad input
    (exit 2) before anything starts; a good one is what the cascade's channels are built from."""
    p = subprocess.run(FLY + ["hover", "--gains", str(tmp_path / "none.toml"), "--no-live"],
                       capture_output=True, text=True, timeout=30)
    assert p.returncode == 2 and "gains error" in p.stdout and "none.toml" in p.stdout
    from offboard.agent.cascade import Cascade, CascadeConfig
    from offboard.control.gains import DEFAULT_GAINS_PATH

    text = DEFAULT_GAINS_PATH.read_text()
    mine = tmp_path / "mine.toml"
    mine.write_text(text)
    default = Cascade(CascadeConfig(controller="sni")).gains()
    assert Cascade(CascadeConfig(controller="sni", gains_path=str(mine))).gains() == default
    broken = tmp_path / "broken.toml"
    broken.write_text(text.replace("[x.sni]", "[x_missing.sni]", 1))
    with pytest.raises(ValueError):
        Cascade(CascadeConfig(controller="sni", gains_path=str(broken)))
