"""The rate a pose stream is promised at: what the vehicle reports for a stream we asked for
(MAV_CMD_GET_MESSAGE_INTERVAL -> MESSAGE_INTERVAL), or the configured motion-capture rate.

The pose checks judge rate and dropouts against this, never against the spacing of the
stamps: PX4 v1.15.4 SITL sends LOCAL_POSITION_NED / ODOMETRY at the 100 Hz we ask for
(MESSAGE_INTERVAL 10000 us) with stamps 8 or 16 ms apart (EKF2's 125 Hz estimate sampled).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

from sitl_bridge.commands import CommandError


@dataclass(frozen=True)
class Promise:
    rate_hz: float
    source: str  # where the number comes from, for the report


def configured(rate_hz: float) -> Promise:
    return Promise(rate_hz, "[pose] expected_rate_hz, the configured motion-capture rate")


def reported_interval_us(link, message: str, timeout_s: float, retries: int) -> int | None:
    """The vehicle's MESSAGE_INTERVAL.interval_us for ``message`` (-1 disabled, 0 not
    available, > 0 the interval), or None when it does not answer."""
    msg_id = getattr(mavlink, f"MAVLINK_MSG_ID_{message}")
    with link.subscribe("MESSAGE_INTERVAL") as replies:
        try:
            link.command_long(mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, float(msg_id),
                              timeout_s=timeout_s, retries=retries)
        except CommandError:
            return None
        deadline = time.monotonic() + timeout_s
        while (m := replies.get(deadline - time.monotonic())) is not None:
            if m.message_id == msg_id:
                return int(m.interval_us)
    return None


def vehicle_promise(link, message: str, fallback_hz: float, timeout_s: float,
                    retries: int) -> Promise:
    """The rate the vehicle says it sends ``message`` at; the configured rate (said so)
    when it does not tell."""
    us = reported_interval_us(link, message, timeout_s, retries)
    if us is not None and us > 0:
        return Promise(1e6 / us, f"the vehicle's MESSAGE_INTERVAL for {message}: {us} us")
    why = ("no MESSAGE_INTERVAL answer" if us is None else
           f"MESSAGE_INTERVAL for {message} says {'disabled' if us < 0 else 'not available'}")
    return Promise(fallback_hz, f"{why}; [pose] expected_rate_hz used")
