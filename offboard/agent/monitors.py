"""Control-authority monitors: is the vehicle still doing what the agent asks?

Pure logic, one ``AuthorityMonitor.update`` per flying period after the command is known.
Each monitor is a condition that must hold continuously for its duration (vehicle seconds,
``offboard.mission.Authority``; a duration of 0 disables it) before it trips; the first one
that trips is returned once (its name is the verdict's cause) and the agent reacts: hold,
then land where it is (docs/reliability.md).

* ``thrust_saturation``: the thrust command at ``limits.thrust_max_norm`` (any flying phase),
  or at ``limits.thrust_min_norm`` outside landing, for ``thrust_sat_s``.
* ``tilt_saturation``: the commanded tilt at ``limits.tilt_max_deg`` for ``tilt_sat_s``.
* ``attitude_not_following``: the measured attitude more than ``att_err_deg`` away from the
  attitude target sent one period earlier, or the vehicle's own attitude (ATTITUDE_QUATERNION)
  that far from its own target (ATTITUDE_TARGET), for ``att_err_s``, while airborne (above
  0.15 m and not on the ground by the vehicle's land detector).
* ``ground_contact``: height below ``ground_h_m``, or the vehicle's own land detector on the
  ground (EXTENDED_SYS_STATE), while the reference asks for at least ``max(0.3 m, 3 ground_h_m)``,
  in track or hold phases, for ``ground_s``.
* ``tracking_error``: the 3-D position error above ``track_err_m`` in track or hold phases
  for ``track_err_s``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from offboard.control.translational_fl import quat_angle_rad
from offboard.mission import Authority, Limits

MONITORS = ("thrust_saturation", "tilt_saturation", "attitude_not_following", "ground_contact",
            "tracking_error")
SAT_EPS = 1e-3  # a command within this of a limit is at the limit
AIRBORNE_H_M = 0.15


@dataclass
class Sample:
    """What one period tells the monitors (NED, relative height up, radians)."""

    t_s: float
    phase_kind: str  # takeoff / hold / track / land (the agent's landing override: land)
    thrust_norm: float
    tilt_cmd_rad: float
    quat_meas_wxyz: tuple
    quat_target_prev_wxyz: tuple | None  # the attitude target sent one period earlier
    h_m: float
    ref_h_m: float
    pos_err_m: float
    vehicle_on_ground: bool = False  # the vehicle's land detector says landed (EXTENDED_SYS_STATE)
    vehicle_att_err_rad: float = 0.0  # the vehicle's ATTITUDE_TARGET vs its attitude (0: unknown)


@dataclass
class AuthorityMonitor:
    authority: Authority
    limits: Limits
    tripped: str = ""
    detail: str = ""
    worst: dict = field(default_factory=lambda: {m: 0.0 for m in MONITORS})  # longest run, s

    def __post_init__(self) -> None:
        self._since: dict[str, float] = {m: math.nan for m in MONITORS}

    def update(self, s: Sample) -> str | None:
        """The name of the monitor that trips at this sample (once), else None."""
        if self.tripped:
            return None
        a, lim = self.authority, self.limits
        flying = s.phase_kind in ("takeoff", "hold", "track", "land")
        tracking = s.phase_kind in ("hold", "track")
        # the vehicle's land detector overrules the height: PX4 SIH's height estimate was seen to
        # wander 1.3 m while the vehicle sat on the ground, and a vehicle on the ground cannot
        # follow an attitude (the ground_contact monitor judges a vehicle that should fly)
        airborne = s.h_m > AIRBORNE_H_M and not s.vehicle_on_ground
        at_max = s.thrust_norm >= lim.thrust_max_norm - SAT_EPS
        at_min = s.thrust_norm <= lim.thrust_min_norm + SAT_EPS and s.phase_kind != "land"
        att_err = (quat_angle_rad(s.quat_meas_wxyz, s.quat_target_prev_wxyz)
                   if s.quat_target_prev_wxyz is not None else 0.0)
        att_who = "attitude"
        if s.vehicle_att_err_rad > att_err:
            att_err, att_who = s.vehicle_att_err_rad, "vehicle's attitude"
        low = s.h_m < a.ground_h_m
        conditions = {
            "thrust_saturation": (a.thrust_sat_s, flying and (at_max or at_min),
                                  f"thrust {s.thrust_norm:.2f} at its limit"),
            "tilt_saturation": (a.tilt_sat_s, flying and s.tilt_cmd_rad >= lim.tilt_max_rad - math.radians(0.5),
                                f"tilt command {math.degrees(s.tilt_cmd_rad):.1f} deg at its limit"),
            "attitude_not_following": (a.att_err_s, flying and airborne and att_err > math.radians(a.att_err_deg),
                                       f"{att_who} {math.degrees(att_err):.1f} deg from its target"),
            "ground_contact": (a.ground_s, tracking and (low or s.vehicle_on_ground)
                               and s.ref_h_m >= max(0.3, 3 * a.ground_h_m),
                               f"h {s.h_m:.2f} m{'' if low else ' (the vehicle reports landed)'} "
                               f"with the reference at {s.ref_h_m:.2f} m"),
            "tracking_error": (a.track_err_s, tracking and s.pos_err_m > a.track_err_m,
                               f"position error {s.pos_err_m:.2f} m"),
        }
        for name, (dur, bad, text) in conditions.items():
            if not bad or dur <= 0:
                self._since[name] = math.nan
                continue
            if math.isnan(self._since[name]):
                self._since[name] = s.t_s
            run = s.t_s - self._since[name]
            self.worst[name] = max(self.worst[name], run)
            if run >= dur:
                self.tripped = name
                self.detail = f"{text} for {run:.2f} s (limit {dur:g} s)"
                return name
        return None
