"""Run the readiness check against one MAVLink endpoint: connect, observe, probe, judge.

Order: connect (HEARTBEAT discovery) -> request telemetry rates and start the pose
forwarding and TIMESYNC -> wait (bounded) until the vehicle is ready to arm -> observe for
``duration_s`` -> ask the vehicle the pose stream's interval -> read parameters -> probe
OFFBOARD -> optional arm test -> time the controller and a 100 Hz loop (links still
receiving, as in the agent's process) -> judge everything. The link, heartbeat, loss and
TIMESYNC checks cover the whole session. A vehicle that is not ready within the wait is
still measured (the other checks often say why, e.g. EKF2_EV_CTRL), and the run ends with
``vehicle.ready`` FAIL and exit code 3 (`vehicle_wait.EXIT_NOT_READY`).
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field

from sitl_bridge.commands import CommandError, ParamError
from sitl_bridge.connection import LinkError, connect

from . import checks_compute, checks_estimator, checks_link, checks_params, checks_pose
from . import checks_signing, checks_telemetry, checks_timesync, offboard_probe, promised_rate
from .observations import EstimatorObservation, TelemetryObservation
from .recorder import LinkRecorder
from .result import Check, Status, exit_code, not_applicable
from .thresholds import Thresholds
from .vehicle_wait import (EXIT_NOT_READY, ProgressLine, WaitOutcome, current, evaluate_ready,
                           wait_until_ready)

EXIT_NO_CONNECTION = 2


@dataclass(frozen=True)
class CheckConfig:
    connect_url: str
    pose: str | None  # a `fqlsni fly --pose` source ('mocap:URL', 'vehicle', ...); None: none
    default_mocap_url: str | None  # what plain 'mocap' means (the built-in simulator's stream)
    duration_s: float
    arm_test: bool
    thresholds: Thresholds
    signing_key: str | None = None  # key file: sign our frames, demand signed ones
    wait_ready_s: float | None = None  # bound of the readiness wait (None: [ready] wait_s)
    progress: ProgressLine | None = None  # the wait's progress line (None: silent)
    mocap: object = None  # a motion-capture source's MocapSourceConfig (offboard.agent.mocap_sources)

    @property
    def wait_s(self) -> float:
        return self.thresholds.ready.wait_s if self.wait_ready_s is None else self.wait_ready_s


@dataclass
class CheckRun:
    checks: list[Check] = field(default_factory=list)
    exit_code: int = 0
    message: str = ""  # why it could not connect (exit 2)


class _Ticker:
    """Call ``fn`` at ``rate_hz`` in a thread until stopped."""

    def __init__(self, fn, rate_hz: float):
        self.fn, self.period_s = fn, 1.0 / rate_hz
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._loop, name="readiness-ticker", daemon=True)
        self._t.start()

    def _loop(self) -> None:
        next_t = time.monotonic()
        while not self._stop.is_set():
            try:
                self.fn()
            except OSError:
                pass
            next_t += self.period_s
            self._stop.wait(max(0.0, next_t - time.monotonic()))

    def stop(self) -> None:
        self._stop.set()
        self._t.join(timeout=1.0)


def run_check(cfg: CheckConfig) -> CheckRun:
    """Run every check against ``cfg.connect_url``; exit code 2 (and no checks) when
    nothing could be reached."""
    try:
        link = connect(cfg.connect_url, wait_heartbeat_s=None, heartbeat_rate_hz=1.0,
                       signing_key=cfg.signing_key, signing_role="check")
    except (LinkError, ValueError) as exc:
        return CheckRun([], EXIT_NO_CONNECTION, f"could not connect: {exc}")
    try:
        return _session(link, cfg)
    finally:
        link.close()


def _session(link, cfg: CheckConfig) -> CheckRun:
    th = cfg.thresholds
    rec = LinkRecorder(link, list(th.telemetry.rates_hz))
    try:
        if not link.wait_status(lambda s: s.wall_s > 0, th.link.connect_timeout_s):
            return _no_heartbeat(link, rec, cfg)
        return _observe_and_probe(link, rec, cfg)
    finally:
        rec.close()


def _no_heartbeat(link, rec: LinkRecorder, cfg: CheckConfig) -> CheckRun:
    seen = sum(link.rx_counts.values())
    rejects = link.rx_rejects
    if seen == 0:
        why = (f"; {sum(rejects.values())} frames rejected ("
               + ", ".join(f"{k} {v}" for k, v in sorted(rejects.items())) + ")") if rejects else ""
        return CheckRun([], EXIT_NO_CONNECTION,
                        f"could not connect: nothing received on {cfg.connect_url} within "
                        f"{cfg.thresholds.link.connect_timeout_s:g} s (is the vehicle running, "
                        f"and sending to this address?){why}")
    # MAVLink arrives but no autopilot HEARTBEAT: judge the link with what was seen.
    systems = sorted({k[0] for k in rec.link_observation(time.monotonic()).seqs})
    link.target_system = systems[0] if systems else 0
    obs = rec.link_observation(time.monotonic())
    checks = checks_link.evaluate_link(obs, cfg.thresholds.link)
    checks.append(checks_link.evaluate_loss(obs, cfg.thresholds.loss))
    signing = link.signing is not None and link.signing.active
    if signing and link.policy.accepted_unauthenticated:
        detail = ("autopilot HEARTBEATs arrive, but none signed with our key (with "
                  "--signing-key only a signed HEARTBEAT identifies the vehicle)")
    else:
        detail = (f"MAVLink traffic from system(s) {', '.join(map(str, systems))} but no "
                  "autopilot HEARTBEAT")
    checks.append(Check("link.target", Status.FAIL, f"{seen} packets, no HEARTBEAT",
                        "vehicle HEARTBEAT", detail + ": the vehicle cannot be identified, so "
                        "nothing else was checked"))
    if signing and systems:
        checks.append(checks_signing.evaluate_signing(checks_signing.probe_signing(
            link, cfg.thresholds.link.request_timeout_s, 1)))
    return CheckRun(checks, exit_code(checks))


def _observe_and_probe(link, rec: LinkRecorder, cfg: CheckConfig) -> CheckRun:
    th = cfg.thresholds
    checks: list[Check] = []
    ticker = _Ticker(rec.request_timesync, th.timesync.request_rate_hz)
    request_errors = _request_rates(link, th)
    # After the rate requests: the 'vehicle' pose source asks for its own (higher) rates.
    monitor, pose_error = _open_pose(link, rec, cfg)
    t_wait = time.monotonic()
    try:
        # Poses are forwarded during the wait: a motion-capture vehicle needs them to get ready.
        waited = _wait_ready(link, cfg)
        if monitor is not None:
            monitor.first_pose.wait(th.pose.first_pose_timeout_s)
            if monitor.forwards:  # let EKF2 take the pose: LOCAL_POSITION_NED starts then
                _wait_until(lambda: rec.estimates, th.estimator.settle_s)
        rec.record_streams(True)
        t_start = time.monotonic()
        time.sleep(cfg.duration_s)  # streams keep being measured through the probes below

        promise = _promise(link, monitor, th)
        values, errors = _read_params(link, th)
        # every configured retry: on a 20 %-loss link 4 tries all fail 1.7 % of the time, 9 tries 1e-4
        sig_probe = checks_signing.probe_signing(link, th.link.request_timeout_s, th.link.request_retries)
        req = offboard_probe.Requests(th.link.request_timeout_s, th.link.request_retries)
        outcomes, armed_seen = offboard_probe.run_offboard_acceptance(link, th.offboard, req)
        arm_check = None
        if cfg.arm_test:
            arm_out = offboard_probe.run_arm_test(link, th.offboard, th.arm, req)
            arm_check = offboard_probe.evaluate_arm(arm_out, link.status.armed)
        # Compute last, alone but with the links receiving, as in the agent's process.
        rec.record_streams(False)
        t_streams_end = time.monotonic()
        compute_obs = checks_compute.measure_compute(th.compute)
        session_end = time.monotonic()

        link_obs = rec.link_observation(session_end)
        ready_check = evaluate_ready(waited, WaitOutcome(current(link), session_end - t_wait,
                                                         cfg.wait_s, link.status.armed))
        checks.append(ready_check)
        checks += checks_link.evaluate_link(link_obs, th.link)
        checks.append(checks_signing.evaluate_signing(sig_probe))
        checks.append(checks_link.evaluate_loss(link_obs, th.loss))
        checks += checks_timesync.evaluate_timesync(rec.timesync_observation(), th.timesync)
        clock_rate = rec.timesync_observation().clock_rate
        checks += checks_telemetry.evaluate_telemetry(TelemetryObservation(
            dict(th.telemetry.rates_hz), request_errors, rec.stream_samples(), t_start,
            t_streams_end,
            clock_rate if clock_rate == clock_rate else 1.0), th.telemetry)
        checks += _pose_checks(monitor, pose_error, rec, values, t_start, t_streams_end, cfg,
                               promise)
        vision = monitor is None or monitor.forwards  # no source: judged as for motion capture
        checks += checks_params.evaluate_params(values, errors, th.params,
                                                None if vision else cfg.pose)
        checks.append(checks_params.evaluate_battery(rec.battery(), th.params))
        checks.append(offboard_probe.evaluate_offboard(outcomes, armed_seen))
        if arm_check is not None:
            checks.append(arm_check)
        checks += checks_compute.evaluate_compute(compute_obs, th.compute)
    finally:
        ticker.stop()
        if monitor is not None:
            monitor.close()
    if ready_check.status is Status.FAIL:
        return CheckRun(checks, EXIT_NOT_READY, "the vehicle was not ready to arm: "
                        + ready_check.detail)
    return CheckRun(checks, exit_code(checks))


def _wait_ready(link, cfg: CheckConfig) -> WaitOutcome:
    th = cfg.thresholds
    waited = wait_until_ready(link, cfg.wait_s, th.ready.poll_s, cfg.progress)
    if cfg.progress is not None:
        cfg.progress.done(waited)
    return waited


def _promise(link, monitor, th: Thresholds) -> promised_rate.Promise:
    """The rate the pose stream is promised at: the vehicle's own interval for its estimate
    ('--pose vehicle'), the configured motion-capture rate otherwise."""
    message = monitor.vehicle_stream() if monitor is not None else None
    if message is None:
        return promised_rate.configured(th.pose.expected_rate_hz)
    return promised_rate.vehicle_promise(link, message, th.pose.expected_rate_hz,
                                         th.link.request_timeout_s, min(th.link.request_retries, 3))


def _wait_until(predicate, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() >= deadline:
            return False
        time.sleep(0.02)
    return True


def _open_pose(link, rec: LinkRecorder, cfg: CheckConfig):
    """The pose monitor on the agent's own pose source, or why there is none."""
    if not cfg.pose:
        return None, ""
    from offboard.agent.pose_sources import open_pose_source

    from .pose_monitor import PoseMonitor

    try:
        source = open_pose_source(cfg.pose, link, cfg.default_mocap_url, mocap=cfg.mocap)
    except Exception as exc:  # a plug-in is third-party code: report whatever it raises
        return None, f"cannot open the pose source '{cfg.pose}': {exc}"
    return PoseMonitor(cfg.pose, source, link, rec), ""


def _request_rates(link, th: Thresholds) -> dict[str, str | None]:
    errors: dict[str, str | None] = {}
    for name, hz in th.telemetry.rates_hz.items():
        try:
            link.set_message_interval(name, hz, timeout_s=th.link.request_timeout_s,
                                      retries=th.link.request_retries)
            errors[name] = None
        except (CommandError, ValueError) as exc:
            errors[name] = str(exc)
    return errors


def _read_params(link, th: Thresholds) -> tuple[dict[str, float | None], dict[str, str]]:
    values: dict[str, float | None] = {}
    errors: dict[str, str] = {}
    for name in checks_params.PARAMS_READ:
        optional = name == "EKF2_DELAY_MAX"  # older PX4 / the simulator may not have it
        try:
            values[name] = link.get_param(name, timeout_s=th.link.request_timeout_s,
                                          retries=0 if optional else th.link.request_retries)
        except ParamError as exc:
            values[name] = None
            errors[name] = str(exc)
    return values, errors


def _pose_checks(monitor, pose_error: str, rec: LinkRecorder, values, t_start: float,
                 t_end: float, cfg: CheckConfig, promise: promised_rate.Promise) -> list[Check]:
    th = cfg.thresholds
    names = checks_pose.POSE_CHECKS + ("pose.forward_form", "estimator.follows_pose",
                                       "estimator.vision_health")
    if monitor is None:
        status = Status.FAIL if pose_error else Status.WARN
        why = pose_error or ("no pose source (--pose mocap:URL): the pose stream and the "
                             "estimator were not checked")
        return [Check(n, status, "not checked", "", why) for n in names]
    checks = checks_pose.evaluate_pose(monitor.observation(t_start, t_end, promise), th.pose)
    if monitor.error:
        checks.append(Check("pose.source", Status.FAIL, "failed", "", monitor.error))
    if not monitor.forwards:
        why = (f"--pose {cfg.pose} is the vehicle's own estimate: no pose is forwarded, so "
               "there is no forward form and no vision fusion to check")
        return checks + [not_applicable(n, "nothing forwarded", why) for n in names[-3:]]
    checks.append(checks_pose.evaluate_forward_form(monitor.forward_observation()))
    if type(monitor.source).__name__ == "MotionCaptureSource":  # frames of our own making
        checks += checks_pose.evaluate_frame(monitor.recent_quats(t_end), _vehicle_rpy(monitor))
    hgt = values.get("EKF2_HGT_REF")
    checks += checks_estimator.evaluate_estimator(EstimatorObservation(
        monitor.forwarded_samples(), rec.estimate_samples(), th.estimator.settle_s,
        None if hgt is None else int(hgt) == 3, rec.vision_sensor()), th.estimator)
    return checks


def _vehicle_rpy(monitor) -> tuple[float, float, float] | None:
    m = monitor.sender.link.latest.get("ATTITUDE")
    return None if m is None else (m.roll, m.pitch, m.yaw)
