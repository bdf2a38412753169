"""What each PX4 mode makes the attitude and rate loops do: the navigator and mc_pos_control
of the simulated firmware, a mixin of ``simulator.firmware.Firmware``.

Under climb-rate control (position modes, AUTO, OFFBOARD position/velocity setpoints, the
DESCEND failsafe) the thrust follows PX4's takeoff handling (``simulator.land_detector``):
idle until the mode asks to climb, a thrust ramp over MPC_TKO_RAMP_T, and no thrust once the
land detector sees ground contact in flight (mc_pos_control's "flying but ground contact").
Attitude and rate setpoints (OFFBOARD) and the manual modes pass their thrust straight on.

The simulator has no RC and no joystick, as PX4 SITL here: in POSCTL and ALTCTL PX4's
FlightModeManager cannot start the manual flight task without stick input and runs its
Descend task instead (level, down at MPC_LAND_SPEED; measured: the offboard-loss failsafe to
POSCTL lands the vehicle). The mode shown stays POSCTL / ALTCTL.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from simulator.attitude_control import PositionGains, q_from_euler
from simulator.estimator import Estimate
from simulator.land_detector import TakeoffState

# internal nav states: (main, sub) of PX4's custom mode; DESCEND is reported as AUTO.LAND
from sitl_bridge.px4_modes import AutoSubMode, MainMode

POSCTL = (MainMode.POSCTL, 0)
ALTCTL = (MainMode.ALTCTL, 0)
MANUAL = (MainMode.MANUAL, 0)
STABILIZED = (MainMode.STABILIZED, 0)
ACRO = (MainMode.ACRO, 0)
OFFBOARD = (MainMode.OFFBOARD, 0)
TAKEOFF = (MainMode.AUTO, AutoSubMode.TAKEOFF)
LOITER = (MainMode.AUTO, AutoSubMode.LOITER)
LAND = (MainMode.AUTO, AutoSubMode.LAND)
RTL = (MainMode.AUTO, AutoSubMode.RTL)
MISSION = (MainMode.AUTO, AutoSubMode.MISSION)
MANUAL_THRUST_MODES = (STABILIZED, MANUAL, ACRO)

NAV_MC_ALT_RAD_M = 0.8  # takeoff altitude acceptance radius (PX4 NAV_MC_ALT_RAD default)
TAKEOFF_MIN_CLIMB_M = 0.2  # FlightTask::_checkTakeoff: position setpoint this far above
TAKEOFF_MIN_VZ_M_S = 0.3  # ... or a climb rate above this asks for take-off


@dataclass
class Demand:
    """What the attitude/rate loops must do this step."""

    kind: str  # "off" (motors stopped), "idle" (armed on ground), "attitude", "rates"
    q_d: tuple = (1.0, 0.0, 0.0, 0.0)
    rates_rad_s: tuple = (0.0, 0.0, 0.0)
    thrust: float = 0.0
    yaw_rate_ff_rad_s: float = 0.0


class ModeControlMixin:
    """The demand of the current mode (needs the Firmware's state: nav, hold, setpoints, ...)."""

    def _refresh_gains(self) -> None:
        p = self.params
        if p.version == self._gains_version:
            return
        self._gains_version = p.version
        self.pos_ctrl.g = PositionGains(
            xy_p=p["MPC_XY_P"], z_p=p["MPC_Z_P"], xy_vel_p=p["MPC_XY_VEL_P_ACC"],
            xy_vel_i=p["MPC_XY_VEL_I_ACC"], xy_vel_d=p["MPC_XY_VEL_D_ACC"], z_vel_p=p["MPC_Z_VEL_P_ACC"],
            z_vel_i=p["MPC_Z_VEL_I_ACC"], z_vel_d=p["MPC_Z_VEL_D_ACC"], xy_vel_max=p["MPC_XY_VEL_MAX"],
            z_vel_max_up=p["MPC_Z_VEL_MAX_UP"], z_vel_max_dn=p["MPC_Z_VEL_MAX_DN"],
            tilt_max_rad=math.radians(p["MPC_TILTMAX_AIR"]), thr_hover=p["MPC_THR_HOVER"],
            thr_min=p["MPC_THR_MIN"], thr_max=p["MPC_THR_MAX"])

    # ------------------------------------------------------------------ what the land detector reads
    def climb_rate_control(self) -> bool:
        """PX4's vehicle_control_mode.flag_control_climb_rate_enabled for the current mode."""
        if self.descend:
            return True
        if self.nav == OFFBOARD:
            return self._pos_sp is not None
        return self.nav not in MANUAL_THRUST_MODES

    def _want_takeoff(self, est: Estimate) -> bool:
        """The mode's setpoint asks to climb (FlightTask::_checkTakeoff, FlightTaskAuto)."""
        if self.nav == TAKEOFF and not self.descend:
            return True
        psp = self._pos_sp
        if self.nav != OFFBOARD or psp is None:
            return False
        if psp.pos is not None and psp.pos[2] is not None and psp.pos[2] < est.pos_ned_m[2] - TAKEOFF_MIN_CLIMB_M:
            return True
        return psp.vel is not None and psp.vel[2] is not None and psp.vel[2] < -TAKEOFF_MIN_VZ_M_S

    # ------------------------------------------------------------------ control per mode
    def _idle(self) -> Demand:
        self.pos_ctrl.reset()
        return Demand("idle", thrust=0.0)

    def _position_demand(self, q: tuple, thrust: float, yaw_rate_ff: float = 0.0) -> Demand:
        """A climb-rate-controlled demand through PX4's takeoff handling."""
        state = self.takeoff_ctl.state
        if state < TakeoffState.RAMPUP or (state == TakeoffState.FLIGHT and self.land_detector.ground_contact.state):
            return self._idle()  # not taken off, or flying but ground contact: no thrust, no windup
        if state == TakeoffState.RAMPUP:  # PX4 ramps the climb-rate limit; here the thrust, without windup
            thrust *= self.takeoff_ctl.ramp
            self.pos_ctrl.vel_int = [0.0, 0.0, 0.0]
        return Demand("attitude", q, thrust=thrust, yaw_rate_ff_rad_s=yaw_rate_ff)

    def _control(self, now_s: float, est: Estimate, dt_s: float) -> Demand:
        hover = self.params["MPC_THR_HOVER"]
        yaw = est.euler_rad[2]
        if self._hold is None:
            self._hold = (tuple(est.pos_ned_m), yaw)
        hold_pos, hold_yaw = self._hold
        land_vel = (None, None, self.params["MPC_LAND_SPEED"])
        nav = self.nav
        if self.descend or nav in (POSCTL, ALTCTL):  # DESCEND, and the manual modes without sticks
            self._descend_sp_m_s = land_vel[2]
            if est.z_valid:
                q, t = self.pos_ctrl.update(est.pos_ned_m, est.vel_ned_m_s, hold_yaw, dt_s,
                                            vel_sp=(0.0, 0.0, land_vel[2]))
                return self._position_demand(q_from_euler(0.0, 0.0, hold_yaw), t)
            return self._position_demand(q_from_euler(0.0, 0.0, hold_yaw), 0.85 * hover)
        if nav == OFFBOARD:
            return self._offboard(est, dt_s, hold_yaw)
        if nav in (STABILIZED, MANUAL):
            if self.landed:
                return self._idle()
            return Demand("attitude", q_from_euler(0.0, 0.0, hold_yaw), thrust=hover)
        if nav == ACRO:
            if self.landed:
                return self._idle()
            return Demand("rates", rates_rad_s=(0.0, 0.0, 0.0), thrust=hover)
        if nav == LOITER:
            q, t = self.pos_ctrl.update(est.pos_ned_m, est.vel_ned_m_s, hold_yaw, dt_s, pos_sp=hold_pos)
            return self._position_demand(q, t)
        if nav == TAKEOFF:
            return self._takeoff_demand(est, dt_s, hold_pos, hold_yaw)
        if nav == LAND or (nav == RTL and self._rtl_phase == "land"):
            self._descend_sp_m_s = land_vel[2]
            q, t = self.pos_ctrl.update(est.pos_ned_m, est.vel_ned_m_s, hold_yaw, dt_s,
                                        pos_sp=(hold_pos[0], hold_pos[1], None), vel_sp=land_vel)
            return self._position_demand(q, t)
        if nav == RTL:
            home = self.home.pos_ned_m
            target = (home[0], home[1], hold_pos[2])
            if math.hypot(est.pos_ned_m[0] - home[0], est.pos_ned_m[1] - home[1]) < 0.3:
                self._rtl_phase = "land"
                self._hold = (target, hold_yaw)
            q, t = self.pos_ctrl.update(est.pos_ned_m, est.vel_ned_m_s, hold_yaw, dt_s, pos_sp=target)
            return self._position_demand(q, t)
        return self._idle()

    def _takeoff_demand(self, est: Estimate, dt_s: float, hold_pos: tuple, hold_yaw: float) -> Demand:
        if self._takeoff_target_d is None:
            base = self.home.pos_ned_m[2] if self.home else est.pos_ned_m[2]
            self._takeoff_target_d = base - self.params["MIS_TAKEOFF_ALT"]
        target = (hold_pos[0], hold_pos[1], self._takeoff_target_d)
        if abs(est.pos_ned_m[2] - self._takeoff_target_d) < NAV_MC_ALT_RAD_M and not self.landed:
            self._set_nav(LOITER, est)
            self._hold = (target, hold_yaw)
        if est.pos_ned_m[2] < self._takeoff_target_d + 1.0:  # last metre: position control
            q, t = self.pos_ctrl.update(est.pos_ned_m, est.vel_ned_m_s, hold_yaw, dt_s, pos_sp=target)
        else:
            q, t = self.pos_ctrl.update(est.pos_ned_m, est.vel_ned_m_s, hold_yaw, dt_s,
                                        pos_sp=(hold_pos[0], hold_pos[1], None),
                                        vel_sp=(None, None, -self.params["MPC_TKO_SPEED"]))
        return self._position_demand(q, t)

    def _offboard(self, est: Estimate, dt_s: float, hold_yaw: float) -> Demand:
        sp = self._att_sp
        if sp is not None:
            if sp.q is not None:
                return Demand("attitude", sp.q, thrust=sp.thrust, yaw_rate_ff_rad_s=sp.rates_rad_s[2])
            return Demand("rates", rates_rad_s=sp.rates_rad_s, thrust=sp.thrust)
        psp = self._pos_sp
        if psp is None:
            return self._idle()
        if psp.vel is not None and psp.vel[2] is not None:
            self._descend_sp_m_s = psp.vel[2]
        yaw = psp.yaw_rad if psp.yaw_rad is not None else hold_yaw
        q, t = self.pos_ctrl.update(est.pos_ned_m, est.vel_ned_m_s, yaw, dt_s, pos_sp=psp.pos,
                                    vel_sp=psp.vel)
        return self._position_demand(q, t, psp.yaw_rate_rad_s or 0.0)
