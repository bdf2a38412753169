"""Timed events of the true plant: a payload picked up or dropped, a rotor that degrades.

One mechanism for every user of the plant: ``fqlsni compare`` (``offboard.compare``, events
from a scenario's ``[[event]]`` tables) and the MAVLink simulator (``simulator.vehicle``,
events from ``fqlsni sim --event``). An :class:`EventSchedule` is asked once per control
period, before the plant is integrated, to apply every event whose time has come; it
changes the plant through ``Quadrotor.set_params`` / ``Quadrotor.set_rotor_efficiency``
and returns the events it fired (the caller logs them with their time). The controller is
never told: its model, FL and mixer keep the nominal vehicle.

Kinds (times in s of the plant's clock: scenario time in ``compare``, simulated time since
boot in the simulator):

``payload``  the payload attached to the vehicle becomes ``mass_fraction`` x the base mass
             (0 drops it), a point mass at ``offset_frd_m`` from the centre of gravity
             (FRD, m; default 0.15 m below it). Mass m + m_p; inertia about the body origin
             by the parallel-axis theorem, Ixx += m_p (dy^2 + dz^2), Iyy += m_p (dx^2 + dz^2),
             Izz += m_p (dx^2 + dy^2). The plant has no centre-of-gravity offset, so the CG
             shift (m_p d / (m + m_p), 2.9 cm for +40 % at 0.15 m) is neglected.
``rotor``    rotor ``rotor`` (1..4, ``simulator.mixer`` layout: 1 back, 2 left, 3 front,
             4 right) produces ``efficiency`` x its thrust and drag torque (kf and km scaled
             together; 0.75 = a rotor that lost 25 %); 1 repairs it.

Text form (``fqlsni sim --event``): ``T:KIND[:KEY=VALUE,...]``, e.g.
``8:payload:mass_fraction=0.4``, ``14:payload:mass_fraction=0``, ``10:rotor:rotor=1,efficiency=0.75``
(``offset_frd_m=0/0/0.15`` for the payload offset).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from simulator.params import VehicleParams

KINDS = ("payload", "rotor")
DEFAULT_PAYLOAD_OFFSET_FRD_M = (0.0, 0.0, 0.15)
_KEYS = {"payload": {"t_s", "kind", "mass_fraction", "offset_frd_m"},
         "rotor": {"t_s", "kind", "rotor", "efficiency"}}
MAX_EVENT_TIME_S = 1e7


@dataclass(frozen=True)
class PlantEvent:
    """One timed change of the true plant (see the module docstring)."""

    t_s: float
    kind: str
    mass_fraction: float = 0.0  # payload: payload mass / base mass
    offset_frd_m: tuple[float, float, float] = DEFAULT_PAYLOAD_OFFSET_FRD_M  # payload position
    rotor: int = 1  # rotor: 1..4
    efficiency: float = 1.0  # rotor: factor on its kf and km

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"event kind must be one of {', '.join(KINDS)}, got {self.kind!r}")
        if not (math.isfinite(self.t_s) and 0.0 <= self.t_s <= MAX_EVENT_TIME_S):
            raise ValueError(f"event t_s must be in [0, {MAX_EVENT_TIME_S:g}] s, got {self.t_s!r}")
        if not (math.isfinite(self.mass_fraction) and 0.0 <= self.mass_fraction <= 2.0):
            raise ValueError(f"payload mass_fraction must be in [0, 2], got {self.mass_fraction!r}")
        if len(self.offset_frd_m) != 3 or not all(math.isfinite(x) and abs(x) <= 2.0 for x in self.offset_frd_m):
            raise ValueError(f"payload offset_frd_m must be 3 numbers within 2 m, got {self.offset_frd_m!r}")
        if not (isinstance(self.rotor, int) and 1 <= self.rotor <= 4):
            raise ValueError(f"rotor must be 1..4, got {self.rotor!r}")
        if not (math.isfinite(self.efficiency) and 0.0 <= self.efficiency <= 1.5):
            raise ValueError(f"rotor efficiency must be in [0, 1.5], got {self.efficiency!r}")

    def describe(self) -> str:
        """One line for logs, e.g. ``payload +40 % mass at (0, 0, 0.15) m FRD``."""
        if self.kind == "payload":
            if self.mass_fraction == 0.0:
                return "payload released (mass back to the base plant's)"
            off = ", ".join(f"{x:g}" for x in self.offset_frd_m)
            return f"payload +{100 * self.mass_fraction:g} % mass at ({off}) m FRD"
        return f"rotor {self.rotor} at {100 * self.efficiency:g} % thrust and drag torque"


def payload_params(base: VehicleParams, mass_fraction: float,
                   offset_frd_m=DEFAULT_PAYLOAD_OFFSET_FRD_M) -> VehicleParams:
    """``base`` carrying a point mass ``mass_fraction * base.mass_kg`` at ``offset_frd_m``."""
    m_p = mass_fraction * base.mass_kg
    dx, dy, dz = (float(v) for v in offset_frd_m)
    return dataclasses.replace(
        base,
        mass_kg=base.mass_kg + m_p,
        ixx_kg_m2=base.ixx_kg_m2 + m_p * (dy * dy + dz * dz),
        iyy_kg_m2=base.iyy_kg_m2 + m_p * (dx * dx + dz * dz),
        izz_kg_m2=base.izz_kg_m2 + m_p * (dx * dx + dy * dy),
    )


class EventSchedule:
    """The plant's events in time order; ``apply_due(plant, t_s)`` fires the due ones."""

    def __init__(self, events, base_params: VehicleParams) -> None:
        self.events = tuple(sorted(events, key=lambda e: e.t_s))
        self.base_params = base_params
        self._next = 0
        self.fired: list[tuple[float, PlantEvent]] = []  # (plant time it fired at, event)

    @property
    def pending(self) -> int:
        return len(self.events) - self._next

    def next_time_s(self) -> float:
        return self.events[self._next].t_s if self._next < len(self.events) else math.inf

    def apply_due(self, plant, t_s: float) -> list[PlantEvent]:
        """Apply every event with ``t_s_event <= t_s`` (1 ns tolerance) to ``plant``."""
        out = []
        while self._next < len(self.events) and self.events[self._next].t_s <= t_s + 1e-9:
            ev = self.events[self._next]
            self._next += 1
            if ev.kind == "payload":
                plant.set_params(payload_params(self.base_params, ev.mass_fraction, ev.offset_frd_m))
            else:
                plant.set_rotor_efficiency(ev.rotor, ev.efficiency)
            self.fired.append((t_s, ev))
            out.append(ev)
        return out


def _num(v, key: str, where: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ValueError(f"{where}: '{key}' must be a number, got {v!r}")
    try:
        f = float(v)
    except OverflowError:
        raise ValueError(f"{where}: '{key}' is out of range") from None
    if not math.isfinite(f):
        raise ValueError(f"{where}: '{key}' must be finite, got {v!r}")
    return f


def parse_event(table: dict, where: str = "event") -> PlantEvent:
    """A :class:`PlantEvent` from a TOML ``[[event]]`` table (errors name ``where`` and the key)."""
    if not isinstance(table, dict):
        raise ValueError(f"{where}: an event must be a table, got {table!r}")
    kind = table.get("kind")
    if kind not in KINDS:
        raise ValueError(f"{where}: 'kind' must be one of {', '.join(KINDS)}, got {kind!r}")
    extra = set(table) - _KEYS[kind]
    if extra:
        raise ValueError(f"{where}: unknown key(s) {', '.join(sorted(extra))} for a {kind} event "
                         f"(allowed: {', '.join(sorted(_KEYS[kind]))})")
    if "t_s" not in table:
        raise ValueError(f"{where}: missing key 't_s'")
    kw: dict = {"t_s": _num(table["t_s"], "t_s", where), "kind": kind}
    if kind == "payload":
        if "mass_fraction" not in table:
            raise ValueError(f"{where}: missing key 'mass_fraction'")
        kw["mass_fraction"] = _num(table["mass_fraction"], "mass_fraction", where)
        if "offset_frd_m" in table:
            off = table["offset_frd_m"]
            if not (isinstance(off, list) and len(off) == 3):
                raise ValueError(f"{where}: 'offset_frd_m' must be a list of 3 numbers, got {off!r}")
            kw["offset_frd_m"] = tuple(_num(x, "offset_frd_m", where) for x in off)
    else:
        r = table.get("rotor")
        if isinstance(r, bool) or not isinstance(r, int):
            raise ValueError(f"{where}: 'rotor' must be an integer 1..4, got {r!r}")
        kw["rotor"] = r
        if "efficiency" not in table:
            raise ValueError(f"{where}: missing key 'efficiency'")
        kw["efficiency"] = _num(table["efficiency"], "efficiency", where)
    try:
        return PlantEvent(**kw)
    except ValueError as exc:
        raise ValueError(f"{where}: {exc}") from exc


def parse_event_text(text: str) -> PlantEvent:
    """``T:KIND[:KEY=VALUE,...]`` (the ``--event`` option), e.g. ``10:rotor:rotor=1,efficiency=0.75``."""
    parts = text.split(":", 2)
    if len(parts) < 2:
        raise ValueError(f"event {text!r}: expected T:KIND[:KEY=VALUE,...]")
    try:
        t = float(parts[0])
    except ValueError:
        raise ValueError(f"event {text!r}: time {parts[0]!r} is not a number") from None
    table: dict = {"t_s": t, "kind": parts[1].strip()}
    if len(parts) == 3 and parts[2].strip():
        for item in parts[2].split(","):
            key, sep, val = item.partition("=")
            key = key.strip()
            if not sep or not key:
                raise ValueError(f"event {text!r}: expected KEY=VALUE, got {item!r}")
            try:
                if key == "offset_frd_m":
                    table[key] = [float(x) for x in val.split("/")]
                elif key == "rotor":
                    table[key] = int(val)
                else:
                    table[key] = float(val)
            except ValueError:
                raise ValueError(f"event {text!r}: {key} = {val!r} is not a number") from None
    return parse_event(table, f"event {text!r}")
