"""The vehicle's console: commands, mode changes, arming, disarming, parameter changes and
failsafes, each with its sender (sysid, compid, address).

Every event goes to three places:
- STATUSTEXT on every link (as PX4 prints on its console; at most 50 characters), e.g.
  ``cmd 400 ok 245/190 127.0.0.1:14540``, ``mode OFFBOARD by 245/190 127.0.0.1:14540``,
  ``param COM_OF_LOSS_T=0.1 250/1 127.0.0.1:40211``; the firmware's own texts
  ("Armed by external command", "Failsafe activated: ...") are sent as before;
- the simulator's stderr log, one line with the full detail;
- the truth log's events file (``simulator.truth_log``), one JSON line.
Changes the firmware makes by itself (failsafe, auto-disarm, takeoff -> loiter) have no
sender: stderr and the events file only, no extra STATUSTEXT.

A flood cannot turn the log into an amplifier: STATUSTEXT and stderr lines share a token
bucket (burst ``TEXT_BURST``, ``TEXT_PER_S`` per wall second), the events file its own
(``EVENTS_BURST`` / ``EVENTS_PER_S``) except for state changes (mode, arming, parameter,
failsafe), which are always written; what was held back is counted (``suppressed``) and
said on the next line that is let through.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Callable

from simulator.firmware import SEV_INFO, SEV_WARNING

TEXT_BURST, TEXT_PER_S = 20.0, 10.0
EVENTS_BURST, EVENTS_PER_S = 200.0, 100.0
RESULT_SHORT = {0: "ok", 1: "temp_rej", 2: "denied", 3: "unsupp", 4: "failed", 5: "in_prog", 6: "cancel"}
STATE_EVENTS = frozenset(("mode", "arming", "disarming", "param", "failsafe", "plant"))


@dataclass(frozen=True)
class Sender:
    """Who sent a message: MAVLink source system/component and UDP address."""

    sysid: int
    compid: int
    host: str
    port: int

    def short(self) -> str:
        return f"{self.sysid}/{self.compid} {self.host}:{self.port}"

    def as_json(self) -> list:
        return [self.sysid, self.compid, f"{self.host}:{self.port}"]


def sender_of(m, addr) -> Sender:
    host, port = (addr[0], addr[1]) if isinstance(addr, tuple) and len(addr) >= 2 else (str(addr), 0)
    return Sender(int(m.get_srcSystem()), int(m.get_srcComponent()), str(host), int(port))


class _Bucket:
    """Token bucket on the wall clock."""

    def __init__(self, burst: float, per_s: float) -> None:
        self.burst, self.per_s = burst, per_s
        self.tokens = burst
        self.t = time.monotonic()
        self.suppressed = 0  # held back since the last line let through
        self.suppressed_total = 0

    def take(self) -> bool:
        now = time.monotonic()
        self.tokens = min(self.burst, self.tokens + (now - self.t) * self.per_s)
        self.t = now
        if self.tokens >= 1.0:
            self.tokens -= 1.0
            return True
        self.suppressed += 1
        self.suppressed_total += 1
        return False


class EventLog:
    """Formats and routes the vehicle's events (see the module docstring).

    ``statustext(severity, text)`` sends on every link; ``stderr(text)`` writes one log line;
    ``write_event(dict)`` appends to the events file (None: no truth log).
    ``cause`` is the sender of the command being executed (None: the firmware itself).
    """

    def __init__(self, now_s: Callable[[], float], statustext: Callable[[int, str], None],
                 stderr: Callable[[str], None], write_event: Callable[[dict], None] | None) -> None:
        self.now_s = now_s
        self.statustext = statustext
        self.stderr = stderr
        self.write_event = write_event
        self.cause: Sender | None = None
        self._text = _Bucket(TEXT_BURST, TEXT_PER_S)
        self._events = _Bucket(EVENTS_BURST, EVENTS_PER_S)
        self.counts: dict[str, int] = {}

    @property
    def suppressed(self) -> dict:
        return {"text": self._text.suppressed_total, "events": self._events.suppressed_total}

    def record(self, event: str, detail: str, sender: Sender | None, text: str | None = None,
               severity: int = SEV_INFO) -> None:
        """One event; text: the STATUSTEXT (None: none)."""
        self.counts[event] = self.counts.get(event, 0) + 1
        who = sender.short() if sender is not None else "vehicle"
        if self._text.take():
            held = self._text.suppressed
            self._text.suppressed = 0
            more = f" ({held} earlier lines not shown)" if held else ""
            self.stderr(f"{event}: {detail} [from {who}]{more}")
            if text is not None:
                self.statustext(severity, text[:50])
        if self.write_event is not None and (event in STATE_EVENTS or self._events.take()):
            self.write_event({"t_s": round(self.now_s(), 4), "event": event, "detail": detail,
                              "sender": sender.as_json() if sender is not None else None})

    # ------------------------------------------------------------------ the events
    def command(self, cmd: int, params: tuple, result: int, sender: Sender) -> None:
        res = RESULT_SHORT.get(result, str(result))
        shown = ", ".join(_fmt(x) for x in params)
        self.record("command", f"{cmd} ({shown}) -> {res}", sender, f"cmd {cmd} {res} {sender.short()}")

    def rejected(self, what: str, reason: str, sender: Sender) -> None:
        """A command-type message the receive policy dropped (allow-list, signing)."""
        self.record("rejected", f"{what}: {reason}", sender, f"{reason[:17]} {sender.short()}",
                    SEV_WARNING)

    def mode(self, old: str, new: str) -> None:
        s = self.cause
        self.record("mode", f"{old} -> {new}", s, None if s is None else f"mode {new} by {s.short()}")

    def arming(self, armed: bool) -> None:
        s = self.cause
        word = "armed" if armed else "disarmed"
        self.record("arming" if armed else "disarming", word, s, None if s is None else f"{word} by {s.short()}")

    def param(self, name: str, old, new, sender: Sender) -> None:
        self.record("param", f"{name} {_fmt(old)} -> {_fmt(new)}", sender,
                    f"param {name}={_fmt(new)} {sender.short()}")

    def failsafe(self, text: str) -> None:
        self.record("failsafe", text, None)


def _fmt(x) -> str:
    if isinstance(x, float):
        if not math.isfinite(x):
            return str(x)
        return f"{x:.6g}"
    return str(x)
