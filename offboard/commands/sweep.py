"""``fqlsni sweep STUDY.toml``: a Monte-Carlo study (offboard.study.spec documents the file)."""

from __future__ import annotations

import argparse


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "sweep", help="a Monte-Carlo study: scenarios x controllers x seeds x a parameter grid",
        description="Fly every run of STUDY.toml (scenarios, controllers, seeds and a grid of dotted keys of "
                    "the scenario, the gains file or a learner; offboard/study/spec.py) on local processes or "
                    "a Dask cluster; each run's record goes to DIR/runs.csv as it finishes (--resume flies "
                    "only the missing runs). Writes DIR/metrics.csv, DIR/summary.md (mean, 95 %% CI, paired "
                    "Wilcoxon against the reference controller) and figures.")
    p.add_argument("study", help="the study file (TOML)")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    from offboard.study.options import add_study_options

    add_study_options(p, "runs/sweep/STUDY-NAME")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from rich.console import Console
    from rich.markdown import Markdown

    from offboard.study import report
    from offboard.study.options import check_study_options, fly_study
    from offboard.study.plan import plan_study
    from offboard.study.spec import load_study

    console = Console()
    problem = check_study_options(args)
    if problem:
        console.print(f"[red]{problem}[/red]")
        return 2
    try:
        spec = load_study(args.study)
        plan = plan_study(spec)
    except ValueError as exc:
        console.print(f"[red]{exc}[/red]")
        return 2
    out = Path(args.out if args.out != "runs/sweep/STUDY-NAME" else f"runs/sweep/{spec.name}")
    console.print(f"study {spec.name}: {len(spec.points())} grid point(s) x {len(spec.scenarios)} scenario(s) x "
                  f"{len(spec.controllers)} controller(s) x {len(spec.seeds)} seed(s) = {len(plan)} runs")
    outcome = fly_study(console, plan, out, args)
    if outcome is None:
        return 2
    rows = report.rows_of(plan, outcome.records)
    report.write_rows_csv(out / "metrics.csv", rows, tuple(spec.grid))
    tags = list(dict.fromkeys(r.tag for r in plan))
    md = report.summary_markdown(rows, spec.metrics, spec.reference, tags)
    (out / "summary.md").write_text(f"# Study {spec.name}\n\n{md}")
    console.print(Markdown(md))
    if not args.no_plots:
        _figures(spec, plan, outcome, rows, out)
    console.print(f"{len(plan)} runs ({outcome.flown} flown, {outcome.reused} from {out}/runs.csv) in "
                  f"{outcome.wall_s:.1f} s wall; output in {out}/")
    return 0


def _figures(spec, plan, outcome, rows, out) -> None:
    """Windowed RMSE per scenario (every grid point pooled) and, for a one-axis numeric grid,
    RMSE against the axis per scenario and controller."""
    from offboard import comparison_plots as plots
    from offboard.compare import aggregate
    from offboard.study.report import window_curves

    for sc in dict.fromkeys(r.scenario_name for r in plan):
        curves, events, n = window_curves(plan, outcome.records, sc)
        plots.windowed_curves_figure(curves, events, n, sc, out / f"rmse_windows_{sc}.png")
    if len(spec.grid) != 1:
        return
    (axis, values), = spec.grid.items()
    if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values):
        return
    for sc in dict.fromkeys(r["scenario"] for r in rows):
        for kind in spec.controllers:
            stats = {}
            for v in values:
                sub = [dict(r, controller=str(v)) for r in rows
                       if r["scenario"] == sc and r["controller"] == kind and r[axis] == v]
                agg = aggregate(sub)
                for ch in ("roll", "pitch", "yaw", "z"):
                    stats[(v, ch)] = agg[(sc, str(v), ch, "rmse")]
            name = axis.replace(".", "_")
            plots.sweep_figure(list(values), stats, f"{axis} ({kind})", out / f"sweep_{name}_{sc}_{kind}.png")
