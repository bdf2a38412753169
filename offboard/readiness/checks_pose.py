"""Pose stream checks: rate, period jitter, age at arrival, gaps, dropouts, monotonic
timestamps, and the form it is forwarded in (what EKF2 fuses). Pure."""

from __future__ import annotations

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from .observations import ForwardObservation, PoseObservation
from .result import Check, Status, fmt, grade_high, grade_low
from .stats import percentile, stream_stats
from .thresholds import PoseThresholds

# A stream is regular (a tick, maybe with dropouts) when this many periods sit on the tick.
REGULAR_FRACTION = 0.9
POSE_CHECKS = ("pose.rate", "pose.jitter", "pose.age", "pose.gaps", "pose.dropouts",
               "pose.monotonic")


def evaluate_pose(obs: PoseObservation, th: PoseThresholds) -> list[Check]:
    n = len(obs.samples)
    if n < 2:
        detail = (f"{n} poses from {obs.source} in "
                  f"{obs.window_end_local_s - obs.window_start_local_s:.1f} s: no pose stream")
        return [Check(name, Status.FAIL, f"{n} poses", _threshold(name, th), detail)
                for name in POSE_CHECKS]
    stamps = [s.capture_vehicle_s for s in obs.samples]
    st = stream_stats(stamps)
    checks = [
        Check("pose.rate", grade_low(st.rate_hz, th.rate_fail_below_hz, th.rate_warn_below_hz),
              fmt(st.rate_hz, "Hz"), _threshold("pose.rate", th),
              f"{n} {obs.message_in} from {obs.source} over {st.span_s:.2f} s (capture clock); "
              f"{th.expected_rate_hz:g} Hz expected"),
        Check("pose.jitter", grade_high(st.jitter_p99_ms, th.jitter_warn_ms, th.jitter_fail_ms),
              fmt(st.jitter_p99_ms, "ms", 2), _threshold("pose.jitter", th),
              f"p99 deviation of the capture period from its tick "
              f"{st.nominal_period_s * 1e3:.2f} ms"),
        _age(obs, th),
    ]
    tail_s = (obs.window_end_local_s - obs.samples[-1].arrival_local_s) * obs.clock_rate
    gap_s = max(st.max_gap_s, tail_s)
    checks.append(Check("pose.gaps", grade_high(gap_s * 1e3, th.gap_warn_ms, th.gap_fail_ms),
                        fmt(gap_s * 1e3, "ms"), _threshold("pose.gaps", th),
                        "longest interval between captures (a stream that stops counts); "
                        "EKF2 stops vision fusion after 400 ms"))
    if st.on_tick_fraction < REGULAR_FRACTION:
        checks.append(Check("pose.dropouts", Status.WARN, "unknown", _threshold("pose.dropouts", th),
                            f"irregular stream: only {st.on_tick_fraction:.0%} of the periods are "
                            f"whole multiples of its {st.nominal_period_s * 1e3:.1f} ms tick, so "
                            f"missing samples cannot be counted; {obs.rejected} rejected as "
                            "malformed"))
    else:
        checks.append(Check("pose.dropouts",
                            grade_high(st.dropout_fraction, th.dropout_warn_fraction,
                                       th.dropout_fail_fraction),
                            f"{st.dropout_fraction:.1%}", _threshold("pose.dropouts", th),
                            f"{st.dropped} samples missing at the stream's own period; "
                            f"{obs.rejected} rejected as malformed"
                            + (f"; {obs.dropped_other} from other senders dropped"
                               if obs.dropped_other else "")))
    frac = st.non_monotonic / n
    mono = (Status.PASS if st.non_monotonic == 0 else
            Status.FAIL if frac > th.non_monotonic_fail_fraction else Status.WARN)
    checks.append(Check("pose.monotonic", mono, f"{st.non_monotonic} of {n}",
                        _threshold("pose.monotonic", th),
                        "capture timestamps that did not increase"))
    return checks


def _age(obs: PoseObservation, th: PoseThresholds) -> Check:
    ages = np.array([s.age_ms for s in obs.samples])
    threshold = _threshold("pose.age", th)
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
    if p50 < -(unc + 5.0):
        return Check("pose.age", Status.WARN, fmt(p99, "ms"), threshold,
                     detail + ": poses arrive before their capture time, so the pose source's "
                     "clock and the vehicle's disagree (asymmetric link delay or another clock)")
    return Check("pose.age", grade_high(p99, th.age_warn_ms, th.age_fail_ms), fmt(p99, "ms"),
                 threshold, "p99 " + detail)


def _threshold(name: str, th: PoseThresholds) -> str:
    return {
        "pose.rate": f">= {th.rate_warn_below_hz:g} Hz PASS, < {th.rate_fail_below_hz:g} Hz FAIL",
        "pose.jitter": f"<= {th.jitter_warn_ms:g} ms PASS, > {th.jitter_fail_ms:g} ms FAIL",
        "pose.age": f"p99 <= {th.age_warn_ms:g} ms PASS, > {th.age_fail_ms:g} ms FAIL",
        "pose.gaps": f"<= {th.gap_warn_ms:g} ms PASS, > {th.gap_fail_ms:g} ms FAIL",
        "pose.dropouts": (f"<= {th.dropout_warn_fraction:.0%} PASS, "
                          f"> {th.dropout_fail_fraction:.0%} FAIL"),
        "pose.monotonic": f"0 PASS, > {th.non_monotonic_fail_fraction:.0%} FAIL",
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
