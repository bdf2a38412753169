"""The plausibility gate every pose passes before the agent controls on it or forwards it.

Pure logic: ``PoseGate.check(pose, wall_s, state)`` returns None (accepted) or the reason
of the rejection, and counts it. Nothing rejected ever moves the gate's "newest" mark, so
one forged or corrupt sample cannot lock out the real stream. Rules, in order:

* ``nonfinite``: a NaN/inf position or quaternion.
* ``not_newer``: a time stamp at or before the newest accepted one (duplicate, reordered).
* ``time_backwards``: more than ``backwards_s`` before the newest accepted one (a clock that
  jumped back, a replay).
* ``too_soon``: less than ``min_dt_s`` after the newest accepted one (0.4 periods of the
  agent's rate: 4 ms at 100 Hz; PX4's own estimate comes 8 or 16 ms apart). A twin stamped a
  millisecond after a real pose would otherwise pass the position bound and turn into a
  velocity spike of the differentiated estimate.
* ``time_future``: more than ``future_s`` after the vehicle time expected now: the newest
  accepted stamp plus the wall time since it, times the vehicle-clock rate (``rate``), or the
  vehicle's own clock (``vehicle_now_s``, the newest ATTITUDE time stamp, a lower bound of
  its clock) when that is later. Without the second term a vehicle clock that once runs
  ahead of the wall estimate (a simulator at x3 catching up 20 ms of wall lag runs 60 ms of
  its time in a burst) would leave every later real pose "in the future" for good.
  Before the first lock the vehicle's clock alone bounds it when known, with
  ``acquire_future_s`` (0.5 s) of slack for telemetry delay.
* ``position_jump`` / ``attitude_jump``: the innovation against the estimator's
  constant-velocity prediction to the pose's time exceeds what the vehicle can physically
  do in the elapsed time: ``pos_margin_m + vel_margin_m_s * dt + acc_max_m_s2 * dt^2 / 2``
  for the position, ``att_margin_rad + rate_max_rad_s * dt`` for the attitude. While the
  gate is rejecting jumps, ``dt`` stops growing at the first rejected sample: the bound of a
  silent gap grows with it (nothing is known), but a stream that keeps contradicting the
  track cannot get in by waiting (a replaced stream 1 m off would pass after 0.3 s of 2 g).
* Touchdown: ``near_ground`` (the agent: armed and below 0.3 m above the arming height), a
  pose the track's prediction rejects may still match the newest accepted pose held still,
  within the same bounds: the floor stops a landing vehicle dead (the built-in simulator's
  Z-N PID hit it at 1.7 m/s; the estimate's rates spiked and the extrapolated track ran on
  1.5 m below the floor, locking every later pose out). An attacker gains nothing new
  there: such a pose must sit still where the vehicle last was.
* Acquisition: until ``acquire_n`` consecutive samples agree with each other (increasing
  time stamps less than ``acquire_gap_s`` apart, steps within the same physical bounds),
  samples are counted as ``acquiring`` and not used; a sample that disagrees restarts it.

Thresholds (defaults, see docs/security.md): ``future_s`` 0.05 s (half the pose timeout: a
forged stamp inside the bound that is accepted holds the real stream off for at most that;
bursts are no problem, each pose is judged against the one accepted just before it), ``backwards_s`` 0.1 s,
``min_dt_s`` 4 ms,
acceleration 20 m/s^2 (2 g), position margin 0.05 m (100x the mocap noise), velocity
margin 0.5 m/s (the filtered velocity's lag under 1 g), body rate 10 rad/s (2.6x PX4's
MC_ROLLRATE_MAX of 220 deg/s), attitude margin 5 deg.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from offboard.control.translational_fl import quat_angle_rad
from sitl_bridge.mocap import Pose

REASONS = ("nonfinite", "not_newer", "time_backwards", "too_soon", "time_future", "position_jump",
           "attitude_jump", "acquiring")


@dataclass(frozen=True)
class PoseGateConfig:
    future_s: float = 0.05
    backwards_s: float = 0.1
    min_dt_s: float = 0.004  # 0.4 periods at 100 Hz (the agent sets it from its rate)
    acc_max_m_s2: float = 20.0
    pos_margin_m: float = 0.05
    vel_margin_m_s: float = 0.5
    rate_max_rad_s: float = 10.0
    att_margin_rad: float = math.radians(5.0)
    acquire_n: int = 5
    acquire_gap_s: float = 0.2
    acquire_future_s: float = 0.5  # before the first lock: at most this after the vehicle's clock


@dataclass
class PoseGate:
    cfg: PoseGateConfig = PoseGateConfig()
    rate: float = 1.0  # vehicle seconds per wall second (the simulator's speed factor)
    counts: dict = field(default_factory=lambda: {r: 0 for r in REASONS})
    accepted: int = 0
    consecutive_rejects: int = 0
    last_reason: str = ""
    last_detail: str = ""  # of the last jump rejection: the innovation and its bound
    first_detail: str = ""  # the first rejection of the current run of rejections

    def __post_init__(self) -> None:
        self._newest_usec: int | None = None
        self._newest_pose: Pose | None = None
        self._newest_wall_s = math.nan
        self._cand: Pose | None = None  # the last sample of the acquisition run
        self._cand_n = 0
        self._jump_since_s = math.nan  # stamp of the first rejected jump since the last accept

    @property
    def locked(self) -> bool:
        return self._newest_usec is not None

    def relock(self) -> None:
        """Forget the lock (counts kept): the next poses must acquire a first lock again. Only
        for a vehicle on the ground whose estimate was reset (offboard.agent.startup)."""
        self.__post_init__()
        self.consecutive_rejects = 0

    def check(self, pose: Pose, wall_s: float, state=None, vehicle_now_s: float = math.nan,
              near_ground: bool = False) -> str | None:
        """None if ``pose`` may be used (it becomes the newest), else the reason (counted).
        ``state``: the estimator's latest State (its ``predict(t)`` is the innovation's
        reference), None before the first pose. ``near_ground``: the vehicle is within reach
        of the floor, where it may stop dead (touchdown)."""
        reason = self._reason(pose, wall_s, state, vehicle_now_s, near_ground)
        if reason is None:
            self._newest_pose = pose
            self._newest_usec = pose.time_usec
            self._newest_wall_s = wall_s
            self._jump_since_s = math.nan
            self.accepted += 1
            self.consecutive_rejects = 0
            return None
        self.counts[reason] += 1
        self.consecutive_rejects += 1
        self.last_reason = reason
        if self.consecutive_rejects == 1:
            self.first_detail = f"{reason}: {self.last_detail}" if reason.endswith("_jump") else reason
        return reason

    def _reason(self, pose: Pose, wall_s: float, state, vehicle_now_s: float, near_ground: bool) -> str | None:
        if not pose.is_finite():
            return "nonfinite"
        c = self.cfg
        if self._newest_usec is None:
            return self._acquire(pose, vehicle_now_s)
        dt_us = pose.time_usec - self._newest_usec
        if dt_us <= 0:
            return "time_backwards" if -dt_us > c.backwards_s * 1e6 else "not_newer"
        if dt_us < c.min_dt_s * 1e6:
            return "too_soon"
        expected_usec = self._newest_usec + max(0.0, wall_s - self._newest_wall_s) * self.rate * 1e6
        if math.isfinite(vehicle_now_s):  # the vehicle's own clock ran ahead of the wall estimate
            expected_usec = max(expected_usec, vehicle_now_s * 1e6)
        if pose.time_usec > expected_usec + c.future_s * 1e6:
            return "time_future"
        if state is not None:
            t = pose.time_usec * 1e-6
            dt = max(0.0, t - state.t_s)
            pred = state.predict(t) if dt > 0 else state
            bound_dt = dt if math.isnan(self._jump_since_s) else min(dt, self._jump_since_s - state.t_s)
            reason = self._innovation(pose, pred.pos_ned_m, pred.quat_wxyz, max(0.0, bound_dt))
            if reason is not None and near_ground and self._newest_pose is not None:
                # touchdown: the floor stops the vehicle dead (1.7 m/s to 0 in a step, the attitude
                # levelled), which the track's extrapolation cannot follow; held still it can
                last = self._newest_pose
                if self._innovation(pose, last.pos_ned_m, last.quat_wxyz, dt_us * 1e-6) is None:
                    return None
            if reason is not None and math.isnan(self._jump_since_s):
                self._jump_since_s = t
            return reason
        return None

    def _innovation(self, pose: Pose, pos_ref, quat_ref, dt: float) -> str | None:
        c = self.cfg
        err = math.dist(pose.pos_ned_m, pos_ref)
        bound = c.pos_margin_m + c.vel_margin_m_s * dt + 0.5 * c.acc_max_m_s2 * dt * dt
        if err > bound:
            self.last_detail = f"{err:.3f} m off the track, bound {bound:.3f} m"
            return "position_jump"
        ang, bound = quat_angle_rad(pose.quat_wxyz, quat_ref), c.att_margin_rad + c.rate_max_rad_s * dt
        if ang > bound:
            self.last_detail = f"{math.degrees(ang):.1f} deg off the track, bound {math.degrees(bound):.1f} deg"
            return "attitude_jump"
        return None

    def _acquire(self, pose: Pose, vehicle_now_s: float) -> str | None:
        """First lock: acquire_n mutually consistent samples (the last one is accepted)."""
        c = self.cfg
        if math.isfinite(vehicle_now_s) and pose.time_usec * 1e-6 > vehicle_now_s + c.acquire_future_s:
            self._cand, self._cand_n = None, 0
            return "time_future"
        prev = self._cand
        ok = False
        if prev is not None:
            dt = (pose.time_usec - prev.time_usec) * 1e-6
            # a run of samples at rest or moving slowly: velocity unknown, so allow vel_margin
            ok = 0.0 < dt <= c.acquire_gap_s and self._innovation(pose, prev.pos_ned_m, prev.quat_wxyz, dt) is None
        if ok:
            self._cand_n += 1
        else:
            self._cand_n = 1
        self._cand = pose
        if self._cand_n >= c.acquire_n:
            return None
        return "acquiring"
