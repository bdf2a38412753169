"""Scaling of the study runner on this machine (issue 14): runs/s with 1 and 2 local worker
processes and a 2-worker Dask LocalCluster (batched tasks, and one run a task for
comparison), the efficiency at 2 workers, the per-run overhead of each path, and the
extrapolated wall time of a 10,000-run study.

    nice -n 10 python benchmarks/bench_scale.py [--runs 200] [--duration 20]

The runs: the disturbed scenario, the five controllers in turn, seeds 0.. (the comparison's
mix). A run's own cost is its ``wall_s`` in the record (measured inside the worker); the
overhead of a path is ``wall x workers / runs - mean run cost`` (dispatch, pickling,
result transport, the record written by the driver, the idle tail at the end). The Dask
cluster is started before the clock (its start is a one-off, reported apart). Run it alone
on the machine; the load average before and after is printed.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from offboard.compare import CONTROLLERS
from offboard.scenario import load_scenario
from offboard.study.executors import DaskExecutor, LocalExecutor, dask_executor
from offboard.study.plan import make_run
from offboard.study.runner import run_study


def _spin(n: int) -> float:
    t0 = time.perf_counter()
    x = 0
    for i in range(n):
        x += i * i % 7
    return time.perf_counter() - t0


def machine_ceiling(n: int = 4_000_000) -> float:
    """Efficiency of 2 processes of a fixed pure-Python loop against one alone: what the
    machine (and whatever else runs on it) allows any 2-worker path."""
    import multiprocessing as mp

    alone = min(_spin(n) for _ in range(2))
    with mp.get_context("fork").Pool(2) as pool:
        both = max(pool.map(_spin, [n, n]))
    return alone / both


def timed(plan, executor, out: Path) -> tuple[float, float]:
    """(wall s, mean run cost s measured in the workers)."""
    t0 = time.perf_counter()
    outcome = run_study(plan, out, executor, progress=False)
    wall = time.perf_counter() - t0
    return wall, sum(r["wall_s"] for r in outcome.records.values()) / len(outcome.records)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=200)
    ap.add_argument("--rounds", type=int, default=4, help="the paths take turns on slices of the runs")
    ap.add_argument("--duration", type=float, default=20.0)
    a = ap.parse_args()
    load_before = Path("/proc/loadavg").read_text().split()[:3]
    s = load_scenario("disturbed")
    plan = [make_run(s, CONTROLLERS[i % 5], i // 5, {}, None, "paper", a.duration) for i in range(a.runs)]
    tmp = Path(tempfile.mkdtemp(prefix="bench_scale_"))
    run_study(plan[:5], tmp / "warm", LocalExecutor(1), progress=False)  # numba cache, imports
    t0 = time.perf_counter()
    dex = dask_executor(local_workers=2)
    start_s = time.perf_counter() - t0
    dex1 = DaskExecutor(dex.client, batch_s=0.0)  # one run a task: a Dask task's cost without batching
    paths = {"local-1": (1, LocalExecutor(1)), "local-2": (2, LocalExecutor(2)), "dask-2": (2, dex),
             "dask-2/1": (2, dex1)}
    res = {name: [w, 0.0, 0.0] for name, (w, _) in paths.items()}  # workers, wall s, summed run cost s
    ceiling = []
    try:
        run_study(plan[:2], tmp / "dwarm", dex, progress=False)  # workers import and warm up
        for r in range(a.rounds):  # taking turns: drift of the machine's load hits every path alike
            part = plan[r::a.rounds]
            ceiling.append(machine_ceiling())
            for name, (w, ex) in paths.items():
                wall, cost = timed(part, ex, tmp / f"{name.replace('/', '_')}-{r}")
                res[name][1] += wall
                res[name][2] += cost * len(part)
    finally:
        dex.close()
    n = len(plan)
    rate1 = n / res["local-1"][1]
    print(f"{n} runs of the {a.duration:g} s disturbed scenario (five controllers in turn), {a.rounds} rounds")
    print(f"load average before: {' '.join(load_before)}, after: "
          f"{' '.join(Path('/proc/loadavg').read_text().split()[:3])}")
    print(f"machine ceiling per round (2 processes of a pure-Python loop vs 1): "
          f"{' '.join(f'{c:.2f}' for c in ceiling)}")
    print(f"{'path':8s} {'workers':>7s} {'wall s':>7s} {'runs/s':>7s} {'efficiency':>10s} {'run cost ms':>11s} "
          f"{'overhead ms/run':>15s} {'overhead %':>10s}")
    for name, (w, wall, cost_sum) in res.items():
        rate, cost = n / wall, cost_sum / n
        over = wall * w / n - cost
        print(f"{name:8s} {w:7d} {wall:7.2f} {rate:7.3f} {rate / (w * rate1):10.3f} {1e3 * cost:11.1f} "
              f"{1e3 * over:15.1f} {100 * over / cost:10.1f}")
    print(f"Dask LocalCluster start (2 workers): {start_s:.1f} s, once per study")
    one_machine_h = 10_000 / (n / res["local-2"][1]) / 3600
    w, wall, _ = res["dask-2"]
    per_core = wall * w / n  # s of one core per run on the Dask path, overhead included
    print(f"10,000-run study: this 2-core machine {one_machine_h:.2f} h (local-2 rate); a 64-core cluster "
          f"{10_000 * per_core / 64 / 60:.1f} min (+ its start) at the Dask path's {1e3 * per_core:.0f} ms "
          f"of one core a run, if the efficiency holds at 64 workers")


if __name__ == "__main__":
    main()
