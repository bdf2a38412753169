"""Fault rig: real sockets, real MAVLink bytes, between the simulator and `fqlsni fly`.

``FaultProxy`` sits on both of the simulator's streams (issue 11, the fault matrix):

    simulator --(vehicle link, udp)--> proxy.vehicle_port   -> agent link port  (udpin)
    simulator <-------------------------- proxy (replies)   <- agent
    simulator --(mocap ATT_POS_MOCAP)--> proxy.pose_port    -> agent pose port  (udpin)

The simulator is started with ``offboard_port = proxy.vehicle_port`` and ``pose_port =
proxy.pose_port`` (simulator.launch.SimConfig); the agent with ``--connect
udpin://127.0.0.1:<link port> --pose mocap:udpin://127.0.0.1:<pose port>``. The proxy sends
to the agent from one socket per stream, so the agent sees one peer per port (pinning), and
the simulator latches the proxy's vehicle-link socket as its client.

Faults (``Fault``) follow a schedule in vehicle time (the simulator's clock, read from the
streams themselves: ATT_POS_MOCAP ``time_usec``, ATTITUDE ``time_boot_ms``), anchored at boot
or at arming (the vehicle's first HEARTBEAT with the armed flag), or in wall time:

* ``pose_dropout``: every ATT_POS_MOCAP frame captured inside the window is dropped (the
  window is exact in vehicle time: the frame's own time stamp decides).
* ``pose_delay``: frames captured inside the window are held back ``value`` vehicle ms (wall
  = value / speed) and released in order (a frame is never released before an older one, so
  the end of a spike releases a burst, as a real stalled network does).
* ``pose_time_shift``: ``time_usec`` of every ``every``-th frame in the window is rewritten
  by ``value`` seconds (negative: backwards) and the frame is re-packed with pymavlink (same
  sequence number and ids, new CRC), so it is a valid frame with a wrong time stamp.
* ``link_loss``: every vehicle-link datagram in both directions is dropped while the
  vehicle's clock is inside the window.

Each fault records what it did (``Fault.hits``, first/last vehicle time and wall time), so a
test can check that the fault really happened before it judges the agent's reaction.

Also here: running ``fqlsni fly`` as a subprocess (so it can be SIGKILLed), reading its
summary.json / events.jsonl / flight.csv, reading the simulator's truth log
(``--truth-log FILE``: FILE and FILE.events.jsonl, see simulator/launch.py), a small tmpfs
for the log directory, CPU hogs pinned to a core, and RSS sampling from /proc.
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import heapq
import json
import math
import os
import select
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink

from simulator.launch import (
    FaultConfig,
    SimConfig,
    SimHandle,
    free_udp_port,
    start_simulator,
)

REPO = Path(__file__).resolve().parents[1]
try:
    from offboard.agent.verdict import EXIT_CODES
except ImportError:  # before the verdicts existed (docs/design_round9: the agreed table)
    EXIT_CODES = {"completed": 0, "crashed": 1, "bad_input": 2, "link_lost": 3, "failsafe": 4,
                  "lost_control": 5, "refused": 6, "interrupted": 130}
REPORT_ENV = "FQLSNI_FAULT_MATRIX_OUT"  # JSON lines of measured cases (benchmarks/fault_matrix.py)
HOST = "127.0.0.1"
MSG_HEARTBEAT = mavlink.MAVLINK_MSG_ID_HEARTBEAT
MSG_ATTITUDE = mavlink.MAVLINK_MSG_ID_ATTITUDE
MSG_ATTITUDE_Q = mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION
MSG_MOCAP = mavlink.MAVLINK_MSG_ID_ATT_POS_MOCAP
ARMED_FLAG = mavlink.MAV_MODE_FLAG_SAFETY_ARMED
FAULT_KINDS = ("pose_dropout", "pose_delay", "pose_time_shift", "link_loss")
ANCHORS = ("arm", "boot", "wall")


# ----------------------------------------------------------------------------- frames
def split_frames(data: bytes) -> list[tuple[int, int, int]] | None:
    """(start, end, msgid) of each MAVLink 1/2 frame of a datagram, from the headers alone;
    None if the datagram is not a clean sequence of frames (then it is passed on untouched)."""
    out = []
    i, n = 0, len(data)
    while i < n:
        stx = data[i]
        if stx == mavlink.PROTOCOL_MARKER_V2:
            if i + 12 > n:
                return None
            end = i + 12 + data[i + 1] + (13 if data[i + 2] & 1 else 0)
            msgid = data[i + 7] | (data[i + 8] << 8) | (data[i + 9] << 16)
            payload = i + 10
        elif stx == mavlink.PROTOCOL_MARKER_V1:
            if i + 8 > n:
                return None
            end = i + 8 + data[i + 1]
            msgid = data[i + 5]
            payload = i + 6
        else:
            return None
        if end > n:
            return None
        out.append((i, end, msgid, payload))
        i = end
    return [(a, b, m) for a, b, m, _ in out]


def _payload(data: bytes, start: int) -> bytes:
    """The payload of the frame at start (zero-padded to 8 bytes: MAVLink 2 truncation)."""
    if data[start] == mavlink.PROTOCOL_MARKER_V2:
        body = data[start + 10:start + 10 + data[start + 1]]
    else:
        body = data[start + 6:start + 6 + data[start + 1]]
    return body + b"\x00" * max(0, 8 - len(body))


def frame_time_usec(data: bytes, start: int) -> int:
    """ATT_POS_MOCAP.time_usec (the first field on the wire) of the frame at start."""
    return struct.unpack_from("<Q", _payload(data, start))[0]


def retime_att_pos_mocap(frame: bytes, delta_usec: int) -> bytes:
    """The same ATT_POS_MOCAP frame with time_usec moved by delta_usec, re-packed by pymavlink
    (same sequence number, system and component ids; a correct CRC)."""
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = False
    msgs = parser.parse_buffer(frame)
    if not msgs or msgs[0].get_type() != "ATT_POS_MOCAP":
        raise ValueError("not an ATT_POS_MOCAP frame")
    m = msgs[0]
    m.time_usec = max(0, int(m.time_usec) + int(delta_usec))
    packer = mavlink.MAVLink(None, srcSystem=m.get_srcSystem(), srcComponent=m.get_srcComponent())
    packer.seq = m.get_seq()
    return m.pack(packer)


def decode_frames(data: bytes) -> list:
    """pymavlink messages of a datagram (for checks in tests)."""
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    return [m for m in (parser.parse_buffer(data) or []) if m.get_type() != "BAD_DATA"]


# ----------------------------------------------------------------------------- faults
@dataclass
class Fault:
    """One scheduled fault. Times in vehicle seconds (anchor 'arm': after the vehicle armed;
    'boot': since its boot) or wall seconds since the proxy started (anchor 'wall').
    ``value``: pose_delay -> vehicle ms; pose_time_shift -> seconds (negative = backwards)."""

    kind: str
    start_s: float
    duration_s: float
    value: float = 0.0
    anchor: str = "arm"
    every: int = 1  # pose_time_shift: rewrite every n-th frame of the window
    name: str = ""
    # filled in by the proxy
    hits: int = 0
    seen: int = 0  # frames inside the window (affected or not)
    first_vt_s: float = math.nan
    last_vt_s: float = math.nan
    first_wall_s: float = math.nan
    last_wall_s: float = math.nan
    window_vt: tuple[float, float] | None = None  # the resolved window in vehicle time

    def __post_init__(self) -> None:
        if self.kind not in FAULT_KINDS:
            raise ValueError(f"fault kind {self.kind!r}: one of {FAULT_KINDS}")
        if self.anchor not in ANCHORS:
            raise ValueError(f"fault anchor {self.anchor!r}: one of {ANCHORS}")
        if not (self.duration_s > 0 and math.isfinite(self.start_s)):
            raise ValueError("fault needs a finite start and a duration > 0")
        self.name = self.name or f"{self.kind}:{self.value:g}@{self.start_s:g}+{self.duration_s:g}"

    def record(self, vt: float, wall: float) -> None:
        self.hits += 1
        if math.isnan(self.first_vt_s):
            self.first_vt_s, self.first_wall_s = vt, wall
        self.last_vt_s, self.last_wall_s = vt, wall

    def as_dict(self) -> dict:
        return {k: v for k, v in dataclasses.asdict(self).items()}


class FaultProxy:
    """The fault-injecting UDP proxy (module docstring). Use as a context manager."""

    def __init__(self, agent_link_port: int, agent_pose_port: int, speed: float,
                 faults: list[Fault] = (), host: str = HOST):
        self.speed = float(speed)
        self.faults = list(faults)
        self.host = host
        self.agent_link = (host, agent_link_port)
        self.agent_pose = (host, agent_pose_port)
        self.vs = self._sock(bind=True)  # the simulator's vehicle link talks to this one
        self.va = self._sock()  # ... relayed to the agent's link port from this one
        self.ps = self._sock(bind=True)  # the simulator's mocap stream arrives here
        self.pa = self._sock()  # ... relayed to the agent's pose port from this one
        self.vehicle_port = self.vs.getsockname()[1]
        self.pose_port = self.ps.getsockname()[1]
        self.sim_addr: tuple | None = None
        self.armed = False
        self.t_arm_vt = math.nan  # vehicle time of the first armed HEARTBEAT
        self.disarm_vt = math.nan  # vehicle time of the first disarmed HEARTBEAT after arming
        self._vt = math.nan  # newest vehicle time seen on the streams
        self._vt_wall = math.nan
        self._wall0 = time.monotonic()
        self._held: list = []  # heap (release_wall, seq, sock, data, addr)
        self._held_seq = 0
        self._pose_last_release = 0.0
        self.counts = dict(sim_to_agent=0, agent_to_sim=0, poses_in=0, poses_out=0, dropped_link=0,
                           dropped_poses=0, delayed_poses=0, retimed_poses=0, unparsed=0, send_errors=0)
        self.hb_forwarded_vt: list[float] = []  # vehicle time of each HEARTBEAT passed to the agent
        self._running = False
        self._thread: threading.Thread | None = None
        self.error = ""

    def _sock(self, bind: bool = False) -> socket.socket:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        s.bind((self.host, 0))
        s.setblocking(False)
        return s

    # -- clock ------------------------------------------------------------------------
    def vehicle_now(self) -> float:
        """Vehicle seconds now: the newest stream time stamp, extrapolated at the speed."""
        if math.isnan(self._vt):
            return math.nan
        return self._vt + (time.monotonic() - self._vt_wall) * self.speed

    def wall_s(self) -> float:
        return time.monotonic() - self._wall0

    def _saw_vt(self, vt: float) -> None:
        if math.isnan(self._vt) or vt > self._vt:
            self._vt, self._vt_wall = vt, time.monotonic()

    def _window(self, f: Fault) -> tuple[float, float] | None:
        if f.window_vt is not None:
            return f.window_vt
        if f.anchor == "boot":
            f.window_vt = (f.start_s, f.start_s + f.duration_s)
        elif f.anchor == "arm" and not math.isnan(self.t_arm_vt):
            f.window_vt = (self.t_arm_vt + f.start_s, self.t_arm_vt + f.start_s + f.duration_s)
        return f.window_vt

    def _active(self, f: Fault, vt: float, wall: float) -> bool:
        if f.anchor == "wall":
            return f.start_s <= wall - self._wall0 < f.start_s + f.duration_s
        w = self._window(f)
        return w is not None and w[0] <= vt < w[1]

    # -- run --------------------------------------------------------------------------
    def start(self) -> FaultProxy:
        self._running = True
        self._wall0 = time.monotonic()
        self._thread = threading.Thread(target=self._run, name="fault-proxy", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._running = False
        if self._thread is not None:
            self._thread.join(2.0)
        for s in (self.vs, self.va, self.ps, self.pa):
            s.close()

    def __enter__(self) -> FaultProxy:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def _run(self) -> None:
        socks = [self.vs, self.va, self.ps]
        try:
            while self._running:
                timeout = 0.01
                if self._held:
                    timeout = max(0.0, min(timeout, self._held[0][0] - time.monotonic()))
                try:
                    ready, _, _ = select.select(socks, [], [], timeout)
                except (InterruptedError, ValueError):
                    ready = []
                for s in ready:
                    self._drain(s)
                self._release_due()
        except Exception as exc:  # the rig must say why it stopped, never hang a test
            self.error = f"{type(exc).__name__}: {exc}"
            raise

    def _drain(self, s: socket.socket) -> None:
        for _ in range(256):
            try:
                data, addr = s.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return  # ICMP port unreachable from an earlier send: nothing to read
            wall = time.monotonic()
            if s is self.vs:
                self._from_sim(data, addr, wall)
            elif s is self.va:
                self._from_agent(data, wall)
            else:
                self._pose(data, wall)

    def _send(self, s: socket.socket, data: bytes, addr) -> None:
        try:
            s.sendto(data, addr)
        except OSError:
            self.counts["send_errors"] += 1  # nobody listening yet / gone: UDP

    def _link_faulted(self, wall: float) -> bool:
        vt = self.vehicle_now()
        hit = False
        for f in self.faults:
            if f.kind == "link_loss" and self._active(f, vt, wall):
                f.record(vt, wall - self._wall0)
                hit = True
        return hit

    def _from_sim(self, data: bytes, addr, wall: float) -> None:
        self.sim_addr = addr
        frames = split_frames(data)
        heartbeat = False
        if frames is None:
            self.counts["unparsed"] += 1
        else:
            for a, _, msgid in frames:
                if msgid in (MSG_ATTITUDE, MSG_ATTITUDE_Q):
                    self._saw_vt(struct.unpack_from("<I", _payload(data, a))[0] * 1e-3)
                elif msgid == MSG_HEARTBEAT:
                    heartbeat = True
                    p = _payload(data, a)
                    if len(p) >= 7 and p[5] != mavlink.MAV_AUTOPILOT_INVALID:
                        armed = bool(p[6] & ARMED_FLAG)
                        if armed and not self.armed and math.isnan(self.t_arm_vt):
                            self.t_arm_vt = self.vehicle_now()
                        if not armed and self.armed and math.isnan(self.disarm_vt):
                            self.disarm_vt = self.vehicle_now()
                        self.armed = armed
        if self._link_faulted(wall):
            self.counts["dropped_link"] += 1
            return
        self.counts["sim_to_agent"] += 1
        if heartbeat:
            self.hb_forwarded_vt.append(self.vehicle_now())
        self._send(self.va, data, self.agent_link)

    def _from_agent(self, data: bytes, wall: float) -> None:
        if self._link_faulted(wall):
            self.counts["dropped_link"] += 1
            return
        if self.sim_addr is None:
            return
        self.counts["agent_to_sim"] += 1
        self._send(self.vs, data, self.sim_addr)

    def _pose(self, data: bytes, wall: float) -> None:
        frames = split_frames(data)
        if frames is None:
            self.counts["unparsed"] += 1
            self._send(self.pa, data, self.agent_pose)
            return
        out = []
        delay_wall = 0.0
        w = wall - self._wall0
        for a, b, msgid in frames:
            frame = data[a:b]
            if msgid != MSG_MOCAP:
                out.append(frame)
                continue
            self.counts["poses_in"] += 1
            vt = frame_time_usec(data, a) * 1e-6
            self._saw_vt(vt)
            drop = False
            for f in self.faults:
                if f.kind == "link_loss" or not self._active(f, vt, wall):
                    continue
                f.seen += 1
                if f.kind == "pose_dropout":
                    f.record(vt, w)
                    drop = True
                elif f.kind == "pose_delay":
                    f.record(vt, w)
                    delay_wall = max(delay_wall, f.value * 1e-3 / self.speed)
                elif f.kind == "pose_time_shift" and (f.seen - 1) % max(1, f.every) == 0:
                    f.record(vt, w)
                    frame = retime_att_pos_mocap(frame, int(round(f.value * 1e6)))
                    self.counts["retimed_poses"] += 1
            if drop:
                self.counts["dropped_poses"] += 1
                continue
            out.append(frame)
        if not out:
            return
        buf = b"".join(out)
        self._release_due()  # what is due goes first: a frame never overtakes an older one
        release = max(wall + delay_wall, self._pose_last_release)
        if release > wall + 1e-6 or self._held:
            self.counts["delayed_poses"] += 1
            self._pose_last_release = release
            self._held_seq += 1
            heapq.heappush(self._held, (release, self._held_seq, self.pa, buf, self.agent_pose))
            return
        self._pose_last_release = wall
        self.counts["poses_out"] += 1
        self._send(self.pa, buf, self.agent_pose)

    def _release_due(self) -> None:
        now = time.monotonic()
        while self._held and self._held[0][0] <= now:
            _, _, s, buf, addr = heapq.heappop(self._held)
            self.counts["poses_out"] += 1
            self._send(s, buf, addr)

    def report(self) -> dict:
        return {"counts": dict(self.counts), "t_arm_vt": self.t_arm_vt, "disarm_vt": self.disarm_vt,
                "faults": [f.as_dict() for f in self.faults], "error": self.error,
                "heartbeats_vt": [round(t, 3) for t in self.hb_forwarded_vt]}


def heartbeat_gap(heartbeats_vt: list[float], t0: float, t1: float) -> tuple[float, float, float]:
    """The longest gap between the HEARTBEATs passed to the agent (FaultProxy.report()
    ["heartbeats_vt"], vehicle time) that overlaps [t0, t1]: (gap, last before it, first after)."""
    best = (0.0, math.nan, math.nan)
    for a, b in zip(heartbeats_vt, heartbeats_vt[1:]):
        if b >= t0 and a <= t1 and b - a > best[0]:
            best = (b - a, a, b)
    return best


# ----------------------------------------------------------------------------- simulator
def sim_supports_truth_log() -> bool:
    return "truth_log" in {f.name for f in dataclasses.fields(SimConfig)}


def sim_config(speed: float, offboard_port: int, pose_port: int, params: dict | None = None,
               truth_log: str | Path | None = None, **kw) -> SimConfig:
    """A SimConfig on loopback with free ports for everything else; ``params``: PX4 overrides
    (COM_OBL_RC_ACT = 4 Land unless given: what `fqlsni fly` sets on the built-in simulator)."""
    p = {"COM_OBL_RC_ACT": 4}
    p.update(params or {})
    extra = {}
    if truth_log is not None and sim_supports_truth_log():
        extra["truth_log"] = str(truth_log)
    return SimConfig(speed=speed, offboard_port=offboard_port, vehicle_port=free_udp_port(), gcs_port=0,
                     pose_port=pose_port, faults=FaultConfig(param_overrides=p), **extra, **kw)


# ----------------------------------------------------------------------------- the agent
FLY = [sys.executable, "-m", "offboard.cli", "fly"]


class FlyProcess:
    """`fqlsni fly` as a subprocess (killable), with its log directory."""

    def __init__(self, mission: str, log_dir: Path, link_port: int, pose_port: int, speed: float,
                 args: list[str] = (), cpus: set[int] | None = None, stdout_path: Path | None = None):
        self.log_dir = Path(log_dir)
        self.cmd = FLY + [mission, "--connect", f"udpin://{HOST}:{link_port}",
                          "--pose", f"mocap:udpin://{HOST}:{pose_port}", "--speed", f"{speed:g}",
                          "--no-live", "--no-plots", "--log", str(self.log_dir), *args]
        env = dict(os.environ, MPLBACKEND="Agg", PYTHONUNBUFFERED="1")
        env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
        pre = (lambda: os.sched_setaffinity(0, cpus)) if cpus else None
        # stdout outside the log directory (whose disk may be made full)
        self._out_path = Path(stdout_path) if stdout_path else self.log_dir.parent / f"{self.log_dir.name}.stdout.txt"
        self.log_dir.parent.mkdir(parents=True, exist_ok=True)
        self._out = open(self._out_path, "w")
        self.t_start = time.monotonic()
        self.proc = subprocess.Popen(self.cmd, cwd=REPO, env=env, stdout=self._out, stderr=subprocess.STDOUT,
                                     text=True, preexec_fn=pre)
        self.t_exit = math.nan

    @property
    def pid(self) -> int:
        return self.proc.pid

    def poll(self) -> int | None:
        rc = self.proc.poll()
        if rc is not None and math.isnan(self.t_exit):
            self.t_exit = time.monotonic()
        return rc

    def wait(self, timeout_s: float) -> int:
        try:
            rc = self.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(5.0)
            raise AssertionError(f"`fqlsni fly` still running after {timeout_s:g} s (killed)\n{self.output()}")
        self.poll()
        return rc

    def kill(self, sig: int = signal.SIGKILL) -> float:
        """Send sig; returns the wall time it was sent."""
        t = time.monotonic()
        self.proc.send_signal(sig)
        return t

    def output(self) -> str:
        self._out.flush()
        try:
            return self._out_path.read_text()
        except OSError:
            return ""

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(5.0)
        self._out.close()

    # -- the log directory --------------------------------------------------------------
    def events(self) -> list[dict]:
        return read_events(self.log_dir / "events.jsonl")

    def summary(self) -> dict:
        return read_summary(self.log_dir / "summary.json")

    def wait_event(self, name: str, timeout_s: float, after=None) -> dict:
        """The first event ``name`` (and ``after(event)`` true), waiting up to timeout_s."""
        deadline = time.monotonic() + timeout_s
        while True:
            for e in self.events():
                if e.get("event") == name and (after is None or after(e)):
                    return e
            if self.poll() is not None or time.monotonic() > deadline:
                raise AssertionError(f"no event {name!r} within {timeout_s:g} s (exit {self.poll()}):\n"
                                     f"{[e.get('event') for e in self.events()]}\n{self.output()[-3000:]}")
            time.sleep(0.02)

    def wait_mission_time(self, t_mission_s: float, timeout_s: float) -> None:
        """Until flight.csv has a row at or after t_mission_s (it is flushed every 50 ms)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and self.poll() is None:
            t = last_csv_time(self.log_dir / "flight.csv", "t_mission_s")
            if t is not None and t >= t_mission_s:
                return
            time.sleep(0.02)
        raise AssertionError(f"mission time {t_mission_s} s not reached (exit {self.poll()})\n"
                             f"{self.output()[-3000:]}")


def read_events(path: Path) -> list[dict]:
    out = []
    try:
        text = Path(path).read_text()
    except OSError:
        return out
    for line in text.splitlines():
        try:
            out.append(json.loads(line))
        except ValueError:
            pass  # a line being written
    return out


def read_summary(path: Path) -> dict:
    return json.loads(Path(path).read_text())


def read_csv(path: Path) -> dict:
    """flight.csv (or the truth log) as {column: list}; numbers as floats where they parse."""
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    if not rows:
        return {}
    header, body = rows[0], [r for r in rows[1:] if len(r) == len(rows[0])]
    out = {}
    for j, name in enumerate(header):
        col = [r[j] for r in body]
        try:
            out[name] = [float(v) for v in col]
        except ValueError:
            out[name] = col
    return out


def last_csv_time(path: Path, column: str = "t_s") -> float | None:
    """The given time column of the last complete line of a CSV (reads the tail only)."""
    try:
        with open(path, "rb") as fh:
            header = fh.readline().decode().strip().split(",")
            fh.seek(0, os.SEEK_END)
            size = fh.tell()
            fh.seek(max(0, size - 8192))
            tail = fh.read().decode(errors="replace")
    except OSError:
        return None
    if column not in header:
        return None
    j = header.index(column)
    lines = [ln for ln in tail.split("\n")[1:] if ln]
    if tail.endswith("\n") is False and lines:
        lines = lines[:-1]  # a line being written
    for ln in reversed(lines):
        cells = ln.split(",")
        if len(cells) == len(header):
            try:
                return float(cells[j])
            except ValueError:
                return None
    return None


def event_names(events: list[dict]) -> list[str]:
    return [e.get("event") for e in events]


# ----------------------------------------------------------------------------- truth log
@dataclass
class Truth:
    """The simulator's truth log (plant state at 50 Hz sim time) and its events."""

    rows: dict
    events: list[dict]

    def column(self, name: str) -> list:
        return self.rows.get(name, [])

    def of(self, kind: str, after_t: float = -math.inf, detail: str | None = None) -> list[dict]:
        """Events of one kind ('failsafe', 'mode', 'arming', 'disarming', 'param', 'command')
        at or after after_t, optionally with ``detail`` in their detail text."""
        return [e for e in self.events if e.get("event") == kind and (e.get("t_s") or 0.0) >= after_t
                and (detail is None or detail in str(e.get("detail", "")))]

    def first(self, kind: str, after_t: float = -math.inf, detail: str | None = None) -> dict | None:
        ev = self.of(kind, after_t, detail)
        return ev[0] if ev else None

    def modes_between(self, t0: float, t1: float) -> list[str]:
        """The modes of the rows in [t0, t1], in order, without repeats."""
        out: list[str] = []
        for t, m in zip(self.column("t_s"), self.column("mode")):
            if t0 <= t <= t1 and (not out or out[-1] != m):
                out.append(m)
        return out

    def armed_at(self, t_s: float) -> bool | None:
        t, a = self.column("t_s"), self.column("armed")
        for i in range(len(t) - 1, -1, -1):
            if t[i] <= t_s:
                return _truthy(a[i])
        return None

    def arm_time(self) -> float:
        """Sim time of the first armed row (nan if never armed)."""
        for t, a in zip(self.column("t_s"), self.column("armed")):
            if _truthy(a):
                return t
        return math.nan

    def disarm_time(self, after_t: float) -> float:
        """Sim time of the first row after after_t with armed false (nan if never)."""
        for t, a in zip(self.column("t_s"), self.column("armed")):
            if t > after_t and not _truthy(a):
                return t
        return math.nan

    def last_setpoint_t(self, before_t: float = math.inf) -> float:
        ts = [s for t, s in zip(self.column("t_s"), self.column("last_setpoint_t_s")) if t <= before_t
              and isinstance(s, float) and math.isfinite(s)]
        return max(ts) if ts else math.nan

    def height_at(self, t_s: float) -> float:
        """Height above the ground (-z NED) at the row nearest before t_s."""
        best = math.nan
        for t, z in zip(self.column("t_s"), self.column("z_m")):
            if t <= t_s:
                best = -z
        return best

    def max_xy_after(self, t_s: float) -> float:
        return max((math.hypot(x, y) for t, x, y in zip(self.column("t_s"), self.column("x_m"), self.column("y_m"))
                    if t >= t_s), default=math.nan)


def _truthy(v) -> bool:
    if isinstance(v, float):
        return v != 0.0
    return str(v).strip().lower() in ("1", "true", "yes", "armed")


def read_truth(path: Path) -> Truth:
    path = Path(path)
    rows = read_csv(path) if path.exists() else {}
    return Truth(rows, read_events(Path(str(path) + ".events.jsonl")))


# ----------------------------------------------------------------------------- one flight
@dataclass
class FlightResult:
    rc: int
    wall_s: float
    output: str
    summary: dict
    events: list[dict]
    log_dir: Path
    truth: Truth | None
    proxy: dict | None
    sim_stats: dict | None = None
    extra: dict = field(default_factory=dict)

    def csv(self) -> dict:
        return read_csv(self.log_dir / "flight.csv")

    @property
    def status(self) -> str:
        return self.summary.get("status", "")

    @property
    def verdict(self) -> dict:
        return self.summary.get("verdict") or {}

    def names(self) -> list[str]:
        return event_names(self.events)

    def describe(self) -> str:
        ev = [(e.get("event"), e.get("t_mission_s"), e.get("detail")) for e in self.events
              if e.get("event") not in ("phase", "command_ok", "param")]
        return (f"rc={self.rc} status={self.status} verdict={self.verdict} wall={self.wall_s:.1f}s\n"
                f"events={ev}\ncounts={self.summary.get('counts')}\nproxy={self.proxy}\n"
                f"output tail:\n{self.output[-2500:]}")


class Rig:
    """Simulator (+ optional proxy) + agent subprocess for one flight. ``proxy=False``: the
    agent talks to the simulator directly (kill tests, CPU starvation)."""

    def __init__(self, tmp: Path, speed: float = 3.0, faults: list[Fault] = (), proxy: bool = True,
                 sim_params: dict | None = None, log_dir: Path | None = None, sim_kw: dict | None = None):
        self.tmp = Path(tmp)
        self.speed = speed
        self.link_port, self.pose_port = free_udp_port(), free_udp_port()
        self.proxy = FaultProxy(self.link_port, self.pose_port, speed, list(faults)) if proxy else None
        self.truth_path = self.tmp / "truth.csv"
        self.log_dir = Path(log_dir) if log_dir else self.tmp / "log"
        self.sim_params = sim_params
        self.sim_kw = sim_kw or {}
        self.sim: SimHandle | None = None
        self.fly: FlyProcess | None = None

    def __enter__(self) -> Rig:
        if self.proxy is not None:
            self.proxy.start()
            off, pose = self.proxy.vehicle_port, self.proxy.pose_port
        else:
            off, pose = self.link_port, self.pose_port
        self.sim = start_simulator(sim_config(self.speed, off, pose, self.sim_params, self.truth_path,
                                              **self.sim_kw))
        return self

    def start_agent(self, mission: str = "square", args: list[str] = (), cpus: set[int] | None = None) -> FlyProcess:
        self.fly = FlyProcess(mission, self.log_dir, self.link_port, self.pose_port, self.speed, args, cpus,
                              stdout_path=self.tmp / "agent.stdout.txt")
        return self.fly

    def __exit__(self, *exc) -> None:
        if self.fly is not None:
            self.fly.close()
        if self.sim is not None:
            self.sim.stop()
        if self.proxy is not None:
            self.proxy.stop()

    def truth(self) -> Truth | None:
        if not self.truth_path.exists():
            return None
        return read_truth(self.truth_path)

    def result(self, rc: int) -> FlightResult:
        f = self.fly
        try:
            summary = f.summary()
        except (OSError, ValueError):
            summary = {}
        return FlightResult(rc, (f.t_exit if math.isfinite(f.t_exit) else time.monotonic()) - f.t_start,
                            f.output(), summary, f.events(), f.log_dir, self.truth(),
                            self.proxy.report() if self.proxy else None,
                            self.sim.stats if self.sim else None)


def fly(tmp: Path, mission: str = "square", faults: list[Fault] = (), speed: float = 3.0,
        args: list[str] = (), timeout_s: float = 90.0, settle_s: float = 0.0, **rig_kw) -> FlightResult:
    """Fly one mission through the rig and wait for the agent to exit; the simulator runs on
    settle_s wall seconds more (a landing handed to the vehicle), then stops."""
    with Rig(tmp, speed, faults, **rig_kw) as rig:
        f = rig.start_agent(mission, args)
        rc = f.wait(timeout_s)
        if settle_s > 0:
            time.sleep(settle_s)
        rig.sim.stop()
        return rig.result(rc)


# ----------------------------------------------------------------------------- measured cases
def record(case: str, expected: str, ok: bool, measured: dict) -> None:
    """Append one measured case to $FQLSNI_FAULT_MATRIX_OUT (JSON lines), if set: the docs
    table (benchmarks/fault_matrix.py) is built from these."""
    path = os.environ.get(REPORT_ENV)
    if not path:
        return
    line = json.dumps({"case": case, "expected": expected, "ok": bool(ok), "measured": measured,
                       "wall_time": time.time()}, default=_json_default)
    with open(path, "a") as fh:
        fh.write(line + "\n")


def _json_default(o):
    if isinstance(o, (set, tuple)):
        return list(o)
    if isinstance(o, float) and not math.isfinite(o):
        return None
    return str(o)


# ----------------------------------------------------------------------------- environment
@contextlib.contextmanager
def small_tmpfs(path: Path, size: str):
    """Mount a tmpfs of ``size`` (e.g. '1m') at path; yields the path; pytest.skip if mounting
    is not permitted here (not root, no CAP_SYS_ADMIN, a container without mount)."""
    import pytest

    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    p = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size},mode=0755", "tmpfs", str(path)],
                       capture_output=True, text=True)
    if p.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs for the disk-full case (needs root / CAP_SYS_ADMIN): "
                    f"{(p.stderr or p.stdout).strip()}")
    try:
        yield path
    finally:
        subprocess.run(["umount", "-l", str(path)], capture_output=True)


def fill_disk(path: Path, name: str = "filler.bin") -> int:
    """Fill the file system of path until ENOSPC; returns the bytes written."""
    n = 0
    chunk = b"\0" * 65536
    with open(Path(path) / name, "wb", buffering=0) as fh:
        while True:
            try:
                n += fh.write(chunk)
            except OSError:
                break
        for small in (4096, 512, 64, 1):
            while True:
                try:
                    n += fh.write(b"\0" * small)
                except OSError:
                    break
    return n


def _hog(cpu: int) -> None:  # runs in a child process
    os.sched_setaffinity(0, {cpu})
    x = 0
    while True:
        x = (x + 1) % 1000003


@contextlib.contextmanager
def cpu_hogs(cpu: int, n: int = 1):
    """n busy processes pinned to cpu (os.sched_setaffinity), killed at exit."""
    import multiprocessing as mp

    ctx = mp.get_context("fork")
    procs = [ctx.Process(target=_hog, args=(cpu,), daemon=True) for _ in range(n)]
    for p in procs:
        p.start()
        os.sched_setaffinity(p.pid, {cpu})  # now, not when the child gets to it
    try:
        yield procs
    finally:
        for p in procs:
            p.kill()
        for p in procs:
            p.join(2.0)


def pin_process(pid: int, cpus: set[int]) -> None:
    """Affinity of every thread of pid."""
    for tid in os.listdir(f"/proc/{pid}/task"):
        with contextlib.suppress(OSError):
            os.sched_setaffinity(int(tid), cpus)


def rss_kb(pid: int) -> int | None:
    """VmRSS of pid in kB (None if it is gone)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        return None
    return None


def cpu_seconds(pid: int) -> float | None:
    """utime + stime of pid, seconds."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return None
