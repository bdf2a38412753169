"""Failsafe and estimator parameters read back from the vehicle, judged sane; battery. Pure.

Value meanings are PX4's (commander_params.yaml, ekf2 params_external_vision.yaml and
module.yaml); docs/readiness.md quotes them.
"""

from __future__ import annotations

import math

from .observations import BatteryObservation
from .result import Check, Status, fmt, not_applicable
from .thresholds import ParamThresholds

PARAMS_READ = ("COM_OF_LOSS_T", "COM_OBL_RC_ACT", "COM_RC_IN_MODE", "EKF2_EV_CTRL",
               "EKF2_HGT_REF", "EKF2_EV_DELAY", "EKF2_DELAY_MAX")

OBL_RC_ACT = {0: "Position", 1: "Altitude", 2: "Stabilized", 3: "Return", 4: "Land", 5: "Hold",
              6: "Terminate", 7: "Disarm"}
RC_IN_MODE = {0: "RC only", 1: "MAVLink only", 2: "RC or MAVLink, fallback",
              3: "RC or MAVLink, keep first", 4: "manual control disabled",
              5: "RC > MAVL 1 > MAVL 2", 6: "MAVL 1 > MAVL 2 > RC", 7: "RC > MAVL 2 > MAVL 1",
              8: "MAVL 2 > MAVL 1 > RC"}
HGT_REF = {0: "baro", 1: "GPS", 2: "range", 3: "vision"}
EV_BITS = {1: "hpos", 2: "vpos", 4: "vel", 8: "yaw"}


VISION_PARAMS = ("EKF2_EV_CTRL", "EKF2_HGT_REF", "EKF2_EV_DELAY")


def evaluate_params(values: dict[str, float | None], errors: dict[str, str],
                    th: ParamThresholds, no_vision: str | None = None) -> list[Check]:
    """``values``: name -> value read back (None if it could not be read, see ``errors``).
    ``no_vision``: the pose source when it sends the vehicle no vision (``vehicle``): the
    external-vision parameters then do not apply and are N/A with the value read."""
    checks = [_of_loss_t(values, errors, th), _obl_rc_act(values, errors, th),
              _rc_in_mode(values, errors, th)]
    if no_vision is not None:
        return checks + [_vision_na(name, values, no_vision) for name in VISION_PARAMS]
    return checks + [_ev_ctrl(values, errors, th), _hgt_ref(values, errors, th),
                     _ev_delay(values, errors, th)]


def _vision_na(name: str, v, pose: str) -> Check:
    x = v.get(name)
    if x is None:
        value = "not read"
    elif name == "EKF2_EV_CTRL":
        value = f"{int(x)} ({_bits(int(x)) or 'none'})"
    elif name == "EKF2_HGT_REF":
        value = f"{int(x)} {HGT_REF.get(int(x), '(unknown)')}"
    else:
        value = fmt(x, "ms")
    return not_applicable(f"params.{name}", value,
                          f"--pose {pose}: no vision is sent to the vehicle, so its external-vision "
                          "settings are not judged (the motion-capture rules do not apply)")


def _missing(name: str, errors: dict[str, str], threshold: str) -> Check:
    return Check(f"params.{name}", Status.FAIL, "not read", threshold,
                 errors.get(name, "parameter not read") + ": its value cannot be checked")


def _of_loss_t(v, e, th: ParamThresholds) -> Check:
    name = "COM_OF_LOSS_T"
    threshold = (f"{th.of_loss_t_pass_min_s:g}..{th.of_loss_t_pass_max_s:g} s PASS, "
                 f"outside {th.of_loss_t_fail_min_s:g}..{th.of_loss_t_fail_max_s:g} s FAIL")
    x = v.get(name)
    if x is None:
        return _missing(name, e, threshold)
    if not math.isfinite(x) or x < th.of_loss_t_fail_min_s or x > th.of_loss_t_fail_max_s:
        why = ("0 leaves no grace: any late setpoint is an offboard loss" if x == 0 else
               "too short: a Wi-Fi hiccup triggers the failsafe" if x < th.of_loss_t_fail_min_s else
               "too long: the last attitude+thrust setpoint stays in force that long after the "
               "companion dies" if math.isfinite(x) else "not a finite timeout")
        return Check(f"params.{name}", Status.FAIL, fmt(x, "s", 2), threshold, why)
    ok = th.of_loss_t_pass_min_s <= x <= th.of_loss_t_pass_max_s
    return Check(f"params.{name}", Status.PASS if ok else Status.WARN, fmt(x, "s", 2), threshold,
                 "offboard setpoint loss timeout (PX4 default 1.0 s)")


def _obl_rc_act(v, e, th: ParamThresholds) -> Check:
    name = "COM_OBL_RC_ACT"
    threshold = ("/".join(OBL_RC_ACT.get(i, str(i)) for i in th.obl_rc_act_pass) + " PASS, "
                 + "/".join(OBL_RC_ACT.get(i, str(i)) for i in th.obl_rc_act_warn) + " WARN")
    x = v.get(name)
    if x is None:
        return _missing(name, e, threshold)
    i = int(x)
    label = f"{i} {OBL_RC_ACT.get(i, '(unknown)')}"
    if i in th.obl_rc_act_pass:
        return Check(f"params.{name}", Status.PASS, label, threshold,
                     "on offboard loss the vehicle lands or holds by itself")
    if i in th.obl_rc_act_warn:
        why = ("Return needs a global position, which a motion-capture lab does not have"
               if i == 3 else "a manual mode: safe only with a pilot on the sticks")
        return Check(f"params.{name}", Status.WARN, label, threshold, why)
    why = ("Terminate/Disarm drops the vehicle on any offboard loss" if i in (6, 7) else
           "not a PX4 offboard-loss action")
    return Check(f"params.{name}", Status.FAIL, label, threshold, why)


def _rc_in_mode(v, e, th: ParamThresholds) -> Check:
    name = "COM_RC_IN_MODE"
    threshold = ("RC available PASS, " + "/".join(str(i) for i in th.rc_in_mode_warn) + " WARN")
    x = v.get(name)
    if x is None:
        return _missing(name, e, threshold)
    i = int(x)
    label = f"{i} {RC_IN_MODE.get(i, '(unknown)')}"
    if i in th.rc_in_mode_pass:
        return Check(f"params.{name}", Status.PASS, label, threshold,
                     "an RC transmitter can take over")
    if i in th.rc_in_mode_warn:
        return Check(f"params.{name}", Status.WARN, label, threshold,
                     "no RC takeover: a safety pilot cannot intervene by radio")
    return Check(f"params.{name}", Status.FAIL, label, threshold, "not a PX4 value")


def _ev_ctrl(v, e, th: ParamThresholds) -> Check:
    name = "EKF2_EV_CTRL"
    req, rec = th.ev_ctrl_required_bits, th.ev_ctrl_recommended_bits
    threshold = f"bits {_bits(req)} required, {_bits(rec)} recommended"
    x = v.get(name)
    if x is None:
        return _missing(name, e, threshold)
    i = int(x)
    label = f"{i} ({_bits(i) or 'none'})"
    if i & req != req:
        return Check(f"params.{name}", Status.FAIL, label, threshold,
                     f"EKF2 does not fuse {_bits(req & ~i)} from vision: no position from the mocap")
    if i & rec != rec:
        return Check(f"params.{name}", Status.WARN, label, threshold,
                     f"{_bits(rec & ~i)} not fused from vision: heading from the magnetometer, "
                     "unreliable indoors")
    return Check(f"params.{name}", Status.PASS, label, threshold, "vision position (and yaw) fused")


def _bits(mask: int) -> str:
    return "+".join(n for b, n in EV_BITS.items() if mask & b)


def _hgt_ref(v, e, th: ParamThresholds) -> Check:
    name = "EKF2_HGT_REF"
    threshold = "/".join(HGT_REF.get(i, str(i)) for i in th.hgt_ref_pass) + " PASS"
    x = v.get(name)
    if x is None:
        return _missing(name, e, threshold)
    i = int(x)
    label = f"{i} {HGT_REF.get(i, '(unknown)')}"
    if i in th.hgt_ref_pass:
        return Check(f"params.{name}", Status.PASS, label, threshold,
                     "height referenced to the motion-capture frame")
    if i in HGT_REF:
        return Check(f"params.{name}", Status.WARN, label, threshold,
                     "height drifts from the motion-capture frame (baro indoors, no GPS)")
    return Check(f"params.{name}", Status.FAIL, label, threshold, "not a PX4 value (0..3)")


def _ev_delay(v, e, th: ParamThresholds) -> Check:
    name = "EKF2_EV_DELAY"
    horizon = v.get("EKF2_DELAY_MAX")
    horizon_ms = horizon if horizon is not None and math.isfinite(horizon) else th.delay_max_default_ms
    limit = min(th.ev_delay_max_ms, horizon_ms)
    source = "EKF2_DELAY_MAX" if horizon is not None else "EKF2_DELAY_MAX default"
    threshold = f"0..{limit:g} ms ({source})"
    x = v.get(name)
    if x is None:
        return _missing(name, e, threshold)
    if not math.isfinite(x) or x < 0 or x > limit:
        return Check(f"params.{name}", Status.FAIL, fmt(x, "ms"), threshold,
                     "outside EKF2's delayed horizon: vision samples would be dropped")
    return Check(f"params.{name}", Status.PASS, fmt(x, "ms"), threshold,
                 "vision delay relative to the IMU; forwarded poses carry their capture time")


def evaluate_battery(obs: BatteryObservation, th: ParamThresholds) -> Check:
    name = "params.battery"
    threshold = f">= {th.battery_warn_pct:g} % PASS, < {th.battery_fail_pct:g} % FAIL"
    if not obs.reported:
        return Check(name, Status.WARN, "not reported", threshold,
                     "no battery in SYS_STATUS/BATTERY_STATUS: low-battery failsafe cannot act")
    pct, volt = obs.remaining_pct, obs.voltage_v
    vtxt = f"{volt:.2f} V" if volt is not None else "voltage unknown"
    if pct is None:
        return Check(name, Status.PASS, vtxt, threshold, "battery present, remaining unknown")
    status = (Status.FAIL if pct < th.battery_fail_pct else
              Status.WARN if pct < th.battery_warn_pct else Status.PASS)
    return Check(name, status, f"{pct:.0f} %", threshold, f"battery present, {vtxt}")
