"""The paper's comparison scenarios: references per channel and disturbances, from TOML.

A scenario file (see ``offboard/scenarios/nominal.toml``) has a ``[scenario]`` table
(name, description, duration_s, control_rate_hz, physics_rate_hz, initial_altitude_m),
one ``[reference.<channel>]`` table for each of roll, pitch, yaw, z, and an optional
``[disturbance]`` table (bias_fraction on mass and inertias of the TRUE plant, and
``[disturbance.wind]`` / ``.gust`` / ``.dryden`` for :mod:`simulator.wind`), optional
``[[event]]`` tables (timed plant events, :mod:`simulator.events`: a payload step, a rotor
that degrades; times in s of scenario time) and an optional ``gains`` key in ``[scenario]``
(a gains file, relative to the scenario file, that every controller of the scenario starts
from; ``fqlsni compare --gains`` overrides it) and an optional ``vehicle`` key (a vehicle file,
:func:`simulator.params.load_vehicle`, relative to the scenario file: the TRUE plant's vehicle
before the bias and the events; the controller's FL and mixer keep the paper's). Unknown keys,
missing keys and non-physical numbers are errors naming the file and the key.

Reference kinds (angles rad, z = height up m):
  step    initial before start_s, initial + amplitude from start_s on
  sine    offset + amplitude sin(2 pi (t - start_s) / period_s) from start_s (offset before)
  square  offset + amplitude sign(sin(...)) for ``cycles`` periods from start_s (0 = forever),
          offset otherwise
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from simulator.events import PlantEvent, parse_event
from simulator.params import VehicleParams, load_vehicle
from simulator.wind import DrydenConfig, GustConfig, WindConfig

SCENARIO_DIR = Path(__file__).resolve().parent / "scenarios"
PAPER_CHANNELS = ("roll", "pitch", "yaw", "z")
KINDS = ("step", "sine", "square")
MAX_PHYSICS_RATE_HZ = 100_000.0  # a typo like 1e12 would otherwise hang one plant step


@dataclass(frozen=True)
class Reference:
    """One channel's reference r(t)."""

    kind: str
    amplitude: float
    start_s: float = 0.0
    period_s: float = 1.0
    initial: float = 0.0  # step: value before start_s
    offset: float = 0.0  # sine/square: centre value
    cycles: int = 0  # square/sine: number of periods (0 = until the end)

    def values(self, t_s: np.ndarray) -> np.ndarray:
        """r at the times ``t_s`` (array)."""
        t = np.asarray(t_s, dtype=float)
        if self.kind == "step":
            return np.where(t >= self.start_s, self.initial + self.amplitude, self.initial)
        cyc = (t - self.start_s) / self.period_s  # periods since start
        active = t >= self.start_s
        if self.cycles > 0:
            active &= cyc < self.cycles - 1e-9
        if self.kind == "sine":
            wave = np.sin(2.0 * np.pi * cyc)
        else:  # + for the first half of each period; the half index is rounded so that an
            # edge on the sample grid is not moved by one sample (sign(sin(pi)) is rounding)
            half = np.floor(2.0 * cyc + 1e-9)
            wave = np.where(np.mod(half, 2.0) == 0.0, 1.0, -1.0)
        return np.where(active, self.offset + self.amplitude * wave, self.offset)

    @property
    def settle_from_s(self) -> float:
        """Time of the last discontinuity/event, from which the settling time is measured."""
        if self.kind != "step" and self.cycles > 0:
            return self.start_s + self.cycles * self.period_s
        return self.start_s


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str
    duration_s: float
    control_rate_hz: float
    physics_rate_hz: float
    initial_altitude_m: float
    references: dict[str, Reference]
    bias_fraction: float = 0.0
    wind: WindConfig | None = None
    events: tuple[PlantEvent, ...] = ()
    gains_path: str | None = None  # gains file every controller starts from (None: the packaged one)
    vehicle_path: str | None = None  # the true plant's vehicle file (None: the paper's vehicle)
    plant_vehicle: VehicleParams | None = None  # loaded from vehicle_path (before bias and events)
    source: str = ""
    raw: dict = field(default_factory=dict, repr=False)

    @property
    def dt_s(self) -> float:
        return 1.0 / self.control_rate_hz

    def with_duration(self, duration_s: float) -> "Scenario":
        if not (math.isfinite(duration_s) and duration_s > 0):
            raise ValueError(f"duration must be a positive number of seconds, got {duration_s!r}")
        _check_duration(duration_s, self.control_rate_hz, "duration")
        return replace(self, duration_s=float(duration_s))


def _check_keys(table: dict, allowed: set, where: str) -> None:
    extra = set(table) - allowed
    if extra:
        raise ValueError(f"{where}: unknown key(s) {', '.join(sorted(extra))} (allowed: {', '.join(sorted(allowed))})")


def _number(table: dict, key: str, where: str, default=None, positive=False, nonneg=False) -> float:
    if key not in table:
        if default is None:
            raise ValueError(f"{where}: missing key '{key}'")
        return default
    v = table[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not _finite(v):
        raise ValueError(f"{where}: '{key}' must be a finite number, got {_short(v)}")
    if positive and v <= 0:
        raise ValueError(f"{where}: '{key}' must be > 0, got {v!r}")
    if nonneg and v < 0:
        raise ValueError(f"{where}: '{key}' must be >= 0, got {v!r}")
    return float(v)


def _finite(v: int | float) -> bool:
    """math.isfinite that also takes integers beyond the float range (TOML's are unbounded)."""
    try:
        return math.isfinite(v)
    except OverflowError:
        return False


def _short(v) -> str:
    r = repr(v) if not isinstance(v, int) or v.bit_length() < 200 else f"an integer of {v.bit_length()} bits"
    return r if len(r) <= 80 else r[:77] + "..."


MAX_CYCLES = 1_000_000  # more periods than any duration_s needs; keeps cycles * period_s a float


def _vec3(table: dict, key: str, where: str, default) -> tuple[float, float, float]:
    if key not in table:
        return default
    v = table[key]
    if not (isinstance(v, list) and len(v) == 3):
        raise ValueError(f"{where}: '{key}' must be a list of 3 numbers, got {v!r}")
    out = []
    for x in v:
        if isinstance(x, bool) or not isinstance(x, (int, float)) or not _finite(x):
            raise ValueError(f"{where}: '{key}' must hold finite numbers, got {_short(v)}")
        out.append(float(x))
    return tuple(out)


def _reference(t: dict, where: str) -> Reference:
    allowed = {"kind", "amplitude", "start_s", "period_s", "initial", "offset", "cycles"}
    _check_keys(t, allowed, where)
    kind = t.get("kind")
    if kind not in KINDS:
        raise ValueError(f"{where}: 'kind' must be one of {', '.join(KINDS)}, got {kind!r}")
    cycles = t.get("cycles", 0)
    if isinstance(cycles, bool) or not isinstance(cycles, int) or not 0 <= cycles <= MAX_CYCLES:
        raise ValueError(f"{where}: 'cycles' must be an integer in 0..{MAX_CYCLES}, got {_short(cycles)}")
    return Reference(
        kind=kind,
        amplitude=_number(t, "amplitude", where),
        start_s=_number(t, "start_s", where, 0.0, nonneg=True),
        period_s=_number(t, "period_s", where, 1.0 if kind == "step" else None, positive=True),
        initial=_number(t, "initial", where, 0.0),
        offset=_number(t, "offset", where, 0.0),
        cycles=cycles,
    )


def _wind(d: dict, where: str) -> WindConfig | None:
    allowed = {"bias_fraction", "wind", "gust", "dryden"}
    _check_keys(d, allowed, where)
    if not any(k in d for k in ("wind", "gust", "dryden")):
        return None
    for k in ("wind", "gust", "dryden"):
        if k in d and not isinstance(d[k], dict):
            raise ValueError(f"{where}: '{k}' must be a table [disturbance.{k}], got {d[k]!r}")
    w = d.get("wind", {})
    _check_keys(w, {"steady_ned_m_s", "max_speed_m_s"}, f"{where}.wind")
    gust = None
    if "gust" in d:
        g = d["gust"]
        wg = f"{where}.gust"
        _check_keys(g, {"amplitude_ned_m_s", "length_m", "start_s", "airspeed_m_s", "return_to_zero"}, wg)
        rtz = g.get("return_to_zero", False)
        if not isinstance(rtz, bool):
            raise ValueError(f"{wg}: 'return_to_zero' must be true or false")
        gust = GustConfig(amplitude_ned_m_s=_vec3(g, "amplitude_ned_m_s", wg, (2.0, 2.0, 0.5)),
                          length_m=_number(g, "length_m", wg, 20.0, positive=True),
                          start_s=_number(g, "start_s", wg, 5.0, nonneg=True),
                          airspeed_m_s=_number(g, "airspeed_m_s", wg, 6.0, positive=True),
                          return_to_zero=rtz).validate()
    dryden = None
    if "dryden" in d:
        y = d["dryden"]
        wy = f"{where}.dryden"
        _check_keys(y, {"wind_speed_20ft_m_s", "altitude_m", "direction_deg"}, wy)
        dryden = DrydenConfig(wind_speed_20ft_m_s=_number(y, "wind_speed_20ft_m_s", wy, 6.0, nonneg=True),
                              altitude_m=_number(y, "altitude_m", wy, 1.5, positive=True),
                              direction_rad=math.radians(_number(y, "direction_deg", wy, 0.0))).validate()
    vmax = _number(w, "max_speed_m_s", f"{where}.wind", 5.0, positive=True)
    return WindConfig(steady_ned_m_s=_vec3(w, "steady_ned_m_s", f"{where}.wind", (0.0, 0.0, 0.0)),
                      gust=gust, dryden=dryden, max_speed_m_s=vmax)


def parse_scenario(data: dict, source: str = "scenario") -> Scenario:
    """Validate a parsed scenario document (see the module docstring)."""
    _check_keys(data, {"scenario", "reference", "disturbance", "event"}, source)
    s = data.get("scenario")
    if not isinstance(s, dict):
        raise ValueError(f"{source}: missing [scenario] table")
    where = f"{source} [scenario]"
    _check_keys(s, {"name", "description", "duration_s", "control_rate_hz", "physics_rate_hz",
                    "initial_altitude_m", "gains", "vehicle"}, where)
    name = s.get("name")
    if not isinstance(name, str) or not name:
        raise ValueError(f"{where}: 'name' must be a non-empty string")
    refs_t = data.get("reference")
    if not isinstance(refs_t, dict):
        raise ValueError(f"{source}: missing [reference.<channel>] tables")
    _check_keys(refs_t, set(PAPER_CHANNELS), f"{source} [reference]")
    refs = {}
    for ch in PAPER_CHANNELS:
        if not isinstance(refs_t.get(ch), dict):
            raise ValueError(f"{source}: missing [reference.{ch}] table")
        refs[ch] = _reference(refs_t[ch], f"{source} [reference.{ch}]")
    dist = data.get("disturbance", {})
    if not isinstance(dist, dict):
        raise ValueError(f"{source}: [disturbance] must be a table")
    bias = _number(dist, "bias_fraction", f"{source} [disturbance]", 0.0)
    if bias <= -0.9 or bias > 2.0:
        raise ValueError(f"{source} [disturbance]: 'bias_fraction' must be in (-0.9, 2], got {bias}")
    sc = Scenario(
        name=name,
        description=str(s.get("description", "")),
        duration_s=_number(s, "duration_s", where, positive=True),
        control_rate_hz=_number(s, "control_rate_hz", where, 100.0, positive=True),
        physics_rate_hz=_number(s, "physics_rate_hz", where, 1000.0, positive=True),
        initial_altitude_m=_number(s, "initial_altitude_m", where, 1.0, positive=True),
        references=refs,
        bias_fraction=bias,
        wind=_wind(dist, f"{source} [disturbance]"),
        events=_events(data.get("event", []), source),
        gains_path=_scenario_file(s, "gains", where, source),
        vehicle_path=_scenario_file(s, "vehicle", where, source),
        source=source,
        raw=data,
    )
    if sc.vehicle_path is not None:
        try:
            vehicle = load_vehicle(sc.vehicle_path)
        except ValueError as exc:
            raise ValueError(f"{where}: 'vehicle': {exc}") from None
        sc = replace(sc, plant_vehicle=vehicle)
    if sc.physics_rate_hz < sc.control_rate_hz:
        raise ValueError(f"{where}: physics_rate_hz must be >= control_rate_hz")
    if sc.physics_rate_hz > MAX_PHYSICS_RATE_HZ:
        raise ValueError(f"{where}: physics_rate_hz must be <= {MAX_PHYSICS_RATE_HZ:g}")
    _check_duration(sc.duration_s, sc.control_rate_hz, where)
    return sc


def _events(tables, source: str) -> tuple[PlantEvent, ...]:
    if not isinstance(tables, list):
        raise ValueError(f"{source}: 'event' must be an array of tables [[event]]")
    return tuple(sorted((parse_event(t, f"{source} [[event]] #{i + 1}") for i, t in enumerate(tables)),
                        key=lambda e: e.t_s))


def _scenario_file(s: dict, key: str, where: str, source: str) -> str | None:
    """The file named by [scenario] ``key`` (``gains``, ``vehicle``), relative to the scenario file."""
    if key not in s:
        return None
    g = s[key]
    if not isinstance(g, str) or not g:
        raise ValueError(f"{where}: '{key}' must be a file name, got {_short(g)}")
    p = Path(g)
    if not p.is_absolute():
        p = (Path(source).parent if source not in ("", "scenario") else SCENARIO_DIR) / p
    if not p.is_file():
        raise ValueError(f"{where}: '{key}': {key} file {p} not found")
    return str(p)


def _check_duration(duration_s: float, control_rate_hz: float, where: str) -> None:
    if duration_s * control_rate_hz < 1.0 - 1e-9:
        raise ValueError(f"{where}: duration_s = {duration_s:g} s is shorter than one control period "
                         f"({1.0 / control_rate_hz:g} s)")


def load_scenario(name_or_path: str | Path) -> Scenario:
    """A packaged scenario by name (nominal, disturbed) or a TOML file path."""
    p = Path(name_or_path)
    if not p.suffix and not p.exists():
        p = SCENARIO_DIR / f"{name_or_path}.toml"
    try:
        text = p.read_bytes().decode("utf-8")  # TOML is UTF-8
    except OSError as exc:
        known = ", ".join(sorted(q.stem for q in SCENARIO_DIR.glob("*.toml")))
        raise ValueError(f"{p}: cannot read scenario ({exc.strerror}); packaged scenarios: {known}") from exc
    except UnicodeDecodeError as exc:
        raise ValueError(f"{p}: not valid TOML: not UTF-8 text (byte {exc.start}: {exc.reason})") from exc
    try:
        data = tomllib.loads(text)
    except ValueError as exc:  # TOMLDecodeError, and int()'s digit limit that tomllib lets through
        raise ValueError(f"{p}: not valid TOML: {exc}") from exc
    except RecursionError as exc:  # arrays / inline tables nested thousands deep
        raise ValueError(f"{p}: not valid TOML: nested too deeply") from exc
    return parse_scenario(data, str(p))
