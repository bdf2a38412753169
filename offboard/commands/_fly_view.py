"""Live progress and the final metrics table of ``fqlsni fly`` (rich)."""

from __future__ import annotations

import math

from rich.console import Console
from rich.live import Live
from rich.table import Table

UNITS = {"x": "m", "y": "m", "z": "m", "roll": "rad", "pitch": "rad", "yaw": "rad"}


def _f(v, fmt="{:.3f}") -> str:
    return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else fmt.format(v)


def metrics_table(summary: dict) -> Table:
    """RMSE, steady-state offset and settling time per channel, each with its unit."""
    t = Table(title=f"{summary['mission']} / {summary['controller']} / {summary['setpoint']} "
                    "(track + hold phases)")
    for col in ("channel", "RMSE", "steady offset", "settling"):
        t.add_column(col, justify="right")
    for ch, m in (summary.get("metrics") or {}).items():
        if isinstance(m, dict):
            u = UNITS.get(ch, "")
            t.add_row(ch, f"{_f(m.get('rmse'))} {u}", f"{_f(m.get('so'))} {u}",
                      f"{_f(m.get('settling_s'), '{:.2f}')} s")
    return t


class LiveView:
    """A rich Live panel refreshed 4 times a second from the agent's Progress."""

    def __init__(self, agent, console: Console, enabled: bool = True):
        self.agent, self.console, self.enabled = agent, console, enabled
        self._live = None

    def __rich__(self) -> Table:
        p = self.agent.progress
        t = Table.grid(padding=(0, 2))
        t.add_row("phase", f"{p.phase} / {p.mission_phase}", "t", f"{p.t_s:6.2f} s",
                  "late poses", str(p.late))
        errs = "  ".join(f"{c} {_f(p.errors.get(c), '{:+.3f}')}" for c in UNITS)
        t.add_row("errors", errs, "", "", "events", str(p.events))
        if p.last_event:
            t.add_row("last", p.last_event, "", "", "", "")
        return t

    def __enter__(self):
        if self.enabled:
            self._live = Live(self, console=self.console, refresh_per_second=4, transient=True)
            self._live.__enter__()
        return self

    def __exit__(self, *exc):
        if self._live is not None:
            self._live.__exit__(*exc)
