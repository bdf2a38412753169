"""A study file (``fqlsni sweep STUDY.toml``): what to fly, over which grid, what to report.

    [study]
    name = "bias-grid"                     # optional, default: the file's stem
    scenarios = ["nominal", "disturbed"]   # packaged names or scenario TOML paths
    controllers = ["fql-sni", "sni"]       # default: all five
    seeds = 20                             # N (seeds 0..N-1) or an explicit list [0, 3, 7]
    duration_s = 20.0                      # optional: every scenario's duration
    fl = "paper"                           # paper | exact
    gains = "my-gains.toml"                # optional: instead of the packaged / scenario gains
    metrics = ["rmse", "so"]               # reported metrics (default: rmse, so, settling_s, tv)
    reference = "sni"                      # the paired tests compare every controller against it

    [grid]                                 # every combination of these values is flown
    "fql.eta" = [0.05, 0.1, 0.2]
    "scenario.disturbance.bias_fraction" = [0.0, 0.15, 0.3]

    [set]                                  # single values applied to every run (same keys)
    "stiffness.adapt_kappa" = false

Dotted keys name what they change: ``scenario.<path>`` a key of the scenario TOML document
(e.g. ``scenario.disturbance.wind.max_speed_m_s``, ``scenario.event.0.t_s``), ``gains.<path>``
a key of the gains file (``gains.roll.sni.gamma``), ``fql.<field>`` an
:class:`~offboard.control.fql.FQLConfig` field, ``stiffness.<field>`` a
:class:`~offboard.control.fql_stiffness.StiffnessConfig` field. Relative paths are relative
to the study file. Every error names the file and the key.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from offboard.compare import CONTROLLERS, FL_MODES, METRICS
from offboard.control.fql import FQLConfig
from offboard.control.fql_stiffness import StiffnessConfig

PREFIXES = ("scenario", "gains", "fql", "stiffness")
STUDY_KEYS = {"name", "scenarios", "controllers", "seeds", "duration_s", "fl", "gains", "metrics", "reference"}
LEARNER_CONFIGS = {"fql": FQLConfig, "stiffness": StiffnessConfig}


@dataclass(frozen=True)
class StudySpec:
    """A validated study; ``grid`` and ``fixed`` map dotted keys to values (see module doc)."""

    name: str
    scenarios: tuple[str, ...]
    controllers: tuple[str, ...] = CONTROLLERS
    seeds: tuple[int, ...] = (0,)
    duration_s: float | None = None
    fl: str = "paper"
    gains: str | None = None
    metrics: tuple[str, ...] = METRICS
    reference: str = "sni"
    grid: dict[str, tuple] = field(default_factory=dict)
    fixed: dict[str, object] = field(default_factory=dict)
    source: str = "study"

    def points(self) -> list[dict[str, object]]:
        """Every combination of the grid values ({} once without a grid), in file order."""
        keys = list(self.grid)
        return [dict(zip(keys, combo)) for combo in itertools.product(*(self.grid[k] for k in keys))]


def _err(source: str, where: str, key: str, msg: str) -> ValueError:
    return ValueError(f"{source}: {where} '{key}': {msg}")


def _flatten(table: dict, where: str, source: str, prefix: str = "") -> dict[str, object]:
    """Dotted keys from a table that may also be nested (``fql.eta = ...`` unquoted is a sub-table)."""
    out = {}
    for k, v in table.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_flatten(v, where, source, key + "."))
        else:
            out[key] = v
    return out


def check_dotted_key(key: str, value, where: str, source: str) -> None:
    """The prefix must be known and a learner field must exist with a value of its type."""
    head, _, rest = key.partition(".")
    if head not in PREFIXES or not rest:
        raise _err(source, where, key, f"must start with one of {', '.join(p + '.' for p in PREFIXES)} "
                                      "followed by a key")
    if head in LEARNER_CONFIGS:
        cls = LEARNER_CONFIGS[head]
        fields = {f.name for f in dataclasses.fields(cls)}
        if rest not in fields:
            raise _err(source, where, key, f"unknown {cls.__name__} field (known: {', '.join(sorted(fields))})")
        default = getattr(cls(), rest)
        if isinstance(default, bool) != isinstance(value, bool):
            raise _err(source, where, key, f"expected {type(default).__name__}, got {value!r}")
        if isinstance(default, tuple) and not isinstance(value, list):
            raise _err(source, where, key, f"expected a list, got {value!r}")
        try:
            learner_config(head, {rest: value})
        except (TypeError, ValueError) as exc:
            raise _err(source, where, key, str(exc)) from None


def learner_config(head: str, overrides: dict):
    """FQLConfig / StiffnessConfig with ``overrides`` ({field: value}; lists become tuples)."""
    cls = LEARNER_CONFIGS[head]
    kw = {k: (tuple(v) if isinstance(v, list) else v) for k, v in overrides.items()}
    for k, v in kw.items():
        if isinstance(v, int) and not isinstance(v, bool) and isinstance(getattr(cls(), k), float):
            kw[k] = float(v)
    return cls(**kw)


def _str_list(s: dict, key: str, source: str, default=None) -> tuple[str, ...]:
    if key not in s:
        if default is None:
            raise _err(source, "[study]", key, "missing")
        return tuple(default)
    v = s[key]
    if isinstance(v, str):
        v = [v]
    if not isinstance(v, list) or not v or not all(isinstance(x, str) and x for x in v):
        raise _err(source, "[study]", key, f"must be a non-empty list of strings, got {v!r}")
    return tuple(v)


def _seeds(s: dict, source: str) -> tuple[int, ...]:
    v = s.get("seeds", 1)
    if isinstance(v, bool):
        raise _err(source, "[study]", "seeds", f"must be a count >= 1 or a list of seeds, got {v!r}")
    if isinstance(v, int):
        if v < 1:
            raise _err(source, "[study]", "seeds", f"must be >= 1, got {v}")
        return tuple(range(v))
    if (isinstance(v, list) and v and all(isinstance(x, int) and not isinstance(x, bool) and x >= 0 for x in v)
            and len(set(v)) == len(v)):
        return tuple(v)
    raise _err(source, "[study]", "seeds", f"must be a count >= 1 or a list of distinct seeds >= 0, got {v!r}")


def _resolve(path: str, base: Path) -> str:
    p = Path(path)
    if p.suffix == ".toml" and not p.is_absolute():
        p = base / p
    return str(p)


def parse_study(data: dict, source: str = "study") -> StudySpec:
    """Validate a parsed study document (see the module docstring)."""
    extra = set(data) - {"study", "grid", "set"}
    if extra:
        raise ValueError(f"{source}: unknown table(s) {', '.join(sorted(extra))} (allowed: study, grid, set)")
    s = data.get("study")
    if not isinstance(s, dict):
        raise ValueError(f"{source}: missing [study] table")
    unknown = set(s) - STUDY_KEYS
    if unknown:
        k = sorted(unknown)[0]
        raise _err(source, "[study]", k, f"unknown key (allowed: {', '.join(sorted(STUDY_KEYS))})")
    base = Path(source).parent if source != "study" else Path(".")
    name = s.get("name", Path(source).stem)
    if not isinstance(name, str) or not name:
        raise _err(source, "[study]", "name", f"must be a non-empty string, got {name!r}")
    scenarios = tuple(_resolve(x, base) for x in _str_list(s, "scenarios", source))
    controllers = _str_list(s, "controllers", source, CONTROLLERS)
    bad = [c for c in controllers if c not in CONTROLLERS]
    if bad:
        raise _err(source, "[study]", "controllers", f"unknown {bad[0]!r} (known: {', '.join(CONTROLLERS)})")
    metrics = _str_list(s, "metrics", source, METRICS)
    bad = [m for m in metrics if m not in METRICS]
    if bad:
        raise _err(source, "[study]", "metrics", f"unknown {bad[0]!r} (known: {', '.join(METRICS)})")
    duration = s.get("duration_s")
    if duration is not None and (isinstance(duration, bool) or not isinstance(duration, (int, float))
                                 or not math.isfinite(duration) or duration <= 0):
        raise _err(source, "[study]", "duration_s", f"must be a number > 0, got {duration!r}")
    fl = s.get("fl", "paper")
    if fl not in FL_MODES:
        raise _err(source, "[study]", "fl", f"must be one of {', '.join(FL_MODES)}, got {fl!r}")
    gains = s.get("gains")
    if gains is not None:
        if not isinstance(gains, str) or not gains:
            raise _err(source, "[study]", "gains", f"must be a file name, got {gains!r}")
        gains = _resolve(gains, base)
        if not Path(gains).is_file():
            raise _err(source, "[study]", "gains", f"file {gains} not found")
    reference = s.get("reference", "sni")
    if not isinstance(reference, str) or reference not in CONTROLLERS:
        raise _err(source, "[study]", "reference", f"must be a controller, got {reference!r}")
    grid = {}
    for key, values in _flatten(data.get("grid", {}), "[grid]", source).items():
        if not isinstance(values, list) or not values:
            raise _err(source, "[grid]", key, f"must be a non-empty list of values, got {values!r}")
        for v in values:
            check_dotted_key(key, v, "[grid]", source)
        grid[key] = tuple(values)
    fixed = _flatten(data.get("set", {}), "[set]", source)
    for key, v in fixed.items():
        check_dotted_key(key, v, "[set]", source)
        if key in grid:
            raise _err(source, "[set]", key, "is also a [grid] key")
    return StudySpec(name=name, scenarios=scenarios, controllers=controllers, seeds=_seeds(s, source),
                     duration_s=None if duration is None else float(duration), fl=fl, gains=gains,
                     metrics=metrics, reference=reference, grid=grid, fixed=fixed, source=source)


def load_study(path: str | Path) -> StudySpec:
    p = Path(path)
    try:
        data = tomllib.loads(p.read_bytes().decode("utf-8"))
    except OSError as exc:
        raise ValueError(f"{p}: cannot read study file ({exc.strerror})") from exc
    except (UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ValueError(f"{p}: not valid TOML: {exc}") from exc
    return parse_study(data, str(p))
