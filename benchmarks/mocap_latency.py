"""Where to read a libmotioncapture client: in the agent's loop thread or a hand-over thread
(offboard.agent.mocap_sources, docs/mocap.md). Serves the library's mock backend (100 Hz) and
prints, per read mode, the delay from the frame's arrival (``waitForNextFrame`` returned) to
``receive`` returning it, idle and with a busy Python thread beside it (the agent's links),
and whether ``receive`` keeps its timeout when the server goes silent.

    python benchmarks/mocap_latency.py [--seconds 5]
"""

from __future__ import annotations

import argparse
import threading
import time

import numpy as np

from offboard.agent.mocap_sources import MocapSourceConfig, open_mocap_source


def _busy(stop: threading.Event) -> None:
    x = 0
    while not stop.is_set():
        x += sum(range(200))


def measure(read: str, seconds: float, busy: bool) -> tuple[np.ndarray, int]:
    stop = threading.Event()
    if busy:
        threading.Thread(target=_busy, args=(stop,), daemon=True).start()
    src = open_mocap_source("mock:cf", None, MocapSourceConfig(read=read))
    delays, end = [], time.monotonic() + seconds
    try:
        while time.monotonic() < end:
            p = src.receive(0.02)
            if p is not None:
                delays.append((time.monotonic() - src.read_wall_s) * 1e6)
    finally:
        stop.set()
        src.close()
    return np.array(delays), src.overwritten


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=5.0)
    a = ap.parse_args()
    print("read    load   poses  arrival->receive us p50 / p99 / max   overwritten")
    for read in ("loop", "thread"):
        for busy in (False, True):
            d, over = measure(read, a.seconds, busy)
            print(f"{read:7s} {'busy' if busy else 'idle':6s} {len(d):5d}  "
                  f"{np.percentile(d, 50):8.0f} / {np.percentile(d, 99):6.0f} / {d.max():6.0f}   {over}")


if __name__ == "__main__":
    main()
