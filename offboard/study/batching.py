"""Group a study's runs into Dask tasks (guided self-scheduling): each task about
``batch_s`` of work while much remains, then smaller, down to one run a task for the last
runs, so that every worker has ~``tasks_per_worker`` tasks of what is left and none idles
long at the end. Tasks are handed out in order, the large ones first."""

from __future__ import annotations

import math

# wall seconds of one core per simulated second of a run (a 20 s run ~0.17 s on a 2020s x86
# core: the five controllers' mean); only the batch sizes depend on it, no result does
COST_S_PER_SIM_S = 0.0085


def run_cost_s(slim) -> float:
    """Expected wall time of one run (from its simulated duration)."""
    return COST_S_PER_SIM_S * slim.duration_s


def batches(slims: list, workers: int, tasks_per_worker: int = 4, batch_s: float = 1.5) -> list[list]:
    """Consecutive groups of ``slims`` (plan order kept), each of cost
    min(batch_s, remaining / (workers x tasks_per_worker)), at least one run."""
    costs = [max(run_cost_s(s), 1e-6) for s in slims]
    remaining = math.fsum(costs)
    share = max(1, int(workers)) * max(1, int(tasks_per_worker))
    out, i = [], 0
    while i < len(slims):
        target = min(batch_s, remaining / share)
        j, acc = i + 1, costs[i]
        while j < len(slims) and acc + costs[j] <= target:
            acc += costs[j]
            j += 1
        out.append(slims[i:j])
        remaining -= acc
        i = j
    return out
