"""The agent before take-off: first pose -> vehicle ready to arm -> setpoint stream ->
OFFBOARD -> armed (a mixin of offboard.agent.loop.Agent; every step runs in the timing loop,
once per period, so poses keep being forwarded to the vehicle's EKF2 while it waits).

Ready to arm is what the vehicle tells any MAVLink client (sitl_bridge.vehicle_readiness):
HEARTBEAT system_status past UNINIT/BOOT, the SYS_STATUS pre-arm bit, an attitude estimate on
the link. PX4 v1.15.4 SITL takes about 36 s after boot for that; the agent waits up to
``AgentConfig.ready_timeout_s`` (``fqlsni fly --ready-timeout``, default 90 s) with a progress
line every ``ready_report_s`` saying what it still waits for and the vehicle's own reason, and
ends ``refused`` (exit 6) with both if it never comes.
"""

from __future__ import annotations

import math
import time
from dataclasses import replace

from offboard.agent.cascade import Origin, idle_command
from offboard.agent.estimator import StateEstimator
from offboard.agent.hover import HoverConfig, HoverThrustEstimator
from sitl_bridge.vehicle_readiness import (LEAVE_OFFBOARD_EVERY_S, LEAVE_OFFBOARD_MODE, assess, stuck_in_offboard,
                                           vehicle_reason)

STARTUP_PHASES = ("wait_pose", "wait_ready", "prestream", "enter_offboard", "arming")


class StartupMixin:
    def _init_hover(self) -> None:
        cfg = self.cfg
        hov = cfg.hover_thrust_norm
        if hov is None:
            try:
                hov = self.link.get_param("MPC_THR_HOVER", timeout_s=0.5, retries=3)
                self._event("param", f"MPC_THR_HOVER = {hov:.3f}")
            except Exception as exc:
                hov = 0.5
                self._event("param_failed", f"MPC_THR_HOVER unreadable ({exc}); using 0.5")
        if not (0.05 <= hov <= 0.95):
            self._event("param_bad", f"MPC_THR_HOVER = {hov} out of range; using 0.5")
            hov = 0.5
        self.hover = HoverThrustEstimator(hov, cfg.g_m_s2, HoverConfig(rate_hz=cfg.rate_hz))
        self.hover_initial = hov

    def _init_drag(self) -> None:
        """The FL's drag term: configured, or PX4 SIH's own (SIH_KDV / SIH_MASS) when SIH is the
        vehicle's physics; 0 otherwise (a real vehicle: `fqlsni fly --drag-per-s`)."""
        drag = self.cfg.drag_per_s
        self.drag_known = drag is not None
        if drag is None:
            drag = 0.0
            why = self._sih_physics()
            if why:
                try:
                    kdv = self.link.get_param("SIH_KDV", timeout_s=0.5, retries=1)
                    mass = self.link.get_param("SIH_MASS", timeout_s=0.5, retries=1)
                    drag = kdv / mass if mass > 0 and math.isfinite(kdv / mass) else 0.0
                    self._event("param", f"{why}: SIH_KDV = {kdv:.3f}, SIH_MASS = {mass:.3f}: drag {drag:.3f} /s")
                    self.drag_known = True
                except Exception as exc:
                    self._event("param_failed", f"{why}, but SIH_KDV/SIH_MASS unreadable ({exc}): drag 0")
            else:
                self._event("param", "not PX4 SIH physics: drag 0 (--drag-per-s sets it)")
        if not (0.0 <= drag <= 10.0):
            self._event("param_bad", f"drag {drag} /s out of [0, 10]; using 0")
            drag = 0.0
        self.drag_per_s = drag
        self.cascade.cfg = replace(self.cascade.cfg, drag_per_s=drag)

    def _sih_physics(self) -> str:
        """Why SIH is the vehicle's physics ('' if not): an SIH airframe (SYS_AUTOSTART 10040-10049,
        sihsim_*) or SIH on a flight controller (SYS_HITL 2). A build with SIH compiled in has
        SIH_* parameters on every airframe (simulator_mavlink's none_iris too): they alone say
        nothing."""
        for name, ok in (("SYS_AUTOSTART", lambda v: 10040 <= v <= 10049), ("SYS_HITL", lambda v: v == 2)):
            try:
                v = int(round(self.link.get_param(name, timeout_s=0.5, retries=1)))
            except Exception:
                continue
            if ok(v):
                return f"{name} = {v} (SIH)"
        return ""

    def _readiness(self):
        link = self.link
        st = link.status
        have_hb = link.target_system and st.wall_s > 0
        return assess(link.latest, st.system_status if have_hb else None,
                      vehicle_reason(link.latest, link.statustexts))

    def _say(self, text: str) -> None:
        """A progress line for the user (the command prints it), also in events.jsonl."""
        self._event("progress", text)
        if self.notify is not None:
            self.notify(text)

    def _maybe_reacquire(self, pose) -> None:
        """Disarmed on the ground, a pose stream that jumped and stayed (PX4's EKF2 resets its
        local position when it starts fusing GPS, about 31 s after boot: 15 m on SIH) is
        locked again after ``reacquire_s`` of nothing but jump rejections: the estimate
        restarts, and the arming pose is taken from the new lock. Never once armed."""
        gate = self.gate
        if self.link.status.armed or gate.last_reason not in ("position_jump", "attitude_jump"):
            return
        t = pose.time_usec * 1e-6
        if gate.consecutive_rejects == 1 or math.isnan(self._jump_t0):
            self._jump_t0 = t
        if t - self._jump_t0 < self.cfg.reacquire_s:
            return
        last = self.estimator.state
        jump = math.dist(pose.pos_ned_m, last.pos_ned_m) if last is not None else math.nan
        self._event("pose_reacquire", f"poses jumped by {jump:.2f} m and stayed for {t - self._jump_t0:.1f} s "
                    f"on the ground ({gate.consecutive_rejects} rejected, {gate.last_reason}): locking again")
        gate.relock()
        self.estimator = StateEstimator(self.estimator.cfg)
        self._pose_wait_wall0 = time.monotonic()  # startup_timeout_s again for the new lock
        self._jump_t0 = math.nan
        if self.phase != "wait_pose":
            self._goto("wait_pose", t)

    def _leave_offboard_disarmed(self, wall: float) -> None:
        """A vehicle stuck disarmed in OFFBOARD never gets ready there
        (sitl_bridge.vehicle_readiness.stuck_in_offboard): ask for AUTO.LOITER first, again every
        2 s while it stays; the agent's own OFFBOARD request follows the setpoint pre-stream."""
        if not stuck_in_offboard(self.link.status) or self.runner.busy or wall < self._loiter_retry_wall:
            return
        if math.isnan(self._loiter_asked_wall):
            self._loiter_asked_wall = wall
            self._event("quirk_offboard_disarmed", "vehicle disarmed in OFFBOARD (not ready to arm there): "
                        f"{LEAVE_OFFBOARD_MODE} first")
        self._loiter_retry_wall = wall + LEAVE_OFFBOARD_EVERY_S
        self.runner.submit(LEAVE_OFFBOARD_MODE, self.link.set_mode, LEAVE_OFFBOARD_MODE)

    def _step_startup(self, s, t: float, wall: float, age: float = 0.0) -> None:
        cfg = self.cfg
        ph = self.phase
        yaw_now = s.euler_rad[2]
        if ph != "wait_pose" and age > self.mission.limits.pose_timeout_s:
            # no fresh pose: nothing more may happen before take-off (never arm on a prediction)
            self._event("pose_stale", f"no pose for {age:.2f} s in {ph}: waiting for poses again")
            if self.link.status.armed:
                self.runner.submit("disarm", self.link.disarm)
            self._goto("wait_pose", t)
            return
        if ph == "wait_pose":
            last = self._pose_wait_wall0 if math.isnan(self._last_pose_wall) else \
                max(self._last_pose_wall, self._pose_wait_wall0)
            if age > 0.0 and wall - last > cfg.startup_timeout_s:
                # poses once accepted, then none for that long (a stream rejected since): stop
                why = self._no_pose_reason()
                self._event("no_pose", why)
                self._fail("link_lost", "no_pose", why)
                self._goto("aborted", t)
                return
            if self.estimator.valid and age == 0.0:  # a pose accepted this period
                if math.isnan(self._ready_wall0):
                    self._ready_wall0 = wall
                self._goto("wait_ready", t)
            return
        if ph == "wait_ready":
            self._leave_offboard_disarmed(wall)
            r = self._readiness()
            if r.ready:
                waited = wall - self._ready_wall0
                if waited > 1.0:
                    self._say(f"vehicle ready to arm after {waited:.1f} s")
                self._startup_wall0 = wall
                self._goto("prestream", t)
                return
            waited = wall - self._ready_wall0
            if waited > cfg.ready_timeout_s:
                self._abort(t, f"vehicle not ready to arm after {cfg.ready_timeout_s:g} s: {r.line()}")
                return
            if r.waiting_for != self._ready_last or wall >= self._ready_next_report:
                self._ready_last = r.waiting_for
                self._ready_next_report = wall + cfg.ready_report_s
                self._say(f"{r.line()} [{waited:.0f} of {cfg.ready_timeout_s:g} s]")
            return
        q, thr = idle_command(yaw_now, 0.0)
        self._send(q, thr, None, t)
        if wall - self._startup_wall0 > cfg.startup_timeout_s + 10.0:
            self._abort(t, f"not flying {cfg.startup_timeout_s + 10:g} s after the vehicle was ready "
                           f"(mode {self.link.status.mode})")
        elif ph == "prestream" and t - self._phase_t0 >= cfg.prestream_s and not self.runner.busy:
            self.runner.submit("OFFBOARD", self.link.set_mode, "OFFBOARD")
            self._goto("enter_offboard", t)
        elif ph == "enter_offboard" and self.link.status.offboard and not self.runner.busy:
            self.runner.submit("arm", self.link.arm)
            self._goto("arming", t)
        elif ph == "arming" and self.link.status.armed:
            self.origin = Origin(s.pos_ned_m, yaw_now)
            self.t_arm = t
            self._t_ctrl = t
            self._reset_cascade = True  # after this period's send (the FQL draws take ms)
            self._event("armed", f"origin NED {tuple(round(v, 3) for v in s.pos_ned_m)} m, "
                        f"yaw {math.degrees(yaw_now):.1f} deg")
            self._goto("flying", t)
