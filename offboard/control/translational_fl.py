"""Translational feedback linearisation: desired NED acceleration + yaw -> collective
thrust (N) and attitude quaternion (FRD body -> NED). Pure functions, no I/O.

The translational part of the quadrotor model (3.1.12) in NED is
``m a = R (0, 0, -T) + m (0, 0, g)``: the thrust T acts along body -z (up). For a desired
acceleration ``a_d`` the required thrust vector is ``F = m (a_d - (0, 0, g))``; the body z
axis points along ``-F`` and ``T = |F|``. With the desired yaw, the body x axis is the
heading direction projected onto the plane normal to body z (the usual geometric
construction, exact for any yaw). Limits, applied in this order:
  1. the vertical (up) thrust component is kept within [thrust_min_n, thrust_max_n];
  2. the tilt is limited to ``tilt_max_rad`` by shrinking the horizontal component
     (altitude has priority over horizontal motion);
  3. the total is kept <= thrust_max_n by shrinking the horizontal component again.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class TranslationalLimits:
    thrust_min_n: float = 0.5
    thrust_max_n: float = 12.0
    tilt_max_rad: float = math.radians(30.0)

    def __post_init__(self):
        if not (0 <= self.thrust_min_n < self.thrust_max_n):
            raise ValueError("need 0 <= thrust_min_n < thrust_max_n")
        if not (0 < self.tilt_max_rad < math.pi / 2):
            raise ValueError("tilt_max_rad must be in (0, pi/2)")


@dataclass(frozen=True)
class AttitudeThrust:
    """Result: thrust N (along body -z), attitude q w,x,y,z (FRD -> NED), its ZYX Euler
    angles (rad), and whether a limit changed the request."""

    thrust_n: float
    quat_wxyz: tuple[float, float, float, float]
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    limited: bool


def quat_from_euler(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """ZYX Euler (rad) -> unit quaternion w,x,y,z (FRD body -> NED)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)


def euler_from_quat(q) -> tuple[float, float, float]:
    """Unit quaternion w,x,y,z -> ZYX Euler (roll, pitch, yaw) rad."""
    w, x, y, z = q
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


def quat_angle_rad(q0, q1) -> float:
    """Rotation angle (rad, 0..pi) between two unit quaternions (w, x, y, z), either sign."""
    d = abs(q0[0] * q1[0] + q0[1] * q1[1] + q0[2] * q1[2] + q0[3] * q1[3])
    return 2.0 * math.acos(min(1.0, d))


def quat_from_axes(xb, yb, zb) -> tuple[float, float, float, float]:
    """Quaternion of the rotation whose matrix has columns xb, yb, zb (Shepperd's method)."""
    r00, r10, r20 = xb
    r01, r11, r21 = yb
    r02, r12, r22 = zb
    tr = r00 + r11 + r22
    if tr > 0:
        s = 2 * math.sqrt(tr + 1.0)
        w, x, y, z = 0.25 * s, (r21 - r12) / s, (r02 - r20) / s, (r10 - r01) / s
    elif r00 > r11 and r00 > r22:
        s = 2 * math.sqrt(1.0 + r00 - r11 - r22)
        w, x, y, z = (r21 - r12) / s, 0.25 * s, (r01 + r10) / s, (r02 + r20) / s
    elif r11 > r22:
        s = 2 * math.sqrt(1.0 + r11 - r00 - r22)
        w, x, y, z = (r02 - r20) / s, (r01 + r10) / s, 0.25 * s, (r12 + r21) / s
    else:
        s = 2 * math.sqrt(1.0 + r22 - r00 - r11)
        w, x, y, z = (r10 - r01) / s, (r02 + r20) / s, (r12 + r21) / s, 0.25 * s
    if w < 0:
        w, x, y, z = -w, -x, -y, -z
    n = math.sqrt(w * w + x * x + y * y + z * z)
    return (w / n, x / n, y / n, z / n)


def _cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _unit(v):
    n = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    return (v[0] / n, v[1] / n, v[2] / n), n


def attitude_thrust(acc_ned_m_s2, yaw_rad: float, mass_kg: float, g_m_s2: float = 9.81,
                    limits: TranslationalLimits = TranslationalLimits()) -> AttitudeThrust:
    """Thrust and attitude that produce the desired NED acceleration with the given yaw.

    Non-finite input is replaced by hover (zero acceleration, yaw 0) and flagged limited.
    """
    ax, ay, az = (float(v) for v in acc_ned_m_s2)
    limited = False
    if not all(math.isfinite(v) for v in (ax, ay, az, yaw_rad)):
        ax = ay = az = 0.0
        yaw_rad = yaw_rad if math.isfinite(yaw_rad) else 0.0
        limited = True
    # required thrust vector in NED (the force the rotors must produce)
    fx, fy, fz_up = mass_kg * ax, mass_kg * ay, mass_kg * (g_m_s2 - az)
    lo, hi = limits.thrust_min_n, limits.thrust_max_n
    if fz_up < lo or fz_up > hi:
        fz_up = min(max(fz_up, lo), hi)
        limited = True
    fh = math.hypot(fx, fy)
    fh_max = min(fz_up * math.tan(limits.tilt_max_rad), math.sqrt(max(hi * hi - fz_up * fz_up, 0.0)))
    if fh > fh_max:
        k = fh_max / fh
        fx, fy, fh = fx * k, fy * k, fh_max
        limited = True
    zb, thrust = _unit((-fx, -fy, fz_up))  # body z (down) is along -F; F's NED z is -fz_up
    heading = (math.cos(yaw_rad), math.sin(yaw_rad), 0.0)
    yb, n = _unit(_cross(zb, heading))
    xb = _cross(yb, zb)
    q = quat_from_axes(xb, yb, zb)
    roll, pitch, yaw = euler_from_quat(q)
    return AttitudeThrust(thrust, q, roll, pitch, yaw, limited)
