"""`GcPacer`: Python's cyclic garbage collector, run only where it cannot delay a message.

CPython collects cycles when allocations pass a threshold, i.e. at an arbitrary bytecode of
whatever runs then, a control period included. A full (generation 2) collection scans every
tracked object of the process; after importing numpy, scipy, numba and pymavlink that is
hundreds of thousands of objects and ten milliseconds or more: a missed 100 Hz period. The
pacer (the soft real-time practice: ``gc.freeze`` + collections at chosen points)

* freezes what exists at ``start()`` (imports, set-up) into the permanent generation, which
  collections never scan again;
* turns automatic collection off and runs the same generational policy itself
  (``gc.get_threshold()``) from ``collect_if_due()``, which the loop calls right after it
  has sent its message, in the time it would otherwise sleep;
* restores the collector at ``stop()``. Pacers may overlap (a simulator and an agent in one
  test process): the first ``start()`` freezes and disables, the last ``stop()`` restores.

Collection times are recorded (``pause_ms``) so they show in the loop's timing figures.
"""

from __future__ import annotations

import gc
import threading
import time
from collections import deque

PAUSES_KEPT = 10_000
_lock = threading.Lock()
_users = 0  # active pacers in this process
_was_enabled = True  # the collector's state before the first of them


class GcPacer:
    def __init__(self, enabled: bool = True) -> None:
        self.enabled = enabled
        self.active = False
        self.collections = [0, 0, 0]  # per generation, run by collect_if_due()
        # durations of the last PAUSES_KEPT of them (bounded: a long flight must not grow)
        self.pause_ms: deque[float] = deque(maxlen=PAUSES_KEPT)

    def start(self) -> None:
        global _users, _was_enabled
        if not self.enabled or self.active:
            return
        with _lock:
            if _users == 0:
                _was_enabled = gc.isenabled()
                gc.collect()  # what set-up left behind, then freeze the survivors
                gc.freeze()
                gc.disable()
            _users += 1
        self.active = True

    def collect_if_due(self) -> int | None:
        """Collect the generation the default policy would have collected by now (None: none
        due). Call where a pause of up to a few hundred microseconds is harmless."""
        if not self.active:
            return None
        t0, t1, t2 = gc.get_threshold()
        c0, c1, c2 = gc.get_count()
        if t0 <= 0 or c0 < t0:
            return None
        gen = 0
        if c1 >= t1:
            gen = 1
            if c2 >= t2:
                gen = 2
        start = time.perf_counter()
        gc.collect(gen)
        self.pause_ms.append((time.perf_counter() - start) * 1e3)
        self.collections[gen] += 1
        return gen

    def stop(self) -> None:
        global _users
        if not self.active:
            return
        self.active = False
        with _lock:
            _users -= 1
            if _users == 0:
                gc.unfreeze()
                if _was_enabled:
                    gc.enable()

    def __enter__(self) -> "GcPacer":
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()
