"""Figures of ``fqlsni compare`` (PNG, matplotlib Agg): like the paper's Figs. of tracking,
control signals, wind profile, input membership functions and the sensitivity sweeps."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from offboard.scenario import PAPER_CHANNELS

LABELS = {"fql-sni": "FQL-SNI", "fuzzy-sni": "Fuzzy-SNI", "sni": "SNI", "pid": "PID",
          "fql-stiffness": "FQL-stiffness"}
UNITS = {"roll": "rad", "pitch": "rad", "yaw": "rad", "z": "m (height up)"}


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def tracking_figure(results, path: Path) -> Path:
    """Reference and the four controllers per channel (first seed of each controller)."""
    plt = _plt()
    fig, axes = plt.subplots(4, 1, figsize=(9, 10), sharex=True)
    first = {}
    for r in results:
        first.setdefault(r.controller, r)
    for ax, ch in zip(axes, PAPER_CHANNELS):
        any_r = next(iter(first.values()))
        ax.plot(any_r.t_s, any_r.ref[ch], "k--", lw=1.2, label="reference")
        for kind, r in first.items():
            ax.plot(r.t_s, r.meas[ch], lw=1.0, label=LABELS.get(kind, kind))
        ax.set_ylabel(f"{ch} [{UNITS[ch]}]")
        ax.grid(alpha=0.3)
    axes[0].legend(ncol=5, fontsize=8, loc="upper right")
    axes[-1].set_xlabel("t [s]")
    fig.suptitle(f"Attitude and altitude tracking: {any_r.scenario}")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def controls_figure(results, path: Path) -> Path:
    """U1 (N) and U2..U4 (N m) of the four controllers."""
    plt = _plt()
    names = ("U1 thrust [N]", "U2 roll [N m]", "U3 pitch [N m]", "U4 yaw [N m]")
    fig, axes = plt.subplots(4, 1, figsize=(9, 10), sharex=True)
    first = {}
    for r in results:
        first.setdefault(r.controller, r)
    for i, ax in enumerate(axes):
        for kind, r in first.items():
            ax.plot(r.t_s, r.u[:, i], lw=0.8, label=LABELS.get(kind, kind))
        ax.set_ylabel(names[i])
        ax.grid(alpha=0.3)
    axes[0].legend(ncol=4, fontsize=8)
    axes[-1].set_xlabel("t [s]")
    fig.suptitle(f"Control signals: {next(iter(first.values())).scenario}")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def wind_figure(result, path: Path) -> Path:
    """Wind (NED m/s) seen by the plant in one run, and its magnitude."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(9, 3.5))
    for i, name in enumerate(("north", "east", "down")):
        ax.plot(result.t_s, result.wind[:, i], lw=0.9, label=name)
    ax.plot(result.t_s, np.linalg.norm(result.wind, axis=1), "k", lw=1.0, label="|w|")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("wind [m/s]")
    ax.grid(alpha=0.3)
    ax.legend(ncol=4, fontsize=8)
    ax.set_title(f"Wind gust and turbulence profile ({result.scenario}, seed {result.seed})")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def membership_figure(path: Path, cfg=None) -> Path:
    """The FQL input membership functions over the clipped error range."""
    from offboard.control.fql import SET_NAMES, FQLConfig, memberships

    cfg = cfg or FQLConfig()
    plt = _plt()
    x = np.linspace(-cfg.error_limit, cfg.error_limit, 401)
    m = np.array([memberships(float(v), cfg.centres, cfg.width) for v in x])
    fig, ax = plt.subplots(figsize=(7, 3))
    for i, c in enumerate(cfg.centres):
        ax.plot(x, m[:, i], label=SET_NAMES[i] if i < len(SET_NAMES) else f"set {i}")
    ax.set_xlabel("tracking error e (clipped)")
    ax.set_ylabel("membership")
    ax.grid(alpha=0.3)
    ax.legend(ncol=5, fontsize=8)
    ax.set_title("Input fuzzy membership functions")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def gains_figure(results, path: Path) -> Path:
    """gamma(t) of the adaptive controllers (first seed), per channel."""
    plt = _plt()
    fig, axes = plt.subplots(4, 1, figsize=(9, 8), sharex=True)
    for r in results:
        if r.controller not in ("fql-sni", "fuzzy-sni", "fql-stiffness") or r.seed != results[0].seed:
            continue
        for ax, ch in zip(axes, PAPER_CHANNELS):
            ax.plot(r.t_s, r.gains[ch][:, 0], lw=0.8, label=LABELS[r.controller])
            ax.set_ylabel(f"gamma {ch}")
            ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    axes[-1].set_xlabel("t [s]")
    fig.suptitle("Adapted SNI gain gamma")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def sweep_figure(values, stats: dict, name: str, path: Path) -> Path:
    """RMSE per channel against the swept FQL parameter (mean +/- std over seeds)."""
    plt = _plt()
    fig, axes = plt.subplots(1, 4, figsize=(13, 3.2))
    for ax, ch in zip(axes, PAPER_CHANNELS):
        mean = [stats[(v, ch)].mean for v in values]
        std = [stats[(v, ch)].std for v in values]
        ax.errorbar(values, mean, yerr=std, marker="o", capsize=3)
        ax.set_title(ch)
        ax.set_xlabel(name)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("RMSE")
    fig.suptitle(f"FQL-SNI RMSE against {name}")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def windowed_rmse_figure(results, path: Path, window_s: float = 2.0) -> Path:
    """RMSE in consecutive 2 s windows against time, mean over seeds, for the fixed SNI and
    each learner (PID left out), per channel; the scenario's plant events as vertical lines."""
    from offboard.metrics import tracking_error
    from offboard.statistics import windowed_rmse

    curves: dict = {}
    for r in results:
        for ch in PAPER_CHANNELS:
            e = tracking_error(r.ref[ch], r.meas[ch], wrap=(ch == "yaw"))
            c, v = windowed_rmse(r.t_s, e, window_s)
            curves.setdefault(r.controller, {}).setdefault(ch, []).append((c, v))
    mean = {k: {ch: (cv[0][0], np.nanmean(np.vstack([v for _, v in cv]), axis=0)) for ch, cv in chans.items()}
            for k, chans in curves.items()}
    return windowed_curves_figure(mean, [t for t, _ in results[0].events], len({r.seed for r in results}),
                                  results[0].scenario, path, window_s)


def windowed_curves_figure(curves: dict, events_s, n_seeds: int, scenario: str, path: Path,
                           window_s: float = 2.0) -> Path:
    """The windowed-RMSE figure from {controller: {channel: (window centres s, mean RMSE)}}."""
    plt = _plt()
    fig, axes = plt.subplots(4, 1, figsize=(9, 9), sharex=True)
    kinds = [k for k in curves if k != "pid"]
    for ax, ch in zip(axes, PAPER_CHANNELS):
        for kind in kinds:
            if ch in curves[kind]:
                c, v = curves[kind][ch]
                ax.plot(c, v, marker="o", ms=3, lw=1.0, label=LABELS.get(kind, kind))
        for t_ev in events_s:
            ax.axvline(t_ev, color="k", ls=":", lw=0.8)
        ax.set_ylabel(f"RMSE {ch} [{UNITS[ch]}]")
        ax.grid(alpha=0.3)
    axes[0].legend(ncol=4, fontsize=8)
    axes[-1].set_xlabel(f"t [s] (window centre, {window_s:g} s windows; dotted: plant events)")
    fig.suptitle(f"Windowed RMSE, mean over {n_seeds} seed(s): {scenario}")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
