"""Cost and result of the issue-13 comparison: `fqlsni compare --scenario all --seeds N`
(seven scenarios x five controllers, paired seeds) timed on this machine, then the
fql-stiffness ablations (each design choice switched off) on the same seeds.

    nice -n 10 python benchmarks/bench_compare.py [--seeds 20] [--out runs/compare20] [--part all]

``--part comparison`` / ``--part ablations`` run one half (on a shared machine, two shorter jobs).

Prints the wall time of the whole comparison (with figures) and writes DIR/paired.md,
DIR/metrics.csv and, per ablation, DIR/ablation-NAME/paired.md. Not a test: it takes minutes.
"""

from __future__ import annotations

import argparse
import time

from offboard.cli import main
from offboard.commands.compare import ALL_SCENARIOS

ABLATIONS = {
    "no-kappa": ["adapt_kappa=false"],
    "no-gamma": ["adapt_gamma=false"],
    "no-prior": ["prior=false"],
    "no-learning": ["eta=0"],
    "one-step-reward": ["windowed_reward=false"],
}


def timed(argv: list[str]) -> float:
    t0 = time.perf_counter()
    rc = main(argv)
    if rc != 0:
        raise SystemExit(f"`fqlsni {' '.join(argv)}` exited {rc}")
    return time.perf_counter() - t0


def run() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--out", default="runs/compare20")
    ap.add_argument("--processes", type=int, default=2)
    ap.add_argument("--part", choices=("all", "comparison", "ablations"), default="all")
    ap.add_argument("--no-ablations", action="store_true", help="the same as --part comparison")
    a = ap.parse_args()
    part = "comparison" if a.no_ablations else a.part
    common = ["--seeds", str(a.seeds), "--processes", str(a.processes)]
    lines = []
    if part != "ablations":
        wall = timed(["compare", "--scenario", "all", "--out", a.out, *common])
        n = len(ALL_SCENARIOS)
        lines.append(f"full comparison: {n} scenarios x 5 controllers x {a.seeds} seeds = {5 * n * a.seeds} runs, "
                     f"{wall:.1f} s wall with figures ({a.processes} processes)")
    if part != "comparison":
        for name, opts in ABLATIONS.items():
            argv = ["compare", "--scenario", "all", "--controllers", "sni,fql-stiffness", "--no-plots",
                    "--out", f"{a.out}/ablation-{name}", *common]
            for o in opts:
                argv += ["--stiffness", o]
            lines.append(f"ablation {name}: {timed(argv):.1f} s wall -> {a.out}/ablation-{name}/paired.md")
    print("\n".join(lines))


if __name__ == "__main__":
    run()
