"""Our plant as PX4's physics, in lockstep: ``HilSimulator.run``.

Per step of ``STEP_S`` (4 ms, PX4's IMU_INTEG_RATE 250 Hz for simulators) at simulated time
t_k: the sensors are sampled from the plant's state at t_k and sent (HIL_SENSOR; HIL_GPS at
10 Hz unless ``gps`` is off; HIL_STATE_QUATERNION at the interval PX4 asked, 200 Hz; a
HEARTBEAT at 1 Hz), PX4's HIL_ACTUATOR_CONTROLS for t_k is awaited (``simulator.hil.lockstep``)
and mapped to rotor speeds (``simulator.hil.actuators``), due plant events fire
(``simulator.events``, as in ``fqlsni compare``), and the plant integrates to t_k + dt at
1 kHz under the wind (``simulator.step_wind``), split at the mocap capture instants so the
VICON-style stream (``simulator.pose_stream``, ATT_POS_MOCAP, stamped in simulated time =
PX4's time) samples the true pose on its 1 ms grid.

PX4's clock: HIL_SENSOR's ``time_usec`` is ``epoch + t_k``, where the epoch is the host's
CLOCK_MONOTONIC (us) when PX4 connected. At ``--speed 1`` PX4's clock then reads what SIH's
(or a vehicle's, seen through TIMESYNC) would: the companion's monotonic clock within a step,
so a client that answers PX4's TIMESYNC in its own monotonic clock and stamps poses in PX4's
clock gets a zero offset (docs/px4_hil.md, "Clocks"). Every time stamp we send (HIL_*, the
ATT_POS_MOCAP stream) uses the same base; ``t_s`` (events, wind, logs) counts from 0.

Pacing: ``speed`` K > 0 keeps simulated time at K x wall time at most; a lag up to 0.5 s is
caught up (steps back to back: PX4 in lockstep follows), more re-anchors pacing (the run is
slower than asked, and PX4's clock falls behind the host's); 0 runs as fast as PX4 and we can. Before PX4's first controls the
steps run at max(K, 1) x wall time (0 -> 1).
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass

import numpy as np

from simulator.events import EventSchedule
from simulator.hil.actuators import ActuatorMap
from simulator.hil.airframe import AIRFRAME_FILE, MOCAP_EKF2_FILE, NO_GPS_PARAMS, ParamApplier, load_params
from simulator.hil.encode import HilEncoder
from simulator.hil.geo import Home
from simulator.hil.lockstep import DEFAULT_URL, LockstepConfig, LockstepError, LockstepServer, LockstepStall
from simulator.hil.sensors import SensorNoise, SensorSuite
from simulator.params import VehicleParams
from simulator.plant import Quadrotor
from simulator.pose_stream import PoseStream, PoseStreamConfig
from simulator.step_wind import StepWind

STEP_S = 0.004
PHYSICS_RATE_HZ = 1000.0
STATE_DEFAULT_HZ = 50.0
# EKF origin altitude sent without GNSS: EKF2 v1.15.4 (Ekf::setEkfGlobalOrigin) moves its local
# height by (new - old) origin altitude, old = 0 at boot; 0 keeps local z = the mocap frame's z
EKF_ORIGIN_ALT_M = 0.0
MAX_LAG_S = 0.5  # wall seconds behind the asked speed that are caught up; more re-anchors pacing
MAV_CMD_SET_MESSAGE_INTERVAL = 511
HIL_STATE_QUATERNION_ID = 115


@dataclass(frozen=True)
class HilConfig:
    """Everything ``fqlsni sim --px4`` needs (built by ``simulator.__main__``)."""

    url: str = DEFAULT_URL
    vehicle: VehicleParams = VehicleParams()
    uncertainty: float = 0.0
    wind: str = "none"
    seed: int = 0
    speed: float = 1.0  # 0: as fast as possible
    gps: bool = True
    events: tuple = ()
    pose: PoseStreamConfig | None = PoseStreamConfig()
    home: Home = Home()
    noise: SensorNoise = SensorNoise()
    lockstep: LockstepConfig = LockstepConfig()
    param_files: tuple = (str(AIRFRAME_FILE), str(MOCAP_EKF2_FILE))
    param_url: str | None = "udpin://127.0.0.1:14550"  # PX4's GCS link; None: apply nothing
    duration_s: float | None = None  # simulated seconds, None: until stopped

    def validate(self) -> "HilConfig":
        if not (math.isfinite(self.speed) and 0.0 <= self.speed <= 1000.0):
            raise ValueError(f"speed must be in [0, 1000] (0: as fast as possible), got {self.speed!r}")
        self.vehicle.validate()
        self.home.validate()
        self.noise.validate()
        self.lockstep.validate()
        if self.pose is not None:
            self.pose.validate()
        return self

    def px4_params(self) -> dict:
        """The parameters to set on PX4, files in order, then the no-GPS additions."""
        out: dict = {}
        for f in self.param_files:
            out.update(load_params(f))
        if not self.gps:
            out.update(NO_GPS_PARAMS, EKF2_MAG_DECL=round(math.degrees(self.home.mag_declination_rad), 2))
        return out


class HilSimulator:
    """Plant, wind, events, sensors, pose stream, and the lockstep link to PX4."""

    def __init__(self, cfg: HilConfig, log=print) -> None:
        self.cfg = cfg.validate()
        self.log = log
        nominal = cfg.vehicle
        self.true_params = nominal.with_bias(cfg.uncertainty) if cfg.uncertainty else nominal
        self.quad = Quadrotor(self.true_params, physics_rate_hz=PHYSICS_RATE_HZ, motor_lag=True)
        self.quad.step(np.zeros(4), STEP_S)  # compile the physics before PX4 connects
        self.quad.reset()
        self.plant_events = EventSchedule(cfg.events, self.true_params)
        self.wind = StepWind(cfg.wind, cfg.seed, STEP_S)
        self.sensors = SensorSuite(cfg.home, cfg.noise, cfg.seed, self.true_params.g_m_s2)
        self.encoder = HilEncoder(cfg.home)
        self.actuators = ActuatorMap(self.true_params)  # the rotor limits are the plant's
        self.params_to_apply = cfg.px4_params() if cfg.param_url else {}
        self.server = LockstepServer(cfg.url, cfg.lockstep, log)
        self.pose = PoseStream(cfg.pose, seed=cfg.seed) if cfg.pose is not None else None
        self.applier: ParamApplier | None = None
        self.t_s = 0.0
        self.k = 0
        self.rotor_cmd = np.zeros(4)
        self.armed = False
        self.state_period_s = 1.0 / STATE_DEFAULT_HZ
        self._next_state_s = 0.0
        self._next_heartbeat_s = 0.0
        self.boot_unix_usec = int(time.time() * 1e6)
        self.epoch_usec, self.epoch_s = 0, 0.0  # PX4's time at our t = 0 (set when PX4 connects)
        self._running = True
        self.ended: str = ""
        self.wall_locked_s = 0.0
        self.sim_locked_s = 0.0
        self._sim0 = 0.0
        self.fired_events: list = []

    def stop(self) -> None:
        self._running = False

    def px4_time_usec(self) -> int:
        """PX4's clock at our current step (the time_usec of the last HIL_SENSOR sent)."""
        return self.epoch_usec + int(round(self.t_s * 1e6))

    def endpoints(self) -> dict:
        return {"px4_url": f"tcp://{self.server.host}:{self.server.port}",
                "pose_port": self.cfg.pose.port if self.cfg.pose is not None else 0,
                "gps": self.cfg.gps, "speed": self.cfg.speed}

    # ------------------------------------------------------------------ one step
    def _send_sensors(self) -> int:
        """HIL_SENSOR (+ whatever else is due) for the plant at t_s; returns time_usec."""
        q, x, t = self.quad, self.quad._x, self.t_s
        t_usec = self.epoch_usec + int(round(t * 1e6))
        enc, out = self.encoder, []
        imu = self.sensors.imu(t, q._acc, x[6:10], x[10:13], float(x[2]))
        out.append(enc.pack(enc.hil_sensor(t_usec, imu)))
        if self.cfg.gps:
            fix = self.sensors.gps(t, x[0:3], x[3:6])
            if fix is not None:
                out.append(enc.pack(enc.hil_gps(self.boot_unix_usec + int(round(t * 1e6)), fix)))
        if t + 1e-9 >= self._next_state_s:  # on the asked rate's grid (200 Hz: 4 of 5 steps)
            self._next_state_s = max(self._next_state_s + self.state_period_s, t)
            air = float(np.linalg.norm(x[3:6] - self.wind.at(t)))
            out.append(enc.pack(enc.hil_state_quaternion(t_usec, x[0:3], x[3:6], x[6:10], x[10:13], q._acc, air)))
        if t + 1e-9 >= self._next_heartbeat_s:
            self._next_heartbeat_s = t + 1.0
            out.append(enc.pack(enc.heartbeat()))
        self.server.send(b"".join(out))
        return t_usec

    def _handle_inbox(self) -> None:
        for m in self.server.inbox:
            if m.get_type() == "COMMAND_LONG" and m.command == MAV_CMD_SET_MESSAGE_INTERVAL \
                    and int(m.param1) == HIL_STATE_QUATERNION_ID and m.param2 > 0:
                self.state_period_s = max(STEP_S, m.param2 * 1e-6)
        self.server.inbox.clear()

    def _apply(self, controls) -> None:
        if controls is None:
            return
        cmd = self.actuators.command(controls)
        self.rotor_cmd = cmd.rotor_speed_rad_s
        if cmd.armed != self.armed:
            self.armed = cmd.armed
            self.log(f"[hil t={self.t_s:9.3f}] PX4 {'armed' if cmd.armed else 'disarmed'}")

    def _integrate(self) -> None:
        """Events due, then the plant from t_s to t_s + STEP_S, split at mocap captures."""
        now = self.t_s
        if self.plant_events.pending and self.plant_events.next_time_s() <= now + 1e-9:
            for ev in self.plant_events.apply_due(self.quad, now):
                self.fired_events.append((round(now, 3), ev.describe()))
                self.log(f"[hil t={now:9.3f}] plant event: {ev.describe()}")
        t_end = round(now + STEP_S, 6)
        wind = self.wind.at(now)
        t = now
        pose = self.pose
        while pose is not None and pose.next_capture_s() <= t_end + 1e-9:
            tc = pose.next_capture_s()
            if tc > t + 1e-9:
                self.quad.step(self.rotor_cmd, round(tc - t, 6), wind)
                t = tc
            x = self.quad._x
            pose.capture(self.epoch_s + tc, x[0:3].tolist(), x[6:10].tolist())
        if t_end > t + 1e-9:
            self.quad.step(self.rotor_cmd, round(t_end - t, 6), wind)
        self.t_s = t_end
        self.k += 1
        if pose is not None:
            pose.deliver_due(self.epoch_s + t_end)

    # ------------------------------------------------------------------ the run
    def run(self, on_ready=None, should_stop=None) -> int:
        """Serve PX4 until stopped, PX4 leaves or a stall; 0 on a clean end, 3 on a stall/no PX4."""
        srv = self.server
        if on_ready is not None:
            on_ready(self)
        stop = lambda: not self._running or (should_stop is not None and should_stop())  # noqa: E731
        try:
            srv.accept(stop)
        except LockstepError as exc:
            self.ended = str(exc)
            return 3 if self._running else 0
        code = 0
        wall0 = time.monotonic()
        self.epoch_usec = int(wall0 * 1e6)  # PX4's clock = the host's CLOCK_MONOTONIC at speed 1
        self.epoch_s = self.epoch_usec * 1e-6
        if self.params_to_apply:
            home = self.cfg.home
            origin = None if self.cfg.gps else (home.lat_deg, home.lon_deg, EKF_ORIGIN_ALT_M)
            self.applier = ParamApplier(self.params_to_apply, self.cfg.param_url, self.px4_time_usec, self.log,
                                        origin=origin)
            self.applier.start()
        self._anchor_wall, self._anchor_sim = wall0, 0.0
        locked = False
        next_poll = wall0 + 0.25
        try:
            while self._running:
                if time.monotonic() >= next_poll:
                    next_poll = time.monotonic() + 0.25
                    if stop():
                        break
                if self.cfg.duration_s is not None and self.t_s >= self.cfg.duration_s:
                    self.ended = f"duration {self.cfg.duration_s:g} s reached"
                    break
                t_usec = self._send_sensors()
                srv.note_sensor_sent(locked)
                if locked:
                    self._apply(srv.wait_controls(t_usec))
                else:
                    self._apply(srv.poll(0.0))
                    if srv.last_controls is not None:
                        locked = True
                        srv.stats.first_lock_sim_s = self.t_s
                        self.log(f"[hil t={self.t_s:9.3f}] lockstep: PX4's first HIL_ACTUATOR_CONTROLS "
                                 f"(lockstep flag {srv.last_controls.flags & 1})")
                        wall0, self._sim0 = time.monotonic(), self.t_s
                        self._anchor_wall, self._anchor_sim = wall0, self.t_s
                self._handle_inbox()
                self._integrate()
                self._pace(locked)
        except LockstepError as exc:
            self.ended = str(exc)
            self.log(self.ended)
            code = 3 if isinstance(exc, LockstepStall) else 0
        else:
            self.ended = self.ended or "stopped"
        finally:
            if locked:
                self.wall_locked_s = time.monotonic() - wall0
                self.sim_locked_s = self.t_s - self._sim0
            if self.applier is not None:
                self.applier.stop()
            srv.close()
            if self.pose is not None:
                self.pose.close()
        return code

    def _pace(self, locked: bool) -> None:
        """Wait until simulated time is due at the asked speed; re-anchor when more than MAX_LAG_S late
        (a slow PX4 makes the run slower, and it never bursts to catch up)."""
        speed = self.cfg.speed if locked else max(self.cfg.speed, 1.0)
        if speed <= 0.0:
            return
        now = time.monotonic()
        due = self._anchor_wall + (self.t_s - self._anchor_sim) / speed
        if now - due > MAX_LAG_S:
            self._anchor_wall, self._anchor_sim = now, self.t_s
            return
        # unlocked (PX4 booting): also listen while waiting, so the first controls lock at once
        while (delay := due - time.monotonic()) > 0:
            if locked:
                time.sleep(delay)
                return
            self._apply(self.server.poll(delay))
            if self.server.last_controls is not None:
                return

    def stats(self) -> dict:
        st = dataclasses.asdict(self.server.stats)
        achieved = self.sim_locked_s / self.wall_locked_s if self.wall_locked_s > 0 else None
        out = {"sim_time_s": round(self.t_s, 3), "steps": self.k, "lockstep": st,
               "locked_sim_s": round(self.sim_locked_s, 3), "locked_wall_s": round(self.wall_locked_s, 3),
               "speed_asked": self.cfg.speed, "speed_achieved": round(achieved, 3) if achieved else None,
               "actuator_nonfinite": self.actuators.nonfinite, "events": self.fired_events,
               "pose_sent": self.pose.sent if self.pose is not None else 0, "ended": self.ended}
        if self.applier is not None:
            out["px4_params"] = {"applied": len(self.applier.applied), "asked": len(self.params_to_apply),
                                 "errors": self.applier.errors}
            out["px4_clock"] = self.applier.clock.summary()
        return out
