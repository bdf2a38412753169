"""The record store of a study: ``DIR/runs.csv``, one line per finished run, keyed by the
hash of the run's configuration.

Why CSV and not Parquet: a record must be on disk the moment its run finishes, so that a
Ctrl-C or a dead machine loses nothing. A CSV line is appended, flushed and fsync'ed in
microseconds; a Parquet file cannot be appended to (one file per run would mean 10,000
small files for a large study, buffering row groups would lose the buffer on a crash), and
pyarrow would add a ~40 MB dependency for ~10 MB of numbers. Floats are written by ``repr``
(shortest exact round trip), so a record read back is bit-identical to the one computed.
A line torn by a kill mid-write (no newline, or the wrong number of fields) is dropped on
reading and cut off before the next append: that run is simply flown again.
pandas / pyarrow / polars read the file as it is.
"""

from __future__ import annotations

import csv
import fcntl
import io
import math
import os
from pathlib import Path

from offboard.study.execute import RUN_COLUMNS

ID_COLUMNS = ("key", "scenario", "controller", "seed", "tag", "params", "diverged", "nonfinite_events")
TAIL_COLUMNS = ("windows", "wall_s", "worker")
COLUMNS = ID_COLUMNS + RUN_COLUMNS + TAIL_COLUMNS
INT_COLUMNS = {"seed", "diverged", "nonfinite_events"}
TEXT_COLUMNS = {"key", "scenario", "controller", "tag", "params", "windows", "worker"}


def _cell(v) -> str:
    if isinstance(v, float):
        return "nan" if math.isnan(v) else repr(v)
    return str(v)


def _parse(row: list[str]) -> dict:
    rec = {}
    for k, v in zip(COLUMNS, row):
        rec[k] = v if k in TEXT_COLUMNS else (int(v) if k in INT_COLUMNS else float(v))
    return rec


class RecordStore:
    """Append-only runs.csv of one study directory; one writer at a time (an flock)."""

    def __init__(self, directory: str | Path, resume: bool) -> None:
        self.path = Path(directory) / "runs.csv"
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.records: dict[str, dict] = {}
        if resume and self.path.exists():
            self._load()
        else:
            self.path.write_text(",".join(COLUMNS) + "\n")
        self._fh = open(self.path, "a", newline="")
        try:
            fcntl.flock(self._fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            self._fh.close()
            raise ValueError(f"{self.path} is in use by another study run") from None

    def _load(self) -> None:
        data = self.path.read_bytes()
        good = data.rfind(b"\n") + 1  # a torn last line (no newline) is cut off
        text = data[:good].decode("utf-8", errors="replace")
        rows = list(csv.reader(io.StringIO(text)))
        if not rows or tuple(rows[0]) != COLUMNS:
            raise ValueError(f"{self.path}: not a record file of this version (columns differ); "
                             "use another --out or drop --resume")
        for row in rows[1:]:
            if len(row) != len(COLUMNS):
                continue  # torn by a kill mid-write: that run is flown again
            try:
                rec = _parse(row)
            except ValueError:
                continue
            self.records[rec["key"]] = rec
        if good != len(data):
            with open(self.path, "r+b") as fh:
                fh.truncate(good)

    def add(self, rec: dict) -> None:
        """Write one record now (flushed and fsync'ed) and keep it."""
        buf = io.StringIO()
        csv.writer(buf, lineterminator="\n").writerow([_cell(rec[k]) for k in COLUMNS])
        self._fh.write(buf.getvalue())
        self._fh.flush()
        os.fsync(self._fh.fileno())
        self.records[rec["key"]] = rec

    def close(self) -> None:
        self._fh.close()

    def __enter__(self) -> "RecordStore":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
