"""The truth log: the plant's true state as CSV, and the vehicle's events as JSON lines.

For the fault tests, which judge a flight by what really happened, not by what the vehicle
or the agent reported. Written by the simulator process:

``FILE`` (CSV, one row per ``TRUTH_PERIOD_S`` = 20 ms of simulated time, 50 Hz)::

    t_s,x_m,y_m,z_m,vx_m_s,vy_m_s,vz_m_s,qw,qx,qy,qz,armed,mode,on_ground,last_setpoint_t_s

t_s simulated seconds since boot; position and velocity NED (m, m/s) of the true plant;
q the true attitude FRD body -> NED (w, x, y, z); armed and on_ground 0/1; mode the PX4
mode name (``sitl_bridge.px4_modes``); last_setpoint_t_s the simulated time of the newest
accepted offboard setpoint (``nan``: none yet).

``FILE.events.jsonl``: ``{"t_s", "event", "detail", "sender": [sysid, compid, "ip:port"] | null}``
per line (``simulator.event_log``).

Cost: one formatted line every 5 control steps into a buffered file; both files are flushed
at most every ``FLUSH_WALL_S`` of wall time (called from the loop's slack, not from the
step), so a SIGKILL loses at most that much. A write error (disk full) stops the log, is
said once on stderr and counted; the vehicle flies on.
"""

from __future__ import annotations

import json
import math
import sys

TRUTH_PERIOD_S = 0.02
FLUSH_WALL_S = 0.05  # well inside the promised 0.1 s
HEADER = ("t_s,x_m,y_m,z_m,vx_m_s,vy_m_s,vz_m_s,qw,qx,qy,qz,armed,mode,on_ground,"
          "last_setpoint_t_s\n")
EVENTS_SUFFIX = ".events.jsonl"


def events_path(truth_path: str) -> str:
    return truth_path + EVENTS_SUFFIX


class TruthLog:
    """Writes the truth CSV and the events file; ``due(t_s)`` says when a row is due."""

    def __init__(self, path: str) -> None:
        self.path = path
        self._csv = open(path, "w", buffering=1 << 16, encoding="ascii")
        self._events = open(events_path(path), "w", buffering=1 << 14, encoding="utf-8")
        self._csv.write(HEADER)
        self._next_row_s = 0.0
        self._next_flush_wall = 0.0
        self.rows = 0
        self.events = 0
        self.write_errors = 0
        self._dirty = True

    def due(self, t_s: float) -> bool:
        return t_s + 1e-9 >= self._next_row_s and self._csv is not None

    def row(self, t_s: float, x, armed: bool, mode: str, on_ground: bool, last_setpoint_s: float) -> None:
        """x: the plant state list (pos NED 0:3, vel NED 3:6, q 6:10)."""
        self._next_row_s = round(self._next_row_s + TRUTH_PERIOD_S, 6)
        if self._next_row_s <= t_s:  # resync after a jump (never write a backlog)
            self._next_row_s = round(t_s + TRUTH_PERIOD_S, 6)
        sp = f"{last_setpoint_s:.4f}" if math.isfinite(last_setpoint_s) else "nan"
        line = (f"{t_s:.3f},{x[0]:.5f},{x[1]:.5f},{x[2]:.5f},{x[3]:.5f},{x[4]:.5f},{x[5]:.5f},"
                f"{x[6]:.6f},{x[7]:.6f},{x[8]:.6f},{x[9]:.6f},{int(armed)},{mode},{int(on_ground)},{sp}\n")
        self._write(self._csv, line)
        self.rows += 1

    def event(self, record: dict) -> None:
        if self._events is None:
            return
        self._write(self._events, json.dumps(record, allow_nan=True) + "\n")
        self.events += 1

    def _write(self, f, text: str) -> None:
        try:
            f.write(text)
            self._dirty = True
        except (OSError, ValueError) as exc:
            self._fail(exc)

    def maybe_flush(self, wall_now: float) -> None:
        if self._dirty and wall_now >= self._next_flush_wall:
            self._next_flush_wall = wall_now + FLUSH_WALL_S
            self.flush()

    def flush(self) -> None:
        self._dirty = False
        for f in (self._csv, self._events):
            if f is None:
                continue
            try:
                f.flush()
            except (OSError, ValueError) as exc:
                self._fail(exc)
                return

    def _fail(self, exc: Exception) -> None:
        self.write_errors += 1
        if self.write_errors == 1:
            print(f"[sim] truth log {self.path}: {exc}; not written any more", file=sys.stderr, flush=True)
        self._close_files()

    def close(self) -> None:
        self.flush()
        self._close_files()

    def _close_files(self) -> None:
        for f in (self._csv, self._events):
            try:
                if f is not None:
                    f.close()
            except (OSError, ValueError):
                pass
        self._csv = self._events = None

    def stats(self) -> dict:
        return {"rows": self.rows, "events": self.events, "write_errors": self.write_errors}


def read_truth(path: str) -> list[dict]:
    """The truth CSV as dicts (floats, ints for armed / on_ground, str mode): for tests."""
    out = []
    with open(path, encoding="ascii") as f:
        names = f.readline().strip().split(",")
        for line in f:
            vals = line.strip().split(",")
            if len(vals) != len(names):
                continue  # a torn last line after a kill
            row = dict(zip(names, vals))
            rec = {k: float(v) for k, v in row.items() if k not in ("mode", "armed", "on_ground")}
            rec["mode"] = row["mode"]
            rec["armed"] = int(row["armed"])
            rec["on_ground"] = int(row["on_ground"])
            out.append(rec)
    return out


def read_events(truth_path: str) -> list[dict]:
    out = []
    with open(events_path(truth_path), encoding="utf-8") as f:
        for line in f:
            try:
                out.append(json.loads(line))
            except ValueError:
                continue
    return out
