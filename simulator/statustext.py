"""STATUSTEXT as PX4 v1.15.4's mavlink module sends it (``streams/STATUSTEXT.hpp``).

- A text (at most 126 characters, ``mavlink_log.text``) longer than 50 characters goes out
  in chunks of 50 that share one ``id`` (a per-link counter from 0) with ``chunk_seq`` 0, 1,
  ...; the last chunk is zero padded. "Arming denied: Resolve system health failures first\\t"
  is two chunks, the second "t\\t".
- Only on a link where a ground station is connected: a HEARTBEAT with MAV_TYPE_GCS heard
  within the last 2.5 s (``telemetry_status.HEARTBEAT_TIMEOUT_US``). A client that sends
  other heartbeats (an offboard computer: MAV_TYPE_ONBOARD_CONTROLLER) hears no STATUSTEXT
  at all (measured on PX4 v1.15.4 SITL). Until a GCS connects, texts wait in a queue of 8
  (``mavlink_log`` ORB_QUEUE_LENGTH, the oldest dropped) and are dropped at 5 s old.

Times are the vehicle's simulated seconds.
"""

from __future__ import annotations

import os
from collections import deque
from collections.abc import Callable

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as M  # noqa: E402

MAX_TEXT_CHARS = 126
CHUNK_CHARS = 50
GCS_TIMEOUT_S = 2.5
STALE_S = 5.0
QUEUE_LENGTH = 8


def chunks(severity: int, text: str, text_id: int) -> list:
    """The STATUSTEXT messages of one text (PX4's chunking)."""
    raw = text.encode("utf-8", errors="replace")[:MAX_TEXT_CHARS]
    parts = [raw[i:i + CHUNK_CHARS] for i in range(0, len(raw), CHUNK_CHARS)] or [b""]
    return [M.MAVLink_statustext_message(severity, part, text_id & 0xFFFF, seq) for seq, part in enumerate(parts)]


class _LinkTexts:
    def __init__(self) -> None:
        self.gcs_heard_s = -1e9
        self.next_id = 0
        self.queue: deque = deque(maxlen=QUEUE_LENGTH)
        self.dropped = 0  # overwritten in the queue or stale before a GCS connected


class StatusTextService:
    """Per-link STATUSTEXT queues; ``send(link, msg)`` puts one message on a link."""

    def __init__(self, links, now_s: Callable[[], float], send: Callable) -> None:
        self._now = now_s
        self._send = send
        self._links = list(links)
        self._state = {id(lk): _LinkTexts() for lk in self._links}

    def gcs_connected(self, link) -> bool:
        return self._now() - self._state[id(link)].gcs_heard_s <= GCS_TIMEOUT_S

    def post(self, severity: int, text: str) -> None:
        """A text for every link: sent now where a GCS is connected, else queued."""
        now = self._now()
        for lk in self._links:
            st = self._state[id(lk)]
            if len(st.queue) == st.queue.maxlen:
                st.dropped += 1
            st.queue.append((now, severity, text))
            self._flush(lk, st, now)

    def handle_heartbeat(self, m, addr, link) -> None:
        """Receiver handler: a GCS heartbeat connects a ground station on that link."""
        if m.type != M.MAV_TYPE_GCS or id(link) not in self._state:
            return
        st = self._state[id(link)]
        st.gcs_heard_s = self._now()
        self._flush(link, st, st.gcs_heard_s)

    def _flush(self, link, st: _LinkTexts, now: float) -> None:
        if not st.queue or now - st.gcs_heard_s > GCS_TIMEOUT_S:
            return
        while st.queue:
            t, severity, text = st.queue.popleft()
            if now - t >= STALE_S:
                st.dropped += 1
                continue
            for msg in chunks(severity, text, st.next_id):
                self._send(link, msg)
            st.next_id += 1

    def stats(self) -> dict:
        return {lk.name: {"queued": len(self._state[id(lk)].queue), "dropped": self._state[id(lk)].dropped,
                          "sent": self._state[id(lk)].next_id} for lk in self._links}
