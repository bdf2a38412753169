"""Link checks: HEARTBEAT rate and gaps, autopilot identity, MAVLink version, signing,
and packet loss from sequence numbers. Pure: observations in, `Check`s out."""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink

from .observations import LinkObservation
from .result import Check, Status, fmt, grade_high, grade_low
from .stats import max_gap_s, sequence_loss, stream_stats
from .thresholds import LinkThresholds, LossThresholds


def _enum_name(enum: str, value: int) -> str:
    e = mavlink.enums[enum].get(value)
    return e.name if e else f"{enum} {value}"


def evaluate_link(obs: LinkObservation, th: LinkThresholds) -> list[Check]:
    hbs = [h for h in obs.heartbeats
           if h.sysid == obs.target_system and h.compid == th.autopilot_component]
    times = [h.local_s for h in hbs]
    checks = []
    k = obs.clock_rate if obs.clock_rate == obs.clock_rate and obs.clock_rate > 0 else 1.0
    stats = stream_stats(times)
    rate = stats.rate_hz / k  # in the vehicle's clock (a simulator may run K x real time)
    window_s = obs.window_end_local_s - obs.window_start_local_s
    if len(times) < 2:
        checks.append(Check("link.heartbeat_rate", Status.FAIL, f"{len(times)} HEARTBEATs in {window_s:.1f} s",
                            f">= {th.heartbeat_min_rate_hz:g} Hz",
                            f"fewer than two HEARTBEATs from component {th.autopilot_component}"
                            " of the vehicle: the rate cannot be measured"))
    else:
        checks.append(Check("link.heartbeat_rate",
                            grade_low(rate, th.heartbeat_min_rate_hz, th.heartbeat_min_rate_hz),
                            fmt(rate, "Hz", 2), f">= {th.heartbeat_min_rate_hz:g} Hz",
                            f"{len(times)} HEARTBEATs from {obs.target_system}/"
                            f"{th.autopilot_component} over {stats.span_s * k:.1f} s"
                            + (f" of the vehicle's clock ({k:.2f}x ours)" if abs(k - 1) > 0.01
                               else "")))
    gap = max_gap_s(times, obs.window_start_local_s, obs.window_end_local_s) * k
    checks.append(Check("link.heartbeat_gap",
                        grade_high(gap, th.heartbeat_max_gap_s, th.heartbeat_max_gap_s),
                        fmt(gap, "s", 2), f"<= {th.heartbeat_max_gap_s:g} s",
                        "longest silence between HEARTBEATs, window edges included"))
    checks.append(_identity(hbs))
    checks.append(_version(obs, th))
    checks.append(_signing(obs, th))
    return checks


def _identity(hbs) -> Check:
    if not hbs:
        return Check("link.autopilot", Status.FAIL, "unknown", "PX4, quadrotor",
                     "no HEARTBEAT from the autopilot component")
    last = hbs[-1]
    ap = _enum_name("MAV_AUTOPILOT", last.autopilot)
    ty = _enum_name("MAV_TYPE", last.mav_type)
    value = f"{ap.removeprefix('MAV_AUTOPILOT_')}, {ty.removeprefix('MAV_TYPE_')}"
    problems = []
    if last.autopilot != mavlink.MAV_AUTOPILOT_PX4:
        problems.append(f"autopilot is {ap}: PX4's modes, parameters and failsafes are assumed")
    if last.mav_type != mavlink.MAV_TYPE_QUADROTOR:
        problems.append(f"vehicle type is {ty}: the controllers are for a quadrotor")
    return Check("link.autopilot", Status.FAIL if problems else Status.PASS, value,
                 "PX4, quadrotor", "; ".join(problems) or "HEARTBEAT autopilot and type")


def _version(obs: LinkObservation, th: LinkThresholds) -> Check:
    v1, v2 = obs.mavlink1_packets, obs.mavlink2_packets
    total = v1 + v2
    if total == 0:
        return Check("link.mavlink_version", Status.FAIL, "no packets", "MAVLink 2",
                     "nothing received from the vehicle")
    if v1 == 0:
        return Check("link.mavlink_version", Status.PASS, "MAVLink 2", "MAVLink 2",
                     f"all {v2} packets are MAVLink 2")
    status = Status.FAIL if th.mavlink1 == "fail" else Status.WARN
    return Check("link.mavlink_version", status, f"MAVLink 1 in {v1} of {total} packets", "MAVLink 2",
                 "MAVLink 1 packets seen: ODOMETRY extensions and signing need MAVLink 2 "
                 "(PX4: MAV_PROTO_VER 2)")


def _signing(obs: LinkObservation, th: LinkThresholds) -> Check:
    total = obs.mavlink1_packets + obs.mavlink2_packets
    signed = obs.signed_packets
    if total and signed == total:
        return Check("link.signing", Status.PASS, "on", f"off -> {th.signing_off.upper()}",
                     f"all {total} packets signed")
    if signed:
        return Check("link.signing", Status.WARN, f"partial: {signed} of {total} packets",
                     f"off -> {th.signing_off.upper()}",
                     "some packets unsigned: signing is not enforced on this link")
    status = {"pass": Status.PASS, "warn": Status.WARN, "fail": Status.FAIL}[th.signing_off]
    return Check("link.signing", status, "off", f"off -> {th.signing_off.upper()}",
                 "no signed packets (MAVLink 2 signing is off); fine on an isolated lab network")


def evaluate_loss(obs: LinkObservation, th: LossThresholds) -> Check:
    """Loss over every component of the vehicle's system, from sequence numbers."""
    total = None
    per = []
    for (sysid, compid), seqs in sorted(obs.seqs.items()):
        if sysid != obs.target_system:
            continue
        s = sequence_loss(seqs)
        total = s if total is None else total + s
        per.append(f"{sysid}/{compid}: {s.lost} lost of {s.received + s.lost}")
    threshold = f"<= {th.warn_fraction:.1%} PASS, > {th.fail_fraction:.1%} FAIL"
    if total is None or total.received < 20:
        n = 0 if total is None else total.received
        return Check("link.packet_loss", Status.FAIL, f"{n} packets", threshold,
                     "too few packets from the vehicle to estimate loss")
    frac = total.loss_fraction
    status = grade_high(frac, th.warn_fraction, th.fail_fraction)
    detail = "; ".join(per)
    if total.duplicates:
        detail += f"; {total.duplicates} duplicated/reordered"
    if obs.bad_packets:
        detail += f"; {obs.bad_packets} malformed datagrams dropped"
    return Check("link.packet_loss", status, f"{frac:.2%}", threshold, detail)
