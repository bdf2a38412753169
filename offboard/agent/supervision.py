"""The agent's supervision of the vehicle and of itself: mode, link and parameter watch,
command results, touchdown, control authority, the pre-arm offboard-loss check, and the
verdict (hand-back, abort, failure). A mixin of ``offboard.agent.loop.Agent``; everything
here runs after the period's setpoint has been sent (``_housekeeping``) or before arming.
The decisions are pure functions elsewhere (``safety``, ``monitors``, ``preflight``,
``verdict``); this module applies them to the live vehicle."""

from __future__ import annotations

import math
import time

from pymavlink.dialects.v20 import common as mavlink

from offboard.agent.cascade import Command
from offboard.agent.estimator import State
from offboard.agent.monitors import Sample
from offboard.agent.preflight import LAND_VALUE, offboard_loss_outcome
from offboard.control.translational_fl import quat_angle_rad, quat_from_euler
from offboard.mission import RefPoint
from sitl_bridge.commands import decode_param

# results after which a mode change or arming is worth asking again (vehicle not ready yet)
TRANSIENT = (mavlink.MAV_RESULT_TEMPORARILY_REJECTED, mavlink.MAV_RESULT_DENIED)


class SupervisionMixin:
    def _drain_statustext(self) -> None:
        n = self.link.statustext_count
        if n != self._texts_seen:
            new = list(self.link.statustexts)[-min(n - self._texts_seen, len(self.link.statustexts)):]
            self._texts_seen = n
            for _, sev, text in new:
                self._event("vehicle", text, severity=sev)

    def _watch_authority(self, t: float, s: State, ref: RefPoint, rel, cmd: Command, tilt_sp: float) -> None:
        """Control-authority monitors (offboard.agent.monitors) on the period just sent
        (``tilt_sp``: its commanded tilt, rad); a trip: hold, then land where the vehicle is."""
        self._vehicle_att_err = self._vehicle_att_err_rad(t)
        r = cmd.refs_abs
        p = s.pos_ned_m
        err = math.sqrt((r["x"] - p[0]) ** 2 + (r["y"] - p[1]) ** 2 + (r["z"] - p[2]) ** 2)
        target = quat_from_euler(*cmd.att_sp_rad)
        trip = self.monitor.update(Sample(t, self._phase_kind(ref), cmd.thrust_norm, tilt_sp, s.quat_wxyz,
                                          self._prev_target_q, rel[2], ref.h, err,
                                          self._vehicle_landed() is True, self._vehicle_att_err))
        self._prev_target_q = target
        if trip is None:
            return
        hold_s = self.mission.authority.hold_s
        self._event("authority_lost", f"{trip}: {self.monitor.detail}; holding {hold_s:g} s, then landing",
                    monitor=trip)
        self._fail("lost_control", trip, self.monitor.detail)
        self._authority_hold = (t, hold_s)
        if self._land_override is None:
            self._start_agent_land(t, s, hold_s=hold_s)

    def _check_touchdown(self, t: float, s: State, ref: RefPoint, rel, thrust_norm: float = math.nan) -> None:
        """Touchdown while landing, whichever comes first: low and still by our pose for
        touchdown_hold_s; the vehicle's own land detector on the ground (EXTENDED_SYS_STATE);
        or resting: for touchdown_rest_s the reference more than 0.1 m below the vehicle, the
        thrust asked below 3/4 of the hover thrust (frozen while landing) and no vertical motion
        (in the air that thrust sinks at g/4 or more: it cannot stay still for 0.5 s).
        PX4 SIH's height estimate was seen 0.24-1.3 m above the arming height with the vehicle
        on the ground: the agent waited 60 s for a height that never came, or its attitude
        monitor tripped on a vehicle that could not tilt (lost_control, exit 5)."""
        cfg = self.cfg
        landing = self._phase_kind(ref) == "land"
        still = abs(s.vel_ned_m_s[2]) < cfg.touchdown_vz_m_s
        low = rel[2] < cfg.touchdown_h_m and still and ref.h <= 0.0
        detector = landing and self._vehicle_landed() is True
        resting = landing and still and thrust_norm < 0.75 * self.hover.value and ref.h < rel[2] - 0.1
        if not resting:
            self._rest_since = math.nan
        elif math.isnan(self._rest_since):
            self._rest_since = t
        rested = resting and t - self._rest_since >= cfg.touchdown_rest_s
        if landing and (low or detector or rested):
            if math.isnan(self._touch_since):
                self._touch_since = t
            elif t - self._touch_since >= cfg.touchdown_hold_s or rested:
                why = "" if low else (", the vehicle's land detector on ground" if detector else
                                      f", resting: thrust {thrust_norm:.2f} < 3/4 of the hover thrust, no vertical motion")
                self._event("touchdown", f"h {rel[2]:.3f} m" + why)
                self._touchdown_planned = self._land_override is None and self._authority_hold is None
                self._disarm_sent_t = math.nan  # sent once the vehicle's land detector agrees
                self._goto("disarming", t)
                return
        else:
            self._touch_since = math.nan
        if ref.done and t - self.t_arm > self.traj.end_s + cfg.land_timeout_s:
            self._fail("failsafe", "no_touchdown", f"no touchdown {cfg.land_timeout_s:g} s after the mission end")
            self._release(t, f"no touchdown {cfg.land_timeout_s:g} s after the mission end")

    def _vehicle_att_err_rad(self, t: float) -> float:
        """The vehicle's own attitude error: ATTITUDE_TARGET vs ATTITUDE_QUATERNION, both from
        the last 0.3 s of the vehicle's clock and within 0.1 s of each other; 0 if unknown."""
        latest = self.link.latest
        tgt, att = latest.get("ATTITUDE_TARGET"), latest.get("ATTITUDE_QUATERNION")
        if tgt is None or att is None:
            return 0.0
        t_tgt, t_att = tgt.time_boot_ms * 1e-3, att.time_boot_ms * 1e-3
        if abs(t_tgt - t_att) > 0.1 or t - min(t_tgt, t_att) > 0.3 or tgt.type_mask & 128:
            return 0.0  # stale, or bit 7: the target's attitude is to be ignored
        return quat_angle_rad(tuple(tgt.q), (att.q1, att.q2, att.q3, att.q4))

    def _vehicle_landed(self) -> bool | None:
        """The vehicle's land detector (EXTENDED_SYS_STATE): True on the ground, None if the
        vehicle sends no landed state."""
        ext = self.link.latest.get("EXTENDED_SYS_STATE")
        if ext is None or ext.landed_state == mavlink.MAV_LANDED_STATE_UNDEFINED:
            return None
        return ext.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND

    def _step_disarming(self, t: float) -> None:
        """After touchdown: idle thrust until the vehicle's land detector says landed, then
        disarm (PX4 refuses "Disarming denied: not landed" before; it may also disarm by
        itself, COM_DISARM_LAND). Without a landed state, or after ``land_detect_timeout_s``,
        disarm anyway; a disarm not confirmed in ``command_retry_s``: AUTO.LAND."""
        cfg = self.cfg
        if not self.link.status.armed:
            self._event("disarmed", f"{t - self._phase_t0:.2f} s after touchdown")
            self._goto("done", t)
        elif math.isnan(self._disarm_sent_t):
            landed = self._vehicle_landed()
            waited = t - self._phase_t0
            if landed is not False or waited > cfg.land_detect_timeout_s:
                if landed is False:
                    self._event("land_detector_timeout", f"vehicle not landed {waited:.1f} s after "
                                "touchdown: disarming anyway")
                elif landed:
                    self._event("vehicle_landed", f"land detector: on ground {waited:.2f} s after touchdown")
                self.runner.submit("disarm", self.link.disarm)
                self._disarm_sent_t = t
        elif t - self._disarm_sent_t > cfg.command_retry_s and not self.runner.busy:
            self._release(t, "disarm not confirmed: AUTO.LAND", fail=False)

    def _watch_mode(self, t: float) -> None:
        st = self.link.status
        if st.offboard and st.armed:
            self._mode_bad_since = math.nan
            return
        if math.isnan(self._mode_bad_since):
            self._mode_bad_since = t
            return
        if t - self._mode_bad_since >= self.cfg.mode_grace_s:
            if not st.armed:
                ref = self._reference(t, self.estimator.state, None)
                if self._phase_kind(ref) == "land":
                    self._event("disarmed", f"by the vehicle's land detector (mode {st.mode})")
                    self._touchdown_planned = self._land_override is None
                else:
                    self._event("disarmed_in_flight", f"vehicle disarmed (mode {st.mode})")
                    self._fail("failsafe", "disarmed_in_flight", f"vehicle disarmed in flight (mode {st.mode})")
                self._goto("done", t)
                return
            self._event("offboard_lost", f"vehicle left OFFBOARD: now {st.mode}")
            self._fail("failsafe", "offboard_lost", f"vehicle left OFFBOARD: now {st.mode}")
            if self.cfg.on_offboard_lost == "land" and st.mode not in ("AUTO.LAND", "AUTO.RTL"):
                self._release(t, "left OFFBOARD")
            else:
                self._goto("released", t)

    def _check_link(self, t: float) -> None:
        age = self.link.heartbeat_age_s() * self.cfg.clock_rate
        if age > self.cfg.link_timeout_s and not self._link_lost:
            self._link_lost = True
            self._link_lost_wall = time.monotonic()
            why = f"no HEARTBEAT for {age:.1f} s (vehicle clock) in phase {self.phase}"
            self._event("link_lost", why)
            if self.phase == "flying" and self._land_override is None:
                self._start_agent_land(t, self.estimator.state)
                why += ": landing by the agent's setpoints"
            self._fail("link_lost", "link_lost", why + self._last_known())
            if self.phase in ("prestream", "enter_offboard", "arming"):
                self._abort(t, "link lost before take-off")
        elif age <= self.cfg.link_timeout_s and self._link_lost:
            self._link_lost = False
            self._link_lost_wall = math.nan
            self._event("link_restored", "")
        if self._link_lost and self.phase in ("released", "disarming", "wait_pose") and \
                time.monotonic() - self._link_lost_wall > self.cfg.link_lost_exit_s:
            # nothing left to do without a link: the vehicle's own failsafes have it
            self._event("link_lost_exit", f"no link for {self.cfg.link_lost_exit_s:g} s more in phase "
                        f"{self.phase}: stopping{self._last_known()}")
            self._goto("done", t)

    def _poll_commands(self, t: float) -> None:
        if self._retry is not None and t >= self._retry[0] and not self.runner.busy:
            _, what, fn = self._retry
            self._retry = None
            self._event("command_retry", what)
            self.runner.submit(what, fn, *(("OFFBOARD",) if what == "OFFBOARD" else ()))
        done = self.runner.poll()
        if done is None:
            return
        what, err = done
        if err is None:
            self._event("command_ok", what)
            return
        self._event("command_failed", f"{what}: {err}")
        retry = {"arm": ("arming", self.link.arm), "OFFBOARD": ("enter_offboard", self.link.set_mode),
                 "disarm": ("disarming", self.link.disarm)}
        if (what in retry and self.phase == retry[what][0] and getattr(err, "result", None) in TRANSIENT
                and t - self._phase_t0 < self.cfg.command_retry_s):
            fn = retry[what][1]
            self._retry = (t + 0.5, what, fn)  # the vehicle may just not be ready yet (EKF alignment)
            return
        if self.phase in ("prestream", "enter_offboard", "arming"):
            hint = ""
            if getattr(err, "result", None) in TRANSIENT:
                hint = (f" (refused for {self.cfg.command_retry_s:g} s after the vehicle reported ready "
                        "to arm; raise --command-retry if it needs longer)")
            text = self.link.last_statustext()
            self._abort(t, f"{what} refused: {err}{hint}" + (f"; vehicle says: {text}" if text else ""),
                        status="refused" if what in ("arm", "OFFBOARD") else "link_lost")
        elif self.phase == "disarming":
            self._release(t, "disarm refused", fail=False)

    def _release(self, t: float, why: str, fail: bool = True) -> None:
        """Hand the vehicle to its own AUTO.LAND and stop streaming (``fail``: the mission
        did not go as planned; False after a planned touchdown whose disarm was refused)."""
        if self.link.status.armed and self.link.status.mode != "AUTO.LAND":
            self.runner.submit("AUTO.LAND", self.link.set_mode, "AUTO.LAND")
        self._event("release", why)
        if fail:
            self._fail("failsafe", "release", why)
        self._goto("released", t)

    def _abort(self, t: float, why: str, status: str = "refused") -> None:
        self._fail(status, "abort", why)
        self._event("abort", why)
        self._goto("aborted", t)

    def _fail(self, status: str, cause: str, detail: str) -> None:
        """A failing verdict (the first one decides, offboard.agent.verdict)."""
        if self.verdict.fail(status, cause, detail, self._t):
            self._event("verdict", f"{status} ({cause}): {detail}", status=status, cause=cause)

    def _last_known(self) -> str:
        st = self.link.status
        s = self.estimator.state
        h = f", h {self._rel(s)[2]:.2f} m" if s is not None and self.origin is not None else ""
        return f"; last seen {'armed' if st.armed else 'disarmed'} in {st.mode}{h}"

    def _no_pose_reason(self) -> str:
        why = f"no usable pose within {self.cfg.startup_timeout_s:g} s"
        rej = {k: v for k, v in self.gate.counts.items() if v}
        src = getattr(self.pose, "rejections", None)
        if rej:
            why += f"; rejected by the pose gate: {rej}"
        if src:
            why += f"; rejected at the source: {dict(src)}"
        return why

    def _mission_as_planned(self) -> bool:
        """Touchdown in the mission's own landing, no override, nothing failed."""
        return self._touchdown_planned

    def _preflight(self) -> None:
        """Before arming: will the vehicle land by itself if the agent dies? (COM_OBL_RC_ACT,
        offboard.agent.preflight). Refuses to arm when it would not, unless configured."""
        mode = self.cfg.offboard_loss
        try:
            act = int(round(self.link.get_param("COM_OBL_RC_ACT", timeout_s=0.5, retries=3)))
        except Exception as exc:
            if mode == "allow":
                self._event("offboard_loss_unknown", f"COM_OBL_RC_ACT unreadable ({exc}); arming anyway")
                return
            if mode != "set_land":
                self._abort(0.0, f"COM_OBL_RC_ACT unreadable ({exc}): cannot tell whether the vehicle lands "
                            "without the agent (--offboard-loss-land sets it, --allow-unsafe-offboard-loss "
                            "skips the check)")
                return
            act = -1
        out = offboard_loss_outcome(act, self.cfg.own_position)
        self._event("offboard_loss_action", out.text, lands=out.lands)
        if out.lands:
            return
        if mode == "set_land":
            try:
                got = self.link.set_param("COM_OBL_RC_ACT", LAND_VALUE, timeout_s=0.5, retries=3)
            except Exception as exc:
                self._abort(0.0, f"could not set COM_OBL_RC_ACT = 4 (Land): {exc}")
                return
            self._params_set["COM_OBL_RC_ACT"] = got  # its late echoes are not a change under us
            self._event("param_set", f"COM_OBL_RC_ACT = {got:g} (Land), was {act}")
            return
        if mode == "allow":
            self._event("offboard_loss_unsafe", f"{out.text}; arming anyway (--allow-unsafe-offboard-loss)")
            return
        self._abort(0.0, f"{out.text}: the vehicle would not land if the agent died. Set COM_OBL_RC_ACT = 4 "
                    "(Land), e.g. `fqlsni fly --offboard-loss-land`, or accept the risk with "
                    "--allow-unsafe-offboard-loss")

    def _watch_params(self) -> None:
        """From here on, any PARAM_VALUE is one the agent did not ask for: a change under it."""
        if self.phase != "aborted":
            self._param_sub = self.link.subscribe("PARAM_VALUE", maxsize=64)

    def _drain_params(self) -> None:
        """A PARAM_VALUE the agent did not cause: someone changed a parameter under it (PX4
        broadcasts a change on every link). The echo of the agent's own PARAM_SET is not one."""
        sub = self._param_sub
        if sub is None:
            return
        while (m := sub.get(0.0)) is not None:
            name = m.param_id.decode(errors="replace") if isinstance(m.param_id, bytes) else str(m.param_id)
            name = name.split("\x00", 1)[0]
            value = decode_param(m.param_value, m.param_type)
            if self._params_set.get(name) == value:
                continue
            self._params_set.pop(name, None)
            self.counts["params_changed"] = self.counts.get("params_changed", 0) + 1
            self._event("param_changed", f"{name} = {value:g} (PARAM_VALUE the agent did not ask for)",
                        param=name, value=value, sender=m.get_srcSystem())
