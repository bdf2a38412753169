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
from offboard.agent.accel_bias import AccelBiasConfig, AccelBiasEstimator
from offboard.agent.hover import HoverThrustEstimator
from offboard.agent.offboard_protocol import CommandRunner
from offboard.agent.pose_sources import PoseSource
from offboard.agent.recording import CHANNELS, RecordingMixin
from offboard.agent.references import ReferenceMixin
from offboard.agent.startup import STARTUP_PHASES, StartupMixin
from offboard.agent.vehicle_clock import VehicleClockMixin
from offboard.agent.supervision import SupervisionMixin
from offboard.flightlog import FLUSH_INTERVAL_S, FlightLog
from offboard.mission import Mission, Trajectory
from sitl_bridge.connection import Link
from sitl_bridge.mocap import ForwardConfig, PoseForwarder
from sitl_bridge.gc_pacer import GcPacer
from sitl_bridge.quiet import QuietWindow

FOLLOWING_TILT_RAD = math.radians(5.0)  # measured tilt this close to the target: the vehicle follows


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
    # translational drag per unit mass (1/s) the FL cancels (offboard.agent.cascade); None: read
    # SIH_KDV / SIH_MASS from a PX4 SIH vehicle, 0 when it has none (a real vehicle)
    drag_per_s: float | None = 0.0
    link_timeout_s: float = 3.0  # vehicle clock without HEARTBEAT = link lost
    mode_grace_s: float = 0.3  # a mode other than OFFBOARD for this long = left OFFBOARD
    on_offboard_lost: str = "land"  # 'land': ask AUTO.LAND; 'release': leave it to the pilot
    startup_timeout_s: float = 10.0  # wall seconds to get a pose, and to fly once the vehicle is ready
    ready_timeout_s: float = 90.0  # wall seconds to wait for the vehicle to be ready to arm
    ready_report_s: float = 5.0  # a progress line this often (wall) while waiting for it
    reacquire_s: float = 1.0  # on the ground: poses rejected as jumps this long (vehicle s) -> lock again
    command_retry_s: float = 8.0  # vehicle seconds to keep retrying a refused OFFBOARD/arm
    land_timeout_s: float = 8.0  # after the mission ends without touchdown -> AUTO.LAND
    release_timeout_s: float = 30.0  # vehicle seconds to wait for disarm after a hand-back
    touchdown_h_m: float = 0.1
    touchdown_vz_m_s: float = 0.3
    touchdown_hold_s: float = 0.3
    touchdown_rest_s: float = 0.5  # landing, thrust < hover / 2 and no vertical motion this long: on the ground
    land_detect_timeout_s: float = 10.0  # vehicle seconds after touchdown to wait for its land detector
    agent_land_speed_m_s: float = 0.5
    seed: int = 0
    gains_path: str | None = None  # gains.toml (None: the packaged one)
    log_flush_interval_s: float = FLUSH_INTERVAL_S  # flight.csv reaches the OS at least this often (wall)
    quiet: bool = True  # hold background threads while a period runs (sitl_bridge.quiet)
    gc_pacing: bool = True  # cyclic GC only right after a send (sitl_bridge.gc_pacer)
    gate: PoseGateConfig = PoseGateConfig()  # pose plausibility (offboard.agent.pose_gate)
    accel_bias: AccelBiasConfig = AccelBiasConfig()  # horizontal bias feed-forward (offboard.agent.accel_bias)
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


class Agent(StartupMixin, SupervisionMixin, RecordingMixin, ReferenceMixin, VehicleClockMixin):
    def __init__(self, link: Link, pose: PoseSource, mission: Mission, cfg: AgentConfig,
                 log_dir, channels: dict | None = None, vehicle_label: str = ""):
        self.link, self.pose, self.mission, self.cfg = link, pose, mission, cfg
        self.traj = Trajectory(mission)
        self.estimator = StateEstimator(EstimatorConfig(rate_hz=cfg.rate_hz))
        self.cascade = Cascade(CascadeConfig(cfg.controller, cfg.setpoint, cfg.mass_kg, cfg.g_m_s2,
                                             mission.limits, cfg.seed, gains_path=cfg.gains_path), channels)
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
        self.bias = AccelBiasEstimator(replace(cfg.accel_bias, rate_hz=cfg.rate_hz))
        self.notify = None  # callable(str): progress lines for the user (fqlsni fly prints them)
        self._ready_wall0 = math.nan  # when the agent first waited for the vehicle (wall)
        self._startup_wall0 = self._ready_next_report = 0.0
        self._ready_last: tuple = ()
        self._loiter_asked_wall = math.nan  # first AUTO.LOITER asked of a vehicle disarmed in OFFBOARD (wall)
        self._loiter_retry_wall = 0.0
        self._disarm_sent_t = math.nan
        self._jump_t0 = math.nan
        self._vehicle_att_err = 0.0  # the vehicle's ATTITUDE_TARGET vs ATTITUDE_QUATERNION (rad; 0 unknown)
        self._latency_ms = math.nan  # the period's pose: vehicle time at its read - its stamp (TIMESYNC)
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
        self._rest_since = math.nan
        self._land_override: tuple[float, float, float, float] | None = None  # t0, h0, x, y
        self._hold_logged = False
        self._link_lost = False
        self._last_cmd: Command | None = None
        self._wall0 = self._pose_wait_wall0 = time.monotonic()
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
            self._init_drag()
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
        if self.gate.check(pose, time.monotonic(), self.estimator.state, self._vehicle_now_s(),
                           self._near_ground()) is None:
            return pose
        self.counts["rejected_poses"] += 1
        if self.phase in STARTUP_PHASES:
            self._maybe_reacquire(pose)
        return None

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
            # the hover-thrust and acceleration-bias estimates learn from the setpoint just sent
            # (used from the next period); both frozen on the ground (offboard.agent.accel_bias)
            # only while the vehicle follows the attitude asked (else neither the thrust nor the
            # acceleration says anything about the vehicle); the bias, when the vehicle's drag is
            # unknown, only while the horizontal reference is at rest (a drag the model lacks
            # would be learned as a bias on every leg: an integral on the tracking lag)
            # and neither while landing: near the floor, then on it with an estimate that may sit
            # above the arming height (PX4 SIH), the hover estimate fell to its bound and hid the
            # touchdown (offboard.agent.supervision)
            airborne = self._airborne(rel) and self._phase_kind(ref) != "land"
            tilt = math.acos(max(-1.0, min(1.0, math.cos(s.euler_rad[0]) * math.cos(s.euler_rad[1]))))
            roll_sp, pitch_sp, _ = cmd.att_sp_rad
            tilt_sp = math.acos(max(-1.0, min(1.0, math.cos(roll_sp) * math.cos(pitch_sp))))
            following = abs(tilt - tilt_sp) < FOLLOWING_TILT_RAD
            self.hover.update(cmd.thrust_norm, tilt, -s.acc_ned_m_s2[2], dt, airborne and following,
                              cmd.saturated)
            bias_may_learn = self.drag_known or (math.hypot(ref.dx, ref.dy) < 0.05
                                                 and math.hypot(ref.ddx, ref.ddy) < 0.05)
            self.bias.update(cmd.acc_cmd_ned, s.acc_ned_m_s2[:2], dt,
                             airborne and following and bias_may_learn and cmd.bias_used,
                             cmd.limited or cmd.saturated, tilt)
            self._watch_authority(t, s, ref, rel, cmd, tilt_sp)
            self._check_touchdown(t, s, ref, rel, cmd.thrust_norm)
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
            if wall - self._pose_wait_wall0 > cfg.startup_timeout_s:
                why = self._no_pose_reason()
                self._event("no_pose", why)
                self._fail("link_lost", "no_pose", why)
                self.phase = "aborted"
            return False
        self._t = t
        self._age_s = age = 0.0 if pose is not None else self._pose_age_s(wall)
        if pose is not None:
            self._latency_ms = self._pose_latency_ms(pose, wall)
        self._step(state, t, age, wall)
        return True

    def _step(self, s: State, t: float, age: float, wall: float) -> None:
        cfg = self.cfg
        ph = self.phase
        hover = self.hover
        yaw_now = s.euler_rad[2]
        if self.interrupts and ph in STARTUP_PHASES:
            self._fail("interrupted", "interrupt", f"Ctrl-C before take-off (phase {ph})")
            self._event("interrupt", f"Ctrl-C before take-off (phase {ph})")
            if self.link.status.armed:
                self.runner.submit("disarm", self.link.disarm)
            self._goto("aborted", t)
            return
        if ph in STARTUP_PHASES:
            self._step_startup(s, t, wall, age)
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
            # rows until the disarm (the land detector takes ~1 s): the log reaches the end
            self._pending_row = (t, self._reference(t, s, self._rel(s)), s, None, "land")
            self._step_disarming(t)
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
                g = self.gate
                jump = f": {g.last_detail}" if g.last_reason.endswith("_jump") and g.last_detail else ""
                why += f" ({g.consecutive_rejects} rejected poses, first: {g.first_detail}; last: {g.last_reason}{jump})"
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
        cmd = self.cascade.step(s, ref, self.origin, dt, hover, self.bias.value)
        self._control_s += time.perf_counter() - c0
        self._send(cmd.quat_wxyz, cmd.thrust_norm, cmd, t)
        self._last_cmd = cmd
        if cmd.limited:
            self.counts["limited"] += 1
        self._pending_row = (t, ref, s, cmd, self._phase_kind(ref))
        self._after_send = (t, s, ref, rel, cmd, dt)

    # --- pieces ---------------------------------------------------------------------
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

    def _send(self, q, thrust, cmd: Command | None, t: float) -> None:
        """SET_ATTITUDE_TARGET stamped with the pose time (packed directly, see fast_mavlink)."""
        ms = int(t * 1000)
        p = self._att_packer
        p.target_system, p.target_component = self.link.target_system, self.link.target_component
        if cmd is not None and cmd.kind == "rates":
            self.link.send(p.set_rates(cmd.rates_frd_rad_s, float(thrust), ms))
        else:
            self.link.send(p.set_attitude(q, float(thrust), ms))
