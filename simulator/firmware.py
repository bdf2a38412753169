"""The simulated PX4 v1.15 commander/navigator: arming, modes, offboard rules, failsafes.

Pure logic, no I/O and no clock of its own: every call takes the simulated time ``now_s``
and the current ``Estimate``. ``Firmware.update`` returns the ``Demand`` for the attitude
and rate loops. Statustexts go to ``outbox``; ``mode_changed`` tells the MAVLink endpoint
to send a HEARTBEAT at once.

PX4 behaviour reproduced (v1.15.4, measured in SITL and read in its source):
- Mode requirements as ``mode_requirements.cpp`` for a rotary wing: POSCTL needs local
  position, AUTO.LOITER/TAKEOFF need (local = global here) position, AUTO.LAND local
  altitude, OFFBOARD an offboard signal. Disarmed, any supported mode is accepted (the
  requirements are checked at arming); armed, an unmet requirement answers
  TEMPORARILY_REJECTED.
- Offboard signal (offboardCheck.cpp): the newest setpoint with thrust (attitude or body
  rates), or position/velocity setpoint (which also needs a valid local position), is
  younger than COM_OF_LOSS_T. Armed, OFFBOARD is accepted only with a signal; a signal
  lost in OFFBOARD runs the COM_OBL_RC_ACT action, falling back along PX4's chain when
  that mode's requirements fail.
- Boot (``simulator.boot``): during the preflight period arming is refused with PX4's
  "Arming denied: Resolve system health failures first" (the health checks fail while EKF2
  settles); ``arming_failure`` is the one rule behind arming, the SYS_STATUS PREARM_CHECK bit
  and HEARTBEAT STANDBY (PX4's ``canArm(nav_state)``).
- Arming denied (TEMPORARILY_REJECTED + STATUSTEXT) when attitude is not yet valid, the
  vehicle is tilted, the mode's requirements fail, the mode prevents arming (LAND, RTL),
  or COM_ARM_WO_GPS=0 and there is no GPS. Disarm refused unless landed or forced (21196).
- Landed / take-off from PX4's land detector (``simulator.land_detector``: thrust, velocity,
  rotation, three hysteresis stages of LNDMC_TRIG_TIME / 3), with "Takeoff detected" /
  "Landing detected"; EXTENDED_SYS_STATE's landed state from it and the mode.
- Auto-disarm COM_DISARM_LAND after landing, COM_DISARM_PRFLT after arming without takeoff.
- NAV_TAKEOFF -> AUTO.TAKEOFF to max(param7 AMSL, home + MIS_TAKEOFF_ALT), then AUTO.LOITER
  within NAV_MC_ALT_RAD (0.8 m); NAV_LAND -> AUTO.LAND at MPC_LAND_SPEED, disarm after landing.
The demand of each mode is ``simulator.mode_control``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum

from simulator.attitude_control import PositionControl, q_normalise
from simulator.boot import ARMING_DENIED_HEALTH, BootModel
from simulator.estimator import Estimate
from simulator.land_detector import LandDetector, LandInputs, TakeoffHandling
from simulator.mode_control import (  # noqa: F401
    ACRO,
    ALTCTL,
    LAND,
    LOITER,
    MANUAL,
    MISSION,
    NAV_MC_ALT_RAD_M,
    OFFBOARD,
    POSCTL,
    RTL,
    STABILIZED,
    TAKEOFF,
    Demand,
    ModeControlMixin,
)
from simulator.px4_params import ParamStore
from sitl_bridge.px4_modes import encode, name_of

# MAV_RESULT
ACCEPTED, TEMPORARILY_REJECTED, DENIED, UNSUPPORTED, FAILED = 0, 1, 2, 3, 4
# MAV_SEVERITY
SEV_CRITICAL, SEV_WARNING, SEV_NOTICE, SEV_INFO = 2, 4, 5, 6

TILT_ARM_LIMIT_RAD = math.radians(45.0)
FORCE_DISARM_MAGIC = 21196
G_M_S2 = 9.81
PREFLIGHT_REASON = "preflight checks running"  # arming_failure during the boot's preflight period
NO_PREFLIGHT = BootModel(0.0)  # a firmware on its own (unit tests): ready at once
HOME_AMSL_M = 488.0  # PX4 SITL's default home altitude


class LandedState(IntEnum):  # MAV_LANDED_STATE
    UNDEFINED = 0
    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


SUPPORTED_MODES = {POSCTL, ALTCTL, MANUAL, STABILIZED, ACRO, OFFBOARD, TAKEOFF, LOITER, LAND, RTL,
                   MISSION}
# COM_OBL_RC_ACT values -> target (None: terminate/disarm)
OBL_ACTIONS = {0: POSCTL, 1: ALTCTL, 2: STABILIZED, 3: RTL, 4: LAND, 5: LOITER}


@dataclass
class AttitudeSetpoint:
    """SET_ATTITUDE_TARGET as PX4 reads it (q FRD->NED, thrust 0..1, rates FRD rad/s)."""

    t_s: float
    q: tuple | None  # None when the attitude is ignored (body-rate control)
    rates_rad_s: tuple  # (roll, pitch, yaw) rates; yaw rate is a feed-forward with q
    thrust: float


@dataclass
class PositionSetpoint:
    """SET_POSITION_TARGET_LOCAL_NED (NED); each component None when ignored."""

    t_s: float
    pos: tuple | None
    vel: tuple | None
    yaw_rad: float | None
    yaw_rate_rad_s: float | None


@dataclass
class Home:
    pos_ned_m: tuple
    yaw_rad: float


@dataclass
class FirmwareCounters:
    rejected_setpoints: int = 0  # NaN / malformed setpoints dropped
    failsafes: int = 0


class Firmware(ModeControlMixin):
    """Commander + navigator + position control of the simulated PX4."""

    def __init__(self, params: ParamStore, has_gps: bool = False, boot: BootModel | None = None) -> None:
        self.params = params
        self.has_gps = has_gps
        self.boot = boot if boot is not None else NO_PREFLIGHT
        self.armed = False
        self.nav = POSCTL
        self.descend = False  # DESCEND failsafe (reported as AUTO.LAND)
        self.outbox: list[tuple[int, str]] = []
        self.mode_changed = False
        self.home: Home | None = None
        self.counters = FirmwareCounters()
        self.failsafe_active = False  # a failsafe chose the mode (HEARTBEAT CRITICAL) until the user picks one
        self.landed = True
        self.took_off = False
        self.landed_state = LandedState.ON_GROUND
        self._armed_at_s = 0.0
        self._landed_at_s = 0.0  # when the land detector declared "landed"
        self.land_detector = LandDetector()
        self.takeoff_ctl = TakeoffHandling()
        self._thrust_sp = 0.0  # collective thrust setpoint of the last step (the land detector's input)
        self._descend_sp_m_s = 0.0  # velocity setpoint down of the last step (0: none)
        self._att_sp: AttitudeSetpoint | None = None
        self._pos_sp: PositionSetpoint | None = None
        self._last_sp_s = -math.inf
        self._hold: tuple | None = None  # (pos, yaw) held by POSCTL/LOITER/LAND
        self._takeoff_target_d: float | None = None
        self._rtl_phase = "return"
        self.pos_ctrl = PositionControl()
        self._gains_version = -1
        self._last_est = Estimate()
        self._failsafe_reason = ""

    # ------------------------------------------------------------------ reporting
    @property
    def custom_mode(self) -> int:
        if self.descend:
            return encode(*LAND)
        return encode(*self.nav)

    @property
    def last_setpoint_s(self) -> float:
        """Simulated time of the newest accepted offboard setpoint (-inf: none yet)."""
        return self._last_sp_s

    @property
    def mode_name(self) -> str:
        return name_of(self.custom_mode)

    def say(self, severity: int, text: str) -> None:
        """A STATUSTEXT (the vehicle chunks texts over 50 characters, as PX4)."""
        self.outbox.append((severity, text))

    def _set_nav(self, nav: tuple, est: Estimate, reason: str = "") -> None:
        if nav != self.nav or self.descend:
            self.nav = nav
            self.descend = False
            self.mode_changed = True
            self._enter_mode(est)

    def _enter_mode(self, est: Estimate) -> None:
        yaw = est.euler_rad[2]
        self._hold = (tuple(est.pos_ned_m), yaw)
        self.pos_ctrl.reset()
        self._rtl_phase = "return"
        if self.nav == TAKEOFF:
            self._takeoff_target_d = None

    # ------------------------------------------------------------------ offboard stream
    def on_attitude_setpoint(self, sp: AttitudeSetpoint) -> bool:
        """Accept a SET_ATTITUDE_TARGET; False (and counted) if it is not usable."""
        if not math.isfinite(sp.thrust) or (sp.q is not None and not all(math.isfinite(c) for c in sp.q)) \
                or not all(math.isfinite(c) for c in sp.rates_rad_s):
            self.counters.rejected_setpoints += 1
            return False
        if sp.q is not None:
            try:
                sp.q = q_normalise(sp.q)
            except ValueError:
                self.counters.rejected_setpoints += 1
                return False
        sp.thrust = min(1.0, max(0.0, sp.thrust))
        self._att_sp, self._pos_sp = sp, None
        self._note_setpoint(sp.t_s)
        return True

    def on_position_setpoint(self, sp: PositionSetpoint) -> bool:
        """Accept a SET_POSITION_TARGET_LOCAL_NED; False (and counted) if not usable."""
        parts = [c for c in (sp.pos or ()) + (sp.vel or ()) if c is not None]
        if (sp.pos is None and sp.vel is None) or not all(math.isfinite(c) for c in parts) \
                or (sp.yaw_rad is not None and not math.isfinite(sp.yaw_rad)):
            self.counters.rejected_setpoints += 1
            return False
        self._pos_sp, self._att_sp = sp, None
        self._note_setpoint(sp.t_s)
        return True

    def _note_setpoint(self, t_s: float) -> None:
        self._last_sp_s = t_s

    def offboard_signal(self, now_s: float, est: Estimate, for_entry: bool = False) -> bool:
        """PX4's offboard_available (offboardCheck.cpp): a usable setpoint younger than
        COM_OF_LOSS_T; position/velocity setpoints also need a valid local position.
        The same rule gates entering OFFBOARD (for_entry) and keeps it (failsafe)."""
        if not (now_s - self._last_sp_s < self.params["COM_OF_LOSS_T"]):
            return False
        if self._pos_sp is not None and not est.position_valid:
            return False
        return True

    # ------------------------------------------------------------------ requirements
    def requirement_failure(self, nav: tuple, now_s: float, est: Estimate, for_entry: bool) -> str:
        """Why nav cannot run now ('' if it can)."""
        if not est.attitude_valid:
            return "attitude estimate not valid"
        if nav in (POSCTL, LOITER, TAKEOFF, RTL, MISSION) and not est.position_valid:
            return "no valid local position"
        if nav in (ALTCTL, LAND) and not est.z_valid:
            return "no valid altitude estimate"
        if nav == RTL and self.home is None:
            return "no home position"
        if nav == MISSION:
            return "no valid mission"
        if nav == OFFBOARD and not self.offboard_signal(now_s, est, for_entry):
            return "no offboard signal"
        return ""

    def _fallback(self, nav: tuple, now_s: float, est: Estimate) -> tuple:
        """PX4's fallback chain: the first of nav, ALTCTL/LAND, DESCEND that can run."""
        chain = {POSCTL: [POSCTL, ALTCTL, STABILIZED], ALTCTL: [ALTCTL, STABILIZED],
                 LOITER: [LOITER, LAND], RTL: [RTL, LAND], TAKEOFF: [TAKEOFF, LAND],
                 LAND: [LAND], STABILIZED: [STABILIZED], MANUAL: [MANUAL], ACRO: [ACRO]}
        for cand in chain.get(nav, [nav]):
            if not self.requirement_failure(cand, now_s, est, for_entry=False):
                return cand
        return ()  # DESCEND

    # ------------------------------------------------------------------ commands
    def arm(self, now_s: float, est: Estimate, arm: bool, forced: bool = False) -> int:
        if not arm:
            if not self.armed:
                return ACCEPTED
            if not (self.landed or forced):
                self.say(SEV_CRITICAL, "Disarming denied: not landed\t")
                return TEMPORARILY_REJECTED
            self._disarm("command")
            return ACCEPTED
        if self.armed:
            return ACCEPTED
        reason = self.arming_failure(now_s, est)
        if reason and not forced:
            self.say(SEV_CRITICAL, ARMING_DENIED_HEALTH if reason == PREFLIGHT_REASON else f"Arming denied: {reason}")
            return TEMPORARILY_REJECTED
        self.armed = True
        self.mode_changed = True
        self._armed_at_s = now_s
        self.took_off = False
        self._enter_mode(est)
        if est.position_valid:
            self.home = Home(tuple(est.pos_ned_m), est.euler_rad[2])
        self.say(SEV_INFO, "Armed by external command\t")
        return ACCEPTED

    def arming_failure(self, now_s: float, est: Estimate) -> str:
        """Why the vehicle cannot arm in its current mode now ('' if it can): PX4's
        ``canArm(nav_state)``, behind arming, the SYS_STATUS PREARM_CHECK bit and STANDBY."""
        roll, pitch, _ = est.euler_rad
        if not self.boot.preflight_done(now_s):
            return PREFLIGHT_REASON
        if not est.attitude_valid:
            return "attitude estimate not valid"
        if math.cos(roll) * math.cos(pitch) < math.cos(TILT_ARM_LIMIT_RAD):
            return "vehicle tilted"
        if self.descend or self.nav in (LAND, RTL):
            return f"not possible in {self.mode_name}"
        if not self.has_gps and int(self.params["COM_ARM_WO_GPS"]) == 0:
            return "no GPS (COM_ARM_WO_GPS=0)"
        return self.requirement_failure(self.nav, now_s, est, for_entry=True)

    def _disarm(self, why: str) -> None:
        self.armed = False
        self.mode_changed = True
        self.took_off = False
        self.failsafe_active = False
        self.say(SEV_INFO, f"Disarmed by {why}\t")

    def set_mode(self, now_s: float, est: Estimate, nav: tuple) -> int:
        """DO_SET_MODE with PX4 custom (main, sub)."""
        if nav not in SUPPORTED_MODES:
            return DENIED
        if nav == self.nav and not self.descend:
            return ACCEPTED
        if self.armed:
            reason = self.requirement_failure(nav, now_s, est, for_entry=True)
            if reason:
                self.say(SEV_CRITICAL, f"Switching to {name_of(encode(*nav))} is currently not possible")
                return TEMPORARILY_REJECTED
        self._set_nav(nav, est)
        self.failsafe_active = False
        return ACCEPTED

    def takeoff(self, now_s: float, est: Estimate, alt_amsl_m: float) -> int:
        min_rel = self.params["MIS_TAKEOFF_ALT"]
        rel = alt_amsl_m - HOME_AMSL_M if math.isfinite(alt_amsl_m) else min_rel
        if rel < min_rel:
            self.say(SEV_INFO, f"Using minimum takeoff altitude: {min_rel:.2f} m")
            rel = min_rel
        if self.armed and self.requirement_failure(TAKEOFF, now_s, est, for_entry=True):
            self.say(SEV_CRITICAL, "Takeoff denied: no valid position estimate")
            return TEMPORARILY_REJECTED
        self._set_nav(TAKEOFF, est)
        self.failsafe_active = False
        base_d = self.home.pos_ned_m[2] if self.home else est.pos_ned_m[2]
        self._takeoff_target_d = base_d - rel
        self._hold = (tuple(est.pos_ned_m), est.euler_rad[2])
        return ACCEPTED

    def land(self, now_s: float, est: Estimate) -> int:
        if self.armed and self.requirement_failure(LAND, now_s, est, for_entry=True):
            self.say(SEV_CRITICAL, "Land denied: no valid altitude estimate")
            return TEMPORARILY_REJECTED
        self._set_nav(LAND, est)
        self.failsafe_active = False
        return ACCEPTED

    # ------------------------------------------------------------------ periodic update
    def _land_detector(self, now_s: float, est: Estimate) -> None:
        """PX4's land detector on the last step's thrust setpoint; the commander's texts."""
        was_landed = self.landed
        a = est.acc_ned_m_s2
        self.landed = self.land_detector.update(now_s, LandInputs(
            self.armed, self._thrust_sp, self.climb_rate_control(), self._descend_sp_m_s, est.vel_ned_m_s,
            est.z_valid, est.xy_valid, est.rates_frd_rad_s,
            math.sqrt(a[0] * a[0] + a[1] * a[1] + (a[2] - G_M_S2) ** 2)), self.params)
        if self.armed and was_landed and not self.landed:
            self.took_off = True
            self.say(SEV_INFO, "Takeoff detected\t")
        elif self.armed and self.landed and not was_landed:
            self._landed_at_s = now_s
            self.say(SEV_INFO, "Landing detected\t")
        if self.landed:
            self.landed_state = LandedState.ON_GROUND
        elif self.nav == TAKEOFF and not self.descend:
            self.landed_state = LandedState.TAKEOFF
        elif self.nav == LAND or self.descend or (self.nav == RTL and self._rtl_phase == "land"):
            self.landed_state = LandedState.LANDING
        else:
            self.landed_state = LandedState.IN_AIR

    def _failsafes(self, now_s: float, est: Estimate) -> None:
        if self.descend:
            return
        if self.nav == OFFBOARD:
            if not self.offboard_signal(now_s, est, for_entry=False):
                self.counters.failsafes += 1
                self.failsafe_active = True
                act = int(self.params["COM_OBL_RC_ACT"])
                self.say(SEV_WARNING, "Failsafe activated: offboard signal lost")
                if act == 6:
                    self.say(SEV_CRITICAL, "Flight termination")
                    self._disarm("flight termination")
                    return
                if act == 7:
                    self._disarm("failsafe")
                    return
                self._apply_fallback(OBL_ACTIONS.get(act, POSCTL), now_s, est)
            return
        if self.requirement_failure(self.nav, now_s, est, for_entry=False):
            self.counters.failsafes += 1
            self.failsafe_active = True
            self.say(SEV_WARNING, f"Failsafe activated: {self.requirement_failure(self.nav, now_s, est, False)}")
            self._apply_fallback(self.nav, now_s, est)

    def _apply_fallback(self, target: tuple, now_s: float, est: Estimate) -> None:
        nav = self._fallback(target, now_s, est)
        if nav:
            self._set_nav(nav, est)
        else:
            self.nav = LAND
            self.descend = True
            self.mode_changed = True
            self._enter_mode(est)

    def update(self, now_s: float, est: Estimate, dt_s: float) -> Demand:
        """Advance the state machine and produce the demand for the attitude/rate loops."""
        self._last_est = est
        self._refresh_gains()
        if self.home is None and est.position_valid and est.on_ground:
            self.home = Home(tuple(est.pos_ned_m), est.euler_rad[2])
        self._land_detector(now_s, est)
        self._descend_sp_m_s = 0.0
        d = self._update_armed(now_s, est, dt_s)
        self._thrust_sp = d.thrust if d.kind in ("attitude", "rates") else 0.0
        return d

    def _update_armed(self, now_s: float, est: Estimate, dt_s: float) -> Demand:
        if not self.armed:
            self.pos_ctrl.reset()
            self.takeoff_ctl.update(now_s, dt_s, False, self.landed, False, False, self.params)
            return Demand("off")
        self._failsafes(now_s, est)
        if not self.armed:
            return Demand("off")
        # auto-disarm
        t_land = self.params["COM_DISARM_LAND"]
        t_pre = self.params["COM_DISARM_PRFLT"]
        if self.landed and self.took_off and t_land > 0 and now_s - self._landed_at_s >= t_land:
            self._disarm("landing")
            return Demand("off")
        if self.landed and not self.took_off and t_pre > 0 and now_s - self._armed_at_s >= t_pre:
            self._disarm("auto preflight disarming")
            return Demand("off")
        self.takeoff_ctl.update(now_s, dt_s, True, self.landed, self._want_takeoff(est),
                                self.climb_rate_control(), self.params)
        return self._control(now_s, est, dt_s)
