"""A study's tables from its records: per run and channel rows (the layout of compare's
metrics.csv), and per grid point, scenario, controller and channel the mean with its 95 % CI
of each reported metric and the paired Wilcoxon test against the reference controller
(offboard.statistics); the windowed-RMSE curves of the figures."""

from __future__ import annotations

import json
import math

import numpy as np

from offboard.compare import DIAGNOSTIC_COLUMNS, METRICS, write_metrics_csv
from offboard.scenario import PAPER_CHANNELS
from offboard import statistics as st
from offboard.study.plan import RunSpec

CHANNEL_UNITS = {"roll": "rad", "pitch": "rad", "yaw": "rad", "z": "m"}
U_UNITS = {"z": "N", "roll": "N m", "pitch": "N m", "yaw": "N m"}


def metric_unit(metric: str, channel: str) -> str:
    return {"settling_s": "s", "tv": U_UNITS[channel]}.get(metric, CHANNEL_UNITS[channel])


def rows_of(plan: list[RunSpec], records: dict[str, dict]) -> list[dict]:
    """One row per planned run and channel (compare's metrics.csv columns, plus tag/params)."""
    rows = []
    for spec in plan:
        rec = records[spec.key]
        for ch in PAPER_CHANNELS:
            row = {"scenario": rec["scenario"], "controller": spec.controller, "channel": ch, "seed": spec.seed,
                   "param": spec.tag, "params": json.dumps(spec.params, sort_keys=True)}
            for m in METRICS + DIAGNOSTIC_COLUMNS:
                row[m] = rec[f"{ch}.{m}"]
            for k, v in spec.params.items():
                row[k] = v
            rows.append(row)
    return rows


def summary_markdown(rows: list[dict], metrics, reference: str, tags) -> str:
    """Mean ± 95 % CI per (grid point, scenario, controller, channel, metric) and the paired
    difference to ``reference`` with its Wilcoxon p (bold where p < offboard.statistics.ALPHA)."""
    out = [f"Cells: mean ± half-width of the 95 % t interval over seeds; Δ: mean paired difference to "
           f"{reference} (same seeds), p: two-sided Wilcoxon signed-rank, **bold** where p < {st.ALPHA:g}.\n"]
    for tag in tags:
        sub_t = [r for r in rows if r["param"] == tag]
        for sc in dict.fromkeys(r["scenario"] for r in sub_t):
            sub = [r for r in sub_t if r["scenario"] == sc]
            kinds = list(dict.fromkeys(r["controller"] for r in sub))
            others = [k for k in kinds if k != reference] if reference in kinds else []
            n = len({r["seed"] for r in sub})
            out.append(f"**{sc}**{' [' + tag + ']' if tag else ''} ({n} seed(s))\n")
            head = "| channel | metric | " + " | ".join(kinds) + "".join(f" | Δ {k} vs {reference} | p" for k in others)
            out += [head + " | units |", "|---|---|" + "---:|" * (len(kinds) + 2 * len(others)) + "---|"]
            for ch in PAPER_CHANNELS:
                for m in metrics:
                    cells = [st.mean_ci(list(st.by_seed(sub, sc, k, ch, m).values())).text() for k in kinds]
                    for k in others:
                        pr = st.paired_cell(sub, sc, k, reference, ch, m)
                        d, p = pr.diff.text(2), (f"{pr.p_value:.2g}" if math.isfinite(pr.p_value) else "n/a")
                        if pr.significant:
                            d, p = f"**{d}**", f"**{p}**"
                        cells += [d, p]
                    out.append(f"| {ch} | {m} | " + " | ".join(cells) + f" | {metric_unit(m, ch)} |")
            out.append("")
    return "\n".join(out)


def write_rows_csv(path, rows: list[dict], grid_keys=()) -> None:
    """compare's metrics.csv columns, then tv, the diagnostics, the tag and the grid values."""
    write_metrics_csv(path, rows, extra=("tv",) + DIAGNOSTIC_COLUMNS + ("param",) + tuple(grid_keys))


def window_curves(plan: list[RunSpec], records: dict[str, dict], scenario: str):
    """{controller: {channel: (window centres s, mean RMSE over seeds)}}, event times, seeds."""
    acc: dict[str, dict[str, list]] = {}
    t, events, seeds = np.zeros(0), [], set()
    for spec in plan:
        rec = records[spec.key]
        if rec["scenario"] != scenario:
            continue
        w = json.loads(rec["windows"])
        t, events = np.asarray(w["t_s"]), w["events_s"]
        seeds.add(spec.seed)
        for ch in PAPER_CHANNELS:
            acc.setdefault(spec.controller, {}).setdefault(ch, []).append(w[ch])
    curves = {}
    for kind, chans in acc.items():
        curves[kind] = {}
        for ch, vals in chans.items():
            n = min(len(v) for v in vals)
            curves[kind][ch] = (t[:n], np.nanmean(np.vstack([v[:n] for v in vals]), axis=0))
    return curves, events, len(seeds)
