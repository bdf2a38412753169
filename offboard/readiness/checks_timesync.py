"""Round-trip time by TIMESYNC: p50, p99 and jitter (p99 - p50). Pure."""

from __future__ import annotations

from .observations import TimesyncObservation
from .result import Check, Status, fmt, grade_high
from .stats import percentile
from .thresholds import TimesyncThresholds


def evaluate_timesync(obs: TimesyncObservation, th: TimesyncThresholds) -> list[Check]:
    n = len(obs.rtts_ms)
    names = ("timesync.rtt_p50", "timesync.rtt_p99", "timesync.jitter")
    limits = ((th.rtt_p50_warn_ms, th.rtt_p50_fail_ms), (th.rtt_p99_warn_ms, th.rtt_p99_fail_ms),
              (th.jitter_warn_ms, th.jitter_fail_ms))
    replies = n / obs.requests_sent if obs.requests_sent else 0.0
    if n == 0 or replies < th.min_reply_fraction:
        detail = (f"{n} TIMESYNC replies to {obs.requests_sent} requests "
                  f"(need >= {th.min_reply_fraction:.0%}): the vehicle does not answer TIMESYNC, "
                  "so the clock offset and the pose age cannot be measured")
        return [Check(name, Status.FAIL, f"{n} of {obs.requests_sent} replies",
                      f"<= {w:g} ms PASS, > {f:g} ms FAIL", detail)
                for name, (w, f) in zip(names, limits)]
    p50, p99 = percentile(obs.rtts_ms, 50), percentile(obs.rtts_ms, 99)
    values = (p50, p99, p99 - p50)
    detail = f"{n} replies to {obs.requests_sent} requests, min {min(obs.rtts_ms):.2f} ms"
    return [Check(name, grade_high(v, w, f), fmt(v, "ms", 2), f"<= {w:g} ms PASS, > {f:g} ms FAIL",
                  detail if name != "timesync.jitter" else "p99 - p50 of the round-trip time")
            for name, v, (w, f) in zip(names, values, limits)]
