"""The readiness thresholds: typed sections loaded from ``offboard/config/readiness.toml``.

The packaged file holds every number (with its source); a user's file is laid over it
key by key. Every error names the file, the key and what is wrong (`ThresholdsError`).
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import typing
from dataclasses import dataclass
from pathlib import Path
from typing import Any

DEFAULT_PATH = Path(__file__).resolve().parent.parent / "config" / "readiness.toml"


class ThresholdsError(ValueError):
    """The thresholds file is unreadable or a value in it is wrong."""


@dataclass(frozen=True)
class LinkThresholds:
    heartbeat_min_rate_hz: float
    heartbeat_max_gap_s: float
    connect_timeout_s: float
    autopilot_component: int
    request_timeout_s: float
    request_retries: int
    mavlink1: str
    signing_off: str


@dataclass(frozen=True)
class TimesyncThresholds:
    request_rate_hz: float
    rtt_p50_warn_ms: float
    rtt_p50_fail_ms: float
    rtt_p99_warn_ms: float
    rtt_p99_fail_ms: float
    jitter_warn_ms: float
    jitter_fail_ms: float
    min_reply_fraction: float


@dataclass(frozen=True)
class LossThresholds:
    warn_fraction: float
    fail_fraction: float


@dataclass(frozen=True)
class TelemetryThresholds:
    rates_hz: dict[str, float]
    warn_ratio: float
    fail_ratio: float


@dataclass(frozen=True)
class PoseThresholds:
    expected_rate_hz: float
    rate_fail_below_hz: float
    rate_warn_below_hz: float
    jitter_warn_ms: float
    jitter_fail_ms: float
    age_warn_ms: float
    age_fail_ms: float
    gap_warn_ms: float
    gap_fail_ms: float
    dropout_warn_fraction: float
    dropout_fail_fraction: float
    dropout_gap_periods: float
    rate_warn_ratio: float
    non_monotonic_fail_fraction: float
    first_pose_timeout_s: float


@dataclass(frozen=True)
class EstimatorThresholds:
    settle_s: float
    error_warn_m: float
    error_fail_m: float


@dataclass(frozen=True)
class ComputeThresholds:
    controller: str
    channels: list[str]
    samples: int
    loop_rate_hz: float
    loop_duration_s: float
    compute_p99_warn_ms: float
    compute_p99_fail_ms: float
    loop_jitter_warn_ms: float
    loop_jitter_fail_ms: float
    missed_fail_fraction: float


@dataclass(frozen=True)
class ParamThresholds:
    of_loss_t_pass_min_s: float
    of_loss_t_pass_max_s: float
    of_loss_t_fail_min_s: float
    of_loss_t_fail_max_s: float
    obl_rc_act_pass: list[int]
    obl_rc_act_warn: list[int]
    rc_in_mode_pass: list[int]
    rc_in_mode_warn: list[int]
    ev_ctrl_required_bits: int
    ev_ctrl_recommended_bits: int
    hgt_ref_pass: list[int]
    ev_delay_max_ms: float
    delay_max_default_ms: float
    battery_warn_pct: float
    battery_fail_pct: float


@dataclass(frozen=True)
class OffboardThresholds:
    setpoint_rate_hz: float
    prestream_s: float
    mode_timeout_s: float


@dataclass(frozen=True)
class ArmThresholds:
    hold_s: float


@dataclass(frozen=True)
class ReadyThresholds:
    wait_s: float
    poll_s: float


@dataclass(frozen=True)
class Thresholds:
    link: LinkThresholds
    timesync: TimesyncThresholds
    loss: LossThresholds
    telemetry: TelemetryThresholds
    pose: PoseThresholds
    estimator: EstimatorThresholds
    compute: ComputeThresholds
    params: ParamThresholds
    offboard: OffboardThresholds
    arm: ArmThresholds
    ready: ReadyThresholds


_CHOICES = {("link", "mavlink1"): ("fail", "warn"),
            ("link", "signing_off"): ("pass", "warn", "fail")}
# (section, milder, harsher, direction): 'up' means warn <= fail; 'down' means warn >= fail.
_ORDER = [
    ("timesync", "rtt_p50_warn_ms", "rtt_p50_fail_ms", "up"),
    ("timesync", "rtt_p99_warn_ms", "rtt_p99_fail_ms", "up"),
    ("timesync", "jitter_warn_ms", "jitter_fail_ms", "up"),
    ("loss", "warn_fraction", "fail_fraction", "up"),
    ("telemetry", "warn_ratio", "fail_ratio", "down"),
    ("pose", "rate_warn_below_hz", "rate_fail_below_hz", "down"),
    ("pose", "jitter_warn_ms", "jitter_fail_ms", "up"),
    ("pose", "age_warn_ms", "age_fail_ms", "up"),
    ("pose", "gap_warn_ms", "gap_fail_ms", "up"),
    ("pose", "dropout_warn_fraction", "dropout_fail_fraction", "up"),
    ("estimator", "error_warn_m", "error_fail_m", "up"),
    ("compute", "compute_p99_warn_ms", "compute_p99_fail_ms", "up"),
    ("compute", "loop_jitter_warn_ms", "loop_jitter_fail_ms", "up"),
    ("params", "of_loss_t_pass_max_s", "of_loss_t_fail_max_s", "up"),
    ("params", "of_loss_t_pass_min_s", "of_loss_t_fail_min_s", "down"),
    ("params", "battery_warn_pct", "battery_fail_pct", "down"),
]


def load_thresholds(path: str | Path | None = None) -> Thresholds:
    """The packaged thresholds, with the keys of ``path`` (if given) laid over them."""
    merged = _read(DEFAULT_PATH)
    source = str(DEFAULT_PATH)
    if path is not None:
        overlay = _read(Path(path))
        source = str(path)
        for section, table in overlay.items():
            if section not in merged:
                raise ThresholdsError(f"{path}: unknown section [{section}] "
                                      f"(known: {', '.join(merged)})")
            if not isinstance(table, dict):
                raise ThresholdsError(f"{path}: [{section}] must be a table")
            for key, value in table.items():
                if key not in merged[section]:
                    raise ThresholdsError(f"{path}: [{section}] unknown key '{key}'")
                merged[section][key] = value
    return _build(merged, source)


def _read(path: Path) -> dict[str, Any]:
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ThresholdsError(f"{path}: thresholds file not found") from None
    except OSError as exc:
        raise ThresholdsError(f"{path}: cannot read thresholds file: {exc.strerror}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ThresholdsError(f"{path}: not valid TOML: {exc}") from None


def _build(data: dict[str, Any], source: str) -> Thresholds:
    sections = {}
    hints = typing.get_type_hints(Thresholds)
    for name, cls in hints.items():
        table = data.get(name)
        if not isinstance(table, dict):
            raise ThresholdsError(f"{source}: missing section [{name}]")
        kwargs = {}
        for f in dataclasses.fields(cls):
            if f.name not in table:
                raise ThresholdsError(f"{source}: [{name}] missing key '{f.name}'")
            kwargs[f.name] = _coerce(source, name, f.name, table[f.name],
                                     typing.get_type_hints(cls)[f.name])
        unknown = set(table) - {f.name for f in dataclasses.fields(cls)}
        if unknown:
            raise ThresholdsError(f"{source}: [{name}] unknown key '{sorted(unknown)[0]}'")
        sections[name] = cls(**kwargs)
    th = Thresholds(**sections)
    _check_order(th, source)
    return th


def _coerce(source: str, section: str, key: str, value: Any, hint: Any) -> Any:
    where = f"{source}: [{section}] {key}"
    origin = typing.get_origin(hint)
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ThresholdsError(f"{where}: must be a number, got {value!r}")
        value = float(value)
        if not math.isfinite(value) or value < 0:
            raise ThresholdsError(f"{where}: must be a finite number >= 0, got {value}")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int) or value < 0:
            raise ThresholdsError(f"{where}: must be a whole number >= 0, got {value!r}")
        return value
    if hint is str:
        if not isinstance(value, str):
            raise ThresholdsError(f"{where}: must be a string, got {value!r}")
        choices = _CHOICES.get((section, key))
        if choices and value not in choices:
            raise ThresholdsError(f"{where}: must be one of {', '.join(choices)}, got {value!r}")
        return value
    if origin is list:
        (item,) = typing.get_args(hint)
        if not isinstance(value, list):
            raise ThresholdsError(f"{where}: must be a list, got {value!r}")
        return [_coerce(source, section, f"{key}[{i}]", v, item) for i, v in enumerate(value)]
    if origin is dict:
        if not isinstance(value, dict) or not value:
            raise ThresholdsError(f"{where}: must be a non-empty table, got {value!r}")
        out = {}
        for k, v in value.items():
            rate = _coerce(source, section, f"{key}.{k}", v, float)
            if rate <= 0:
                raise ThresholdsError(f"{where}.{k}: must be > 0, got {rate}")
            out[str(k)] = rate
        return out
    raise ThresholdsError(f"{where}: unsupported type {hint}")  # a bug in this module


def _check_order(th: Thresholds, source: str) -> None:
    for section, milder, harsher, direction in _ORDER:
        table = getattr(th, section)
        a, b = getattr(table, milder), getattr(table, harsher)
        bad = a > b if direction == "up" else a < b
        if bad:
            rel = "<=" if direction == "up" else ">="
            raise ThresholdsError(f"{source}: [{section}] {milder} ({a}) must be {rel} "
                                  f"{harsher} ({b})")
    if not 0 < th.compute.loop_rate_hz <= 1000:
        raise ThresholdsError(f"{source}: [compute] loop_rate_hz must be in (0, 1000]")
    if th.compute.samples < 10:
        raise ThresholdsError(f"{source}: [compute] samples must be >= 10")
    if not th.compute.channels:
        raise ThresholdsError(f"{source}: [compute] channels must not be empty")
    for key in ("request_rate_hz",):
        if getattr(th.timesync, key) <= 0:
            raise ThresholdsError(f"{source}: [timesync] {key} must be > 0")
    if th.pose.dropout_gap_periods < 1.0:
        raise ThresholdsError(f"{source}: [pose] dropout_gap_periods must be >= 1 (an interval "
                              "of one promised period is the stream on time)")
    if not 0 < th.pose.rate_warn_ratio <= 1:
        raise ThresholdsError(f"{source}: [pose] rate_warn_ratio must be in (0, 1]")
    if th.pose.expected_rate_hz <= 0:
        raise ThresholdsError(f"{source}: [pose] expected_rate_hz must be > 0")
    if not 0 < th.ready.poll_s <= 5:
        raise ThresholdsError(f"{source}: [ready] poll_s must be in (0, 5]")
    if th.offboard.setpoint_rate_hz <= 2.0:
        raise ThresholdsError(f"{source}: [offboard] setpoint_rate_hz must be > 2 "
                              f"(PX4 needs more than 2 Hz)")
