"""Missions: TOML files with a validated schema, turned into references r(t).

A mission is a list of phases (arm, takeoff, track, hold, land) flown one after the other.
Times are mission seconds from arming, in the vehicle's clock. Positions are relative to
the pose at arming (x north, y east, h height up, m); yaw is relative to the heading at
arming; roll and pitch are absolute. Keys carry their unit: ``_m`` for x, y, h and ``_deg``
for roll, pitch, yaw in the file; inside the program everything is m and rad.

Errors name the file, the key and what is wrong (``MissionError``). See docs/missions.md.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

CHANNELS = ("x", "y", "h", "roll", "pitch", "yaw")
ANGLE_CHANNELS = ("roll", "pitch", "yaw")
CONTROLLERS = ("fql-sni", "fuzzy-sni", "sni", "pid", "fql-stiffness")
SETPOINTS = ("attitude", "rates")
PHASE_KINDS = ("arm", "takeoff", "track", "hold", "land")


class MissionError(ValueError):
    """A mission file is unreadable or breaks the schema; the message says where and why."""


# --- references ---------------------------------------------------------------------
@dataclass(frozen=True)
class Reference:
    """One channel's reference over a phase; t is seconds since the phase began.

    kind: constant (value), step (initial, final, t_step_s), sine (offset, amplitude,
    period_s, phase_rad), square (offset, amplitude, period_s, phase_rad),
    waypoints (times_s, values; ``shape`` linear between them, or smooth: a minimum-jerk
    blend per segment, at rest at every waypoint; held after the last).
    Values in m or rad. ``derivs(t)`` gives (r, r', r'') analytically per kind (the agent's
    acceleration feed-forward); steps, square-wave edges and the corners of linear
    waypoints are impulses there and are left out (r'' = 0 between them).
    """

    kind: str
    value: float = 0.0
    initial: float = 0.0
    final: float = 0.0
    t_step_s: float = 0.0
    offset: float = 0.0
    amplitude: float = 0.0
    period_s: float = 1.0
    phase_rad: float = 0.0
    times_s: tuple[float, ...] = ()
    values: tuple[float, ...] = ()
    shape: str = "linear"  # waypoints: linear | smooth
    until_s: float = math.inf  # sine: held at its value from this time on (the figure eight's laps)

    def __call__(self, t: float) -> float:
        k = self.kind
        if k == "constant":
            return self.value
        if k == "step":
            return self.final if t >= self.t_step_s else self.initial
        if k == "sine":
            t = min(t, self.until_s)
            return self.offset + self.amplitude * math.sin(2 * math.pi * t / self.period_s + self.phase_rad)
        if k == "square":
            s = math.sin(2 * math.pi * t / self.period_s + self.phase_rad)
            return self.offset + (self.amplitude if s >= 0 else -self.amplitude)
        # waypoints
        ts, vs = self.times_s, self.values
        if t <= ts[0]:
            return vs[0]
        for i in range(1, len(ts)):
            if t <= ts[i]:
                a = (t - ts[i - 1]) / (ts[i] - ts[i - 1])
                if self.shape == "smooth":
                    a = smoothstep(a)
                return vs[i - 1] + a * (vs[i] - vs[i - 1])
        return vs[-1]

    def derivs(self, t: float) -> tuple[float, float, float]:
        """(r, r', r'') at t, analytically (units/s, units/s^2)."""
        k = self.kind
        r = self(t)
        if k == "sine":
            if t >= self.until_s:
                return r, 0.0, 0.0
            w = 2 * math.pi / self.period_s
            arg = w * t + self.phase_rad
            return r, self.amplitude * w * math.cos(arg), -self.amplitude * w * w * math.sin(arg)
        if k != "waypoints":
            return r, 0.0, 0.0
        ts, vs = self.times_s, self.values
        if t <= ts[0] or t >= ts[-1]:
            return r, 0.0, 0.0
        for i in range(1, len(ts)):
            if t <= ts[i]:
                T = ts[i] - ts[i - 1]
                dv = vs[i] - vs[i - 1]
                if self.shape == "smooth":
                    _, d1, d2 = smoothstep_derivs((t - ts[i - 1]) / T)
                    return r, dv * d1 / T, dv * d2 / (T * T)
                return r, dv / T, 0.0
        return r, 0.0, 0.0

    def end_value(self, duration_s: float) -> float:
        return self(duration_s)


@dataclass(frozen=True)
class Phase:
    kind: str
    duration_s: float
    refs: dict[str, Reference] = field(default_factory=dict)  # explicit channel references
    height_m: float = 1.0  # takeoff target
    speed_m_s: float = 0.5  # land descent speed
    name: str = ""


@dataclass(frozen=True)
class Limits:
    tilt_max_rad: float = math.radians(25.0)
    thrust_min_norm: float = 0.05
    thrust_max_norm: float = 0.9
    fence_xy_m: float = 3.0  # |x|, |y| from the arming point
    fence_h_max_m: float = 3.0  # height above the arming point
    pose_timeout_s: float = 0.1  # predict this long without pose, then hold
    hold_s: float = 0.5  # hold this long without pose, then land
    keeper_tilt_max_rad: float = math.radians(3.0)  # position keeper under roll/pitch references


@dataclass(frozen=True)
class Authority:
    """Control-authority monitors of the agent (offboard.agent.monitors); a duration of 0
    disables that monitor. Times are vehicle seconds, continuous."""

    thrust_sat_s: float = 2.0  # thrust command at a limit this long
    tilt_sat_s: float = 2.0  # tilt command at limits.tilt_max_deg this long
    att_err_deg: float = 15.0  # measured tilt away from the sent attitude target by more than
    att_err_s: float = 1.0  # ... this long
    ground_h_m: float = 0.05  # height below this while the reference is >= 3x higher ...
    ground_s: float = 1.5  # ... this long, outside take-off and landing = ground contact
    track_err_m: float = 1.0  # 3-D position error above this ...
    track_err_s: float = 3.0  # ... this long
    hold_s: float = 1.0  # reaction: hold the position this long, then land where it is


@dataclass(frozen=True)
class Mission:
    name: str
    description: str
    phases: tuple[Phase, ...]
    limits: Limits = Limits()
    controller: str = "fql-sni"
    setpoint: str = "attitude"
    source: str = ""
    vehicle: str = "paper"  # nominal model: simulator/vehicles/<name>.toml or a path
    authority: Authority = Authority()

    @property
    def duration_s(self) -> float:
        return sum(p.duration_s for p in self.phases)

    def shortened(self, factor: float) -> "Mission":
        """The same mission with every track/hold phase's duration scaled (for tests)."""
        phases = []
        for p in self.phases:
            if p.kind in ("track", "hold"):
                p = Phase(p.kind, p.duration_s * factor, p.refs, p.height_m, p.speed_m_s, p.name)
            phases.append(p)
        return Mission(self.name, self.description, tuple(phases), self.limits, self.controller,
                       self.setpoint, self.source, self.vehicle, self.authority)


@dataclass(frozen=True)
class RefPoint:
    """All references at one time: x, y, h (m, relative), roll, pitch, yaw (rad; yaw
    relative). roll/pitch are None when the mission does not prescribe them (the position
    loop then chooses them)."""

    t_s: float
    phase_index: int
    phase: str
    x: float
    y: float
    h: float
    yaw: float
    roll: float | None
    pitch: float | None
    done: bool
    # analytic reference derivatives of x, y, h (m/s, m/s^2; Reference.derivs); the
    # accelerations possibly taken a preview ahead (Trajectory.__call__)
    dx: float = 0.0
    dy: float = 0.0
    dh: float = 0.0
    ddx: float = 0.0
    ddy: float = 0.0
    ddh: float = 0.0


def smoothstep(a: float) -> float:
    """Minimum-jerk blend 0..1 (zero velocity and acceleration at both ends)."""
    a = min(max(a, 0.0), 1.0)
    return a * a * a * (10 - 15 * a + 6 * a * a)


def smoothstep_derivs(a: float) -> tuple[float, float, float]:
    """smoothstep(a) and its first and second derivatives with respect to a (0 outside 0..1)."""
    if a <= 0.0 or a >= 1.0:
        return smoothstep(a), 0.0, 0.0
    return smoothstep(a), 30.0 * a * a * (1 - a) * (1 - a), 60.0 * a * (1 - a) * (1 - 2 * a)


class Trajectory:
    """References r(t) of a mission: ``traj(t_s) -> RefPoint``. Channels a phase does not
    name keep the value they had at the end of the previous phase."""

    def __init__(self, mission: Mission):
        self.mission = mission
        self.starts: list[float] = []
        self.entry: list[dict[str, float]] = []  # channel values at each phase start
        state = {"x": 0.0, "y": 0.0, "h": 0.0, "yaw": 0.0}
        t = 0.0
        for p in mission.phases:
            self.starts.append(t)
            self.entry.append(dict(state))
            end = self._values(p, p.duration_s, state)
            state = {k: end[k] for k in ("x", "y", "h", "yaw")}  # roll/pitch never carry over
            t += p.duration_s
        self.end_s = t
        self.final = state

    @staticmethod
    def _values(p: Phase, tau: float, entry: dict[str, float]) -> dict[str, float]:
        out = dict(entry)
        if p.kind == "takeoff":
            out["h"] = entry["h"] + (p.height_m - entry["h"]) * smoothstep(tau / p.duration_s)
        elif p.kind == "land":
            out["h"] = max(entry["h"] - p.speed_m_s * tau, -0.2)  # aims below ground: touchdown
        for ch, ref in p.refs.items():
            out[ch] = ref(tau)
        return out

    @staticmethod
    def _derivs(p: Phase, tau: float, entry: dict[str, float]) -> dict[str, tuple[float, float]]:
        """(r', r'') of x, y, h at tau into phase p (zero at and after the phase's end)."""
        out = {ch: (0.0, 0.0) for ch in ("x", "y", "h")}
        if tau >= p.duration_s:
            return out
        if p.kind == "takeoff":
            _, d1, d2 = smoothstep_derivs(tau / p.duration_s)
            dh, T = p.height_m - entry["h"], p.duration_s
            out["h"] = (dh * d1 / T, dh * d2 / (T * T))
        elif p.kind == "land" and entry["h"] - p.speed_m_s * tau > -0.2:
            out["h"] = (-p.speed_m_s, 0.0)
        for ch in ("x", "y", "h"):
            if ch in p.refs:
                out[ch] = p.refs[ch].derivs(tau)[1:]
        return out

    def phase_at(self, t_s: float) -> int:
        for i in range(len(self.starts) - 1, -1, -1):
            if t_s >= self.starts[i]:
                return i
        return 0

    def derivs_at(self, t_s: float) -> dict[str, tuple[float, float]]:
        """(r', r'') of x, y, h at mission time t_s (analytic; zero after the end)."""
        i = self.phase_at(t_s)
        p = self.mission.phases[i]
        tau = min(t_s - self.starts[i], p.duration_s)
        return self._derivs(p, max(tau, 0.0), self.entry[i])

    def __call__(self, t_s: float, preview_s: tuple[float, float, float] | None = None) -> RefPoint:
        """References at t_s; ``preview_s`` (x, y, h): take r'' from t_s + preview (the
        agent's feed-forward leads the inner loop's lag and delay)."""
        i = self.phase_at(t_s)
        p = self.mission.phases[i]
        tau = min(t_s - self.starts[i], p.duration_s)
        v = self._values(p, max(tau, 0.0), self.entry[i])
        d = self._derivs(p, max(tau, 0.0), self.entry[i])
        acc = [d["x"][1], d["y"][1], d["h"][1]]
        if preview_s is not None:
            ahead: dict[float, dict] = {}  # one evaluation per distinct preview
            for j, (ch, pv) in enumerate(zip(("x", "y", "h"), preview_s)):
                if pv > 0:
                    if pv not in ahead:
                        ahead[pv] = self.derivs_at(t_s + pv)
                    acc[j] = ahead[pv][ch][1]
        return RefPoint(t_s, i, p.name or p.kind, v["x"], v["y"], v["h"], v["yaw"],
                        v.get("roll"), v.get("pitch"), t_s >= self.end_s,
                        d["x"][0], d["y"][0], d["h"][0], *acc)


# --- loading and validation ---------------------------------------------------------
class _Ctx:
    def __init__(self, path: str):
        self.path = path

    def err(self, key: str, problem: str) -> MissionError:
        return MissionError(f"{self.path}: key '{key}': {problem}")

    def number(self, table: dict, key: str, where: str, default=None, lo=None, hi=None,
               positive=False) -> float:
        full = f"{where}.{key}" if where else key
        if key not in table:
            if default is None:
                raise self.err(full, "missing (required)")
            return default
        v = table[key]
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise self.err(full, f"must be a number, got {v!r}")
        try:
            v = float(v)
        except OverflowError:  # an integer beyond the float range (TOML integers are unbounded here)
            raise self.err(full, f"must be finite, got an integer of {v.bit_length()} bits") from None
        if not math.isfinite(v):
            raise self.err(full, f"must be finite, got {v}")
        if positive and v <= 0:
            raise self.err(full, f"must be > 0, got {v:g}")
        if lo is not None and v < lo:
            raise self.err(full, f"must be >= {lo:g}, got {v:g}")
        if hi is not None and v > hi:
            raise self.err(full, f"must be <= {hi:g}, got {v:g}")
        return v

    def known(self, table: dict, allowed: set[str], where: str) -> None:
        for k in table:
            if k not in allowed:
                raise self.err(f"{where}.{k}" if where else k,
                               f"unknown key (allowed: {', '.join(sorted(allowed))})")


_REF_KEYS = {
    "constant": ("value",),
    "step": ("initial", "final", "t_step_s"),
    "sine": ("offset", "amplitude", "period_s", "phase_deg"),
    "square": ("offset", "amplitude", "period_s", "phase_deg"),
    "waypoints": ("times_s", "values"),
}
MIN_PERIOD_S = 0.1  # sine / square / figure-eight periods: 10 control periods at least
# limits on reference values, so that a typo cannot fly into the ceiling
_MAX_ABS = {"x": 20.0, "y": 20.0, "h": 10.0, "roll": 35.0, "pitch": 35.0, "yaw": 360.0}


def _parse_ref(ctx: _Ctx, ch: str, t: dict, where: str) -> Reference:
    if not isinstance(t, dict):
        raise ctx.err(where, "must be a table like { type = \"constant\", value_m = 1.0 }")
    kind = t.get("type")
    if not isinstance(kind, str) or kind not in _REF_KEYS:
        raise ctx.err(f"{where}.type", f"must be one of {', '.join(_REF_KEYS)}, got {kind!r}")
    unit = "_deg" if ch in ANGLE_CHANNELS else "_m"
    scale = math.pi / 180 if ch in ANGLE_CHANNELS else 1.0
    value_keys = {"value", "initial", "final", "offset", "amplitude", "values"}
    allowed = {"type"} | {k + unit if k in value_keys else k for k in _REF_KEYS[kind]}
    if kind == "waypoints":
        allowed |= {"shape"}
    ctx.known(t, allowed, where)
    kw: dict = {"kind": kind}
    if kind == "waypoints":
        shape = t.get("shape", "linear")
        if shape not in ("linear", "smooth"):
            raise ctx.err(f"{where}.shape", f"must be \"linear\" or \"smooth\", got {shape!r}")
        kw["shape"] = shape
    lim = _MAX_ABS[ch]
    for k in _REF_KEYS[kind]:
        key = k + unit if k in value_keys else k
        if k == "times_s" or k == "values":
            arr = t.get(key)
            if not isinstance(arr, list) or len(arr) < 2:
                raise ctx.err(f"{where}.{key}", "must be a list of at least 2 numbers")
            vals = []
            for j, x in enumerate(arr):
                vals.append(ctx.number({key: x}, key, where, lo=-lim if k == "values" else 0.0,
                                       hi=lim if k == "values" else None))
            kw[k] = tuple(v * scale for v in vals) if k == "values" else tuple(vals)
        elif k == "period_s":  # a bound, not just > 0: 5e-324 s made sin(t / period) sin(inf)
            kw[k] = ctx.number(t, key, where, positive=True, lo=MIN_PERIOD_S)
        elif k == "phase_deg":
            kw["phase_rad"] = math.radians(ctx.number(t, key, where, default=0.0))
        elif k == "t_step_s":
            kw[k] = ctx.number(t, key, where, lo=0.0)
        else:
            kw[k] = scale * ctx.number(t, key, where, default=0.0 if k == "offset" else None,
                                       lo=-lim, hi=lim)
    if kind == "waypoints":
        if len(kw["times_s"]) != len(kw["values"]):
            raise ctx.err(f"{where}.times_s", f"has {len(kw['times_s'])} entries but "
                          f"values{unit} has {len(kw['values'])}")
        if any(b <= a for a, b in zip(kw["times_s"], kw["times_s"][1:])):
            raise ctx.err(f"{where}.times_s", "must be strictly increasing")
    if kind in ("sine", "square") and abs(kw["offset"]) + abs(kw["amplitude"]) > lim * scale:
        raise ctx.err(where, f"offset + amplitude exceeds the {lim:g}{unit[1:]} limit")
    return Reference(**kw)


def _figure8(ctx: _Ctx, t: dict, where: str) -> dict[str, Reference]:
    """A lemniscate (Gerono): x = (A/2) sin(wt), y = (B/2) sin(2wt) for ``laps`` periods,
    then held: two analytic sines (exact r', r'' for the agent's feed-forward)."""
    ctx.known(t, {"type", "size_x_m", "size_y_m", "period_s", "laps"}, where)
    a = ctx.number(t, "size_x_m", where, positive=True, hi=_MAX_ABS["x"])
    b = ctx.number(t, "size_y_m", where, positive=True, hi=_MAX_ABS["y"])
    period = ctx.number(t, "period_s", where, positive=True, lo=MIN_PERIOD_S)
    laps = ctx.number(t, "laps", where, default=1.0, positive=True)
    end = period * laps
    return {"x": Reference("sine", amplitude=a / 2, period_s=period, until_s=end),
            "y": Reference("sine", amplitude=b / 2, period_s=period / 2, until_s=end)}


def _parse_authority(ctx: _Ctx, at) -> Authority:
    if not isinstance(at, dict):
        raise ctx.err("authority", "must be a table")
    d = Authority()
    names = {f: getattr(d, f) for f in d.__dataclass_fields__}
    ctx.known(at, set(names), "authority")
    bounds = {"att_err_deg": (1.0, 90.0), "ground_h_m": (0.0, 1.0), "track_err_m": (0.05, 20.0)}
    vals = {}
    for k, default in names.items():
        lo, hi = bounds.get(k, (0.0, 60.0))
        vals[k] = ctx.number(at, k, "authority", default, lo, hi)
    return Authority(**vals)


def parse_mission(data: dict, source: str = "<mission>") -> Mission:
    """Validate a parsed TOML document and build the Mission."""
    ctx = _Ctx(source)
    ctx.known(data, {"mission", "limits", "authority", "phase"}, "")
    m = data.get("mission")
    if not isinstance(m, dict):
        raise ctx.err("mission", "missing [mission] table")
    ctx.known(m, {"name", "description", "controller", "setpoint", "vehicle"}, "mission")
    vehicle = m.get("vehicle", "paper")
    if not isinstance(vehicle, str) or not vehicle:
        raise ctx.err("mission.vehicle", "must be a vehicle name (simulator/vehicles) or a path")
    name = m.get("name")
    if not isinstance(name, str) or not name:
        raise ctx.err("mission.name", "must be a non-empty string")
    controller = m.get("controller", "fql-sni")
    if controller not in CONTROLLERS:
        raise ctx.err("mission.controller", f"must be one of {', '.join(CONTROLLERS)}, got {controller!r}")
    setpoint = m.get("setpoint", "attitude")
    if setpoint not in SETPOINTS:
        raise ctx.err("mission.setpoint", f"must be one of {', '.join(SETPOINTS)}, got {setpoint!r}")
    lt = data.get("limits", {})
    if not isinstance(lt, dict):
        raise ctx.err("limits", "must be a table")
    ctx.known(lt, {"tilt_max_deg", "thrust_min_norm", "thrust_max_norm", "fence_xy_m",
                   "fence_h_max_m", "pose_timeout_s", "hold_s", "keeper_tilt_deg"}, "limits")
    d = Limits()
    limits = Limits(
        tilt_max_rad=math.radians(ctx.number(lt, "tilt_max_deg", "limits", math.degrees(d.tilt_max_rad), 1, 60)),
        thrust_min_norm=ctx.number(lt, "thrust_min_norm", "limits", d.thrust_min_norm, 0.0, 0.5),
        thrust_max_norm=ctx.number(lt, "thrust_max_norm", "limits", d.thrust_max_norm, 0.3, 1.0),
        fence_xy_m=ctx.number(lt, "fence_xy_m", "limits", d.fence_xy_m, positive=True),
        fence_h_max_m=ctx.number(lt, "fence_h_max_m", "limits", d.fence_h_max_m, positive=True),
        pose_timeout_s=ctx.number(lt, "pose_timeout_s", "limits", d.pose_timeout_s, positive=True, hi=2.0),
        hold_s=ctx.number(lt, "hold_s", "limits", d.hold_s, lo=0.0, hi=10.0),
        keeper_tilt_max_rad=math.radians(ctx.number(lt, "keeper_tilt_deg", "limits",
                                                    math.degrees(d.keeper_tilt_max_rad), 0.0, 10.0)))
    if limits.thrust_min_norm >= limits.thrust_max_norm:
        raise ctx.err("limits.thrust_min_norm", "must be below limits.thrust_max_norm")
    authority = _parse_authority(ctx, data.get("authority", {}))
    phases_t = data.get("phase")
    if not isinstance(phases_t, list) or not phases_t:
        raise ctx.err("phase", "missing: a mission needs at least one [[phase]]")
    phases: list[Phase] = []
    for i, pt in enumerate(phases_t):
        where = f"phase[{i}]"
        if not isinstance(pt, dict):
            raise ctx.err(where, "must be a table")
        kind = pt.get("kind")
        if kind not in PHASE_KINDS:
            raise ctx.err(f"{where}.kind", f"must be one of {', '.join(PHASE_KINDS)}, got {kind!r}")
        allowed = {"kind", "name", "duration_s"} | set(CHANNELS)
        if kind == "takeoff":
            allowed |= {"height_m"}
        if kind == "land":
            allowed |= {"speed_m_s"}
        if kind == "track":
            allowed |= {"path"}
        ctx.known(pt, allowed, where)
        refs: dict[str, Reference] = {}
        for ch in CHANNELS:
            if ch in pt:
                refs[ch] = _parse_ref(ctx, ch, pt[ch], f"{where}.{ch}")
        if "path" in pt:
            path = pt["path"]
            if not isinstance(path, dict) or path.get("type") != "figure8":
                raise ctx.err(f"{where}.path.type", "must be \"figure8\"")
            if "x" in refs or "y" in refs:
                raise ctx.err(f"{where}.path", "cannot be combined with x or y references")
            refs.update(_figure8(ctx, path, f"{where}.path"))
        if ("roll" in refs or "pitch" in refs) and ("x" in refs or "y" in refs):
            raise ctx.err(where, "roll/pitch references and x/y references exclude each other "
                          "(the position loop sets roll and pitch)")
        pname = pt.get("name", kind)
        if not isinstance(pname, str):
            raise ctx.err(f"{where}.name", "must be a string")
        height = speed = 0.0
        if kind == "takeoff":
            height = ctx.number(pt, "height_m", where, positive=True, hi=_MAX_ABS["h"])
            if height > limits.fence_h_max_m:
                raise ctx.err(f"{where}.height_m", f"{height:g} m is above limits.fence_h_max_m")
        if kind == "land":
            speed = ctx.number(pt, "speed_m_s", where, 0.5, lo=0.1, hi=2.0)
        default_duration = None
        if kind == "land":
            default_duration = 8.0
        if kind == "arm" and refs:
            raise ctx.err(where, "an arm phase takes no references (the vehicle is on the ground)")
        duration = ctx.number(pt, "duration_s", where, default_duration, positive=True, hi=600.0)
        phases.append(Phase(kind, duration, refs, height or 1.0, speed or 0.5, pname))
    first = 1 if phases[0].kind == "arm" else 0
    if len(phases) <= first or phases[first].kind != "takeoff":
        raise ctx.err(f"phase[{first}].kind", "the first phase must be a takeoff (optionally after one arm phase)")
    for i, p in enumerate(phases):
        if p.kind == "arm" and i != 0:
            raise ctx.err(f"phase[{i}].kind", "an arm phase may only come first")
    if phases[-1].kind != "land":
        raise ctx.err(f"phase[{len(phases) - 1}].kind", "the last phase must be a land")
    mission = Mission(name, str(m.get("description", "")), tuple(phases), limits, controller,
                      setpoint, source, vehicle, authority)
    _check_fence(ctx, mission)
    return mission


def _check_fence(ctx: _Ctx, mission: Mission) -> None:
    traj = Trajectory(mission)
    lim = mission.limits
    t, dt = 0.0, 0.05
    while t <= traj.end_s:
        r = traj(t)
        if abs(r.x) > lim.fence_xy_m or abs(r.y) > lim.fence_xy_m:
            raise ctx.err(f"phase[{r.phase_index}]", f"reference ({r.x:.2f}, {r.y:.2f}) m at "
                          f"t = {t:.2f} s leaves the geofence limits.fence_xy_m = {lim.fence_xy_m:g}")
        if r.h > lim.fence_h_max_m:
            raise ctx.err(f"phase[{r.phase_index}]", f"height {r.h:.2f} m at t = {t:.2f} s is "
                          f"above limits.fence_h_max_m = {lim.fence_h_max_m:g}")
        for ch in ("roll", "pitch"):
            v = getattr(r, ch)
            if v is not None and abs(v) > lim.tilt_max_rad:
                raise ctx.err(f"phase[{r.phase_index}].{ch}", f"{math.degrees(v):.1f} deg "
                              f"exceeds limits.tilt_max_deg")
        t += dt


def load_mission(path: str | Path) -> Mission:
    """Load and validate a mission file; MissionError names file, key and problem."""
    path = Path(path)
    try:
        text = path.read_bytes().decode("utf-8")  # TOML is UTF-8
    except OSError as exc:
        raise MissionError(f"{path}: cannot read mission file: {exc.strerror or exc}") from exc
    except UnicodeDecodeError as exc:
        raise MissionError(f"{path}: not valid TOML: not UTF-8 text (byte {exc.start}: {exc.reason})") from exc
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise MissionError(f"{path}: not valid TOML: {exc}") from exc
    except ValueError as exc:  # tomllib lets int()'s digit limit through (an integer > 4300 digits)
        raise MissionError(f"{path}: not valid TOML: {exc}") from exc
    except RecursionError as exc:  # arrays / inline tables nested thousands deep
        raise MissionError(f"{path}: not valid TOML: nested too deeply") from exc
    return parse_mission(data, str(path))


def builtin_names() -> list[str]:
    folder = resources.files("offboard") / "missions"
    return sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".toml"))


def resolve(name_or_path: str) -> Mission:
    """A built-in mission by name ('square') or a mission file by path."""
    if name_or_path in builtin_names():
        res = resources.files("offboard") / "missions" / f"{name_or_path}.toml"
        with resources.as_file(res) as p:
            return load_mission(p)
    p = Path(name_or_path)
    if p.suffix == ".toml" or p.exists():
        return load_mission(p)
    raise MissionError(f"{name_or_path}: no such mission (built-in: {', '.join(builtin_names())}; "
                       "or give a path to a .toml file)")
