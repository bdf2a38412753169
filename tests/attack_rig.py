"""Flights of `square` against the built-in simulator while tests/attacker.py attacks
(the attack suite's rig): real processes, real UDP on loopback, free ports."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from simulator.launch import FaultConfig, SimConfig, SimulatorError, free_udp_port, start_simulator

SPEED = 3.0
SEED = 7
TRACK_SCALE = "0.5"
ATTACKER = [sys.executable, str(Path(__file__).with_name("attacker.py"))]
FLY = [sys.executable, "-m", "offboard.cli", "fly"]


@dataclass
class Flight:
    rc: int
    summary: dict
    events: list
    attacker: dict = field(default_factory=dict)
    sim_stats: dict = field(default_factory=dict)
    out: str = ""

    def names(self) -> list[str]:
        return [e["event"] for e in self.events]

    @property
    def rmse_m(self) -> float:
        """3-D position RMSE over the track and hold phases."""
        m = self.summary["metrics"]
        return math.sqrt(sum(m[c]["rmse"] ** 2 for c in ("x", "y", "z")))


def _wait_armed(events: Path, proc, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and proc.poll() is None:
        if events.exists() and '"armed"' in events.read_text():
            return True
        time.sleep(0.05)
    return False


# "flight unaffected": the 3-D RMSE within 30 % (+2 mm) of a clean flight of the same seed. The
# flights run at 3x on a shared 2-core machine, so they are not bit-repeatable: clean flights of
# one seed spread by about +-20 % here (7.6-10.6 mm through the proxy). An accepted forged pose
# moves the vehicle by centimetres, far outside this bound.
RMSE_RATIO = 1.3
RMSE_SLACK_M = 2e-3
PORT_RACE = "Address already in use"


def unaffected(f: Flight, ref: Flight) -> bool:
    return f.rmse_m <= RMSE_RATIO * ref.rmse_m + RMSE_SLACK_M


def _load(f: Flight) -> int:
    c = f.summary.get("counts", {})
    return int(c.get("late_poses", 0)) + int(c.get("overruns", 0))


def starved(f: Flight, ref: Flight) -> bool:
    """The agent's own counts show CPU starvation: late poses and loop overruns well above
    the clean flight's (another job on the machine, not the attack, took the cores)."""
    return _load(f) > 2 * _load(ref) + 50


def fly_unaffected(ref: Flight, log_dir: Path, *args, **kw) -> Flight:
    """fly(); flown once more only when the RMSE is out of bound *and* the agent counted CPU
    starvation, so that a busy machine is not read as a successful attack. The caller still
    asserts the bound on the flight returned."""
    f = fly(log_dir, *args, **kw)
    if f.summary.get("metrics") and not unaffected(f, ref) and starved(f, ref):
        print(f"re-flown: RMSE {f.rmse_m * 1e3:.1f} mm vs {ref.rmse_m * 1e3:.1f} mm with "
              f"{_load(f)} late poses + overruns (clean {_load(ref)})")
        f = fly(log_dir.with_name(log_dir.name + "-refly"), *args, **kw)
    return f


def fly(log_dir: Path, *args, **kw) -> Flight:
    """_fly_once(), again on fresh ports (and a fresh log directory) if a port probed free was
    taken by another process before the agent bound it (the probe-then-bind race of free ports)."""
    for attempt in range(3):
        try:
            return _fly_once(log_dir if attempt == 0 else log_dir.with_name(f"{log_dir.name}-port{attempt}"),
                             *args, **kw)
        except (AssertionError, SimulatorError) as exc:
            if PORT_RACE not in str(exc) or attempt == 2:
                raise


def _fly_once(log_dir: Path, attack: list[str] | None = None, *, mitm: list[str] | None = None,
              after_armed_s: float = 1.5, sim: dict | None = None, fly_args: list[str] = (),
              faults: dict | None = None, mission: str = "square", track_scale: str = TRACK_SCALE,
              builtin_land: bool = True, link_mitm: list[str] | None = None, key: str | None = None) -> Flight:
    """Fly `square` (track scale 0.5, speed 3) with an optional attacker started
    ``after_armed_s`` wall seconds after arming (``attack``: attacker argv with the
    placeholders {pose}, {link}, {vehicle}), or an attacker in the pose path (``mitm``)."""
    off, veh, pose_sim = free_udp_port(), free_udp_port(), free_udp_port()
    pose_agent = free_udp_port() if mitm else pose_sim
    off_sim = free_udp_port() if link_mitm else off  # where the simulator sends its telemetry
    params = {**({"COM_OBL_RC_ACT": 4} if builtin_land else {}), **(faults or {})}
    cfg = SimConfig(speed=SPEED, seed=SEED, offboard_port=off_sim, vehicle_port=veh, gcs_port=0,
                    pose_port=pose_sim, faults=FaultConfig(param_overrides=params), signing_key=key,
                    **(sim or {}))
    env = dict(os.environ, MPLBACKEND="Agg")
    go = log_dir.parent / f"{log_dir.name}.go"  # the in-path attackers start counting when it appears
    ports = {"pose": pose_agent, "link": off, "vehicle": veh}
    if key is not None:
        fly_args = [*fly_args, "--signing-key", key, "--mocap-signed"]  # the simulator signs its poses too
    with start_simulator(cfg) as s:
        boot_wall = time.monotonic()
        fmt = lambda argv: [a.format(**ports, boot=boot_wall, speed=SPEED) for a in argv]  # noqa: E731
        mitm_proc = None
        if link_mitm:
            mitm_proc = subprocess.Popen(ATTACKER + ["link-mitm", "--listen", str(off_sim), "--forward", str(off),
                                                     "--vehicle", str(veh), "--go-file", str(go)] + fmt(link_mitm),
                                         stdout=subprocess.PIPE, text=True)
        if mitm:
            mitm_proc = subprocess.Popen(ATTACKER + ["mitm", "--listen", str(pose_sim), "--forward",
                                                     str(pose_agent), "--go-file", str(go)] + fmt(mitm),
                                         stdout=subprocess.PIPE, text=True)
        agent = subprocess.Popen(FLY + [mission, "--connect", f"udpin://127.0.0.1:{off}", "--pose",
                                        f"mocap:udpin://127.0.0.1:{pose_agent}", "--speed", str(SPEED),
                                        "--seed", str(SEED), "--track-scale", track_scale, "--no-live",
                                        "--no-plots", "--log", str(log_dir), *fly_args],
                                 env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        att = None
        try:
            if (attack is not None or mitm_proc is not None) and _wait_armed(log_dir / "events.jsonl", agent, 30):
                go.write_text("armed")  # the in-path attacker's --delay counts from here
                if attack is not None:
                    time.sleep(after_armed_s)
                    att = subprocess.Popen(ATTACKER + fmt(attack), stdout=subprocess.PIPE, text=True)
            out, _ = agent.communicate(timeout=90)
        finally:
            if mitm_proc is not None and mitm_proc.poll() is None:
                mitm_proc.terminate()  # prints its counts on SIGTERM
            for p in (agent, att):
                if p is not None and p.poll() is None:
                    p.kill()
        res = {}
        for p in (att, mitm_proc):
            if p is not None:
                line = (p.communicate(timeout=10)[0] or "").strip().splitlines()
                if line:
                    res.update(json.loads(line[-1]))
        s.stop()
        stats = s.stats or {}
    if not (log_dir / "summary.json").exists():
        raise AssertionError(f"no summary.json (agent exit {agent.returncode}):\n{out}")
    summary = json.loads((log_dir / "summary.json").read_text())
    events = [json.loads(x) for x in (log_dir / "events.jsonl").read_text().splitlines() if x.strip()]
    return Flight(agent.returncode, summary, events, res, stats, out)
