"""The simulated PX4 vehicle: plant, firmware, controllers and estimator, assembled with its
MAVLink module, and the loop that runs it.

The MAVLink side is split as PX4's ``src/modules/mavlink`` (one job per module):

| module | job |
|---|---|
| ``simulator.mavlink_link`` | sockets, ``Link`` per channel, fault injection, datagram parsing, pinning, the receive policy |
| ``simulator.mavlink_receiver`` | dispatch by message type; setpoint and vision handlers, TIMESYNC |
| ``simulator.mavlink_commands`` | COMMAND_LONG / COMMAND_INT -> firmware, COMMAND_ACK |
| ``simulator.mavlink_params`` | PARAM_REQUEST_LIST / READ / SET -> PARAM_VALUE |
| ``simulator.mavlink_streams`` | message builders, default rates, the stream scheduler |
| ``simulator.mavlink_signing`` | key store, signing of the encoders, SETUP_SIGNING |
| ``simulator.event_log`` | commands / modes / arming / params / failsafes with their sender |
| ``simulator.truth_log`` | the plant's true state (CSV, 50 Hz) and the events file |

Sockets (all UDP, loopback by default, PX4 SITL layout):
- offboard-API link: bound to ``vehicle_port`` (14580), sends to ``offboard_port`` (14540)
  until a client speaks, then to that first client's source address (pinned);
- GCS link: bound to ``gcs_local_port`` (0: any), sends to ``gcs_port`` (14550), same rule;
- the VICON-style pose stream (``simulator.pose_stream``) to ``pose_port`` (14560).

One loop step is ``CONTROL_DT_S`` (4 ms, 250 Hz) of simulated time: firmware update,
attitude P + rate PID, mixer, then the plant is integrated at 1000 Hz (split at the mocap
capture instants), the estimator propagates, due telemetry is sent. Between steps the loop
waits (select) until the wall clock reaches the next step's time at the speed factor,
handling received datagrams and sending pose frames and delayed packets on time. A late loop
still polls its sockets once per step and never bursts: ``SimClock`` re-anchors pacing 20 ms
behind (the simulation runs slower than asked, and says so).

Every timestamp sent is simulated time since boot. Bad input is counted and dropped, never
raised: ``RxCounters`` and the per-link policy counters (stats ``rx``).
"""

from __future__ import annotations

import math
import os
import random
import select
import sys
import time
from dataclasses import dataclass, field

os.environ.setdefault("MAVLINK20", "1")
import numpy as np  # noqa: E402

from simulator.attitude_control import AttitudeControl, RateControl, TorqueScaling  # noqa: E402
from simulator.boot import BUILTIN_PREFLIGHT_S, BootModel  # noqa: E402
from simulator.clock import SimClock  # noqa: E402
from simulator.estimator import Estimator  # noqa: E402
from simulator.events import EventSchedule  # noqa: E402
from simulator.event_log import EventLog, Sender, sender_of  # noqa: E402
from simulator.firmware import Firmware  # noqa: E402
from simulator.mavlink_commands import CommandHandler  # noqa: E402
from simulator.mavlink_link import LinkFaults, LinkSet, RxCounters, open_link  # noqa: E402
from simulator.mavlink_params import ParamService  # noqa: E402
from simulator.mavlink_receiver import MavlinkReceiver  # noqa: E402
from simulator.mavlink_signing import SigningService  # noqa: E402
from simulator.mavlink_streams import GCS_STREAMS_HZ, OFFBOARD_STREAMS_HZ, TelemetryStreams  # noqa: E402
from simulator.mixer import Mixer  # noqa: E402
from simulator.params import VehicleParams  # noqa: E402
from simulator.plant import Quadrotor  # noqa: E402
from simulator.pose_stream import PoseStream, PoseStreamConfig  # noqa: E402
from simulator.statustext import StatusTextService  # noqa: E402
from simulator.px4_params import ParamStore, build_specs  # noqa: E402
from simulator.step_wind import StepWind  # noqa: E402
from simulator.telemetry_guard import TxGuardCounters  # noqa: E402
from simulator.truth_log import TruthLog  # noqa: E402
from sitl_bridge.gc_pacer import GcPacer  # noqa: E402

CONTROL_DT_S = 0.004
PHYSICS_RATE_HZ = 1000.0
IDLE_THRUST = 0.05
# message types whose rejection by the receive policy is logged with the sender (the rest,
# e.g. a 100 Hz setpoint flood, is only counted)
LOGGED_REJECTS = frozenset(("COMMAND_LONG", "COMMAND_INT", "PARAM_SET", "SETUP_SIGNING",
                            "SET_MODE"))


@dataclass
class VehicleConfig:
    """Everything the vehicle process needs (built by ``simulator.__main__``)."""

    vehicle: VehicleParams = VehicleParams()
    uncertainty: float = 0.0
    wind: str = "none"
    seed: int = 0
    speed: float = 1.0
    sysid: int = 1
    compid: int = 1
    host: str = "127.0.0.1"
    bind_host: str = "127.0.0.1"
    vehicle_port: int = 14580
    offboard_port: int = 14540
    gcs_local_port: int = 0
    gcs_port: int = 14550
    own_position: bool = False
    pose: PoseStreamConfig | None = None  # None: no mocap stream
    link_delay_s: float = 0.0
    link_loss: float = 0.0
    no_heartbeat: bool = False
    param_overrides: dict = field(default_factory=dict)
    allow_sysids: frozenset[int] | None = None  # who may send to the vehicle (None: anyone, as PX4)
    signing_key: str | None = None  # key file (PX4's SD-card key); None: key store in memory only
    truth_log: str | None = None  # CSV of the true state (+ '.events.jsonl'); None: none
    preflight_s: float = BUILTIN_PREFLIGHT_S  # boot: no arming before this, no attitude until shortly before
    events: tuple = ()  # simulator.events.PlantEvent, times in simulated s since boot


class SimVehicle:
    """The whole simulated vehicle: plant, firmware, controllers, estimator, MAVLink I/O."""

    def __init__(self, cfg: VehicleConfig) -> None:
        self.cfg = cfg
        self.clock = SimClock(speed=cfg.speed)
        self.rng = random.Random(cfg.seed + 31337)
        nominal = cfg.vehicle.validate()
        self.true_params = nominal.with_bias(cfg.uncertainty) if cfg.uncertainty else nominal
        self.quad = Quadrotor(self.true_params, physics_rate_hz=PHYSICS_RATE_HZ, motor_lag=True)
        self.quad.step(np.zeros(4), CONTROL_DT_S)  # load the compiled physics before we report ready
        self.quad.reset()
        self.plant_events = EventSchedule(cfg.events, self.true_params)
        # the firmware's allocation and thrust/torque scaling use the nominal vehicle: it does not
        # know the bias (with_bias changes mass and inertia, not the rotor constants)
        self.mixer = Mixer(nominal)
        self.scaling = TorqueScaling.for_vehicle(nominal)
        self.params = ParamStore(build_specs(hover_thrust_norm=round(nominal.hover_thrust_norm, 4)))
        self.params.set("MAV_SYS_ID", cfg.sysid)
        self.params.apply(cfg.param_overrides)
        self.att_ctrl = AttitudeControl()
        self.rate_ctrl = RateControl()
        self._gains_version = -1
        self.boot = BootModel(cfg.preflight_s)
        self.estimator = Estimator(self.params, own_position=cfg.own_position, seed=cfg.seed,
                                   attitude_init_s=self.boot.attitude_ready_s)
        self.firmware = Firmware(self.params, has_gps=cfg.own_position, boot=self.boot)
        self.rx = RxCounters()
        self.tx_guard = TxGuardCounters()  # telemetry saturated or skipped (never raised)
        self.nonfinite_commands = 0  # rotor commands with NaN/inf replaced by motors off
        self._wind = StepWind(cfg.wind, cfg.seed, CONTROL_DT_S)
        self._rotor_cmd = np.zeros(4)
        self.demand = None  # the firmware's Demand of the last step
        self.boot_unix_usec = int(time.time() * 1e6)
        self._running = True
        self.step_wall_s = 0.0  # accumulated wall time spent computing steps
        self.gc = GcPacer()
        self.steps = 0
        self.pose: PoseStream | None = None
        self.truth: TruthLog | None = TruthLog(cfg.truth_log) if cfg.truth_log else None  # OSError: start-up error
        self._seen_armed, self._seen_mode = False, self.firmware.mode_name
        self._seen_failsafes = 0
        # the MAVLink module
        self.streams = TelemetryStreams(self)
        self.commands = CommandHandler(self)
        self.param_service = ParamService(self)
        self.receiver = MavlinkReceiver(self)
        self.signing = SigningService(self, cfg.signing_key)  # SigningKeyError for a bad key file
        self.receiver.add_handler("SETUP_SIGNING", self.signing.handle_setup_signing)
        self.links = self._open_links()
        self.linkset = LinkSet(self.links, cfg.sysid, cfg.compid,
                               LinkFaults(loss=cfg.link_loss, delay_s=cfg.link_delay_s), self.rng,
                               lambda: self.clock.now_s, self.rx, self.receiver.dispatch, self._rejected,
                               lambda text: self._log(text))  # late-bound: a harness may replace _log
        self.linkset.set_policy(self.signing.state, cfg.allow_sysids)
        self.texts = StatusTextService(self.links, lambda: self.clock.now_s, self.linkset.send)
        self.receiver.add_handler("HEARTBEAT", self.texts.handle_heartbeat)
        if cfg.pose is not None:
            self.pose = PoseStream(cfg.pose, seed=cfg.seed)
        self.signing.bind(self.links, self.pose.mav if self.pose is not None else None)
        self.events = EventLog(lambda: self.clock.now_s, self.statustext, lambda text: self._log(text),
                               self.truth.event if self.truth is not None else None)

    # ------------------------------------------------------------------ sockets
    def _open_links(self) -> list:
        cfg = self.cfg
        links = [open_link("offboard", (cfg.bind_host, cfg.vehicle_port), (cfg.host, cfg.offboard_port),
                           cfg.sysid, cfg.compid, OFFBOARD_STREAMS_HZ, self.tx_guard, rcvbuf=1 << 20)]
        if cfg.gcs_port:
            try:
                links.append(open_link("gcs", (cfg.bind_host, cfg.gcs_local_port), (cfg.host, cfg.gcs_port),
                                       cfg.sysid, cfg.compid, GCS_STREAMS_HZ, self.tx_guard))
            except OSError:
                links[0].sock.close()
                raise
        return links

    def endpoints(self) -> dict:
        """Where everything listens / sends, for the launcher's ready line."""
        return {"vehicle_port": self.links[0].sock.getsockname()[1],
                "offboard_port": self.cfg.offboard_port,
                "gcs_port": self.cfg.gcs_port,
                "gcs_local_port": self.links[1].sock.getsockname()[1] if len(self.links) > 1 else 0,
                "pose_port": self.cfg.pose.port if self.cfg.pose is not None else 0,
                "sysid": self.cfg.sysid,
                "signing": self.signing.active,
                "allow_sysids": sorted(self.cfg.allow_sysids) if self.cfg.allow_sysids is not None else None,
                "truth_log": self.cfg.truth_log}

    def close(self) -> None:
        self.linkset.close()
        if self.pose is not None:
            self.pose.close()
        self.signing.close()
        if self.truth is not None:
            self.truth.close()

    def stop(self) -> None:
        self._running = False

    # ------------------------------------------------------------------ MAVLink entry points
    def receive_datagram(self, data: bytes, addr: tuple, link) -> None:
        """The stable receive entry: one UDP datagram from addr on link (one of ``links``),
        through pinning, parsing, the receive policy and the handlers. Never raises on bad
        input (it is counted in ``rx`` and the link's policy counters)."""
        self.linkset.receive_datagram(data, addr, link)

    def statustext(self, severity: int, text: str) -> None:
        """A STATUSTEXT on every link where a GCS is connected, chunked (``simulator.statustext``)."""
        self.texts.post(severity, text)

    def _rejected(self, m, reason: str, addr: tuple, link) -> None:
        if m.get_type() in LOGGED_REJECTS:
            self.events.rejected(m.get_type(), reason, sender_of(m, addr))

    def _log(self, text: str) -> None:
        print(f"[sim t={self.clock.now_s:9.3f}] {text}", file=sys.stderr, flush=True)

    # ------------------------------------------------------------------ firmware output
    def flush_firmware(self) -> None:
        """Send the firmware's STATUSTEXTs; on a mode/arming change log it and send a HEARTBEAT."""
        fw = self.firmware
        if fw.outbox:
            for sev, text in fw.outbox:
                self.statustext(sev, text)
            if fw.counters.failsafes != self._seen_failsafes:
                self._seen_failsafes = fw.counters.failsafes
                said = [t for _, t in fw.outbox if t.startswith(("Failsafe", "Flight termination"))]
                self.events.failsafe("; ".join(said) or "failsafe")
            fw.outbox.clear()
        if fw.mode_changed:
            fw.mode_changed = False
            self._note_state()
            self.linkset.send_all(self.streams.heartbeat)

    def _note_state(self) -> None:
        fw = self.firmware
        if fw.armed != self._seen_armed:
            self._seen_armed = fw.armed
            self.events.arming(fw.armed)
        mode = fw.mode_name
        if mode != self._seen_mode:
            old, self._seen_mode = self._seen_mode, mode
            self.events.mode(old, mode)

    # ------------------------------------------------------------------ control + physics
    def _refresh_gains(self) -> None:
        p = self.params
        if p.version == self._gains_version:
            return
        self._gains_version = p.version
        self.att_ctrl.set_gains((p["MC_ROLL_P"], p["MC_PITCH_P"], p["MC_YAW_P"]), p["MC_YAW_WEIGHT"],
                                (math.radians(p["MC_ROLLRATE_MAX"]), math.radians(p["MC_PITCHRATE_MAX"]),
                                 math.radians(p["MC_YAWRATE_MAX"])))
        self.rate_ctrl.set_gains(
            (p["MC_ROLLRATE_P"], p["MC_PITCHRATE_P"], p["MC_YAWRATE_P"]),
            (p["MC_ROLLRATE_I"], p["MC_PITCHRATE_I"], p["MC_YAWRATE_I"]),
            (p["MC_ROLLRATE_D"], p["MC_PITCHRATE_D"], p["MC_YAWRATE_D"]),
            (p["MC_ROLLRATE_K"], p["MC_PITCHRATE_K"], p["MC_YAWRATE_K"]),
            (p["MC_RR_INT_LIM"], p["MC_PR_INT_LIM"], p["MC_YR_INT_LIM"]))

    def step(self) -> None:
        """One control period: firmware, attitude/rate loops, mixer, physics, estimate."""
        now = self.clock.now_s
        est = self.estimator.est
        self._refresh_gains()
        d = self.firmware.update(now, est, CONTROL_DT_S)
        self.demand = d
        if d.kind == "off":
            self._rotor_cmd[:] = 0.0
            self.rate_ctrl.reset_integral()
        elif d.kind == "idle":
            self.rate_ctrl.reset_integral()
            w = self.mixer.rotor_speeds_for(self.scaling.wrench(IDLE_THRUST, (0.0, 0.0, 0.0)))
            self._rotor_cmd[:] = w
        else:
            if d.kind == "attitude":
                rate_sp = self.att_ctrl.update(est.q, d.q_d, d.yaw_rate_ff_rad_s)
            else:
                rate_sp = d.rates_rad_s
            landed = self.firmware.landed and d.thrust < 0.5 * self.params["MPC_THR_HOVER"]
            torque = self.rate_ctrl.update(est.rates_frd_rad_s, rate_sp, CONTROL_DT_S, landed)
            self._rotor_cmd[:] = self.mixer.rotor_speeds_for(self.scaling.wrench(d.thrust, torque))
        if not np.isfinite(self._rotor_cmd).all():  # never let NaN/inf reach the plant
            self.nonfinite_commands += 1
            self._rotor_cmd[:] = 0.0
            self.rate_ctrl.reset_integral()
        self.flush_firmware()
        if self.plant_events.pending and self.plant_events.next_time_s() <= now + 1e-9:
            for ev in self.plant_events.apply_due(self.quad, now):
                self.events.record("plant", ev.describe(), None, f"plant: {ev.describe()}"[:50])
        # physics, split at mocap capture instants (1 ms grid)
        t_end = round(now + CONTROL_DT_S, 6)
        t = now
        wind = self._wind.at(now)
        while self.pose is not None and self.pose.next_capture_s() <= t_end + 1e-9:
            tc = self.pose.next_capture_s()
            if tc > t + 1e-9:
                self.quad.step(self._rotor_cmd, round(tc - t, 6), wind)
                t = tc
            x = self.quad._x.tolist()
            self.pose.capture(tc, x[0:3], x[6:10])
        if t_end > t + 1e-9:
            self.quad.step(self._rotor_cmd, round(t_end - t, 6), wind)
        self.clock.advance_to(t_end)
        x = self.quad._x.tolist()
        on_ground = self.quad.on_ground
        self.estimator.update(t_end, CONTROL_DT_S, x[0:3], x[3:6], x[6:10], x[10:13],
                              self.quad._acc.tolist(), on_ground)
        if self.truth is not None and self.truth.due(t_end):
            fw = self.firmware
            self.truth.row(t_end, x, fw.armed, fw.mode_name, on_ground, fw.last_setpoint_s)
        self.streams.send_due()
        self.steps += 1

    def _truth_row_now(self) -> None:
        if self.truth is not None:
            fw = self.firmware
            self.truth.row(self.clock.now_s, self.quad._x.tolist(), fw.armed, fw.mode_name, self.quad.on_ground,
                           fw.last_setpoint_s)

    # ------------------------------------------------------------------ main loop
    def _io_until(self, wall_deadline: float) -> None:
        socks = [lk.sock for lk in self.links]
        by_sock = {lk.sock: lk for lk in self.links}
        linkset = self.linkset
        while True:
            now_wall = time.monotonic()
            # what else is due before the deadline: pose frames, delayed packets
            nxt = wall_deadline
            if self.pose is not None and self.pose.pending:
                self.pose.deliver_due(self._sim_time_at(now_wall))
                nxt = min(nxt, self._wall_of(self.pose.next_delivery_s()))
            if linkset.delayed_in or linkset.delayed_out:
                linkset.flush_delayed(self._sim_time_at(now_wall))
                nxt = min(nxt, self._wall_of(linkset.next_delayed_s()))
            # always poll at least once per step, even when late: a loop that is behind must
            # still hear its links (otherwise it flies stale setpoints until it catches up)
            timeout = max(0.0, nxt - now_wall)
            try:
                ready, _, _ = select.select(socks, [], [], timeout)
            except InterruptedError:
                ready = []
            for s in ready:
                linkset.drain(by_sock[s])
            if time.monotonic() >= wall_deadline:
                return

    def _sim_time_at(self, wall: float) -> float:
        """Simulated time corresponding to a wall time (capped at the current step)."""
        return min(self.clock.now_s, self.clock.now_s - (self.clock.wall_deadline() - wall) * self.clock.speed)

    def _wall_of(self, sim_s: float) -> float:
        return self.clock.wall_deadline() + (sim_s - self.clock.now_s) / self.clock.speed

    def stats(self) -> dict:
        """The statistics line printed at exit (FQLSNI_SIM_STATS): steps, pacing, traffic."""
        clock = self.clock
        rejected, by_link = self.linkset.rejected()
        rx = dict(vars(self.rx), rejected=rejected, rejected_by_link=by_link,
                  accepted_unauthenticated=sum(lk.policy.accepted_unauthenticated for lk in self.links),
                  pinned={lk.name: (f"{lk.pinned[0]}:{lk.pinned[1]}" if lk.pinned else None) for lk in self.links})
        return {"sim_time_s": round(clock.now_s, 3), "steps": self.steps,
                "step_wall_us": round(1e6 * self.step_wall_s / max(1, self.steps), 1),
                "speed": clock.speed, "achieved_speed": round(clock.achieved_speed(time.monotonic()), 3),
                "pacing_slips": clock.slips, "behind_sim_s": round(clock.behind_sim_s, 3),
                "rx": rx, "tx_guard": vars(self.tx_guard),
                "nonfinite_commands": self.nonfinite_commands,
                "sent": {lk.name: lk.sent for lk in self.links},
                "pose_sent": self.pose.sent if self.pose else 0,
                "estimator": vars(self.estimator.stats), "firmware": vars(self.firmware.counters),
                "events": dict(self.events.counts, suppressed=self.events.suppressed),
                "signing": self.signing.stats(),
                "statustext": self.texts.stats(),
                "truth_log": self.truth.stats() if self.truth is not None else None,
                "gc_collections": list(self.gc.collections),
                "gc_pause_max_ms": round(max(self.gc.pause_ms, default=0.0), 3)}

    def run(self, duration_s: float | None = None, on_ready=None, should_stop=None) -> None:
        """Run until stop(), duration_s of simulated time, or should_stop() (polled every ~0.25 s wall)."""
        self.clock = SimClock(speed=self.cfg.speed)
        self.estimator.update(0.0, CONTROL_DT_S, self.quad._x[0:3], self.quad._x[3:6], self.quad._x[6:10],
                              self.quad._x[10:13], self.quad._acc, True)
        self._truth_row_now()
        self.linkset.send_all(self.streams.heartbeat)
        if on_ready is not None:
            on_ready(self)
        next_poll = time.monotonic() + 0.25
        truth, signing = self.truth, self.signing
        with self.gc:  # cyclic GC only right after the step's output is out (sitl_bridge.gc_pacer)
            while self._running and (duration_s is None or self.clock.now_s < duration_s):
                t0 = time.monotonic()
                if should_stop is not None and t0 >= next_poll:
                    next_poll = t0 + 0.25
                    if should_stop():
                        break
                self.step()
                t1 = time.monotonic()
                self.step_wall_s += t1 - t0
                self.clock.check_lag(t1)
                report = self.clock.speed_report(t1)
                if report is not None:
                    self._log(report.text())
                self.gc.collect_if_due()  # in the step's slack, before waiting for its wall time
                if truth is not None:
                    truth.maybe_flush(t1)
                signing.save_if_due()
                self._io_until(self.clock.wall_deadline())
                if self.pose is not None:
                    self.pose.deliver_due(self.clock.now_s)
                self.linkset.flush_delayed(self.clock.now_s)


__all__ = ["CONTROL_DT_S", "PHYSICS_RATE_HZ", "RxCounters", "Sender", "SimVehicle", "VehicleConfig"]
