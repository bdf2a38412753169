"""The vehicle as the agent's clock and land detector see it (a mixin of
offboard.agent.loop.Agent): the vehicle's own clock from ATTITUDE* time stamps, the pose age
for the watchdog, the measured rate of the pose clock, and whether the vehicle is airborne
for the in-flight estimates, and whether it is near the floor for the pose gate."""

from __future__ import annotations

import math

from pymavlink.dialects.v20.common import MAV_LANDED_STATE_ON_GROUND as ON_GROUND
from pymavlink.dialects.v20.common import MAV_LANDED_STATE_UNDEFINED as LANDED_UNDEFINED

VEHICLE_CLOCK_MESSAGES = ("ATTITUDE", "ATTITUDE_QUATERNION")


class VehicleClockMixin:
    def _vehicle_now_s(self) -> float:
        """The vehicle's clock from its newest ATTITUDE* time stamp (a lower bound), NaN if none."""
        now = math.nan
        for name in VEHICLE_CLOCK_MESSAGES:
            m = self.link.latest.get(name)
            if m is not None and not (m.time_boot_ms * 1e-3 <= now):
                now = m.time_boot_ms * 1e-3
        return now

    def _airborne(self, rel) -> bool:
        """In the air as far as the estimates may learn: 0.15 m above the arming pose, at
        least 1 s after arming, and not on the ground by the vehicle's land detector
        (EXTENDED_SYS_STATE, when it sends one)."""
        if rel[2] <= 0.15 or self._t - self.t_arm < 1.0:
            return False
        ext = self.link.latest.get("EXTENDED_SYS_STATE")
        return ext is None or ext.landed_state not in (ON_GROUND, LANDED_UNDEFINED)

    def _near_ground(self) -> bool:
        """Armed and the estimate below 0.3 m above the arming height: where the floor may stop
        the vehicle dead (the pose gate's touchdown rule, offboard.agent.pose_gate)."""
        s = self.estimator.state
        if self.origin is None or s is None or self.phase not in ("flying", "disarming"):
            return False
        return self.origin.pos_ned_m[2] - s.pos_ned_m[2] < 0.3

    def _pose_age_s(self, wall: float) -> float:
        """Vehicle seconds since the last pose, for the pose watchdog (the prediction itself runs
        on the wall-clock estimate, so its time always advances). The wall-clock estimate (wall
        gap x the measured clock rate) is capped by the vehicle's own clock (the newest ATTITUDE*
        time stamp on the link): a simulator that stalls or runs slower than its --speed stops
        its clock, and that is no pose loss. After pose_timeout_s + hold_s of real (wall)
        silence the wall estimate alone decides, so a vehicle gone quiet is never waited for."""
        gap_wall_s = wall - self._last_pose_wall
        est_s = gap_wall_s * self._rate_est
        lim = self.mission.limits
        if gap_wall_s > lim.pose_timeout_s + lim.hold_s:
            return est_s
        vehicle_now_s = self._vehicle_now_s()
        if math.isnan(vehicle_now_s):
            return est_s
        behind = vehicle_now_s - self.estimator.state.t_s
        if behind < 0.0:  # the newest pose is stamped ahead of the vehicle's own clock: no cap
            return est_s
        return min(est_s, behind)

    def _track_rate(self, wall: float, t: float) -> None:
        """Vehicle seconds per wall second over the last ~second of poses (<= configured)."""
        if self._rate_ref is None:
            self._rate_ref = (wall, t)
            return
        w0, t0 = self._rate_ref
        if wall - w0 >= 1.0 / self.cfg.clock_rate:
            r = (t - t0) / (wall - w0)
            self._rate_est = min(max(r, 0.1 * self.cfg.clock_rate), self.cfg.clock_rate)
            self._rate_ref = (wall, t)

    def _pose_latency_ms(self, pose, wall: float) -> float:
        """How old the pose was when read, in the vehicle's clock (TIMESYNC's estimate of the
        vehicle's time at the read minus the pose's stamp); NaN without a TIMESYNC fit. For the
        vehicle's own estimate it is the telemetry delay; for mocap, capture -> read."""
        ts = self.link.timesync
        if not ts.valid:
            return math.nan
        read_ns = int(getattr(self.pose, "read_wall_s", wall) * 1e9)
        return (ts.to_vehicle_usec(read_ns) - pose.time_usec) * 1e-3
