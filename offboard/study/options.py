"""The options every study command takes (``fqlsni compare``, ``fqlsni sweep``) and the
executor they select."""

from __future__ import annotations

import argparse


def add_study_options(p: argparse.ArgumentParser, default_out: str) -> None:
    g = p.add_argument_group("where the runs are flown (docs/scale.md)")
    g.add_argument("--workers", type=int, default=2, help="local worker processes (default 2; 1: this process)")
    g.add_argument("--processes", type=int, dest="workers", help=argparse.SUPPRESS)  # the old name
    g.add_argument("--dask-local", type=int, default=None, metavar="N",
                   help="start a Dask LocalCluster of N single-threaded worker processes here")
    g.add_argument("--scheduler", default=None, metavar="ADDR",
                   help="run on an existing Dask cluster, e.g. tcp://HOST:8786 (Slurm/PBS: docs/scale.md)")
    g.add_argument("--resume", action="store_true",
                   help="keep the records already in DIR/runs.csv and fly only the missing runs")
    p.add_argument("--out", default=default_out, help=f"output directory (default {default_out})")


def check_study_options(args) -> str | None:
    """An error message for impossible combinations, else None."""
    if args.workers < 1:
        return "--workers must be >= 1"
    if args.dask_local is not None and args.dask_local < 1:
        return "--dask-local must be >= 1"
    if args.dask_local and args.scheduler:
        return "--dask-local and --scheduler exclude each other"
    return None


def fly_study(console, plan, out, args, trace_keys=()):
    """Run ``plan`` on the executor of the options into ``out`` (the StudyOutcome), or print
    the error and return None (no cluster to reach, a record file in use or of another version)."""
    from offboard.study.executors import make_executor
    from offboard.study.runner import run_study

    try:
        executor = make_executor(args.workers, args.dask_local, args.scheduler)
    except (ValueError, OSError) as exc:
        console.print(f"[red]{exc}[/red]")
        return None
    try:
        return run_study(plan, out, executor, resume=args.resume, trace_keys=trace_keys, console=console)
    except ValueError as exc:
        console.print(f"[red]{exc}[/red]")
        return None
    finally:
        executor.close()
