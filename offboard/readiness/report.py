"""The readiness report: a rich table for the terminal, a JSON list for files."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Iterable, TextIO

from rich.console import Console
from rich.table import Table

from .result import Check, Status

_STYLE = {Status.PASS: "bold green", Status.WARN: "bold yellow", Status.FAIL: "bold red",
          Status.NA: "dim"}


def render_table(checks: Iterable[Check], title: str = "fqlsni check") -> Table:
    checks = list(checks)
    counts = {s: sum(c.status is s for c in checks) for s in Status}
    table = Table(title=title, caption=" ".join(f"{counts[s]} {s.value}" for s in Status),
                  show_lines=False, expand=False)
    table.add_column("check", no_wrap=True, min_width=12)
    table.add_column("status", no_wrap=True, min_width=6)
    table.add_column("value", overflow="fold", min_width=8, max_width=30)
    table.add_column("threshold", overflow="fold", ratio=1, min_width=12)
    table.add_column("detail", overflow="fold", ratio=2, min_width=16)
    for c in checks:
        table.add_row(c.name, f"[{_STYLE[c.status]}]{c.status.value}[/]", c.value, c.threshold,
                      c.detail)
    return table


def print_report(checks: Iterable[Check], file: TextIO | None = None, title: str = "fqlsni check",
                 width: int | None = None) -> None:
    """Print the table; not on a terminal (a log, a pipe) it is laid out 160 wide unless
    COLUMNS says otherwise."""
    console = Console(file=file, width=width, soft_wrap=False)
    if width is None and not console.is_terminal and "COLUMNS" not in os.environ:
        console = Console(file=file, width=160, soft_wrap=False)
    console.print(render_table(checks, title))


def to_json(checks: Iterable[Check]) -> str:
    return json.dumps([c.to_dict() for c in checks], indent=2)


def write_json(checks: Iterable[Check], path: str | Path) -> None:
    """Write the checks as a JSON list of {name, status, value, threshold, detail}."""
    Path(path).write_text(to_json(checks) + "\n", encoding="utf-8")
