"""Single-run throughput (runs/s per core) of the comparison loop, before and after the
issue-14 speed-up, in ONE process on the same machine (issue 14).

    nice -n 10 python benchmarks/bench_throughput.py [--before d5bfdef] [--rounds 3]

"Before" is ``offboard/compare.py`` and ``simulator/wind.py`` (its WindField, whose Dryden
filters were designed anew for every run) as committed at ``--before`` (loaded from git as
second modules; everything else they import is shared), "after" the working tree's. Each round
flies the five controllers on the 20 s disturbed scenario once with each version,
alternating, so drift of the machine hits both alike; the metrics of both must be
bit-identical (the speed-up changes no number). Prints runs/s per core and the ratio.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
import types
from pathlib import Path

from offboard import compare as after
from offboard.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]


def load_module(rev: str, path: str, name: str) -> types.ModuleType:
    """The module at ``path`` as committed at ``rev``, as a new module ``name``."""
    src = subprocess.check_output(["git", "-C", str(ROOT), "show", f"{rev}:{path}"], text=True)
    mod = types.ModuleType(name)
    mod.__file__ = f"{rev}:{path}"
    sys.modules[mod.__name__] = mod  # dataclasses look their module up
    exec(compile(src, mod.__file__, "exec"), mod.__dict__)
    return mod


def load_before(rev: str) -> types.ModuleType:
    """compare.py at ``rev`` flying the WindField of wind.py at ``rev``."""
    mod = load_module(rev, "offboard/compare.py", "compare_before")
    mod.WindField = load_module(rev, "simulator/wind.py", "wind_before").WindField
    return mod


def fly_all(mod, scenario, seed: int) -> tuple[float, list]:
    t0 = time.perf_counter()
    metrics = [mod.run_scenario(scenario, k, seed).metrics for k in after.CONTROLLERS]
    return time.perf_counter() - t0, metrics


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--before", default="d5bfdef", help="git revision of the 'before' compare.py")
    ap.add_argument("--rounds", type=int, default=3)
    a = ap.parse_args()
    before = load_before(a.before)
    s = load_scenario("disturbed")
    for mod in (before, after):
        fly_all(mod, s.with_duration(0.2), 0)  # warm: numba cache, imports, gains
    t_b = t_a = 0.0
    for r in range(a.rounds):
        tb, mb = fly_all(before, s, r)
        ta, ma = fly_all(after, s, r)
        if mb != ma:
            raise SystemExit(f"round {r}: metrics differ between before and after")
        t_b += tb
        t_a += ta
    n = a.rounds * len(after.CONTROLLERS)
    rb, ra = n / t_b, n / t_a
    print(f"20 s disturbed runs, 5 controllers x {a.rounds} seeds, 1 process (one core), metrics bit-identical")
    print(f"before ({a.before}): {rb:.3f} runs/s per core ({1e3 / rb:.0f} ms a run)")
    print(f"after (working tree): {ra:.3f} runs/s per core ({1e3 / ra:.0f} ms a run)")
    print(f"ratio after/before: {ra / rb:.2f}")


if __name__ == "__main__":
    main()
