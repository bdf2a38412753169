"""Telemetry: the measured rate of each message the agent needs, after requesting it. Pure."""

from __future__ import annotations

from .observations import TelemetryObservation
from .result import Check, Status, fmt, grade_low
from .stats import stream_stats
from .thresholds import TelemetryThresholds


def evaluate_telemetry(obs: TelemetryObservation, th: TelemetryThresholds) -> list[Check]:
    checks = []
    for name, want_hz in obs.requested_hz.items():
        threshold = f">= {th.warn_ratio:.0%} of {want_hz:g} Hz PASS, < {th.fail_ratio:.0%} FAIL"
        samples = obs.streams.get(name)
        err = obs.request_errors.get(name)
        n = len(samples.arrivals_local_s) if samples else 0
        if n < 2:
            why = f"interval request failed: {err}" if err else "message not received"
            checks.append(Check(f"telemetry.{name}", Status.FAIL, f"{n} messages", threshold, why))
            continue
        # Rates in the vehicle's clock: its stamps, or arrivals scaled by the clock rate.
        if len(samples.stamps_vehicle_s) == n:
            st, scale, clock = stream_stats(samples.stamps_vehicle_s), 1.0, "vehicle clock"
        else:
            st, scale, clock = stream_stats(samples.arrivals_local_s), obs.clock_rate, \
                "arrival clock"
        span_s = st.span_s * scale
        window_s = (obs.window_end_local_s - obs.window_start_local_s) * obs.clock_rate
        rate = st.rate_hz / scale
        # A stream that stops half way must not look healthy: rate over the whole window.
        if window_s > 0 and span_s < 0.5 * window_s:
            rate = (st.count - 1) / window_s
        ratio = rate / want_hz
        status = grade_low(ratio, th.fail_ratio, th.warn_ratio)
        detail = f"{st.count} messages, rate in the {clock}"
        if clock == "arrival clock" and abs(obs.clock_rate - 1.0) > 0.01:
            detail += f" / {obs.clock_rate:.2f} (vehicle clock rate)"
        if err:
            detail += f"; interval request: {err}"
        checks.append(Check(f"telemetry.{name}", status, fmt(rate, "Hz", 1), threshold, detail))
    return checks
