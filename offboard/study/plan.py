"""A study's runs: one :class:`RunSpec` per (grid point, scenario, controller, seed), each
with its full configuration and the hash of it (the run's key in the record store).

The configuration is everything the run's numbers depend on: the scenario document after the
overrides, the controller, the seed, the whole gains document (file content after the
overrides), the FQL / fql-stiffness settings where the controller has a learner, and the
linearisation. Runs of different grid points with equal configurations (say the fixed SNI
under an ``fql.eta`` grid) share one key: they are flown once.
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import json
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from offboard.control.gains import DEFAULT_GAINS_PATH, parse_gains
from offboard.scenario import load_scenario, parse_scenario
from offboard.study.spec import StudySpec, learner_config

SCHEMA = 1  # bump when the meaning of a configuration changes
LEARNER_OF = {"fql-sni": "fql", "fql-stiffness": "stiffness"}


@dataclass(frozen=True)
class RunSpec:
    """One run, self-contained (a worker on another machine needs nothing else)."""

    key: str
    scenario_doc: dict
    scenario_source: str
    controller: str
    seed: int
    gains_doc: dict
    learner: dict  # {field: value} of the controller's learner config (FQL or fql-stiffness), else {}
    fl: str = "paper"
    params: dict = field(default_factory=dict)  # the grid point (dotted key -> value), for reports
    tag: str = ""  # label of the grid point (compare --sweep: "eta=0.1")

    @property
    def scenario_name(self) -> str:
        return str(self.scenario_doc["scenario"]["name"])


def set_dotted(doc: dict, path: str, value, key: str) -> None:
    """doc[a][b][c] = value for path "a.b.c"; integer parts index arrays of tables."""
    parts = path.split(".")
    node = doc
    for i, part in enumerate(parts):
        last = i == len(parts) - 1
        if isinstance(node, list):
            if not part.isdigit() or int(part) >= len(node):
                raise ValueError(f"'{key}': {'.'.join(parts[:i]) or 'document'} has {len(node)} entries, "
                                 f"no index {part!r}")
            if last:
                node[int(part)] = value
            else:
                node = node[int(part)]
            continue
        if not isinstance(node, dict):
            raise ValueError(f"'{key}': {'.'.join(parts[:i])} is a value, not a table")
        if last:
            node[part] = value
        else:
            node = node.setdefault(part, {})


def config_key(config: dict) -> str:
    """16 hex digits of the SHA-256 of the canonical JSON of ``config`` (floats by repr)."""
    text = json.dumps(config, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _gains_doc(path: str | None) -> dict:
    p = Path(path) if path else DEFAULT_GAINS_PATH
    try:
        return tomllib.loads(p.read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise ValueError(f"{p}: cannot read gains file: {exc}") from exc


def make_run(base_scenario, controller: str, seed: int, overrides: dict, gains_path: str | None, fl: str,
             duration_s: float | None, tag: str = "", params: dict | None = None, source: str = "study") -> RunSpec:
    """The RunSpec of one run; ``overrides`` are dotted keys (spec module) applied in order."""
    doc = copy.deepcopy(base_scenario.raw)
    if duration_s is not None:
        doc.setdefault("scenario", {})["duration_s"] = float(duration_s)
    gains_doc = _gains_doc(gains_path or base_scenario.gains_path)
    learner = {}
    head = LEARNER_OF.get(controller)
    for key, value in overrides.items():
        prefix, _, rest = key.partition(".")
        try:
            if prefix == "scenario":
                set_dotted(doc, rest, copy.deepcopy(value), key)
            elif prefix == "gains":
                set_dotted(gains_doc, rest, copy.deepcopy(value), key)
            elif prefix == head:
                learner[rest] = value
        except ValueError as exc:
            raise ValueError(f"{source}: {exc}") from None
    try:
        parse_scenario(doc, base_scenario.source)
    except ValueError as exc:
        raise ValueError(f"{source}: {', '.join(k for k in overrides if k.startswith('scenario.')) or 'scenario'}"
                         f" gives an invalid scenario: {exc}") from None
    try:
        parse_gains(gains_doc, "gains")
    except ValueError as exc:
        raise ValueError(f"{source}: {', '.join(k for k in overrides if k.startswith('gains.')) or 'gains'}"
                         f" gives an invalid gains file: {exc}") from None
    if head:
        learner = dataclasses.asdict(learner_config(head, learner))  # full config: defaults count too
    config = {"schema": SCHEMA, "scenario": doc, "controller": controller, "seed": seed, "gains": gains_doc,
              "learner": learner, "fl": fl}
    return RunSpec(config_key(config), doc, base_scenario.source, controller, seed, gains_doc, learner, fl,
                   dict(params or {}), tag)


def default_tag(point: dict) -> str:
    return ",".join(f"{k}={v}" for k, v in point.items())


def plan_study(spec: StudySpec, tag_of=default_tag) -> list[RunSpec]:
    """All runs of the study, grid point by grid point, then scenario, controller, seed."""
    scenarios = [load_scenario(s) for s in spec.scenarios]
    runs = []
    for point in spec.points():
        overrides = {**spec.fixed, **point}
        for sc in scenarios:
            for c in spec.controllers:
                for seed in spec.seeds:
                    runs.append(make_run(sc, c, seed, overrides, spec.gains, spec.fl, spec.duration_s,
                                         tag_of(point), point, spec.source))
    return runs
