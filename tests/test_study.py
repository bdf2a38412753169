"""The study runner (issue 14): resume repeats no run and loses none, identical records on
1 process, 2 processes and a Dask cluster (batched tasks), a Dask batch streams each record
as its run finishes, a killed Dask worker's run is flown again, the batches shrink to single
runs at the end, and a malformed study file gets an error naming the key. One Dask
LocalCluster for the module."""

import csv
import math
import os
import signal
import time

import pytest

from offboard.cli import main
from offboard.scenario import load_scenario
from offboard.study.batching import COST_S_PER_SIM_S, batches
from offboard.study.execute import pack
from offboard.study.executors import DaskExecutor, LocalExecutor
from offboard.study.plan import make_run, plan_study
from offboard.study.runner import run_study
from offboard.study.spec import parse_study
from offboard.study.store import COLUMNS

distributed = pytest.importorskip("distributed")  # in the test extra; skipped only without it

VOLATILE = {"wall_s", "worker"}  # where and how fast a run went: not part of its result


def numbers(records: dict) -> dict:
    """Records without the volatile columns, floats by repr (NaN-safe, bit-exact)."""
    return {k: {c: (repr(v) if isinstance(v, float) else v) for c, v in r.items() if c not in VOLATILE}
            for k, r in records.items()}


def small_plan(duration_s: float = 1.0, seeds=(0, 1, 2)) -> list:
    s = load_scenario("disturbed")
    return [make_run(s, c, seed, {}, None, "paper", duration_s) for c in ("fql-sni", "sni") for seed in seeds]


def stored_lines(out) -> list[dict]:
    with open(out / "runs.csv") as fh:
        return list(csv.DictReader(fh))


@pytest.fixture(scope="module")
def dask_client():
    cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None)
    client = distributed.Client(cluster)
    yield client
    client.close()
    cluster.close()


@pytest.fixture(scope="module")
def reference():
    """The small plan flown in this process: the numbers every executor must reproduce."""
    plan = small_plan()
    return plan, numbers({r.key: rec for r, rec in ((r, _one(r)) for r in plan)})


def _one(spec):
    from offboard.study.execute import run_one

    return run_one(spec)[0]


class Interrupt(Exception):
    pass


def test_resume_repeats_no_run_and_loses_none(tmp_path, reference):
    plan, ref = reference
    out = tmp_path / "study"
    first: list[str] = []

    def stop_after_three(rec):
        first.append(rec["key"])
        if len(first) == 3:
            raise Interrupt  # as Ctrl-C would, after three stored records

    with pytest.raises(Interrupt):
        run_study(plan, out, LocalExecutor(1), on_record=stop_after_three, progress=False)
    with open(out / "runs.csv", "a") as fh:  # a record torn by a kill mid-write
        fh.write(plan[5].key + ",disturbed,sni,2,,{},0,0,0.01")
    second: list[str] = []
    outcome = run_study(plan, out, LocalExecutor(1), resume=True, on_record=lambda r: second.append(r["key"]))
    assert outcome.reused == 3 and outcome.flown == 3
    assert not set(first) & set(second), "a stored run was flown again"
    assert set(first) | set(second) == {r.key for r in plan}
    lines = stored_lines(out)
    assert sorted(line["key"] for line in lines) == sorted(r.key for r in plan)  # each once, torn line gone
    assert numbers(outcome.records) == ref
    again = run_study(plan, out, LocalExecutor(1), resume=True)  # complete: nothing left to fly
    assert again.flown == 0 and numbers(again.records) == ref


def test_records_are_identical_on_one_process_two_processes_and_dask(tmp_path, reference, dask_client):
    plan, ref = reference
    batched = DaskExecutor(dask_client, tasks_per_worker=1)  # batches of 3, 2, 1 runs: batching is exercised
    for name, ex in (("one", LocalExecutor(1)), ("two", LocalExecutor(2)), ("dask", batched)):
        outcome = run_study(plan, tmp_path / name, ex, progress=False)
        assert numbers(outcome.records) == ref, name
        from offboard.study.store import RecordStore

        with RecordStore(tmp_path / name, resume=True) as back:  # and read back from runs.csv
            assert numbers(back.records) == ref, name
    workers = {line["worker"] for line in stored_lines(tmp_path / "dask")}
    assert len(workers) == 2  # both Dask workers flew runs


def test_a_dask_batch_stores_each_record_as_its_run_finishes(tmp_path, dask_client):
    s = load_scenario("disturbed")
    plan = [make_run(s, "sni", seed, {}, None, "paper", 6.0) for seed in range(4)]  # batches: 2, 1, 1 runs
    arrived = {}
    run_study(plan, tmp_path / "b", DaskExecutor(dask_client, tasks_per_worker=1),
              on_record=lambda rec: arrived.setdefault(rec["key"], (time.perf_counter(), rec)), progress=False)
    (t0, first), (t1, second) = arrived[plan[0].key], arrived[plan[1].key]  # the two-run batch
    assert first["worker"] == second["worker"]
    assert t1 - t0 > 0.5 * second["wall_s"]  # the first was stored a run earlier, not with the batch


def test_a_killed_dask_worker_costs_only_its_batch_whose_runs_are_flown_again(tmp_path, dask_client):
    s = load_scenario("disturbed")
    plan = [make_run(s, "fql-sni", seed, {}, None, "paper", 12.0) for seed in range(6)]  # ~0.4 s each
    index = {r.key: i for i, r in enumerate(plan)}
    killed = {}

    def kill_a_busy_worker(rec):
        if killed:
            return
        busy = {w: keys for w, keys in dask_client.processing().items() if keys}
        if not busy:
            return
        addr, keys = next(iter(busy.items()))
        pid = dask_client.run(os.getpid, workers=[addr])[addr]
        _, first, n = str(keys[0]).rsplit("-", 2)  # a batch "runs-FIRSTKEY-N": N runs from FIRSTKEY on
        killed.update(pid=pid, keys=[r.key for r in plan[index[first]:index[first] + int(n)]])
        os.kill(pid, signal.SIGKILL)  # the worker dies mid-batch

    outcome = run_study(plan, tmp_path / "k", DaskExecutor(dask_client, tasks_per_worker=1),
                        on_record=kill_a_busy_worker, progress=False)
    assert killed, "no worker was busy when the first record arrived"
    lines = stored_lines(tmp_path / "k")
    assert sorted(line["key"] for line in lines) == sorted(r.key for r in plan)  # nothing lost, nothing twice
    redone = {k: outcome.records[k] for k in killed["keys"]
              if not outcome.records[k]["worker"].endswith(f":{killed['pid']}")}
    assert redone, "the killed batch's unfinished runs were not flown elsewhere"
    assert numbers(redone) == numbers({k: _one(plan[index[k]]) for k in redone})
    dask_client.wait_for_workers(2, timeout=60)  # the nanny restarted it


def test_batches_keep_plan_order_and_shrink_to_single_runs_at_the_end():
    s = load_scenario("nominal")
    plan = [make_run(s, "sni", seed, {}, None, "paper", 20.0) for seed in range(200)]
    _, slims = pack([(r, False) for r in plan])
    groups = batches(slims, workers=2, tasks_per_worker=4, batch_s=1.5)
    assert [x for g in groups for x in g] == slims
    sizes = [len(g) for g in groups]
    assert sizes[0] == int(1.5 / (COST_S_PER_SIM_S * 20.0))  # ~1.5 s of work a task while much remains
    assert sizes == sorted(sizes, reverse=True) and sizes[-8:] == [1] * 8


def test_compare_runs_on_a_dask_scheduler_and_resumes(tmp_path, dask_client, capsys):
    out = tmp_path / "cmp"
    argv = ["compare", "--scenario", "nominal", "--duration", "1", "--controllers", "sni,pid", "--seeds", "2",
            "--no-plots", "--out", str(out)]
    assert main(argv + ["--scheduler", dask_client.scheduler.address]) == 0
    with open(out / "metrics.csv") as fh:
        via_dask = fh.read()
    assert main(argv + ["--workers", "1", "--resume"]) == 0
    assert "4 runs (0 flown, 4 from" in capsys.readouterr().out
    with open(out / "metrics.csv") as fh:
        assert fh.read() == via_dask


def test_sweep_command_flies_the_grid(tmp_path, capsys):
    study = tmp_path / "s.toml"
    study.write_text('[study]\nscenarios = ["nominal"]\ncontrollers = ["fql-sni", "sni"]\nseeds = 2\n'
                     'duration_s = 1.0\nmetrics = ["rmse"]\n[grid]\n"fql.eta" = [0.05, 0.2]\n')
    out = tmp_path / "out"
    assert main(["sweep", str(study), "--out", str(out), "--workers", "1"]) == 0
    text = capsys.readouterr().out
    assert "8 runs (6 flown" in text  # the fixed SNI does not depend on eta: flown once per seed
    with open(out / "metrics.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 8 * 4 and {r["fql.eta"] for r in rows} == {"0.05", "0.2"}
    assert "Wilcoxon" in (out / "summary.md").read_text()
    assert (out / "sweep_fql_eta_nominal_fql-sni.png").stat().st_size > 10_000
    assert list(COLUMNS[:4]) == ["key", "scenario", "controller", "seed"]


BASE = {"study": {"scenarios": ["nominal"], "seeds": 2}}


@pytest.mark.parametrize("patch, key", [
    ({"study": {"scenarios": ["nominal"], "seedz": 2}}, "seedz"),
    ({"study": {"scenarios": ["nominal"], "seeds": 0}}, "seeds"),
    ({"study": {"scenarios": ["nominal"], "controllers": ["lqr"]}}, "controllers"),
    ({"study": {"scenarios": ["nominal"], "metrics": ["rmse", "iae"]}}, "metrics"),
    ({"grid": {"fql.etaa": [0.1]}}, "fql.etaa"),
    ({"grid": {"fql.eta": 0.1}}, "fql.eta"),
    ({"grid": {"fql": {"eta": [0.1, 7.0]}}}, "fql.eta"),
    ({"grid": {"stiffness.adapt_kappa": [1]}}, "stiffness.adapt_kappa"),
    ({"grid": {"plant.mass_kg": [1.0]}}, "plant.mass_kg"),
    ({"set": {"fql.sigma": 1.5}}, "fql.sigma"),
])
def test_malformed_study_file_error_names_the_key(patch, key):
    with pytest.raises(ValueError, match=f"'{key}'"):
        parse_study({**BASE, **patch}, "bad.toml")


def test_invalid_override_values_name_the_key():
    spec = parse_study({**BASE, "grid": {"scenario.disturbance.bias_fraction": [0.1, 5.0]}}, "bad.toml")
    with pytest.raises(ValueError, match=r"scenario\.disturbance\.bias_fraction.*bias_fraction"):
        plan_study(spec)
    spec = parse_study({**BASE, "set": {"gains.roll.sni.gamma": -1.0}}, "bad.toml")
    with pytest.raises(ValueError, match=r"gains\.roll\.sni\.gamma.*gamma"):
        plan_study(spec)
    assert math.isfinite(len(plan_study(parse_study(BASE, "ok.toml"))))


def test_sweep_command_reports_a_bad_file(tmp_path, capsys):
    study = tmp_path / "s.toml"
    study.write_text('[study]\nscenarios = ["nominal"]\n[grid]\n"fql.bogus" = [1.0]\n')
    assert main(["sweep", str(study), "--out", str(tmp_path / "o")]) == 2
    assert "'fql.bogus'" in capsys.readouterr().out
