"""Cost and result of the issue-13 comparison: `fqlsni compare --scenario all --seeds N`
(seven scenarios x five controllers, paired seeds) timed on this machine, then the
fql-stiffness ablations (each design choice switched off) on the same seeds, then the
reference "fixed SNI + the FL mass estimate" (what the estimate alone gives, without learning).

    nice -n 10 python benchmarks/bench_compare.py [--seeds 20] [--out runs/compare20] [--part all]

``--part comparison`` / ``ablations`` / ``reference`` run one part (on a shared machine, shorter jobs).

Prints the wall time of the whole comparison (with figures) and writes DIR/paired.md,
DIR/metrics.csv, per ablation DIR/ablation-NAME/paired.md, and DIR/reference-hover-model.md
(fixed SNI with and without the estimate against fql-stiffness, Wilcoxon over the seeds).
Not a test: it takes minutes.
"""

from __future__ import annotations

import argparse
import time
from multiprocessing import Pool
from pathlib import Path

from offboard.cli import main
from offboard.commands.compare import ALL_SCENARIOS
from offboard.compare import run_scenario
from offboard.scenario import PAPER_CHANNELS, load_scenario
from offboard.statistics import paired_test

ABLATIONS = {
    "no-kappa": ["adapt_kappa=false"],
    "no-gamma": ["adapt_gamma=false"],
    "no-prior": ["prior=false"],
    "no-learning": ["eta=0"],
    "one-step-reward": ["windowed_reward=false"],
    "no-hover-model": ["adapt_hover=false"],
}
REFERENCE = (("sni", False), ("sni", True), ("fql-stiffness", True))  # (kind, FL mass estimate)


def _reference_run(job: tuple[str, str, bool, int]) -> tuple[tuple[str, str, bool, int], dict[str, float]]:
    name, kind, hover, seed = job
    res = run_scenario(load_scenario(name), kind, seed, hover_model=hover)
    return job, {ch: res.metrics[ch]["rmse"] for ch in PAPER_CHANNELS}


def reference(seeds: int, processes: int, out: str) -> str:
    """RMSE of the fixed SNI with the estimate against the fixed SNI and against fql-stiffness."""
    jobs = [(n, k, h, s) for n in ALL_SCENARIOS for k, h in REFERENCE for s in range(seeds)]
    with Pool(processes) as pool:
        got = dict(pool.map(_reference_run, jobs, chunksize=4))
    lines = ["| scenario | channel | SNI | SNI + estimate | vs SNI | p | FQL-stiffness | vs SNI + estimate | p |",
             "|---|---|---:|---:|---:|---:|---:|---:|---:|"]
    for n in ALL_SCENARIOS:
        for ch in PAPER_CHANNELS:
            col = {kh: [got[(n, *kh, s)][ch] for s in range(seeds)] for kh in REFERENCE}
            fixed, est, learner = (col[kh] for kh in REFERENCE)
            a, b = paired_test(est, fixed), paired_test(learner, est)
            lines.append(f"| {n} | {ch} | {sum(fixed) / seeds:.3g} | {sum(est) / seeds:.3g} | {100 * a.rel_change:+.1f} % "
                         f"| {a.p_value:.2g} | {sum(learner) / seeds:.3g} | {100 * b.rel_change:+.1f} % | {b.p_value:.2g} |")
    text = "\n".join(lines) + "\n"
    Path(out).mkdir(parents=True, exist_ok=True)
    (Path(out) / "reference-hover-model.md").write_text(text)
    return text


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
    ap.add_argument("--part", choices=("all", "comparison", "ablations", "reference"), default="all")
    ap.add_argument("--no-ablations", action="store_true", help="the same as --part comparison")
    a = ap.parse_args()
    part = "comparison" if a.no_ablations else a.part
    common = ["--seeds", str(a.seeds), "--processes", str(a.processes)]
    lines = []
    if part in ("all", "comparison"):
        wall = timed(["compare", "--scenario", "all", "--out", a.out, *common])
        n = len(ALL_SCENARIOS)
        lines.append(f"full comparison: {n} scenarios x 5 controllers x {a.seeds} seeds = {5 * n * a.seeds} runs, "
                     f"{wall:.1f} s wall with figures ({a.processes} processes)")
    if part in ("all", "ablations"):
        for name, opts in ABLATIONS.items():
            argv = ["compare", "--scenario", "all", "--controllers", "sni,fql-stiffness", "--no-plots",
                    "--out", f"{a.out}/ablation-{name}", *common]
            for o in opts:
                argv += ["--stiffness", o]
            lines.append(f"ablation {name}: {timed(argv):.1f} s wall -> {a.out}/ablation-{name}/paired.md")
    if part in ("all", "reference"):
        t0 = time.perf_counter()
        table = reference(a.seeds, a.processes, a.out)
        lines.append(f"reference (fixed SNI + FL mass estimate): {time.perf_counter() - t0:.1f} s wall -> "
                     f"{a.out}/reference-hover-model.md\n{table}")
    print("\n".join(lines))


if __name__ == "__main__":
    run()
