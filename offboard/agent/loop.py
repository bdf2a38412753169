"""The 100 Hz offboard agent: pose in, setpoint out, one period at a time.

The loop is driven by pose arrivals: it blocks on the pose source with a deadline of
``deadline_periods`` periods (wall time = vehicle time / the measured rate of the pose clock,
at most ``clock_rate``). A pose that misses the deadline is counted and the period runs on a
predicted state; the pose watchdog
(``safety``) turns a longer gap into hold, then a blind landing. All timing is in the
vehicle's clock (pose time stamps), so the same agent flies at any simulation speed.

Every pose passes the plausibility gate (``pose_gate``) first; rejected ones are counted
and never reset the deadline. Phases: wait_pose -> prestream -> enter_offboard -> arming ->
flying -> disarming -> done, with ``released`` when the vehicle was handed back (left
OFFBOARD, pose lost, second Ctrl-C) and ``aborted`` when nothing flew (refused, no link,
pre-arm check). Every event goes to the log with its time; how the run ended is the
``verdict``. This module is the timing loop and the control period; supervision (mode, link,
commands, authority, pre-arm) is ``supervision.SupervisionMixin``, logging and summaries
``recording.RecordingMixin``. See docs/agent.md.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace


from offboard.agent import safety
from offboard.agent.monitors import AuthorityMonitor
from offboard.agent.pose_gate import PoseGate, PoseGateConfig
from offboard.agent.verdict import Verdict
from offboard.agent.cascade import Cascade, CascadeConfig, Command, Origin, idle_command
from offboard.agent.estimator import EstimatorConfig, State, StateEstimator
from offboard.agent.flight_stats import ErrorRecord, TimingSeries
from offboard.agent.fast_mavlink import AttitudeTargetPacker, OdometryForwarder
from offboard.agent.hover import HoverConfig, HoverThrustEstimator
from offboard.agent.offboard_protocol import CommandRunner
from offboard.agent.pose_sources import PoseSource
from offboard.agent.recording import CHANNELS, RecordingMixin
from offboard.agent.supervision import SupervisionMixin
from offboard.flightlog import FLUSH_INTERVAL_S, FlightLog
from offboard.mission import Mission, RefPoint, Trajectory
from sitl_bridge.connection import Link
from sitl_bridge.mocap import ForwardConfig, PoseForwarder
from sitl_bridge.gc_pacer import GcPacer
from sitl_bridge.quiet import QuietWindow

VEHICLE_CLOCK_MESSAGES = ("ATTITUDE", "ATTITUDE_QUATERNION")  # time_boot_ms: the vehicle's clock


@dataclass(frozen=True)
class AgentConfig:
    controller: str = "fql-sni"
    setpoint: str = "attitude"
    rate_hz: float = 100.0
    clock_rate: float = 1.0  # vehicle seconds per wall second (the simulator's --speed)
    deadline_periods: float = 1.5  # how long to wait for a pose before predicting
    prestream_s: float = 0.5  # setpoints streamed before OFFBOARD is requested
    forward_pose: bool = True  # re-send poses to the vehicle as vision ODOMETRY
    forward: ForwardConfig = ForwardConfig()
    mass_kg: float = 0.65  # nominal model
    g_m_s2: float = 9.81
    hover_thrust_norm: float | None = None  # None: read MPC_THR_HOVER
    link_timeout_s: float = 3.0  # vehicle clock without HEARTBEAT = link lost
    mode_grace_s: float = 0.3  # a mode other than OFFBOARD for this long = left OFFBOARD
    on_offboard_lost: str = "land"  # 'land': ask AUTO.LAND; 'release': leave it to the pilot
    startup_timeout_s: float = 10.0  # wall seconds to get a pose and to enter OFFBOARD
    command_retry_s: float = 8.0  # vehicle seconds to keep retrying a refused OFFBOARD/arm
    land_timeout_s: float = 8.0  # after the mission ends without touchdown -> AUTO.LAND
    release_timeout_s: float = 30.0  # vehicle seconds to wait for disarm after a hand-back
    touchdown_h_m: float = 0.1
    touchdown_vz_m_s: float = 0.3
    touchdown_hold_s: float = 0.3
    agent_land_speed_m_s: float = 0.5
    seed: int = 0
    log_flush_interval_s: float = FLUSH_INTERVAL_S  # flight.csv reaches the OS at least this often (wall)
    quiet: bool = True  # hold background threads while a period runs (sitl_bridge.quiet)
    gc_pacing: bool = True  # cyclic GC only right after a send (sitl_bridge.gc_pacer)
    gate: PoseGateConfig = PoseGateConfig()  # pose plausibility (offboard.agent.pose_gate)
    # pre-arm offboard-loss check (offboard.agent.preflight): 'check' refuses to arm when the
    # vehicle would not land without the agent, 'set_land' sets COM_OBL_RC_ACT = 4 first,
    # 'allow' arms anyway (logged)
    offboard_loss: str = "check"
    own_position: bool = False  # the vehicle keeps a position without our poses (GPS)
    summary_interval_s: float = 1.0  # summary.json rewritten this often (wall) during the flight
    link_lost_exit_s: float = 2.0  # wall seconds after link loss with nothing left to do -> exit

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz


@dataclass
class Progress:
    """What the live display shows (replaced each period, read from another thread)."""

    phase: str = "wait_pose"
    mission_phase: str = ""
    t_s: float = 0.0
    errors: dict = field(default_factory=dict)
    late: int = 0
    events: int = 0
    last_event: str = ""


class Agent(SupervisionMixin, RecordingMixin):
    def __init__(self, link: Link, pose: PoseSource, mission: Mission, cfg: AgentConfig,
                 log_dir, channels: dict | None = None, vehicle_label: str = ""):
        self.link, self.pose, self.mission, self.cfg = link, pose, mission, cfg
        self.traj = Trajectory(mission)
        self.estimator = StateEstimator(EstimatorConfig(rate_hz=cfg.rate_hz))
        self.cascade = Cascade(CascadeConfig(cfg.controller, cfg.setpoint, cfg.mass_kg, cfg.g_m_s2,
                                             mission.limits, cfg.seed), channels)
        self.forwarder = None
        if cfg.forward_pose:
            self.forwarder = (OdometryForwarder(link, cfg.forward) if cfg.forward.message == "odometry"
                              else PoseForwarder(link, cfg.forward))
        self._att_packer = AttitudeTargetPacker(link.target_system, link.target_component)
        self.runner = CommandRunner(link)
        self.vehicle_label = vehicle_label
        self.phase = "wait_pose"
        self.progress = Progress()
        self.interrupts = 0
        self.counts = dict(periods=0, poses=0, late_poses=0, predicted=0, rejected_poses=0,
                           overruns=0, hold_periods=0, limited=0, skipped_poses=0,
                           refs_ahead=0)
        gate_cfg = cfg.gate if cfg.gate != PoseGateConfig() else replace(cfg.gate, min_dt_s=0.4 * cfg.period_s)
        self.gate = PoseGate(gate_cfg, rate=cfg.clock_rate)
        self.monitor = AuthorityMonitor(mission.authority, mission.limits)
        self.verdict = Verdict()
        self._prev_target_q = None  # the attitude target of the previous flying period
        self._next_summary_wall = 0.0
        self._link_lost_wall = math.nan
        self._param_sub = None
        self._params_set: dict[str, float] = {}  # name -> value the agent itself set
        self._touchdown_planned = False
        self._log_error_reported = False
        self._rejections_reported: dict = {}
        self._authority_hold: tuple[float, float, float, float] | None = None  # t0, h, x, y
        # per-period wall timing, ms: compute = pose datagram read (the source's read_wall_s) ->
        # setpoint datagram sent (everything the period does before the send); control = the
        # pure control law inside it (estimator + cascade); log = everything after the send
        # (pose forward excluded: housekeeping, the CSV row, GC); period = between pose reads
        # constant memory however long the flight (offboard.agent.flight_stats)
        self.compute_ms = TimingSeries()
        self.control_ms = TimingSeries()
        self.log_ms = TimingSeries()
        self.period_ms = TimingSeries()
        self.jitter_ms = TimingSeries()  # |period - nominal|
        self._nominal_ms = cfg.period_s / cfg.clock_rate * 1e3
        self._control_s = 0.0
        self._pending_row: tuple | None = None
        self.hover: HoverThrustEstimator | None = None
        self.origin: Origin | None = None
        self.t_arm = math.nan
        self._gain_cols = [(ch, k) for ch, g in self.cascade.gains().items() for k in g]
        self._nan_body_head = (math.nan,) * 9  # sp_qw..sp_r, sp_thrust_norm, thrust_n of a row without a command
        self._ff_cols = ("x", "y", self.cascade.alt_channel)  # reference feed-forward, m/s^2
        self._nan_body_tail = (math.nan,) * (len(self.cascade.ch) + len(self._ff_cols) + len(self._gain_cols))
        # keeps the link's receive thread and the log writer off the interpreter while a
        # period runs (not the link's when the poses come through it)
        self.quiet = QuietWindow() if cfg.quiet else QuietWindow(0.0, 0.0)
        self._quiet_link = cfg.quiet and getattr(pose, "via_link", None) is not link
        if self._quiet_link:
            link.quiet = self.quiet
        self.gc = GcPacer(cfg.gc_pacing)
        self.log = FlightLog(log_dir, self._columns(), cfg.log_flush_interval_s,
                             quiet=self.quiet if cfg.quiet else None)
        self._rec = ErrorRecord(CHANNELS)  # the track and hold periods' errors, for the metrics
        self._phase_t0 = 0.0
        self._t_ctrl = math.nan
        self._last_pose_wall = math.nan
        self._age_s = 0.0  # vehicle seconds since the last pose, this period
        self._mode_bad_since = math.nan
        self._touch_since = math.nan
        self._land_override: tuple[float, float, float, float] | None = None  # t0, h0, x, y
        self._hold_logged = False
        self._link_lost = False
        self._last_cmd: Command | None = None
        self._wall0 = time.monotonic()
        self._last_loop_wall = math.nan
        self._t = 0.0
        self._retry: tuple | None = None
        self._deadline_wall = math.nan
        self._texts_seen = link.statustext_count
        self._rate_est = cfg.clock_rate  # measured vehicle-clock rate (the simulator may lag)
        self._rate_ref: tuple[float, float] | None = None  # (wall, pose t) a second ago
        self._after_send: tuple | None = None  # _check_touchdown's arguments, run after the send
        self._reset_cascade = False
        self._ref_ahead: tuple | None = None  # (t, landing override, RefPoint) for the next pose
        self._period_usec = int(round(cfg.period_s * 1e6))

    # --- public ---------------------------------------------------------------------
    @property
    def status(self) -> str:
        return self.verdict.status

    @property
    def error(self) -> str:
        return self.verdict.detail if self.verdict.failed else ""

    @property
    def exit_code(self) -> int:
        code = self.verdict.exit_code
        return 1 if code is None else code

    def interrupt(self) -> None:
        """Ctrl-C: first -> land here and disarm; second -> hand over to AUTO.LAND."""
        self.interrupts += 1

    def run(self) -> dict:
        """Fly the mission; returns the summary (also written to summary.json)."""
        self.log.write_summary(self._summary())
        try:
            self._init_hover()
            self._preflight()
            self._watch_params()
            self.gc.start()
            while self.phase not in ("done", "aborted"):
                self._iteration()
            if self.verdict.status == "running" and not self._mission_as_planned():
                self._fail("failsafe", "mission_incomplete", "the mission did not run to its planned landing")
            self.verdict.complete()
        except BaseException as exc:
            interrupted = isinstance(exc, KeyboardInterrupt)
            detail = f"{type(exc).__name__}: {exc}"
            self._fail("interrupted" if interrupted else "crashed", "interrupt" if interrupted else "crash",
                       detail)
            self._event("crash", detail)
            if self.link.status.armed:
                try:
                    self.link.set_mode("AUTO.LAND", timeout_s=0.3, retries=2)
                    self._event("auto_land", "requested AUTO.LAND after the crash")
                except Exception as exc2:
                    self._event("auto_land_failed", str(exc2))
            raise
        finally:
            self.gc.stop()
            self.quiet.disable()
            if self._quiet_link and self.link.quiet is self.quiet:
                self.link.quiet = None
            self.runner.close()
            if self._param_sub is not None:
                self._param_sub.close()
            self.log.close()  # first: it counts the rows that reached the disk
            self._check_log_health()
            summary = self._summary()
            self.log.write_summary(summary)  # the log's files are closed; this one is written anew
        return summary

    # --- one period -----------------------------------------------------------------
    def _iteration(self) -> None:
        cfg = self.cfg
        period = cfg.period_s
        period_wall = period / self._rate_est
        if self.phase == "wait_pose" or math.isnan(self._deadline_wall):
            deadline = time.monotonic() + 0.1
        else:
            deadline = self._deadline_wall
        while True:  # rejected poses do not end the wait: only a usable pose or the deadline
            raw = self.pose.receive(max(0.0, deadline - time.monotonic()))
            pose = self._gated(raw)
            if pose is not None or raw is None or time.monotonic() >= deadline:
                break
        wall = time.monotonic()
        if pose is not None:  # a backlog (the simulator bursting, a stall here): fly the newest
            while (newer := self.pose.receive(0.0)) is not None:
                newer = self._gated(newer)
                if newer is not None:
                    self.counts["skipped_poses"] += 1
                    pose = newer
            read = getattr(self.pose, "read_wall_s", math.nan)  # the datagram's read time
            if read <= wall and wall - read < period_wall:
                wall = read
        # next deadline: deadline_periods after this pose, or one more period after a miss
        if pose is not None:
            self._deadline_wall = wall + cfg.deadline_periods * period_wall
        elif not math.isnan(self._deadline_wall):
            self._deadline_wall += period_wall
        if not math.isnan(self._last_loop_wall):
            per_ms = (wall - self._last_loop_wall) * 1e3
            self.period_ms.append(per_ms)
            self.jitter_ms.append(abs(per_ms - self._nominal_ms))
        self._last_loop_wall = wall
        self._control_s = 0.0
        self._after_send = None
        with self.link.batch():  # what the period sends leaves in one datagram
            ran = self._period(pose, wall)
        sent = time.monotonic()
        # background threads may run until the next pose is due (sitl_bridge.quiet)
        self.quiet.release(self._deadline_wall - (cfg.deadline_periods - 1.0) * period_wall, period_wall)
        if pose is not None and self.forwarder is not None:
            self.forwarder.forward(pose)  # to the vehicle's EKF, right after the setpoint
        if ran:
            self.counts["periods"] += 1
            dt_wall = sent - wall  # pose in -> setpoint sent
            self.compute_ms.append(dt_wall * 1e3)
            self.control_ms.append(self._control_s * 1e3)
            if dt_wall > cfg.period_s / self._rate_est:
                self.counts["overruns"] += 1
            self._housekeeping(self._t)
            if self._pending_row is not None:
                self._record(*self._pending_row)
                self._pending_row = None
        if sent >= self._next_summary_wall:  # summary.json kept current (a SIGKILL leaves this)
            self._next_summary_wall = sent + self.cfg.summary_interval_s
            self._check_log_health()
            self._report_rejections()
            self.log.write_summary(self._summary(live=True))
        self.gc.collect_if_due()  # every iteration (also without a pose): after any send
        if ran:
            self.log_ms.append((time.monotonic() - sent) * 1e3)

    def _gated(self, pose):
        """The pose if the plausibility gate accepts it, else None (rejection counted)."""
        if pose is None:
            return None
        gate = self.gate  # the vehicle's clock bounds only the first lock: not looked up after it
        vehicle_now = math.nan if gate.locked else self._vehicle_now_s()
        if gate.check(pose, time.monotonic(), self.estimator.state, vehicle_now) is None:
            return pose
        self.counts["rejected_poses"] += 1
        return None

    def _vehicle_now_s(self) -> float:
        """The vehicle's clock from its newest ATTITUDE* time stamp (a lower bound), NaN if none."""
        now = math.nan
        for name in VEHICLE_CLOCK_MESSAGES:
            m = self.link.latest.get(name)
            if m is not None and not (m.time_boot_ms * 1e-3 <= now):
                now = m.time_boot_ms * 1e-3
        return now

    def _housekeeping(self, t: float) -> None:
        """After the setpoint has left: what does not shape this period's setpoint (the
        hover-thrust estimate, touchdown, vehicle messages, command results, link and mode
        watch, the next reference). Its decisions act from the next period on (10 ms later),
        as in a PX4 module's own cycle."""
        if self._reset_cascade:
            self.cascade.reset()  # before the first flying period
            self._reset_cascade = False
        if self._after_send is not None:
            t, s, ref, rel, cmd, dt = self._after_send
            self._after_send = None
            # the hover-thrust estimate learns from the thrust just sent (used from the next period)
            airborne = rel[2] > 0.15
            tilt = math.acos(max(-1.0, min(1.0, math.cos(s.euler_rad[0]) * math.cos(s.euler_rad[1]))))
            self.hover.update(cmd.thrust_norm, tilt, -s.acc_ned_m_s2[2], dt, airborne, cmd.saturated)
            self._watch_authority(t, s, ref, rel, cmd)
            self._check_touchdown(t, s, ref, rel)
        self._drain_statustext()
        self._drain_params()
        self._poll_commands(t)
        self._check_link(t)
        if self.phase == "flying":
            self._watch_mode(t)
        self._prepare_next_reference()

    def _period(self, pose, wall: float) -> bool:
        """One control period on this pose (or a prediction); False if nothing ran."""
        cfg = self.cfg
        state: State | None = None
        if pose is not None:
            c0 = time.perf_counter()
            state = self.estimator.update(pose)
            self._control_s += time.perf_counter() - c0
            if state is None:
                self.counts["rejected_poses"] += 1
                return False
            self.counts["poses"] += 1
            self._last_pose_wall = wall
            t = state.t_s
            self._track_rate(wall, t)
        elif self.estimator.state is not None:
            self.counts["late_poses"] += 1
            t = self.estimator.state.t_s + (wall - self._last_pose_wall) * self._rate_est
            state = self.estimator.state.predict(t)
        else:
            if wall - self._wall0 > cfg.startup_timeout_s:
                why = self._no_pose_reason()
                self._event("no_pose", why)
                self._fail("link_lost", "no_pose", why)
                self.phase = "aborted"
            return False
        self._t = t
        self._age_s = age = 0.0 if pose is not None else self._pose_age_s(wall)
        self._step(state, t, age, wall)
        return True

    def _pose_age_s(self, wall: float) -> float:
        """Vehicle seconds since the last pose, for the pose watchdog (the prediction itself runs
        on the wall-clock estimate, so its time always advances). The wall-clock estimate (wall
        gap x the measured clock rate) is capped by the vehicle's own clock (the newest ATTITUDE*
        time stamp on the link): a simulator that stalls or runs slower than its --speed stops
        its clock, and that is no pose loss. After pose_timeout_s + hold_s of real (wall)
        silence the wall estimate alone decides, so a vehicle gone quiet is never waited for."""
        gap_wall_s = wall - self._last_pose_wall
        est_s = gap_wall_s * self._rate_est
        lim = self.mission.limits
        if gap_wall_s > lim.pose_timeout_s + lim.hold_s:
            return est_s
        vehicle_now_s = self._vehicle_now_s()
        if math.isnan(vehicle_now_s):
            return est_s
        behind = vehicle_now_s - self.estimator.state.t_s
        if behind < 0.0:  # the newest pose is stamped ahead of the vehicle's own clock: no cap
            return est_s
        return min(est_s, behind)

    def _track_rate(self, wall: float, t: float) -> None:
        """Vehicle seconds per wall second over the last ~second of poses (<= configured)."""
        if self._rate_ref is None:
            self._rate_ref = (wall, t)
            return
        w0, t0 = self._rate_ref
        if wall - w0 >= 1.0 / self.cfg.clock_rate:
            r = (t - t0) / (wall - w0)
            self._rate_est = min(max(r, 0.1 * self.cfg.clock_rate), self.cfg.clock_rate)
            self._rate_ref = (wall, t)

    def _step(self, s: State, t: float, age: float, wall: float) -> None:
        cfg = self.cfg
        ph = self.phase
        hover = self.hover
        yaw_now = s.euler_rad[2]
        if self.interrupts and ph in ("wait_pose", "prestream", "enter_offboard", "arming"):
            self._fail("interrupted", "interrupt", f"Ctrl-C before take-off (phase {ph})")
            self._event("interrupt", f"Ctrl-C before take-off (phase {ph})")
            if self.link.status.armed:
                self.runner.submit("disarm", self.link.disarm)
            self._goto("aborted", t)
            return
        if ph == "wait_pose":
            if self.estimator.valid:
                st = self.link.status
                if st.offboard and not st.armed:
                    self._event("quirk_offboard_disarmed", "vehicle disarmed in OFFBOARD: AUTO.LOITER first")
                    self.runner.submit("AUTO.LOITER", self.link.set_mode, "AUTO.LOITER")
                self._goto("prestream", t)
            return
        if ph in ("prestream", "enter_offboard", "arming"):
            q, thr = idle_command(yaw_now, 0.0)
            self._send(q, thr, None, t)
            if wall - self._wall0 > cfg.startup_timeout_s + 10.0:
                self._abort(t, f"not flying after {cfg.startup_timeout_s + 10:g} s (mode {self.link.status.mode})")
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
            return
        if ph == "released":
            if not self.link.status.armed:
                self._event("disarmed", "vehicle disarmed after hand-back")
                self._goto("done", t)
            elif t - self._phase_t0 > cfg.release_timeout_s:
                self._event("release_timeout", "vehicle still armed; leaving it to the autopilot")
                self._goto("done", t)
            return
        if ph == "disarming":
            q, thr = idle_command(yaw_now, 0.0)
            self._send(q, thr, None, t)
            if not self.link.status.armed:
                self._event("disarmed", "")
                self._goto("done", t)
            elif t - self._phase_t0 > self.cfg.command_retry_s and not self.runner.busy:
                self._release(t, "disarm not confirmed: AUTO.LAND", fail=False)
            return
        # --- flying --- (the mode watch runs after the send, see _housekeeping)
        if self.interrupts >= 2:
            self._event("interrupt", "second Ctrl-C: AUTO.LAND")
            self._release(t, "second Ctrl-C")
            return
        if self.interrupts == 1 and self._land_override is None:
            self._event("interrupt", "Ctrl-C: landing here, then disarm")
            self._fail("interrupted", "interrupt", "Ctrl-C: landed where it was")
            self._start_agent_land(t, s)
        watch = safety.pose_watchdog(age, cfg.period_s, self.mission.limits)
        if watch == safety.LAND:
            why = f"no pose for {age:.2f} s: AUTO.LAND"
            if self.gate.consecutive_rejects:
                why += f" ({self.gate.consecutive_rejects} rejected poses, last: {self.gate.last_reason})"
            self._event("pose_lost", why)
            self._fail("failsafe", "pose_lost", why)
            self._release(t, "pose lost")
            return
        if watch == safety.HOLD:
            self.counts["hold_periods"] += 1
            if not self._hold_logged:
                self._event("pose_hold", f"no pose for {age:.2f} s: holding level")
                self._hold_logged = True
            q, thr = idle_command(self._last_cmd.att_sp_rad[2] if self._last_cmd else yaw_now, hover.value)
            self._send(q, thr, None, t)
            return
        if self._hold_logged and watch == safety.OK:
            self._event("pose_restored", "tracking again")
            self._hold_logged = False
        if watch == safety.PREDICT:
            self.counts["predicted"] += 1
        rel = self._rel(s)
        ref = self._reference_ahead(t, s, rel)
        breach = safety.check_fence(rel[0], rel[1], rel[2], self.mission.limits)
        if breach is not None and self._land_override is None:
            self._event("geofence", str(breach))
            self._fail("failsafe", "geofence", str(breach))
            self._start_agent_land(t, s, into_fence=True)
            ref = self._reference(t, s, rel)
        dt = t - self._t_ctrl
        if dt <= 0:
            return
        dt = min(dt, 3 * cfg.period_s)
        self._t_ctrl = t
        kind = "arm" if ref.phase_index < len(self.mission.phases) and \
            self.mission.phases[ref.phase_index].kind == "arm" and self._land_override is None else "fly"
        if kind == "arm":
            q, thr = idle_command(self.origin.yaw_rad, self.mission.limits.thrust_min_norm)
            self._send(q, thr, None, t)
            self._pending_row = (t, ref, s, None, "arm")
            return
        c0 = time.perf_counter()
        cmd = self.cascade.step(s, ref, self.origin, dt, hover)
        self._control_s += time.perf_counter() - c0
        self._send(cmd.quat_wxyz, cmd.thrust_norm, cmd, t)
        self._last_cmd = cmd
        if cmd.limited:
            self.counts["limited"] += 1
        self._pending_row = (t, ref, s, cmd, self._phase_kind(ref))
        self._after_send = (t, s, ref, rel, cmd, dt)

    # --- pieces ---------------------------------------------------------------------
    def _phase_kind(self, ref: RefPoint) -> str:
        if self._land_override is not None:
            return "land"
        return self.mission.phases[ref.phase_index].kind

    def _rel(self, s: State) -> tuple[float, float, float]:
        x0, y0, d0 = self.origin.pos_ned_m
        return s.pos_ned_m[0] - x0, s.pos_ned_m[1] - y0, d0 - s.pos_ned_m[2]

    def _reference_ahead(self, t: float, s: State, rel) -> RefPoint:
        """The reference at t, from the one evaluated ahead after the last send when t is
        the pose time it was evaluated for (the usual case), else evaluated now. Exact either
        way: the same function of the same t (and the same landing override)."""
        ahead = self._ref_ahead
        self._ref_ahead = None
        if ahead is not None and ahead[0] == t and ahead[1] is self._land_override:
            self.counts["refs_ahead"] += 1
            return ahead[2]
        return self._reference(t, s, rel)

    def _prepare_next_reference(self) -> None:
        """After the send: evaluate the reference for the pose due next (one period on in the
        pose clock, computed exactly as the estimator computes its time from time_usec)."""
        last = self.estimator.last_pose
        if last is None or self.phase != "flying":
            return
        t_next = (last.time_usec + self._period_usec) * 1e-6
        self._ref_ahead = (t_next, self._land_override, self._reference(t_next, None, None))

    def _reference(self, t: float, s: State, rel) -> RefPoint:
        tm = t - self.t_arm
        ref = self.traj(tm, self.cascade.ff_preview_s)
        if self._land_override is None:
            return ref
        t0, h0, x, y = self._land_override
        h = max(h0 - self.cfg.agent_land_speed_m_s * max(0.0, t - t0), -0.2)  # t0: descent start
        return RefPoint(tm, ref.phase_index, "land", x, y, h, ref.yaw, None, None, False)

    def _start_agent_land(self, t: float, s: State, into_fence: bool = False, hold_s: float = 0.0) -> None:
        """Land where the vehicle is (or at the nearest point inside the fence), after holding
        its height for ``hold_s``."""
        rel = self._rel(s)
        x, y = rel[0], rel[1]
        if into_fence:
            x, y = safety.clamp_into_fence(x, y, self.mission.limits)
        self._land_override = (t + hold_s, max(rel[2], 0.0), x, y)

    def _goto(self, phase: str, t: float) -> None:
        self._event("phase", phase)
        self.phase = phase
        self._phase_t0 = t
        self.progress.phase = phase

    def _event(self, kind: str, detail: str, **extra) -> None:
        t_m = self._t - self.t_arm if math.isfinite(self.t_arm) else math.nan
        self.log.event(self._t, kind, detail, t_mission_s=t_m, wall_s=time.monotonic() - self._wall0,
                       **extra)
        self.progress.events += 1
        if kind != "phase" and kind != "command_ok":
            self.progress.last_event = f"{kind}: {detail}"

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

    def _send(self, q, thrust, cmd: Command | None, t: float) -> None:
        """SET_ATTITUDE_TARGET stamped with the pose time (packed directly, see fast_mavlink)."""
        ms = int(t * 1000)
        p = self._att_packer
        p.target_system, p.target_component = self.link.target_system, self.link.target_component
        if cmd is not None and cmd.kind == "rates":
            self.link.send(p.set_rates(cmd.rates_frd_rad_s, float(thrust), ms))
        else:
            self.link.send(p.set_attitude(q, float(thrust), ms))
