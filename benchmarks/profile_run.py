"""Where the time of one 20 s disturbed run goes: plant, wind, controllers, FL + mixer,
measurement, per-run setup
(wind filters, controllers) and metrics, bookkeeping (issue 14).

    nice -n 10 python benchmarks/profile_run.py [--controllers all] [--repeats 3]

Each component's entry point is wrapped with a ``perf_counter`` timer at class level (no
profiler: cProfile inflates pure-Python calls several-fold); the remainder of the run's wall
time is the loop's own bookkeeping (records, gains, divergence check). The wrappers cost
about 0.2 us a call, which the bookkeeping line absorbs. Prints one row per controller and
the share of the whole five-controller study.
"""

from __future__ import annotations

import argparse
import time
from collections import defaultdict

from offboard import compare as cmp
from offboard.control.feedback_linearisation import FeedbackLinearisation
from offboard.control.fql_sni import FQLSNIController
from offboard.control.fql_stiffness import StiffnessFQLController
from offboard.control.fuzzy_sni import FuzzySNIController
from offboard.control.pid import PIDController
from offboard.control.sni import SNIController
from offboard.scenario import load_scenario
from simulator.mixer import Mixer
from simulator.plant import Quadrotor
from simulator.wind import WindField

# component -> (class, method) whose calls are timed; nested calls are charged to the outermost
PARTS = {
    "plant": [(Quadrotor, "step")],
    "wind": [(WindField, "at")],
    "controllers": [(c, "update") for c in (FQLSNIController, StiffnessFQLController, FuzzySNIController,
                                            PIDController, SNIController)],
    "FL + mixer": [(FeedbackLinearisation, "wrench"), (FeedbackLinearisation, "wrench_exact"),
                   (Mixer, "rotor_speeds_for")],
    "measurement": [(cmp.PaperLoop, "measure")],
    "setup": [(WindField, "__init__"), (cmp, "make_channel_controller"), (cmp.PaperLoop, "__init__")],
    "metrics": [(cmp, "run_metrics"), (cmp, "learner_diagnostics")],
}
ACC: dict[str, float] = defaultdict(float)
_DEPTH = [0]


def _wrap(part: str, owner, name: str) -> None:
    """Time the calls of ``owner.name`` (a class's method or a module's function)."""
    orig = getattr(owner, name)

    def timed(*a, **k):
        if _DEPTH[0]:
            return orig(*a, **k)
        _DEPTH[0] += 1
        t0 = time.perf_counter()
        try:
            return orig(*a, **k)
        finally:
            ACC[part] += time.perf_counter() - t0
            _DEPTH[0] -= 1

    setattr(owner, name, timed)


def profile(kind: str, repeats: int, duration_s: float) -> dict[str, float]:
    s = load_scenario("disturbed").with_duration(duration_s)
    cmp.run_scenario(s.with_duration(0.2), kind, 0)  # warm (numba cache, imports)
    ACC.clear()
    t0 = time.perf_counter()
    for r in range(repeats):
        cmp.run_scenario(s, kind, r)
    wall = (time.perf_counter() - t0) / repeats
    out = {p: ACC[p] / repeats for p in PARTS}
    out["bookkeeping"] = wall - sum(out.values())
    out["wall"] = wall
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--controllers", default="all")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--duration", type=float, default=20.0)
    a = ap.parse_args()
    for part, targets in PARTS.items():
        for cls, name in targets:
            _wrap(part, cls, name)
    kinds = cmp.CONTROLLERS if a.controllers == "all" else tuple(a.controllers.split(","))
    cols = list(PARTS) + ["bookkeeping"]
    print(f"one {a.duration:g} s disturbed run, mean of {a.repeats}; ms per run (share)")
    print(f"{'controller':14s} {'wall ms':>8s} " + " ".join(f"{c:>16s}" for c in cols))
    total = defaultdict(float)
    for kind in kinds:
        r = profile(kind, a.repeats, a.duration)
        for k, v in r.items():
            total[k] += v
        print(f"{kind:14s} {1e3 * r['wall']:8.1f} " + " ".join(
            f"{1e3 * r[c]:8.1f} ({100 * r[c] / r['wall']:4.1f} %)" for c in cols))
    print(f"{'all (sum)':14s} {1e3 * total['wall']:8.1f} " + " ".join(
        f"{1e3 * total[c]:8.1f} ({100 * total[c] / total['wall']:4.1f} %)" for c in cols))


if __name__ == "__main__":
    main()
