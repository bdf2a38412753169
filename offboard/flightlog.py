"""Flight logs that survive a crash: DIR/flight.csv, DIR/events.jsonl, DIR/summary.json.

* flight.csv: one row per control period. The control loop only hands a tuple of values to
  ``row()`` (a bounded queue, never blocking); a background writer thread formats and writes
  it and flushes to the OS at least every ``flush_interval_s`` (0.05 s wall), and at close
  (end of flight, crash, Ctrl-C: ``close()`` runs in the agent's ``finally``; an ``atexit``
  hook covers an interpreter exit without it). A crash loses at most that fraction of a
  second. If the writer falls behind and the queue is full, the row is dropped and counted
  (``rows_dropped``), never lost silently. With a ``quiet`` window (sitl_bridge.quiet) the
  writer formats rows only while the control thread is idle. Columns: docs/agent.md.
* events.jsonl: one JSON object per event, written and flushed at once (rare, off the
  per-period path).
* summary.json: written at the start (status "running") and replaced atomically
  (write to a temporary file, then rename) at the end, so it is never half written.
Non-finite numbers are written as ``nan``/``inf`` in the CSV and as null in JSON.
"""

from __future__ import annotations

import atexit
import csv
import json
import math
import os
import queue
import threading
import time
from dataclasses import dataclass
from pathlib import Path

FLUSH_INTERVAL_S = 0.05  # wall seconds between flushes of flight.csv at most
QUEUE_ROWS = 4096  # rows the writer may lag behind (41 s at 100 Hz) before rows are dropped
CLOSE_TIMEOUT_S = 5.0
_STOP = object()


def _clean(obj):
    """JSON-safe copy: NaN/inf -> None, tuples -> lists."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    return obj


def format_row(values) -> list:
    """CSV cells of one row: floats compactly (6 significant digits), the rest as they are."""
    return [f"{v:.6g}" if isinstance(v, float) else v for v in values]


@dataclass
class LogCounters:
    rows: int = 0  # rows accepted by row()
    rows_written: int = 0  # rows the writer has written to the file
    rows_dropped: int = 0  # rows refused because the writer queue was full (or the log closed)
    flushes: int = 0
    writer_error: str = ""
    flush_failures: int = 0  # flushes that failed (disk full): the rows buffered then are lost
    events_dropped: int = 0  # events.jsonl lines that could not be written
    summary_failures: int = 0  # summary.json rewrites that failed
    rows_on_disk: int = -1  # complete rows in flight.csv, counted at close (-1: not yet)
    rows_lost: int = 0  # rows accepted by row() that are not on disk (counted at close)
    error: str = ""  # the first write error of any file


class CsvWriterThread:
    """Formats and writes queued rows on its own thread; flushes every flush_interval_s."""

    def __init__(self, path: Path, columns: list[str], flush_interval_s: float, queue_rows: int,
                 counters: LogCounters, quiet=None) -> None:
        self._file = open(path, "w", newline="")
        self._csv = csv.writer(self._file)
        self._csv.writerow(columns)
        self._file.flush()
        self.flush_interval_s = flush_interval_s
        self.counters = counters
        self.quiet = quiet  # a sitl_bridge.quiet.QuietWindow: format rows outside its windows
        self.queue: queue.Queue = queue.Queue(maxsize=queue_rows)
        self._thread = threading.Thread(target=self._run, name="flightlog-writer", daemon=True)
        self._thread.start()

    def put(self, values: tuple) -> bool:
        try:
            self.queue.put_nowait(values)
            return True
        except queue.Full:
            return False

    def _run(self) -> None:
        c = self.counters
        last_flush = time.monotonic()
        dirty = False
        while True:
            try:
                item = self.queue.get(timeout=self.flush_interval_s)
            except queue.Empty:
                item = None
            if item is _STOP:
                break
            if item is not None:
                if self.quiet is not None:
                    self.quiet.hold()
                try:
                    self._csv.writerow(format_row(item))
                    c.rows_written += 1
                    dirty = True
                except (OSError, ValueError) as exc:  # disk full, closed file: count, keep draining
                    c.rows_dropped += 1
                    c.writer_error = str(exc)
                    c.error = c.error or f"flight.csv: {exc}"
            now = time.monotonic()
            if dirty and now - last_flush >= self.flush_interval_s:
                self._flush()
                dirty = False
                last_flush = now
        self._flush()

    def _flush(self) -> None:
        try:
            self._file.flush()
            self.counters.flushes += 1
        except (OSError, ValueError) as exc:
            self.counters.writer_error = str(exc)
            self.counters.flush_failures += 1
            self.counters.error = self.counters.error or f"flight.csv: {exc}"

    def close(self) -> None:
        """Write everything still queued, flush, close the file."""
        deadline = time.monotonic() + CLOSE_TIMEOUT_S
        while self._thread.is_alive():
            try:
                self.queue.put(_STOP, timeout=0.1)
                break
            except queue.Full:
                if time.monotonic() > deadline:
                    break
        self._thread.join(max(0.0, deadline - time.monotonic()))
        if self._thread.is_alive():  # the writer is stuck (a hung disk): count what stays queued
            self.counters.rows_dropped += self.queue.qsize()
        try:
            self._file.close()
        except OSError as exc:  # the last buffer could not be written (disk full): counted at close
            self.counters.flush_failures += 1
            self.counters.error = self.counters.error or f"flight.csv: {exc}"


class FlightLog:
    def __init__(self, directory: str | Path, columns: list[str], flush_interval_s: float = FLUSH_INTERVAL_S,
                 queue_rows: int = QUEUE_ROWS, quiet=None):
        self.dir = Path(directory)
        self.dir.mkdir(parents=True, exist_ok=True)
        self.columns = list(columns)
        self.csv_path = self.dir / "flight.csv"
        self.events_path = self.dir / "events.jsonl"
        self.summary_path = self.dir / "summary.json"
        self.counters = LogCounters()
        self._writer = CsvWriterThread(self.csv_path, self.columns, flush_interval_s, queue_rows, self.counters, quiet)
        self._events_file = open(self.events_path, "w")
        self.events: list[dict] = []
        self.closed = False
        atexit.register(self.close)

    @property
    def rows(self) -> int:
        return self.counters.rows

    def row(self, values: tuple) -> bool:
        """Queue one CSV row (values in column order); False (and counted) if it was dropped."""
        if self.closed or not self._writer.put(values):
            self.counters.rows_dropped += 1
            return False
        self.counters.rows += 1
        return True

    def event(self, t_s: float, kind: str, detail: str = "", **extra) -> dict:
        ev = {"t_s": round(t_s, 4) if math.isfinite(t_s) else None, "event": kind, "detail": detail}
        ev.update(_clean(extra))
        self.events.append(ev)
        if not self.closed:
            try:
                self._events_file.write(json.dumps(ev) + "\n")
                self._events_file.flush()
            except (OSError, ValueError) as exc:  # disk full: the event stays in memory and summary
                self.counters.events_dropped += 1
                self.counters.error = self.counters.error or f"events.jsonl: {exc}"
        return ev

    def write_summary(self, summary: dict) -> bool:
        """Replace summary.json atomically (write a temporary file, then rename); False if the
        disk refused (counted; the previous summary.json stays whole)."""
        tmp = self.summary_path.with_suffix(".json.tmp")
        try:
            tmp.write_text(json.dumps(_clean(summary), indent=2) + "\n")
            os.replace(tmp, self.summary_path)
            return True
        except OSError as exc:
            self.counters.summary_failures += 1
            self.counters.error = self.counters.error or f"summary.json: {exc}"
            try:
                tmp.unlink()
            except OSError:
                pass
            return False

    def flush(self) -> None:
        """Events are flushed at once; CSV rows within flush_interval_s by the writer."""
        if not self.closed:
            self._events_file.flush()

    def close(self) -> None:
        """Write what is queued, close the files (a full disk is counted, never raised) and
        count the rows that really reached flight.csv (``rows_on_disk``, ``rows_lost``)."""
        if not self.closed:
            self.closed = True
            self._writer.close()
            try:
                self._events_file.close()
            except OSError as exc:  # the last buffered events could not be written
                self.counters.events_dropped += 1
                self.counters.error = self.counters.error or f"events.jsonl: {exc}"
            self._count_rows_on_disk()
            atexit.unregister(self.close)

    def _count_rows_on_disk(self) -> None:
        """Complete lines in flight.csv after the header: what a reader gets (a disk that
        filled up mid-flight loses whole buffers and may leave one torn line)."""
        c = self.counters
        try:
            lines = 0
            with open(self.csv_path, "rb") as f:
                while chunk := f.read(1 << 20):
                    lines += chunk.count(b"\n")
            c.rows_on_disk = max(0, lines - 1)
        except OSError:
            c.rows_on_disk = 0
        c.rows_lost = max(0, c.rows - c.rows_on_disk)
