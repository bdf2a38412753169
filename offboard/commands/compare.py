"""``fqlsni compare``: the paper's comparison (Tables II/III, figures, sensitivity sweeps)."""

from __future__ import annotations

import argparse


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "compare", help="FQL-SNI vs fuzzy-SNI vs SNI vs PID vs FQL-stiffness on the scenarios",
        description="Run the five controllers on scenarios over N seeds (paired: the same wind per seed "
                    "for every controller), print tables like the paper's Tables II/III and the paired "
                    "comparison against the fixed SNI (95 %% CI, Wilcoxon signed-rank), and write "
                    "DIR/metrics.csv, DIR/paired.md and PNG figures. --sweep reproduces the sensitivity figures. "
                    "Every run's record goes to DIR/runs.csv as it finishes (--resume continues a study).")
    p.add_argument("--scenario", default="both",
                   help="nominal, disturbed, payload, motor-fault, mistuned, mistuned-heavy, turbulence, both "
                        "(nominal + disturbed, default), all (the seven), a comma-separated list, or a "
                        "scenario TOML path")
    p.add_argument("--stiffness", action="append", default=[], metavar="KEY=VALUE",
                   help="an fql-stiffness setting (offboard.control.fql_stiffness.StiffnessConfig), repeatable; "
                        "the ablations: adapt_kappa=false, adapt_gamma=false, prior=false, windowed_reward=false, eta=0")
    p.add_argument("--controllers", default=None,
                   help="comma-separated subset of the controllers (default: all five)")
    p.add_argument("--seeds", type=int, default=1, help="seeds per controller (default 1)")
    p.add_argument("--duration", type=float, default=None, help="override the scenario duration (s)")
    p.add_argument("--sweep", choices=("eta", "sigma", "explore"), default=None,
                   help="FQL-SNI sensitivity sweep over the learning rate, discount or exploration time")
    p.add_argument("--gains", default=None,
                   help="gains file to use instead of the packaged offboard/config/gains.toml "
                        "(e.g. one written by `fqlsni tune --kappa 1 --out ...`)")
    p.add_argument("--fl", choices=("paper", "exact"), default="paper",
                   help="feedback linearisation: the paper's (3.1.17) (default) or ours, which also "
                        "inverts the Euler kinematics (docs/controllers.md)")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    from offboard.study.options import add_study_options

    add_study_options(p, "runs/compare")
    p.set_defaults(func=run)


ALL_SCENARIOS = ("nominal", "disturbed", "payload", "motor-fault", "mistuned", "mistuned-heavy", "turbulence")


def _scenarios(arg: str, duration):
    from offboard.scenario import load_scenario

    names = {"both": ("nominal", "disturbed"), "all": ALL_SCENARIOS}.get(arg, tuple(arg.split(",")))
    out = []
    for n in names:
        s = load_scenario(n)
        out.append(s.with_duration(duration) if duration is not None else s)
    return out


def _stiffness(items):
    """StiffnessConfig from KEY=VALUE strings (None without any)."""
    if not items:
        return None
    import dataclasses

    from offboard.control.fql_stiffness import StiffnessConfig

    fields = {f.name: f for f in dataclasses.fields(StiffnessConfig)}
    kw = {}
    for item in items:
        key, sep, val = item.partition("=")
        if not sep or key not in fields:
            raise ValueError(f"--stiffness {item!r}: expected KEY=VALUE with KEY one of {', '.join(fields)}")
        default = getattr(StiffnessConfig(), key)
        if isinstance(default, bool):
            if val.lower() not in ("true", "false"):
                raise ValueError(f"--stiffness {key}: true or false, got {val!r}")
            kw[key] = val.lower() == "true"
        else:
            try:
                kw[key] = float(val)
            except ValueError:
                raise ValueError(f"--stiffness {key}: {val!r} is not a number") from None
    return StiffnessConfig(**kw)


def _plan(args, scenarios, stiff) -> list:
    """The comparison (or --sweep) as runs of the study runner."""
    import dataclasses

    from offboard import compare as cmp
    from offboard.study.plan import make_run

    if args.sweep:
        attr, values = cmp.SWEEPS[args.sweep]
        return [make_run(s, "fql-sni", seed, {f"fql.{attr}": v}, args.gains, args.fl, args.duration,
                         tag=f"{args.sweep}={v}", params={attr: v})
                for s in scenarios for v in values for seed in range(args.seeds)]
    overrides = {f"stiffness.{k}": v for k, v in dataclasses.asdict(stiff).items()} if stiff else {}
    return [make_run(s, c, seed, overrides, args.gains, args.fl, args.duration)
            for s in scenarios for c in args.kinds for seed in range(args.seeds)]


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from rich.console import Console

    from offboard import compare as cmp
    from offboard.study.options import check_study_options, fly_study

    console = Console()
    problem = check_study_options(args) or ("--seeds must be >= 1" if args.seeds < 1 else None)
    if problem:
        console.print(f"[red]{problem}[/red]")
        return 2
    kinds = tuple(args.controllers.split(",")) if args.controllers else cmp.CONTROLLERS
    unknown = [k for k in kinds if k not in cmp.CONTROLLERS]
    if unknown and not args.sweep:
        console.print(f"[red]unknown controller(s) {', '.join(unknown)} (known: {', '.join(cmp.CONTROLLERS)})[/red]")
        return 2
    args.kinds = kinds
    try:
        scenarios = _scenarios(args.scenario, args.duration)
        stiff = None if args.sweep else _stiffness(args.stiffness)
        if args.gains:
            from offboard.control.gains import load_gains

            load_gains(args.gains)
        plan = _plan(args, scenarios, stiff)
    except ValueError as exc:
        console.print(f"[red]{exc}[/red]")
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    first = min(r.seed for r in plan)
    traces = [] if args.sweep or args.no_plots else [r.key for r in plan if r.seed == first]
    outcome = fly_study(console, plan, out, args, traces)
    if outcome is None:
        return 2
    for r in plan:
        if outcome.records[r.key]["diverged"]:
            console.print(f"[yellow]warning: {r.controller} diverged in {r.scenario_name} seed {r.seed} "
                          f"{r.tag} (metrics NaN after that)[/yellow]")
    if args.sweep:
        _report_sweep(console, plan, outcome, args, out)
    else:
        _report_comparison(console, plan, outcome, scenarios, args, out)
    console.print(f"{len(plan)} runs ({outcome.flown} flown, {outcome.reused} from {out}/runs.csv) in "
                  f"{outcome.wall_s:.1f} s wall; output in {out}/")
    return 0


def _report_comparison(console, plan, outcome, scenarios, args, out) -> None:
    from rich.table import Table

    from offboard import compare as cmp
    from offboard.comparison_plots import LABELS
    from offboard.study.report import rows_of, window_curves

    rows = rows_of(plan, outcome.records)
    cmp.write_metrics_csv(out / "metrics.csv", rows, extra=("tv",) + cmp.DIAGNOSTIC_COLUMNS)
    stats = cmp.aggregate(rows)
    units = {"roll": "rad", "pitch": "rad", "yaw": "rad", "z": "m"}
    names = cmp.METRIC_NAMES
    for s in scenarios:
        title = ("Table II layout: flight results without added disturbances" if s.bias_fraction == 0 and s.wind is None
                 else "Table III layout: flight results under wind and modelling errors")
        t = Table(title=f"{title} [{s.name}, {args.seeds} seed(s), mean ± std]")
        t.add_column("channel")
        t.add_column("metric")
        for c in args.kinds:
            t.add_column(LABELS[c], justify="right")
        t.add_column("units")
        for ch in ("roll", "pitch", "yaw", "z"):
            for m in cmp.METRICS:
                unit = {"settling_s": "s", "tv": cmp.U_UNITS[ch]}.get(m, units[ch])
                t.add_row(ch, names[m], *[stats[(s.name, c, ch, m)].text() for c in args.kinds],
                          unit, end_section=(m == cmp.METRICS[-1]))
        console.print(t)
    console.print("n/s: never settled within the band (offboard/metrics.py) after the last reference event; "
                  "TV(U): total variation of the channel's U (control smoothness)")
    (out / "tables.md").write_text(cmp.markdown_tables(stats, [s.name for s in scenarios], args.seeds, args.kinds))
    from offboard.paired_tables import paired_markdown

    paired = paired_markdown(rows, [s.name for s in scenarios], LABELS, adaptive=cmp.ADAPTIVE)
    (out / "paired.md").write_text(paired)
    from rich.markdown import Markdown

    console.print(Markdown(paired))
    if not args.no_plots:
        from offboard import comparison_plots as plots

        plots.membership_figure(out / "membership.png")
        for s in scenarios:
            rs = [outcome.traces[r.key] for r in plan if r.key in outcome.traces and r.scenario_name == s.name]
            plots.tracking_figure(rs, out / f"tracking_{s.name}.png")
            plots.controls_figure(rs, out / f"controls_{s.name}.png")
            plots.gains_figure(rs, out / f"gains_{s.name}.png")
            curves, events, n_seeds = window_curves(plan, outcome.records, s.name)
            plots.windowed_curves_figure(curves, events, n_seeds, s.name, out / f"rmse_windows_{s.name}.png")
            if s.wind is not None:
                plots.wind_figure(rs[0], out / f"wind_{s.name}.png")


def _report_sweep(console, plan, outcome, args, out) -> None:
    from rich.table import Table

    from offboard import compare as cmp
    from offboard.study.report import rows_of

    attr, values = cmp.SWEEPS[args.sweep]
    rows = rows_of(plan, outcome.records)
    cmp.write_metrics_csv(out / f"sweep_{args.sweep}.csv", rows, extra=("param",))
    md = []
    for scen in dict.fromkeys(r["scenario"] for r in rows):
        stats = {}
        for v in values:
            sub = [dict(row, controller=str(v)) for row in rows
                   if row["scenario"] == scen and row["param"] == f"{args.sweep}={v}"]
            agg = cmp.aggregate(sub)
            for ch in ("roll", "pitch", "yaw", "z"):
                stats[(v, ch)] = agg[(scen, str(v), ch, "rmse")]
        t = Table(title=f"FQL-SNI RMSE against {attr} [{scen}, {args.seeds} seed(s)]")
        t.add_column(attr, justify="right")
        for ch in ("roll", "pitch", "yaw", "z"):
            t.add_column(f"RMSE {ch}", justify="right")
        md += [f"**{scen}**, FQL-SNI RMSE against {attr} ({args.seeds} seed(s), mean ± std)\n",
               f"| {attr} | roll [rad] | pitch [rad] | yaw [rad] | z [m] |", "|---:|---:|---:|---:|---:|"]
        for v in values:
            cells = [stats[(v, ch)].text(4) for ch in ("roll", "pitch", "yaw", "z")]
            t.add_row(str(v), *cells)
            md.append(f"| {v} | " + " | ".join(cells) + " |")
        md.append("")
        console.print(t)
        if not args.no_plots:
            from offboard.comparison_plots import sweep_figure

            sweep_figure(list(values), stats, attr, out / f"sweep_{args.sweep}_{scen}.png")
    (out / f"sweep_{args.sweep}.md").write_text("\n".join(md))
