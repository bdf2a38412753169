"""One check's verdict: the `Check` record, its status, and the exit code of a run."""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum
from typing import Iterable


class Status(str, Enum):
    """PASS/WARN/FAIL judge a measurement; NA ("N/A") says the check does not apply to this
    set-up (e.g. vision fusion under ``--pose vehicle``), with the reason in the detail. N/A is
    counted apart and never changes the exit code."""

    PASS = "PASS"
    WARN = "WARN"
    FAIL = "FAIL"
    NA = "N/A"


_RANK = {Status.NA: -1, Status.PASS: 0, Status.WARN: 1, Status.FAIL: 2}


def worst(statuses: Iterable[Status]) -> Status:
    """The most severe status (PASS for none; N/A only when nothing else applies)."""
    return max(statuses, key=_RANK.__getitem__, default=Status.PASS)


@dataclass(frozen=True)
class Check:
    """A measured value judged against its threshold.

    ``value`` and ``threshold`` are short human-readable strings with units
    ("98.7 Hz", ">= 30 Hz FAIL, >= 95 Hz PASS"); ``detail`` says what was seen and why.
    """

    name: str
    status: Status
    value: str
    threshold: str
    detail: str = ""

    def to_dict(self) -> dict[str, str]:
        return {"name": self.name, "status": self.status.value, "value": self.value,
                "threshold": self.threshold, "detail": self.detail}


def not_applicable(name: str, value: str, why: str) -> Check:
    """A check that does not apply here: ``value`` is what was read (or 'not applicable'),
    ``why`` the reason."""
    return Check(name, Status.NA, value, "does not apply", why)


def exit_code(checks: Iterable[Check]) -> int:
    """0 when nothing FAILs, 1 otherwise (2 could not connect and 3 not ready are decided by
    the runner)."""
    return 1 if any(c.status is Status.FAIL for c in checks) else 0


def fmt(value: float | None, unit: str = "", digits: int = 1) -> str:
    """A number with its unit for the report; 'unknown' for None/NaN (not the N/A status)."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "unknown"
    if isinstance(value, float) and math.isinf(value):
        return "inf" + (f" {unit}" if unit else "")
    text = f"{value:.{digits}f}" if isinstance(value, float) else str(value)
    return f"{text} {unit}".strip()


def grade_low(value: float, fail_below: float, warn_below: float) -> Status:
    """Higher is better: FAIL under fail_below, WARN under warn_below (NaN FAILs)."""
    if math.isnan(value) or value < fail_below:
        return Status.FAIL
    return Status.WARN if value < warn_below else Status.PASS


def grade_high(value: float, warn_above: float, fail_above: float) -> Status:
    """Lower is better: WARN over warn_above, FAIL over fail_above (NaN FAILs)."""
    if math.isnan(value) or value > fail_above:
        return Status.FAIL
    return Status.WARN if value > warn_above else Status.PASS
