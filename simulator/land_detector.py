"""PX4 v1.15's multicopter land detector, and the position controller's takeoff state.

``LandDetector`` is ``src/modules/land_detector/MulticopterLandDetector.cpp`` (v1.15.4) on the
firmware's estimate and its last collective thrust setpoint (0..1):

- ground contact: low thrust (<= MPC_THR_MIN + 30 % of MPC_THR_HOVER - MPC_THR_MIN), no
  vertical movement (|vz| < LNDMC_Z_VEL_MAX, 2.5 x that once landed; needs a valid height
  estimate), no horizontal movement (|v_xy| <= LNDMC_XY_VEL_MAX); under climb-rate control
  (position modes, AUTO, OFFBOARD position/velocity) also a commanded descent (velocity
  setpoint down >= 1.1 LNDMC_Z_VEL_MAX) until maybe landed;
- maybe landed: ground contact, minimum thrust (climb-rate control: MPC_THR_MIN + 10 % of
  MPC_THR_HOVER - MPC_THR_MIN; otherwise MPC_MANTHR_MIN + 0.01), no roll/pitch rate above
  LNDMC_ROT_MAX (2.5 x once landed), no free fall (specific force < 2 m/s^2 for 0.3 s); with
  no height estimate, minimum thrust for 8 s instead of ground contact;
- landed: maybe landed.

Each stage turns true only after holding LNDMC_TRIG_TIME / 3, and false at once (PX4's
``systemlib::Hysteresis``): landing is declared about LNDMC_TRIG_TIME after its conditions
hold, take-off the moment the thrust rises above the minimum. Disarmed counts as landed.

``TakeoffHandling`` is mc_pos_control's (``Takeoff.cpp``): under climb-rate control an armed
vehicle keeps idle thrust for COM_SPOOLUP_TIME, then until its setpoint asks to climb
(``want_takeoff``), ramps the thrust up over MPC_TKO_RAMP_T, and is "flying" until landed
again; without climb-rate control (attitude / rate setpoints) it is flying as soon as armed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum

from simulator.px4_params import ParamStore

FREEFALL_TRIGGER_S = 0.3
FREEFALL_SPECIFIC_FORCE_M_S2 = 2.0
MIN_THRUST_NO_HEIGHT_S = 8.0


class Hysteresis:
    """PX4's ``systemlib::Hysteresis`` with a delay from false to true only."""

    def __init__(self, state: bool) -> None:
        self.state = state
        self._since: float | None = None

    def update(self, want: bool, now_s: float, delay_s: float) -> bool:
        if want == self.state:
            self._since = None
        elif not want:
            self.state, self._since = False, None
        else:
            if self._since is None:
                self._since = now_s
            if now_s - self._since >= delay_s:
                self.state, self._since = True, None
        return self.state


@dataclass
class LandInputs:
    """What PX4's land detector reads (NED / FRD, SI units)."""

    armed: bool
    thrust: float  # collective thrust setpoint 0..1 (vehicle_thrust_setpoint)
    climb_rate_control: bool  # vehicle_control_mode.flag_control_climb_rate_enabled
    descend_sp_m_s: float  # velocity setpoint down (trajectory_setpoint.velocity[2]; 0 if none)
    vel_ned_m_s: tuple
    z_valid: bool
    xy_valid: bool
    rates_frd_rad_s: tuple
    specific_force_m_s2: float  # norm of the specific force (9.8 at rest)


class LandDetector:
    """Ground contact, maybe landed, landed: PX4's three stages."""

    def __init__(self) -> None:
        self.freefall = Hysteresis(False)
        self.ground_contact = Hysteresis(True)
        self.maybe_landed = Hysteresis(True)
        self.landed = Hysteresis(True)
        self._min_thrust_8s = Hysteresis(False)

    def update(self, now_s: float, x: LandInputs, p: ParamStore) -> bool:
        """Advance the stages (in PX4's order, each on the others' newest state); returns landed."""
        stage_s = p["LNDMC_TRIG_TIME"] / 3.0
        was_landed = self.landed.state
        hover, thr_min = p["MPC_THR_HOVER"], p["MPC_THR_MIN"]
        freefall = self.freefall.update(x.specific_force_m_s2 < FREEFALL_SPECIFIC_FORCE_M_S2, now_s,
                                        FREEFALL_TRIGGER_S)
        # ground contact
        z_vel_max = p["LNDMC_Z_VEL_MAX"]
        vertical = not (x.z_valid and abs(x.vel_ned_m_s[2]) < z_vel_max * (2.5 if was_landed else 1.0))
        horizontal = x.xy_valid and math.hypot(x.vel_ned_m_s[0], x.vel_ned_m_s[1]) > p["LNDMC_XY_VEL_MAX"]
        contact = x.thrust <= thr_min + (hover - thr_min) * 0.3
        if x.climb_rate_control and not (self.maybe_landed.state or was_landed):
            contact = contact and x.descend_sp_m_s >= 1.1 * z_vel_max
        ground = self.ground_contact.update(not x.armed or (contact and not horizontal and not vertical),
                                            now_s, stage_s)
        # maybe landed
        if x.climb_rate_control:
            min_thrust = x.thrust <= thr_min + (hover - thr_min) * 0.1
        else:
            min_thrust = x.thrust <= p["MPC_MANTHR_MIN"] + 0.01
        min_8s = self._min_thrust_8s.update(min_thrust, now_s, MIN_THRUST_NO_HEIGHT_S)
        rot_max = math.radians(p["LNDMC_ROT_MAX"]) * (2.5 if was_landed else 1.0)
        rotating = math.hypot(x.rates_frd_rad_s[0], x.rates_frd_rad_s[1]) > rot_max
        still = min_thrust and not freefall and not rotating and (ground if x.z_valid else min_8s)
        maybe = self.maybe_landed.update(not x.armed or still, now_s, stage_s)
        return self.landed.update(not x.armed or maybe, now_s, stage_s)


class TakeoffState(IntEnum):  # takeoff_status.takeoff_state
    DISARMED = 0
    SPOOLUP = 1
    READY_FOR_TAKEOFF = 2
    RAMPUP = 3
    FLIGHT = 4


class TakeoffHandling:
    """mc_pos_control's takeoff state machine; ``ramp`` is the thrust scale while ramping up."""

    def __init__(self) -> None:
        self.state = TakeoffState.DISARMED
        self.ramp = 0.0
        self._armed_at_s: float | None = None

    def update(self, now_s: float, dt_s: float, armed: bool, landed: bool, want_takeoff: bool,
               climb_rate_control: bool, p: ParamStore) -> TakeoffState:
        if not armed:
            self.state, self._armed_at_s = TakeoffState.DISARMED, None
            return self.state
        if self._armed_at_s is None:
            self._armed_at_s = now_s
        if not climb_rate_control:  # PX4: takeoff skipped in non-altitude-controlled modes
            self.state = TakeoffState.FLIGHT
            return self.state
        if self.state == TakeoffState.DISARMED:
            self.state = TakeoffState.SPOOLUP
        if self.state == TakeoffState.SPOOLUP and now_s - self._armed_at_s >= p["COM_SPOOLUP_TIME"]:
            self.state = TakeoffState.READY_FOR_TAKEOFF
        if self.state == TakeoffState.READY_FOR_TAKEOFF and want_takeoff:
            self.state, self.ramp = TakeoffState.RAMPUP, 0.0
        if self.state == TakeoffState.RAMPUP:
            ramp_s = p["MPC_TKO_RAMP_T"]
            self.ramp = 1.0 if ramp_s <= dt_s else min(1.0, self.ramp + dt_s / ramp_s)
            if self.ramp >= 1.0:
                self.state = TakeoffState.FLIGHT
        elif self.state == TakeoffState.FLIGHT and landed:
            self.state = TakeoffState.READY_FOR_TAKEOFF
        return self.state
