"""Fly one :class:`~offboard.study.plan.RunSpec` and turn it into a flat record (the work
every executor does; top-level functions, so local processes and Dask workers can import them).

What travels to a worker: the study's distinct scenario and gains documents once
(:func:`pack`: a table keyed by their hash, given to each local process at its start or
scattered to every Dask worker), then per run a :class:`SlimRun` naming its documents by hash
(~1 kB instead of ~13 kB: the gains document is most of a RunSpec)."""

from __future__ import annotations

import hashlib
import json
import math
import os
import socket
import tempfile
import time
from dataclasses import dataclass, replace
from functools import lru_cache
from pathlib import Path
from typing import Callable

from offboard.compare import DIAGNOSTIC_COLUMNS, METRICS, run_scenario
from offboard.control.gains import DEFAULT_GAINS_PATH, dump_gains
from offboard.metrics import tracking_error
from offboard.scenario import PAPER_CHANNELS, parse_scenario
from offboard.statistics import windowed_rmse
from offboard.study.plan import LEARNER_OF, RunSpec, config_key
from offboard.study.spec import learner_config

HEADER = "gains of a study run (offboard.study)"
WINDOW_S = 2.0  # windowed RMSE of every run, for the figures of the whole study
RUN_COLUMNS = tuple(f"{ch}.{m}" for ch in PAPER_CHANNELS for m in METRICS + DIAGNOSTIC_COLUMNS)


@lru_cache(maxsize=1)
def _default_gains_text() -> str:
    import tomllib

    return dump_gains(tomllib.loads(DEFAULT_GAINS_PATH.read_text()), HEADER)


def gains_file(doc: dict) -> str:
    """A file holding the gains document ``doc``: the packaged file when it is that one,
    else a content-named copy in this machine's temp directory (written once)."""
    text = dump_gains(doc, HEADER)
    if text == _default_gains_text():
        return str(DEFAULT_GAINS_PATH)
    d = Path(tempfile.gettempdir()) / "fqlsni-study-gains"
    d.mkdir(exist_ok=True)
    p = d / f"{hashlib.sha256(text.encode()).hexdigest()[:16]}.toml"
    if not p.exists():
        tmp = p.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_text(text)
        os.replace(tmp, p)  # atomic: concurrent workers write the same bytes
    return str(p)


def fly(spec: RunSpec):
    """The run's RunResult (offboard.compare)."""
    scenario = parse_scenario(spec.scenario_doc, spec.scenario_source)
    head = LEARNER_OF.get(spec.controller)
    cfg = learner_config(head, spec.learner) if head else None
    return run_scenario(scenario, spec.controller, spec.seed, fql=cfg if head == "fql" else None,
                        gains_path=gains_file(spec.gains_doc), fl=spec.fl,
                        stiffness=cfg if head == "stiffness" else None)


def record_of(spec: RunSpec, res, wall_s: float) -> dict:
    """The flat record of a finished run: identity, metrics and diagnostics per channel, the
    windowed RMSE per channel (JSON), wall time and where it ran."""
    rec = {"key": spec.key, "scenario": spec.scenario_name, "controller": spec.controller, "seed": spec.seed,
           "tag": spec.tag, "params": json.dumps(spec.params, sort_keys=True), "diverged": int(res.diverged),
           "nonfinite_events": int(res.nonfinite_events)}
    for ch in PAPER_CHANNELS:
        for m in METRICS:
            rec[f"{ch}.{m}"] = float(res.metrics[ch][m])
        diag = res.diagnostics.get(ch, {})
        for m in DIAGNOSTIC_COLUMNS:
            rec[f"{ch}.{m}"] = float(diag.get(m, math.nan))
    windows = {}
    for ch in PAPER_CHANNELS:
        e = tracking_error(res.ref[ch], res.meas[ch], wrap=(ch == "yaw"))
        centres, vals = windowed_rmse(res.t_s, e, WINDOW_S)
        windows[ch] = [float(v) for v in vals]
    windows["t_s"] = [float(c) for c in centres]
    windows["events_s"] = [float(t) for t, _ in res.events]
    rec["windows"] = json.dumps(windows, separators=(",", ":"))
    rec["wall_s"] = wall_s
    rec["worker"] = f"{socket.gethostname()}:{os.getpid()}"
    return rec


def run_one(spec: RunSpec, keep_trace: bool = False):
    """(record, RunResult or None): the executors' task."""
    t0 = time.perf_counter()
    res = fly(spec)
    rec = record_of(spec, res, time.perf_counter() - t0)
    return rec, (res if keep_trace else None)


@dataclass(frozen=True)
class SlimRun:
    """A run as a task carries it: the RunSpec without its two documents, which are named by
    hash in the study's document table; ``keep_trace``: return the full RunResult too."""

    spec: RunSpec  # scenario_doc and gains_doc emptied
    scenario_ref: str
    gains_ref: str
    keep_trace: bool = False
    duration_s: float = 20.0  # simulated, for the batch sizes


def pack(items: list[tuple[RunSpec, bool]]) -> tuple[dict[str, dict], list[SlimRun]]:
    """(document table {hash: doc}, one SlimRun per item) for items of (RunSpec, keep_trace)."""
    docs: dict[str, dict] = {}
    slims = []
    for spec, keep in items:
        refs = []
        for doc in (spec.scenario_doc, spec.gains_doc):
            ref = config_key(doc)
            docs.setdefault(ref, doc)
            refs.append(ref)
        slims.append(SlimRun(replace(spec, scenario_doc={}, gains_doc={}), refs[0], refs[1], keep,
                             float(spec.scenario_doc["scenario"]["duration_s"])))
    return docs, slims


def unpack(slim: SlimRun, docs: dict[str, dict]) -> RunSpec:
    return replace(slim.spec, scenario_doc=docs[slim.scenario_ref], gains_doc=docs[slim.gains_ref])


def run_batch(slims: list[SlimRun], docs: dict[str, dict], emit: Callable[[dict], None] | None = None) -> list:
    """[(record, RunResult or None)] of the runs in order; ``emit(record)`` as each run without
    a trace finishes (the Dask executor streams records to the driver this way)."""
    out = []
    for slim in slims:
        rec, trace = run_one(unpack(slim, docs), slim.keep_trace)
        if emit is not None and not slim.keep_trace:
            emit(rec)
        out.append((rec, trace))
    return out


_DOCS: dict[str, dict] = {}  # a local worker process's document table (set at its start)


def set_worker_docs(docs: dict[str, dict]) -> None:
    """Pool initializer: the table the local process's runs refer to."""
    _DOCS.clear()
    _DOCS.update(docs)


def run_slim(slim: SlimRun):
    """(record, RunResult or None) of one run in a local worker process."""
    return run_batch([slim], _DOCS)[0]
