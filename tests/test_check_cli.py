"""`fqlsni check` as a user runs it: exit codes, messages, the table and the JSON file."""

from __future__ import annotations

import dataclasses
import json
import socket
import subprocess
import sys

import pytest

from test_check_faults import CI_OVERLAY
from test_readiness_report import assert_schema

SimConfig = pytest.importorskip("simulator.launch").SimConfig


def fqlsni(*args, timeout=90):
    return subprocess.run([sys.executable, "-m", "offboard.cli", "check", *args],
                          capture_output=True, text=True, timeout=timeout)


def free_port():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def overlay(tmp_path):
    f = tmp_path / "ci.toml"
    f.write_text(CI_OVERLAY)
    return f


@pytest.mark.timeout(120)
def test_the_clean_builtin_simulator_exits_0_and_writes_the_json_report(tmp_path, overlay):
    out = tmp_path / "report.json"
    r = fqlsni("--duration", "2", "--json", str(out), "--thresholds", str(overlay))
    assert r.returncode == 0, r.stdout + r.stderr
    data = json.loads(out.read_text())
    assert_schema(data)
    assert not [d for d in data if d["status"] == "FAIL"]
    for d in data:  # the table shows the same checks
        assert d["name"] in r.stdout
    assert "PASS" in r.stdout
    ready = [d for d in data if d["name"] == "vehicle.ready"][0]
    assert ready["status"] == "PASS"
    if "preflight_s" in {f.name for f in dataclasses.fields(SimConfig)}:
        # the simulator boots as PX4 does (a short preflight): the check waited, and said so
        assert "waiting for:" in r.stderr and "ready to arm after" in r.stderr, r.stderr
        assert ready["value"].startswith("ready after")


@pytest.mark.timeout(60)
def test_a_vehicle_that_never_gets_ready_is_measured_and_exits_3(tmp_path, overlay):
    # no pose: the simulated motion-capture vehicle has no position, so POSCTL cannot arm
    out = tmp_path / "report.json"
    r = fqlsni("--pose", "none", "--wait-ready", "1", "--duration", "1", "--thresholds",
               str(overlay), "--json", str(out), timeout=60)
    assert r.returncode == 3, r.stdout + r.stderr
    assert "not ready to arm" in r.stderr and "pre-arm checks" in r.stderr
    data = {d["name"]: d for d in json.loads(out.read_text())}
    assert data["vehicle.ready"]["status"] == "FAIL"
    assert data["vehicle.ready"]["value"].startswith("not ready after")
    assert "PREARM_CHECK bit clear" in data["vehicle.ready"]["detail"]
    assert "params.COM_OF_LOSS_T" in data  # the other checks were still measured
    assert "Traceback" not in r.stderr


@pytest.mark.timeout(30)
def test_nothing_at_the_address_exits_2_with_a_clear_message(overlay):
    r = fqlsni("--connect", f"udpin://127.0.0.1:{free_port()}", "--thresholds", str(overlay),
               timeout=30)
    assert r.returncode == 2
    assert "could not connect" in r.stderr and "nothing received" in r.stderr
    assert "Traceback" not in r.stderr


@pytest.mark.timeout(30)
@pytest.mark.parametrize("args, words", [
    (["--connect", "bogus://x:1"], "unknown scheme"),
    (["--connect", "udpin://127.0.0.1:99999"], "out of range"),
    (["--connect", "udpin://127.0.0.1:1", "--pose", "mocap"], "--pose mocap"),
    (["--duration", "-1"], "--duration"),
    (["--wait-ready", "-1"], "--wait-ready"),
])
def test_bad_arguments_exit_2_without_a_traceback(args, words):
    r = fqlsni(*args, timeout=30)
    assert r.returncode == 2
    assert words in r.stderr
    assert "Traceback" not in r.stderr
