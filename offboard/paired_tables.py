"""The paired comparison of ``fqlsni compare`` as Markdown (``DIR/paired.md``): per scenario,
RMSE mean ± 95 % CI of every controller, each adaptive controller's paired difference to
the fixed SNI (Wilcoxon signed-rank p, ``offboard.statistics``), the hit channels and the
learner diagnostics. Units in every table."""

from __future__ import annotations

import math

import numpy as np

from offboard import statistics as st

CHANNEL_UNITS = {"roll": "rad", "pitch": "rad", "yaw": "rad", "z": "m"}
CHANNELS = ("roll", "pitch", "yaw", "z")


def _present(rows, scenario):
    return list(dict.fromkeys(r["controller"] for r in rows if r["scenario"] == scenario))


def paired_markdown(rows: list[dict], scenarios, labels: dict, reference: str = "sni",
                    adaptive=("fql-sni", "fuzzy-sni", "fql-stiffness")) -> str:
    """All scenarios' tables (see the module docstring)."""
    have_nominal = any(r["scenario"] == "nominal" for r in rows)
    n_seeds = len({r["seed"] for r in rows})
    out = [f"Paired design: every controller flies the same {n_seeds} seed(s) (same wind per seed). "
           f"Cells: mean ± half-width of the 95 % t interval. Δ: mean paired difference to the fixed "
           f"SNI (relative change of the means), p: two-sided Wilcoxon signed-rank; **bold** where "
           f"p < {st.ALPHA:g}.\n"]
    for sc in scenarios:
        kinds = _present(rows, sc)
        adapt = [k for k in adaptive if k in kinds and reference in kinds]
        hits = st.hit_channels(rows, sc, CHANNELS) if have_nominal and sc != "nominal" else {}
        hit_text = ", ".join(f"{c} ({v:.2f}x)" for c, v in hits.items()) or "none"
        out.append(f"**{sc}**: RMSE ({n_seeds} seeds); hit channels (fixed SNI >= {st.HIT_FACTOR:g} x its "
                   f"nominal RMSE): {hit_text if have_nominal else 'n/a (nominal not run)'}\n")
        head = "| channel | " + " | ".join(labels.get(k, k) for k in kinds)
        head += "".join(f" | Δ {labels.get(k, k)} vs SNI | p" for k in adapt) + " | units |"
        out += [head, "|---|" + "---:|" * (len(kinds) + 2 * len(adapt)) + "---|"]
        for ch in CHANNELS:
            cells = [st.mean_ci(list(st.by_seed(rows, sc, k, ch).values())).text() for k in kinds]
            for k in adapt:
                pr = st.paired_cell(rows, sc, k, reference, ch)
                d = f"{pr.diff.text(2)} ({100 * pr.rel_change:+.1f} %)"
                p = f"{pr.p_value:.2g}"
                if pr.significant:
                    d, p = f"**{d}**", f"**{p}**"
                cells += [d, p]
            mark = " (hit)" if ch in hits else ""
            out.append(f"| {ch}{mark} | " + " | ".join(cells) + f" | {CHANNEL_UNITS[ch]} |")
        out.append("")
        out += diagnostics_markdown(rows, sc, [k for k in kinds if k in adaptive or k == reference], labels)
    return "\n".join(out)


def diagnostics_markdown(rows: list[dict], scenario: str, kinds, labels: dict) -> list[str]:
    """Learner diagnostics per controller and channel: final kappa / kappa0 is not known here,
    so the final gains are given as means over seeds, with projections and violations summed."""
    out = [f"Learner diagnostics, {scenario} (means over seeds; projections and guard violations summed; "
           "gamma and kappa in rad/s^2 per rad (z: per m), tau in s; mean |action|: fql-sni in % of "
           "gamma0, fql-stiffness in [0, 1] of its rate)\n",
           "| controller | channel | gamma final | tau final s | kappa final | projections | guard violations "
           "| mean abs action |", "|---|---|---:|---:|---:|---:|---:|---:|"]
    for k in kinds:
        for ch in CHANNELS:
            sel = [r for r in rows if r["scenario"] == scenario and r["controller"] == k and r["channel"] == ch]
            if not sel:
                continue

            def m(key):
                a = np.asarray([r.get(key, math.nan) for r in sel], dtype=float)
                return float(np.nanmean(a)) if np.any(np.isfinite(a)) else math.nan

            def s(key):
                a = np.asarray([r.get(key, math.nan) for r in sel], dtype=float)
                return int(np.nansum(a)) if np.any(np.isfinite(a)) else "n/a"

            out.append(f"| {labels.get(k, k)} | {ch} | {m('gamma_final'):.4g} | {m('tau_final_s'):.4g} | "
                       f"{m('kappa_final'):.4g} | {s('projections')} | {s('guard_violations')} | "
                       f"{m('mean_abs_action'):.3g} |")
    out.append("")
    return out
