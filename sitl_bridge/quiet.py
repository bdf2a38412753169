"""`QuietWindow`: keeps background Python threads off the interpreter while a control period runs.

CPython runs one thread's bytecode at a time (the GIL). A receive thread that parses a
telemetry burst, or a log writer that formats a row, just when the next pose arrives makes
the control thread wait for the interpreter: tens to hundreds of microseconds on a 0.2 ms
budget. The control thread knows when its next pose is due, so after each setpoint it
announces the next window ``[due - lead_s, due + max_late_s]``; background threads call
``hold()`` before Python-heavy work and, inside a window, wait until the control thread has
sent its setpoint (``release``) or the window has passed. Outside a window ``hold()`` costs
one clock read. Data is never dropped: a held thread simply handles it a few milliseconds
later (the kernel buffers datagrams), and callers stamp arrival times before holding.

    quiet = QuietWindow()
    link.quiet = quiet                      # its receive thread holds in the windows
    ... pose = source.receive(); compute; send ...
    quiet.release(next_due_wall_s)          # control thread: done; the next window
"""

from __future__ import annotations

import math
import threading
import time


class QuietWindow:
    """See the module docstring. Wall times are ``time.monotonic()`` seconds."""

    def __init__(self, lead_s: float = 0.0015, max_late_s: float = 0.003) -> None:
        if not (lead_s >= 0 and max_late_s >= 0):
            raise ValueError("QuietWindow lead_s and max_late_s must be >= 0")
        self.lead_s, self.max_late_s = lead_s, max_late_s
        self._from = math.inf  # window start (monotonic s); inf: no window announced
        self._until = math.inf
        self._open = threading.Event()
        self._open.set()
        self.holds = 0  # times a background thread waited
        self.expired = 0  # of them, windows that ended by time, not by release()

    def release(self, next_due_wall_s: float | None = None, period_s: float = math.inf) -> None:
        """Control thread: this period is done; the next pose is due at ``next_due_wall_s``
        (None: no window until announced again). With the loop's wall period ``period_s``
        the window is at most 15 % of it before and 30 % after the due time, so background
        threads keep most of every period (a fast-forwarded simulation included)."""
        if next_due_wall_s is None or not math.isfinite(next_due_wall_s):
            self._from = self._until = math.inf
        else:
            self._until = next_due_wall_s + min(self.max_late_s, 0.30 * period_s)
            self._from = next_due_wall_s - min(self.lead_s, 0.15 * period_s)
        self._open.set()

    def disable(self) -> None:
        """No more windows (the control loop stopped): nobody is ever held."""
        self.release(None)

    def active(self, now_s: float | None = None) -> bool:
        now = time.monotonic() if now_s is None else now_s
        return self._from <= now < self._until

    def hold(self) -> None:
        """Background threads: wait while the control thread is (about to be) busy."""
        now = time.monotonic()
        if now < self._from:
            return
        self._open.clear()
        # re-read after clear(): a release() racing with us either moved the window (seen
        # here) or sets the event after our clear (seen by wait()); never a lost wake-up
        until = self._until
        if not (self._from <= now < until):
            self._open.set()
            return
        self.holds += 1
        if not self._open.wait(until - now):
            self.expired += 1
