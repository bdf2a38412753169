"""Pose stream checks: rate, period jitter, age at arrival, gaps, dropouts, monotonic
timestamps, the form it is forwarded in (what EKF2 fuses), and the frame sanity of a
motion-capture source (level reads level, yaw against the vehicle's heading). Pure."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from sitl_bridge.mocap import euler_of_quat

from .observations import ForwardObservation, PoseObservation
from .result import Check, Status, fmt, grade_high, grade_low
from .stats import StreamStats, deviation_p99_ms, percentile, promised_loss, stream_stats
from .thresholds import PoseThresholds

# A stream has a tick of its own when this many of its intervals are whole ticks.
REGULAR_FRACTION = 0.9
POSE_CHECKS = ("pose.rate", "pose.jitter", "pose.age", "pose.gaps", "pose.dropouts",
               "pose.monotonic")


def evaluate_pose(obs: PoseObservation, th: PoseThresholds) -> list[Check]:
    """Rate and dropouts are judged against the rate the stream is promised at
    (``obs.promised_rate_hz``, else ``th.expected_rate_hz``), jitter against the stamps' own
    grid, which is reported as a quantisation when it is finer than the promised period."""
    n = len(obs.samples)
    promised_hz = obs.promised_rate_hz
    promise = obs.promise
    if not (promised_hz == promised_hz and promised_hz > 0):
        promised_hz, promise = th.expected_rate_hz, "[pose] expected_rate_hz"
    if n < 2:
        detail = (f"{n} poses from {obs.source} in "
                  f"{obs.window_end_local_s - obs.window_start_local_s:.1f} s: no pose stream")
        return [Check(name, Status.FAIL, f"{n} poses", _threshold(name, th, promised_hz), detail)
                for name in POSE_CHECKS]
    stamps = [s.capture_vehicle_s for s in obs.samples]
    st = stream_stats(stamps)
    period_s = 1.0 / promised_hz
    on_grid = st.on_tick_fraction >= REGULAR_FRACTION
    grid_s = (st.nominal_period_s if on_grid and st.nominal_period_s < 0.95 * period_s
              else float("nan"))
    checks = [_rate(obs, th, st, promised_hz, promise),
              _jitter(st, th, period_s, grid_s, None if on_grid else stamps),
              _age(obs, th, grid_s, period_s)]
    tail_s = (obs.window_end_local_s - obs.samples[-1].arrival_local_s) * obs.clock_rate
    gap_s = max(st.max_gap_s, tail_s)
    checks.append(Check("pose.gaps", grade_high(gap_s * 1e3, th.gap_warn_ms, th.gap_fail_ms),
                        fmt(gap_s * 1e3, "ms"), _threshold("pose.gaps", th, promised_hz),
                        "longest interval between captures (a stream that stops counts); "
                        "EKF2 stops vision fusion after 400 ms"))
    loss = promised_loss(stamps, period_s, th.dropout_gap_periods)
    checks.append(Check("pose.dropouts",
                        grade_high(loss.fraction, th.dropout_warn_fraction, th.dropout_fail_fraction),
                        f"{loss.fraction:.1%}", _threshold("pose.dropouts", th, promised_hz),
                        f"{loss.missing} samples missing in {loss.holes} intervals longer than "
                        f"{th.dropout_gap_periods:g} periods ({th.dropout_gap_periods * period_s * 1e3:.1f}"
                        f" ms) of the promised {promised_hz:g} Hz; {obs.rejected} rejected as "
                        "malformed"
                        + (f"; {obs.dropped_other} from other senders dropped"
                           if obs.dropped_other else "")))
    frac = st.non_monotonic / n
    mono = (Status.PASS if st.non_monotonic == 0 else
            Status.FAIL if frac > th.non_monotonic_fail_fraction else Status.WARN)
    checks.append(Check("pose.monotonic", mono, f"{st.non_monotonic} of {n} poses",
                        _threshold("pose.monotonic", th, promised_hz),
                        "capture timestamps that did not increase"))
    return checks


def _rate(obs: PoseObservation, th: PoseThresholds, st: StreamStats, promised_hz: float,
          promise: str) -> Check:
    rate = st.rate_hz
    status = grade_low(rate, th.rate_fail_below_hz, th.rate_warn_below_hz)
    ratio = rate / promised_hz
    if status is Status.PASS and ratio < th.rate_warn_ratio:
        status = Status.WARN
    return Check("pose.rate", status, fmt(rate, "Hz"), _threshold("pose.rate", th, promised_hz),
                 f"{st.count} {obs.message_in} from {obs.source} over {st.span_s:.2f} s (capture "
                 f"clock): {ratio:.1%} of the promised {promised_hz:g} Hz ({promise})")


def _jitter(st: StreamStats, th: PoseThresholds, period_s: float, grid_s: float,
            off_grid_stamps) -> Check:
    threshold = _threshold("pose.jitter", th, 1.0 / period_s)
    if off_grid_stamps is not None:  # no tick of its own: measured against the promise
        dev = deviation_p99_ms(off_grid_stamps, period_s)
        return Check("pose.jitter", grade_high(dev, th.jitter_warn_ms, th.jitter_fail_ms),
                     fmt(dev, "ms", 2), threshold,
                     f"no regular tick (only {st.on_tick_fraction:.0%} of the intervals are whole "
                     f"ticks): p99 deviation of the capture period from the promised "
                     f"{period_s * 1e3:.2f} ms")
    status = grade_high(st.jitter_p99_ms, th.jitter_warn_ms, th.jitter_fail_ms)
    if grid_s == grid_s:  # stamps on a clock finer than the promised period: say so
        return Check("pose.jitter", status,
                     f"{fmt(st.jitter_p99_ms, 'ms', 2)} on a grid of {grid_s * 1e3:.0f} ms", threshold,
                     f"capture stamps are quantised to a grid of {grid_s * 1e3:.2f} ms, finer than "
                     f"the promised {period_s * 1e3:.2f} ms period (a faster estimate sampled at "
                     f"the promised rate): intervals {st.period_p1_ms:.1f}..{st.period_p99_ms:.1f}"
                     " ms (p1..p99) are whole ticks; the value is the p99 deviation from the grid")
    return Check("pose.jitter", status, fmt(st.jitter_p99_ms, "ms", 2), threshold,
                 f"p99 deviation of the capture period from its tick "
                 f"{st.nominal_period_s * 1e3:.2f} ms")


def _age(obs: PoseObservation, th: PoseThresholds, grid_s: float, period_s: float) -> Check:
    ages = np.array([s.age_ms for s in obs.samples])
    threshold = _threshold("pose.age", th, 1.0 / period_s)
    if not obs.stamps_in_vehicle_clock:
        return Check("pose.age", Status.WARN, "unknown", threshold,
                     "capture timestamps are not in the vehicle's clock (TIMESYNC offset "
                     f"{percentile(ages, 50) / 1e3:.1f} s): age at arrival cannot be measured")
    if not np.isfinite(ages).any():
        return Check("pose.age", Status.WARN, "unknown", threshold,
                     "no TIMESYNC: the vehicle clock is unknown, so the age is too")
    p50, p99 = percentile(ages, 50), percentile(ages, 99)
    unc = obs.age_uncertainty_ms
    detail = (f"arrival minus capture, vehicle clock via TIMESYNC (+/- {unc:.1f} ms); "
              f"p50 {p50:.1f} ms, max {np.nanmax(ages):.1f} ms")
    if grid_s == grid_s:
        detail += (f"; includes up to {grid_s * 1e3:.0f} ms of sampling: stamps on a grid of "
                   f"{grid_s * 1e3:.0f} ms, sent every {period_s * 1e3:.0f} ms")
    if p50 < -(unc + 5.0):
        return Check("pose.age", Status.WARN, fmt(p99, "ms"), threshold,
                     detail + ": poses arrive before their capture time, so the pose source's "
                     "clock and the vehicle's disagree (asymmetric link delay or another clock)")
    return Check("pose.age", grade_high(p99, th.age_warn_ms, th.age_fail_ms), fmt(p99, "ms"),
                 threshold, "p99 " + detail)


def _threshold(name: str, th: PoseThresholds, promised_hz: float) -> str:
    return {
        "pose.rate": (f">= {th.rate_warn_below_hz:g} Hz and >= {th.rate_warn_ratio:.0%} of "
                      f"{promised_hz:g} Hz PASS, < {th.rate_fail_below_hz:g} Hz FAIL"),
        "pose.jitter": f"<= {th.jitter_warn_ms:g} ms PASS, > {th.jitter_fail_ms:g} ms FAIL",
        "pose.age": f"p99 <= {th.age_warn_ms:g} ms PASS, > {th.age_fail_ms:g} ms FAIL",
        "pose.gaps": f"<= {th.gap_warn_ms:g} ms PASS, > {th.gap_fail_ms:g} ms FAIL",
        "pose.dropouts": (f"<= {th.dropout_warn_fraction:.0%} PASS, "
                          f"> {th.dropout_fail_fraction:.0%} FAIL of {promised_hz:g} Hz samples"),
        "pose.monotonic": f"0 poses PASS, > {th.non_monotonic_fail_fraction:.0%} FAIL",
    }[name]


_FUSED_FRAMES = {mavlink.MAV_FRAME_LOCAL_NED: "LOCAL_NED", mavlink.MAV_FRAME_LOCAL_FRD: "LOCAL_FRD"}
_FUSED_ESTIMATORS = {mavlink.MAV_ESTIMATOR_TYPE_VISION: "VISION", mavlink.MAV_ESTIMATOR_TYPE_VIO: "VIO",
                     mavlink.MAV_ESTIMATOR_TYPE_UNKNOWN: "UNKNOWN"}


def evaluate_forward_form(fwd: ForwardObservation) -> Check:
    """Is the pose sent in a form PX4's EKF2 fuses? ODOMETRY (estimator VISION/VIO/UNKNOWN,
    frame LOCAL_NED/LOCAL_FRD) or VISION_POSITION_ESTIMATE; not ATT_POS_MOCAP."""
    threshold = "ODOMETRY (VISION, LOCAL_NED/FRD) or VISION_POSITION_ESTIMATE"
    if fwd.sent == 0 or not fwd.message:
        return Check("pose.forward_form", Status.FAIL, "nothing sent", threshold,
                     "no pose was forwarded to the vehicle")
    if fwd.message == "VISION_POSITION_ESTIMATE":
        return Check("pose.forward_form", Status.PASS, fwd.message, threshold,
                     f"{fwd.sent} sent; EKF2 fuses it as external vision")
    if fwd.message == "ODOMETRY":
        est = _FUSED_ESTIMATORS.get(fwd.estimator_type)
        frame = _FUSED_FRAMES.get(fwd.frame_id)
        value = f"ODOMETRY ({est or fwd.estimator_type}, {frame or fwd.frame_id})"
        if est and frame:
            return Check("pose.forward_form", Status.PASS, value, threshold,
                         f"{fwd.sent} sent; EKF2 fuses it as external vision")
        return Check("pose.forward_form", Status.FAIL, value, threshold,
                     "EKF2 ignores ODOMETRY with estimator_type MOCAP or frame MOCAP_NED")
    return Check("pose.forward_form", Status.FAIL, fwd.message, threshold,
                 f"EKF2 does not fuse {fwd.message} (PX4 routes it to vehicle_mocap_odometry)")


@dataclass(frozen=True)
class FrameThresholds:
    """The frame sanity check of a motion-capture source (docs/mocap.md)."""

    tilt_warn_deg: float = 5.0  # mocap roll/pitch against the vehicle's own, the vehicle at rest
    tilt_fail_deg: float = 20.0  # a wrong up axis reads 90 or 180 deg
    yaw_warn_deg: float = 10.0  # mocap yaw against the vehicle's heading


FRAME_CHECKS = ("pose.frame_level", "pose.frame_yaw")


def evaluate_frame(quats_wxyz: list, vehicle_rpy_rad: tuple[float, float, float] | None,
                   th: FrameThresholds = FrameThresholds()) -> list[Check]:
    """Do the motion-capture poses (FRD->NED after the source's frame transform) agree with
    the vehicle's own attitude (ATTITUDE: gravity from its IMU, heading from its estimator)?
    ``quats_wxyz``: the poses of the last second; the median roll, pitch and yaw are judged."""
    if not quats_wxyz:
        return [Check(n, Status.FAIL, "no poses", "", "no pose to judge the frame by")
                for n in FRAME_CHECKS]
    rpy = np.array([euler_of_quat(q) for q in quats_wxyz])
    roll, pitch = (float(np.median(rpy[:, i])) for i in (0, 1))
    yaw = float(np.arctan2(np.median(np.sin(rpy[:, 2])), np.median(np.cos(rpy[:, 2]))))
    d = np.degrees
    tilt_th = f"<= {th.tilt_warn_deg:g} deg PASS, > {th.tilt_fail_deg:g} deg FAIL"
    yaw_th = f"<= {th.yaw_warn_deg:g} deg PASS, else WARN"
    mocap = f"mocap roll {d(roll):.1f}, pitch {d(pitch):.1f}, yaw {d(yaw):.1f} deg"
    if vehicle_rpy_rad is None:
        tilt = max(abs(d(roll)), abs(d(pitch)))
        return [Check("pose.frame_level", grade_high(tilt, th.tilt_warn_deg, th.tilt_fail_deg),
                      fmt(tilt, "deg"), tilt_th, f"{mocap}; no ATTITUDE from the vehicle: judged "
                      "against level (the vehicle must sit level)"),
                Check("pose.frame_yaw", Status.WARN, "unknown", yaw_th,
                      f"{mocap}; no ATTITUDE from the vehicle to compare the heading with")]
    vr, vp, vy = vehicle_rpy_rad
    tilt = max(abs(d(_wrap(roll - vr))), abs(d(_wrap(pitch - vp))))
    dyaw = float(d(_wrap(yaw - vy)))
    vehicle = f"vehicle roll {d(vr):.1f}, pitch {d(vp):.1f}, yaw {d(vy):.1f} deg"
    return [Check("pose.frame_level", grade_high(tilt, th.tilt_warn_deg, th.tilt_fail_deg),
                  fmt(tilt, "deg"), tilt_th,
                  f"largest roll/pitch difference, {mocap}, {vehicle}: a vehicle at rest reads "
                  "the same tilt in both (a wrong up axis or body map differs by 90 or 180 deg)"),
            Check("pose.frame_yaw", Status.WARN if abs(dyaw) > th.yaw_warn_deg else Status.PASS,
                  fmt(dyaw, "deg"), yaw_th,
                  f"mocap yaw minus the vehicle's heading, {mocap}, {vehicle}: beyond the bound set "
                  "--mocap-frame yaw_deg (or the vehicle's heading comes from its magnetometer; "
                  "once EKF2 fuses the vision yaw the two agree by construction)")]


def _wrap(a: float) -> float:
    return (a + np.pi) % (2 * np.pi) - np.pi
