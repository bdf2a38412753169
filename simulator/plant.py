"""The nonlinear 6-DOF quadrotor (paper (3.1.12)) integrated with fixed-step RK4.

Frames: world local NED (m), body FRD; quaternion (w, x, y, z) rotates FRD into NED.
One ``Quadrotor.step(cmd, dt_s)`` call is one numba call that runs
``round(dt_s * physics_rate_hz)`` RK4 sub-steps of [pos, vel, quat, omega, rotor speeds]
with the rotor command and the wind held constant (see ``simulator._dynamics``).
The vehicle starts at rest on the ground at the origin (down = 0 is the floor).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from simulator import _dynamics as dyn
from simulator.params import PAPER_VEHICLE, VehicleParams


def param_vector(params: VehicleParams, rotor_efficiency=(1.0, 1.0, 1.0, 1.0)) -> np.ndarray:
    """The flat parameter array the numba kernels read (indices ``_dynamics.P_*``);
    ``rotor_efficiency`` scales each rotor's kf and km (1 = healthy, see simulator.events)."""
    p = np.zeros(dyn.N_PARAM)
    p[dyn.P_M] = params.mass_kg
    p[dyn.P_IXX], p[dyn.P_IYY], p[dyn.P_IZZ] = params.inertia_diag_kg_m2
    p[dyn.P_JR] = params.jr_kg_m2
    p[dyn.P_KM] = params.km_n_m_s2
    p[dyn.P_KF] = params.kf_n_s2
    p[dyn.P_L] = params.arm_m
    p[dyn.P_G] = params.g_m_s2
    p[dyn.P_CDX:dyn.P_CDZ + 1] = params.drag_trans_n_s2_m2
    p[dyn.P_CAX:dyn.P_CAZ + 1] = params.drag_rot_n_m_s_rad
    p[dyn.P_CPX:dyn.P_CPZ + 1] = params.cp_offset_frd_m
    p[dyn.P_WMIN] = params.rotor_speed_min_rad_s
    p[dyn.P_WMAX] = params.rotor_speed_max_rad_s
    p[dyn.P_TAU] = params.motor_tau_s
    p[dyn.P_E1:dyn.P_E4 + 1] = rotor_efficiency
    return p


def quat_from_euler(roll_rad: float, pitch_rad: float, yaw_rad: float) -> np.ndarray:
    """ZYX Euler angles -> quaternion (w, x, y, z), FRD -> NED."""
    cr, sr = math.cos(roll_rad / 2), math.sin(roll_rad / 2)
    cp, sp = math.cos(pitch_rad / 2), math.sin(pitch_rad / 2)
    cy, sy = math.cos(yaw_rad / 2), math.sin(yaw_rad / 2)
    return np.array([
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ])


def euler_from_quat(q) -> tuple[float, float, float]:
    """Quaternion (w, x, y, z) FRD -> NED to ZYX Euler (roll, pitch, yaw) rad."""
    w, x, y, z = (float(v) for v in q)
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


def rotation_from_quat(q) -> np.ndarray:
    """3x3 rotation matrix FRD -> NED of a unit quaternion (w, x, y, z)."""
    r = np.empty((3, 3))
    dyn.rotation_matrix(float(q[0]), float(q[1]), float(q[2]), float(q[3]), r)
    return r


def _vec(n: int):
    return field(default_factory=lambda: np.zeros(n))


@dataclass
class PlantState:
    """Snapshot of the vehicle. NED world, FRD body, SI units."""

    t_s: float = 0.0
    pos_ned_m: np.ndarray = _vec(3)
    vel_ned_m_s: np.ndarray = _vec(3)
    quat_wxyz: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0, 0.0]))
    omega_frd_rad_s: np.ndarray = _vec(3)
    rotor_speed_rad_s: np.ndarray = _vec(4)
    acc_ned_m_s2: np.ndarray = _vec(3)  # coordinate acceleration (0 at rest), NED
    on_ground: bool = True

    @classmethod
    def hovering(cls, params: VehicleParams = PAPER_VEHICLE, altitude_m: float = 1.0,
                 yaw_rad: float = 0.0, pos_ne_m=(0.0, 0.0)) -> "PlantState":
        """Airborne at ``altitude_m`` above the floor, at rest, rotors at hover speed."""
        return cls(
            pos_ned_m=np.array([pos_ne_m[0], pos_ne_m[1], -float(altitude_m)]),
            quat_wxyz=quat_from_euler(0.0, 0.0, yaw_rad),
            rotor_speed_rad_s=np.full(4, params.hover_rotor_speed_rad_s),
            on_ground=altitude_m <= 0.0,
        )

    def copy(self) -> "PlantState":
        return dataclasses.replace(
            self,
            pos_ned_m=np.array(self.pos_ned_m, dtype=float),
            vel_ned_m_s=np.array(self.vel_ned_m_s, dtype=float),
            quat_wxyz=np.array(self.quat_wxyz, dtype=float),
            omega_frd_rad_s=np.array(self.omega_frd_rad_s, dtype=float),
            rotor_speed_rad_s=np.array(self.rotor_speed_rad_s, dtype=float),
            acc_ned_m_s2=np.array(self.acc_ned_m_s2, dtype=float),
        )

    def euler_rad(self) -> tuple[float, float, float]:
        """(roll, pitch, yaw) ZYX, rad."""
        return euler_from_quat(self.quat_wxyz)

    def euler_rates_rad_s(self) -> tuple[float, float, float]:
        """(roll_dot, pitch_dot, yaw_dot) from the body rates (ZYX rate transformation)."""
        roll, pitch, _ = self.euler_rad()
        p, q, r = (float(v) for v in self.omega_frd_rad_s)
        sr, cr = math.sin(roll), math.cos(roll)
        cp = math.cos(pitch)
        cp = math.copysign(max(abs(cp), 1e-9), cp)
        tp = math.sin(pitch) / cp
        return (p + (q * sr + r * cr) * tp, q * cr - r * sr, (q * sr + r * cr) / cp)

    def rotation_frd_to_ned(self) -> np.ndarray:
        return rotation_from_quat(self.quat_wxyz)

    def specific_force_frd_m_s2(self, g_m_s2: float = PAPER_VEHICLE.g_m_s2) -> np.ndarray:
        """What an ideal accelerometer reads (FRD): R^T (a - g e_D); (0, 0, -g) at rest."""
        a = np.asarray(self.acc_ned_m_s2, dtype=float) - np.array([0.0, 0.0, g_m_s2])
        return self.rotation_frd_to_ned().T @ a


class Quadrotor:
    """The true plant: integrate rotor-speed commands through the 6-DOF model.

    ``motor_lag=False`` (or ``params.motor_tau_s == 0``) makes the rotors follow the
    command instantly. Commands are saturated to the rotor limits; non-finite command
    entries hold the previous command (counted in ``nonfinite_commands``).
    """

    def __init__(self, params: VehicleParams = PAPER_VEHICLE, physics_rate_hz: float = 1000.0,
                 motor_lag: bool = True, state: PlantState | None = None) -> None:
        if not (math.isfinite(physics_rate_hz) and physics_rate_hz > 0):
            raise ValueError(f"physics_rate_hz must be a positive number, got {physics_rate_hz!r}")
        self.params = params.validate()
        self.physics_rate_hz = float(physics_rate_hz)
        self._lag_requested = bool(motor_lag)
        self.motor_lag = self._lag_requested and params.motor_tau_s > 0.0
        self._efficiency = np.ones(4)
        self._p = param_vector(params, self._efficiency)
        self._x = np.zeros(dyn.N_STATE)
        self._acc = np.zeros(3)
        self._cmd = np.zeros(4)
        self._wind = np.zeros(3)
        self.nonfinite_commands = 0
        self.reset(state)

    # ------------------------------------------------------------------
    def reset(self, state: PlantState | None = None) -> None:
        """Put the vehicle in ``state`` (default: at rest on the ground at the origin)."""
        s = PlantState() if state is None else state
        x = np.concatenate([
            np.asarray(s.pos_ned_m, dtype=float).reshape(3),
            np.asarray(s.vel_ned_m_s, dtype=float).reshape(3),
            np.asarray(s.quat_wxyz, dtype=float).reshape(4),
            np.asarray(s.omega_frd_rad_s, dtype=float).reshape(3),
            np.asarray(s.rotor_speed_rad_s, dtype=float).reshape(4),
        ])
        if not np.all(np.isfinite(x)):
            raise ValueError("plant state contains NaN or inf")
        n = np.linalg.norm(x[6:10])
        if n < 1e-9:
            raise ValueError("plant state quaternion has zero norm")
        x[6:10] /= n
        x[13:17] = np.clip(x[13:17], self.params.rotor_speed_min_rad_s, self.params.rotor_speed_max_rad_s)
        if x[2] > 0.0:
            x[2] = 0.0
        self._on_ground = bool(s.on_ground) and x[2] >= -1e-9
        if self._on_ground:
            x[2] = 0.0
        self._x[:] = x
        self._t_s = float(s.t_s)
        self._acc[:] = np.asarray(s.acc_ned_m_s2, dtype=float).reshape(3)
        self._cmd[:] = x[13:17]

    def set_params(self, params: VehicleParams) -> None:
        """Change the true plant's parameters mid-run (time-varying uncertainty); state kept."""
        self.params = params.validate()
        self.motor_lag = self._lag_requested and params.motor_tau_s > 0.0
        self._p[:] = param_vector(params, self._efficiency)

    def set_rotor_efficiency(self, rotor: int, factor: float) -> None:
        """Scale rotor ``rotor`` (1..4, ``simulator.mixer`` layout)'s thrust and drag-torque
        coefficients by ``factor`` (0.75: a rotor that lost 25 %); the state is kept."""
        if not (isinstance(rotor, int) and 1 <= rotor <= 4):
            raise ValueError(f"rotor must be 1..4, got {rotor!r}")
        if not (math.isfinite(factor) and 0.0 <= factor <= 1.5):
            raise ValueError(f"rotor efficiency must be in [0, 1.5], got {factor!r}")
        self._efficiency[rotor - 1] = factor
        self._p[dyn.P_E1 + rotor - 1] = factor

    @property
    def rotor_efficiency(self) -> tuple[float, float, float, float]:
        """Each rotor's factor on kf and km (1 = healthy)."""
        return tuple(float(e) for e in self._efficiency)

    def step(self, rotor_speed_cmd_rad_s, dt_s: float = 0.01, wind_ned_m_s=(0.0, 0.0, 0.0)) -> None:
        """Integrate ``dt_s`` seconds with the rotor command and wind (NED m/s) held."""
        if not (math.isfinite(dt_s) and dt_s > 0.0):
            raise ValueError(f"dt_s must be a positive number, got {dt_s!r}")
        cmd = np.asarray(rotor_speed_cmd_rad_s, dtype=float).reshape(4)
        if not np.all(np.isfinite(cmd)):
            self.nonfinite_commands += 1
            cmd = np.where(np.isfinite(cmd), cmd, self._cmd)
        np.clip(cmd, self.params.rotor_speed_min_rad_s, self.params.rotor_speed_max_rad_s, out=self._cmd)
        wind = np.asarray(wind_ned_m_s, dtype=float).reshape(3)
        if not np.all(np.isfinite(wind)):
            raise ValueError(f"wind must be finite, got {wind!r}")
        self._wind[:] = wind
        n_sub = max(1, int(round(dt_s * self.physics_rate_hz)))
        self._on_ground = dyn.integrate(self._x, self._on_ground, self._cmd, self._wind, self._p,
                                        dt_s / n_sub, n_sub, self.motor_lag, self._acc)
        self._t_s = round(self._t_s + dt_s, 9)  # ns grid: no drift over long runs

    # ------------------------------------------------------------------
    @property
    def state(self) -> PlantState:
        """A copy of the current state."""
        x = self._x
        return PlantState(
            t_s=self._t_s,
            pos_ned_m=x[0:3].copy(),
            vel_ned_m_s=x[3:6].copy(),
            quat_wxyz=x[6:10].copy(),
            omega_frd_rad_s=x[10:13].copy(),
            rotor_speed_rad_s=x[13:17].copy(),
            acc_ned_m_s2=self._acc.copy(),
            on_ground=bool(self._on_ground),
        )

    @property
    def t_s(self) -> float:
        return self._t_s

    @property
    def on_ground(self) -> bool:
        return bool(self._on_ground)

    def derivative(self, state: PlantState, rotor_speed_cmd_rad_s=None,
                   wind_ned_m_s=(0.0, 0.0, 0.0)) -> np.ndarray:
        """f(x) of the airborne model (17 values, ``_dynamics`` layout) at ``state``; for tests."""
        x = np.concatenate([state.pos_ned_m, state.vel_ned_m_s, state.quat_wxyz,
                            state.omega_frd_rad_s, state.rotor_speed_rad_s]).astype(float)
        cmd = x[13:17] if rotor_speed_cmd_rad_s is None else np.asarray(rotor_speed_cmd_rad_s, float)
        dx = np.zeros(dyn.N_STATE)
        dyn.derivative(x, cmd, np.asarray(wind_ned_m_s, dtype=float), self._p, self.motor_lag, dx)
        return dx
