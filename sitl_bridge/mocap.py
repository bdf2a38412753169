"""Motion-capture pose: parse it, and forward it to the vehicle in the form EKF2 fuses.

EKF2 fuses ODOMETRY with estimator_type VISION (frame LOCAL_NED or LOCAL_FRD) and
VISION_POSITION_ESTIMATE; it ignores ATT_POS_MOCAP. `PoseForwarder` therefore re-sends
each pose as ODOMETRY (default) or VISION_POSITION_ESTIMATE, with time_usec in the
vehicle's clock and the diagonal pose covariance filled.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

from sitl_bridge.timesync import stamp_for_vehicle_usec

NAN = float("nan")
# Diagonal of the 6x6 upper-triangle, row-major covariance (x, y, z, roll, pitch, yaw).
COV_DIAGONAL_INDEX = (0, 6, 11, 15, 18, 20)


@dataclass(frozen=True)
class Pose:
    """One pose sample. time_usec: capture time in the vehicle's clock (µs since boot);
    pos NED m; quat w,x,y,z rotating FRD body vectors into NED."""

    time_usec: int
    pos_ned_m: tuple[float, float, float]
    quat_wxyz: tuple[float, float, float, float]

    def is_finite(self) -> bool:
        return all(math.isfinite(v) for v in (*self.pos_ned_m, *self.quat_wxyz))

    def normalised(self) -> "Pose":
        """Same pose with a unit quaternion; ValueError if not finite or degenerate."""
        if not self.is_finite():
            raise ValueError("pose has NaN or inf")
        n = math.sqrt(sum(v * v for v in self.quat_wxyz))
        if n < 0.5 or n > 1.5:
            raise ValueError(f"pose quaternion norm {n:.3f} is not ~1")
        return Pose(self.time_usec, self.pos_ned_m, tuple(v / n for v in self.quat_wxyz))


def pose_from_att_pos_mocap(m) -> Pose:
    """ATT_POS_MOCAP (NED, q FRD->NED, time_usec) -> Pose; ValueError on a bad sample."""
    return Pose(int(m.time_usec), (float(m.x), float(m.y), float(m.z)),
                tuple(float(v) for v in m.q)).normalised()


def pose_from_odometry(m) -> Pose:
    """ODOMETRY in LOCAL_NED (PX4's own estimate) -> Pose."""
    if m.frame_id not in (mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_LOCAL_FRD):
        raise ValueError(f"ODOMETRY frame_id {m.frame_id} is not LOCAL_NED/LOCAL_FRD")
    return Pose(int(m.time_usec), (float(m.x), float(m.y), float(m.z)),
                tuple(float(v) for v in m.q)).normalised()


def euler_of_quat(q: tuple[float, float, float, float]) -> tuple[float, float, float]:
    """ZYX Euler (roll, pitch, yaw) rad of a w,x,y,z quaternion."""
    w, x, y, z = q
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


def pose_covariance(pos_std_m: float, ang_std_rad: float) -> list[float]:
    cov = [0.0] * 21
    for i, k in enumerate(COV_DIAGONAL_INDEX):
        cov[k] = (pos_std_m if i < 3 else ang_std_rad) ** 2
    return cov


@dataclass(frozen=True)
class ForwardConfig:
    message: str = "odometry"  # 'odometry' or 'vision_position_estimate'
    frame: str = "LOCAL_NED"  # ODOMETRY frame_id: LOCAL_NED or LOCAL_FRD (pose is NED either way here)
    pos_std_m: float = 0.005  # VICON-class position noise
    ang_std_rad: float = 0.01
    quality: int = 100  # ODOMETRY quality, 0..100 (-1 failed)

    def __post_init__(self):
        if self.message not in ("odometry", "vision_position_estimate"):
            raise ValueError(f"pose forward message must be odometry or vision_position_estimate, got {self.message!r}")
        if self.frame not in ("LOCAL_NED", "LOCAL_FRD"):
            raise ValueError(f"ODOMETRY frame must be LOCAL_NED or LOCAL_FRD, got {self.frame!r}")


class PoseForwarder:
    """Send poses to the vehicle over a `Link` so its EKF2 fuses them."""

    def __init__(self, link, config: ForwardConfig = ForwardConfig()):
        self.link, self.cfg = link, config
        self._cov = pose_covariance(config.pos_std_m, config.ang_std_rad)
        self._nan_cov = [NAN] + [0.0] * 20
        self._frame = getattr(mavlink, f"MAV_FRAME_{config.frame}")
        self.sent = 0
        self.reset_counter = 0

    def forward(self, pose: Pose) -> None:
        """pose.time_usec in the vehicle's clock; sent in ours (sitl_bridge.timesync.stamp_for_vehicle_usec)."""
        stamp = stamp_for_vehicle_usec(self.link, pose.time_usec)
        if self.cfg.message == "odometry":
            self.link.send_msg("odometry", stamp, self._frame, mavlink.MAV_FRAME_BODY_FRD,
                               *pose.pos_ned_m, list(pose.quat_wxyz), NAN, NAN, NAN, NAN, NAN, NAN,
                               self._cov, self._nan_cov, self.reset_counter,
                               mavlink.MAV_ESTIMATOR_TYPE_VISION, self.cfg.quality)
        else:
            r, p, y = euler_of_quat(pose.quat_wxyz)
            self.link.send_msg("vision_position_estimate", stamp, *pose.pos_ned_m, r, p, y,
                               self._cov, self.reset_counter)
        self.sent += 1
