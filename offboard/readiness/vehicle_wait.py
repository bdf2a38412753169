"""Wait (bounded) for the vehicle to be ready to arm before measuring, with one progress
line, and judge the outcome as the ``vehicle.ready`` check.

Readiness is `sitl_bridge.vehicle_readiness.assess` on the link's newest messages (HEARTBEAT
system_status, SYS_STATUS pre-arm bit, an attitude estimate); the reason shown is the
vehicle's own (`vehicle_reason`: a pre-arm STATUSTEXT, else what ESTIMATOR_STATUS lacks).
PX4 v1.15.4 SITL SIH is ready about 36 s after boot (docs/px4_sitl.md, "Boot").
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass
from typing import Callable, TextIO

from sitl_bridge.commands import CommandError
from sitl_bridge.vehicle_readiness import (LEAVE_OFFBOARD_EVERY_S, LEAVE_OFFBOARD_MODE, Readiness, assess,
                                           stuck_in_offboard, vehicle_reason)

from .result import Check, Status

EXIT_NOT_READY = 3


@dataclass(frozen=True)
class WaitOutcome:
    readiness: Readiness  # the last assessment
    waited_s: float
    wait_s: float  # the bound (0: no wait)
    armed: bool  # the vehicle was armed: waiting for "ready to arm" does not apply
    left_offboard: bool = False  # found disarmed in OFFBOARD: AUTO.LOITER was asked first

    @property
    def timed_out(self) -> bool:
        return not self.readiness.ready and not self.armed


def current(link) -> Readiness:
    """The vehicle's readiness from the link's newest messages."""
    return assess(link.latest, link.status.system_status,
                  vehicle_reason(link.latest, list(link.statustexts)))


def _leave_offboard(link) -> bool:
    """Ask a vehicle stuck disarmed in OFFBOARD (``stuck_in_offboard``) for AUTO.LOITER, as the
    agent does before it flies. True if it was asked."""
    if not stuck_in_offboard(link.status):
        return False
    try:
        link.set_mode(LEAVE_OFFBOARD_MODE, timeout_s=1.0, retries=1)
    except CommandError:  # a refusal or no answer: asked again at the next interval; the wait goes on
        pass
    return True


def wait_until_ready(link, wait_s: float, poll_s: float,
                     progress: Callable[[Readiness, float, float], None] | None = None,
                     leave_offboard: bool = True) -> WaitOutcome:
    """Poll until ready, armed, or ``wait_s`` elapsed; ``progress(readiness, waited_s,
    wait_s)`` is called at every poll while not ready. ``leave_offboard``: a vehicle found
    disarmed in OFFBOARD is asked for AUTO.LOITER (every 2 s while it stays there)."""
    t0 = time.monotonic()
    left, next_leave = False, 0.0
    while True:
        now = time.monotonic()
        if leave_offboard and now >= next_leave and _leave_offboard(link):
            left, next_leave = True, now + LEAVE_OFFBOARD_EVERY_S
        r, waited = current(link), time.monotonic() - t0
        if r.ready or link.status.armed or waited >= wait_s:
            return WaitOutcome(r, waited, wait_s, link.status.armed, left)
        if progress is not None:
            progress(r, waited, wait_s)
        time.sleep(poll_s)


def evaluate_ready(waited: WaitOutcome, end: WaitOutcome | None = None) -> Check:
    """``vehicle.ready``: PASS when ready to arm within the wait (``--wait-ready 0``: at the
    end of the run), WARN when ready only later, FAIL naming what is missing and the vehicle's
    reason, N/A when armed (the acceptance test says more). ``end``: the state at the end of
    the run (``waited_s`` then counts from the start of the wait)."""
    if waited.wait_s <= 0 and end is not None:
        waited = end  # no wait: judged as the vehicle is at the end
    r = waited.readiness
    threshold = (f"ready to arm within {waited.wait_s:g} s (--wait-ready)" if waited.wait_s > 0
                 else "ready to arm at the end of the run (--wait-ready 0)")
    landed = f"landed state {r.landed_state} (EXTENDED_SYS_STATE)"
    if waited.left_offboard:
        landed += "; found disarmed in OFFBOARD (not ready there): AUTO.LOITER asked first"
    if waited.armed or (end is not None and end.armed):
        return Check("vehicle.ready", Status.NA, "armed", "does not apply",
                     f"the vehicle is armed (HEARTBEAT): readiness to arm does not apply; {landed}")
    if r.ready:
        value = f"ready after {waited.waited_s:.1f} s" if waited.waited_s >= 0.05 else "ready"
        return Check("vehicle.ready", Status.PASS, value, threshold,
                     "HEARTBEAT past boot, SYS_STATUS pre-arm bit set, attitude arriving; " + landed)
    if end is not None and end.readiness.ready:
        return Check("vehicle.ready", Status.WARN, f"ready only after <= {end.waited_s:.1f} s",
                     threshold, f"not ready when the wait ended ({r.line()}), ready at the end of "
                                "the run: the measurements began before it was; " + landed)
    now = end.readiness if end is not None else r
    return Check("vehicle.ready", Status.FAIL, f"not ready after {waited.waited_s:.1f} s",
                 threshold, now.line() + "; " + f"landed state {now.landed_state} "
                 "(EXTENDED_SYS_STATE)")


class ProgressLine:
    """One progress line on ``file``: rewritten in place on a terminal, else a new line each
    time what is awaited changes."""

    def __init__(self, file: TextIO | None = None, prefix: str = "fqlsni check: "):
        self.file = file if file is not None else sys.stderr
        self.prefix = prefix
        self.tty = bool(getattr(self.file, "isatty", lambda: False)())
        self._last = ""
        self._shown = False

    def __call__(self, r: Readiness, waited_s: float, wait_s: float) -> None:
        what = r.line()
        if self.tty:
            self.file.write(f"\r\x1b[K{self.prefix}{waited_s:3.0f} s of {wait_s:g} s, {what}")
        elif what != self._last:
            self.file.write(f"{self.prefix}at {waited_s:.1f} s of {wait_s:g} s, {what}\n")
        else:
            return
        self._last, self._shown = what, True
        self.file.flush()

    def done(self, outcome: WaitOutcome) -> None:
        """End the line with the outcome (nothing when there was no wait to show)."""
        if not self._shown:
            return
        end = ("ready to arm" if outcome.readiness.ready else
               "armed" if outcome.armed else "gave up")
        self.file.write(("\r\x1b[K" if self.tty else "")
                        + f"{self.prefix}{end} after {outcome.waited_s:.1f} s\n")
        self.file.flush()
