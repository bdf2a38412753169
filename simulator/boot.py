"""The simulated PX4's boot: a preflight period during which it cannot arm.

Measured on PX4 v1.15.4 SITL SIH (``sihsim_quadx``, 2-core machine; docs/simulator.md, "Boot"),
in PX4's own clock (``time_boot_ms``):

- from boot: HEARTBEAT (``system_status`` MAV_STATE_UNINIT), SYS_STATUS without the
  PREARM_CHECK health bit, EXTENDED_SYS_STATE (ON_GROUND), LOCAL_POSITION_NED and ODOMETRY
  (EKF2 publishes its local position on every update, valid or not);
- ATTITUDE / ATTITUDE_QUATERNION / GLOBAL_POSITION_INT only from about 34.1 s (EKF2
  publishes ``vehicle_attitude`` once its attitude is valid);
- arming refused (MAV_RESULT_TEMPORARILY_REJECTED, STATUSTEXT CRITICAL "Arming denied:
  Resolve system health failures first") until about 36.5 s: the commander's health checks
  fail ("Preflight Fail: vertical velocity unstable" on the console) while EKF2 settles;
- then HEARTBEAT MAV_STATE_STANDBY, the PREARM_CHECK bit, arming accepted.

``BootModel`` keeps the two instants; the estimator (attitude), the firmware (arming, health)
and the streams follow it. Times are the vehicle's simulated seconds since boot.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

PX4_SIH_PREFLIGHT_S = 36.5  # PX4 v1.15.4 SIH: STANDBY at 36.2-36.7 s (time_boot_ms) in two boots
BUILTIN_PREFLIGHT_S = 3.0  # the built-in simulator of `fqlsni fly`: the wait shows, the flight stays quick
ATTITUDE_LEAD_S = 2.5  # PX4 SIH: first ATTITUDE 2.0-2.6 s before STANDBY
MAX_PREFLIGHT_S = 600.0
# Commander.cpp (v1.15.4): the text of an arming refused by the health and arming checks
# (the trailing tab is PX4's: it marks texts that also go out as events)
ARMING_DENIED_HEALTH = "Arming denied: Resolve system health failures first\t"


@dataclass(frozen=True)
class BootModel:
    """When the attitude estimate becomes valid and when the preflight checks pass."""

    preflight_s: float = BUILTIN_PREFLIGHT_S

    def __post_init__(self) -> None:
        if not (math.isfinite(self.preflight_s) and 0.0 <= self.preflight_s <= MAX_PREFLIGHT_S):
            raise ValueError(f"preflight_s must be in [0, {MAX_PREFLIGHT_S:g}] s, got {self.preflight_s!r}")

    @property
    def attitude_ready_s(self) -> float:
        """First instant with a valid attitude (ATTITUDE sent): ATTITUDE_LEAD_S before the end
        of the preflight period, or half-way through a period shorter than twice that."""
        return self.preflight_s - min(ATTITUDE_LEAD_S, 0.5 * self.preflight_s)

    def preflight_done(self, now_s: float) -> bool:
        """Whether the boot's health checks pass at now_s (other arming checks still apply)."""
        return now_s >= self.preflight_s
