"""`fqlsni sim --event`: the plant event fires in the MAVLink simulator at its simulated time
and shows in the simulator's log (stderr and the truth log's events file)."""

import json
import os
import signal
import subprocess
import sys
import time

import pytest

from simulator.events import PlantEvent, parse_event_text
from simulator.launch import free_udp_port


def test_event_text_form():
    assert parse_event_text("10:rotor:rotor=1,efficiency=0.75") == PlantEvent(10.0, "rotor", rotor=1, efficiency=0.75)
    assert parse_event_text("8:payload:mass_fraction=0.4,offset_frd_m=0/0/0.2") == PlantEvent(
        8.0, "payload", mass_fraction=0.4, offset_frd_m=(0.0, 0.0, 0.2))
    with pytest.raises(ValueError, match="mass_fraction"):
        parse_event_text("8:payload")


@pytest.mark.timeout(60)
def test_sim_event_shows_in_the_simulators_log(tmp_path):
    truth = tmp_path / "truth.csv"
    argv = [sys.executable, "-m", "offboard.cli", "sim", "--speed", "4", "--offboard-port", str(free_udp_port()),
            "--vehicle-port", "0", "--gcs-port", "0", "--pose-port", "0", "--truth-log", str(truth),
            "--event", "0.5:rotor:rotor=2,efficiency=0.75", "--event", "1.0:payload:mass_fraction=0.4"]
    p = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         env=dict(os.environ, MAVLINK20="1"))
    lines = []
    try:
        deadline = time.monotonic() + 40.0
        while time.monotonic() < deadline:
            line = p.stderr.readline()
            if not line:
                break
            lines.append(line)
            if "payload +40 %" in line:
                break
    finally:
        p.send_signal(signal.SIGTERM)
        p.communicate(timeout=20)
    plant = [ln for ln in lines if "plant:" in ln]
    assert len(plant) == 2, lines
    assert "rotor 2 at 75 % thrust and drag torque" in plant[0] and "t=    0.500]" in plant[0]
    assert "payload +40 % mass" in plant[1] and "t=    1.000]" in plant[1]
    events = [json.loads(x) for x in (tmp_path / "truth.csv.events.jsonl").read_text().splitlines()]
    fired = [(e["t_s"], e["detail"]) for e in events if e["event"] == "plant"]
    assert fired == [(0.5, "rotor 2 at 75 % thrust and drag torque"),
                     (1.0, "payload +40 % mass at (0, 0, 0.15) m FRD")]
