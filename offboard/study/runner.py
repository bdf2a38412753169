"""Run a study's plan on an executor: skip the runs already in the record store (--resume),
fly the others, write each record the moment it arrives, one progress bar with ETA."""

from __future__ import annotations

from dataclasses import dataclass, field

from offboard.study.execute import run_one
from offboard.study.plan import RunSpec
from offboard.study.store import RecordStore


@dataclass
class StudyOutcome:
    """Records by key (every run of the plan), traces by key (those asked for), counts."""

    records: dict[str, dict]
    traces: dict = field(default_factory=dict)
    flown: int = 0  # runs flown by this invocation
    reused: int = 0  # runs found in the store (--resume)
    wall_s: float = 0.0


def unique_runs(plan: list[RunSpec]) -> list[RunSpec]:
    """One RunSpec per key, first occurrence first."""
    seen: dict[str, RunSpec] = {}
    for r in plan:
        seen.setdefault(r.key, r)
    return list(seen.values())


def run_study(plan: list[RunSpec], out_dir, executor, resume: bool = False, trace_keys=(),
              console=None, on_record=None, progress: bool = True) -> StudyOutcome:
    """Fly every run of ``plan`` not yet in ``out_dir/runs.csv`` (all of them without
    ``resume``); ``trace_keys``: runs whose full RunResult is kept (figures; re-flown here
    when resumed from the store); ``on_record(record)`` after each stored record."""
    import time

    t0 = time.perf_counter()
    runs = unique_runs(plan)
    want = set(trace_keys)
    with RecordStore(out_dir, resume) as store:
        todo = [r for r in runs if r.key not in store.records]
        outcome = StudyOutcome(store.records, reused=len(runs) - len(todo))
        items = [(r, r.key in want) for r in todo]
        with _progress(console, len(runs), outcome.reused, executor, progress) as advance:
            for rec, trace in executor.runs(items):
                store.add(rec)
                outcome.flown += 1
                if trace is not None:
                    outcome.traces[rec["key"]] = trace
                advance()
                if on_record:
                    on_record(rec)
    for key in want - set(outcome.traces):  # resumed: the figures' runs again, here (deterministic)
        spec = next(r for r in runs if r.key == key)
        outcome.traces[key] = run_one(spec, keep_trace=True)[1]
    outcome.wall_s = time.perf_counter() - t0
    return outcome


class _progress:
    """A rich bar over all workers (done / total, elapsed, ETA), or nothing."""

    def __init__(self, console, total: int, done: int, executor, enabled: bool) -> None:
        self.args = (console, total, done, executor)
        self.enabled = enabled and console is not None
        self.prog = None

    def __enter__(self):
        if not self.enabled:
            return lambda: None
        from rich.progress import (BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn,
                                   TimeRemainingColumn)

        console, total, done, executor = self.args
        self.prog = Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                             TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn(), console=console)
        self.prog.__enter__()
        task = self.prog.add_task(f"flying on {executor.describe()}", total=total, completed=done)
        return lambda: self.prog.advance(task)

    def __exit__(self, *exc) -> None:
        if self.prog is not None:
            self.prog.__exit__(*exc)
