"""The onboard state estimate, as the simulated PX4 firmware sees its own state.

- Attitude and body rates: always from onboard sensing (the true attitude with a small
  random rotation error and gyro noise), valid ``attitude_init_s`` after boot (the boot
  model's ``attitude_ready_s``, ``simulator.boot``: PX4 SIH publishes its attitude ~34 s
  after boot).
- Position and velocity (NED): from external vision, fused as EKF2 does when
  EKF2_EV_CTRL asks for it (bit 0 horizontal position, bit 1 vertical position, bit 2
  velocity, bit 3 yaw). Between vision samples the position is propagated with the
  accelerometer (true acceleration plus noise); each sample corrects the estimate against
  the estimate ``EKF2_EV_DELAY`` ms in the past (EKF2's delayed-horizon fusion), so a wrong
  delay setting shows as lag. Without vision height, a barometer (true height with noise)
  gives the vertical channel when EKF2_HGT_REF is not vision, and takes it over when vision
  height stops for VISION_HEIGHT_LOST_S (EKF2 fuses the barometer too, EKF2_BARO_CTRL = 1):
  the height stays valid. The horizontal position stays valid for EKF2_NOAID_TOUT after the
  last fused sample (dead reckoning), then is invalid.
- ``own_position=True`` replaces vision by a perfect-ish onboard position sensor (as PX4 SIH's
  simulated GPS): the local position is always valid after boot.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from simulator.attitude_control import q_mul, q_normalise, q_to_euler
from simulator.px4_params import ParamStore

ATTITUDE_INIT_S = 1.0  # default of ``Estimator(attitude_init_s=...)`` (the vehicle passes its boot model's)
POS_GAIN = 0.3  # vision position correction per sample (complementary filter)
VEL_GAIN = 3.0  # velocity correction per sample, 1/s
EV_HPOS, EV_VPOS, EV_VEL, EV_YAW = 1, 2, 4, 8
VISION_HEIGHT_LOST_S = 0.5  # no vision height this long: the barometer takes over the height
BARO_POS_GAIN_1_S, BARO_VEL_GAIN_1_S2 = 6.0, 9.0  # its filter: 3 rad/s, critically damped


@dataclass
class Estimate:
    """The firmware's view of the vehicle (NED / FRD, SI units)."""

    t_s: float = 0.0
    q: tuple = (1.0, 0.0, 0.0, 0.0)
    rates_frd_rad_s: tuple = (0.0, 0.0, 0.0)
    pos_ned_m: tuple = (0.0, 0.0, 0.0)
    vel_ned_m_s: tuple = (0.0, 0.0, 0.0)
    acc_ned_m_s2: tuple = (0.0, 0.0, 0.0)
    attitude_valid: bool = False
    xy_valid: bool = False
    z_valid: bool = False
    on_ground: bool = True  # ground contact (the land detector's input)
    vision_fused_recently: bool = False

    @property
    def position_valid(self) -> bool:
        return self.xy_valid and self.z_valid

    @property
    def euler_rad(self) -> tuple:
        return q_to_euler(self.q)


@dataclass
class VisionSample:
    """One external pose/odometry sample in the local NED frame."""

    pos_ned_m: tuple
    q: tuple | None = None  # FRD -> NED
    vel_ned_m_s: tuple | None = None
    quality: int = 100  # ODOMETRY.quality (-1 unknown... 100 best); VPE has none -> 100


@dataclass
class EstimatorStats:
    fused: int = 0
    rejected_not_finite: int = 0
    rejected_quality: int = 0
    ignored_disabled: int = 0


OWN_POS_ERR_STD_M = 0.01  # own-position (GPS-like) error: standard deviation
OWN_POS_ERR_TAU_S = 2.0  # and correlation time


class Estimator:
    """Attitude from sensing; position from fused vision or the own-position option."""

    def __init__(self, params: ParamStore, own_position: bool = False, seed: int = 0,
                 attitude_noise_rad: float = math.radians(0.1), gyro_noise_rad_s: float = 0.003,
                 accel_noise_m_s2: float = 0.05, baro_noise_m: float = 0.05,
                 attitude_init_s: float = ATTITUDE_INIT_S) -> None:
        self.params = params
        self.attitude_init_s = attitude_init_s
        self.own_position = own_position
        self.rng = np.random.default_rng(seed + 7919)
        self.att_noise = attitude_noise_rad
        self.gyro_noise = gyro_noise_rad_s
        self.acc_noise = accel_noise_m_s2
        self.baro_noise = baro_noise_m
        self.pos = [0.0, 0.0, 0.0]
        self.vel = [0.0, 0.0, 0.0]
        self._pos_err = [0.0, 0.0, 0.0]  # own-position error (Gauss-Markov), m
        self.last_xy_fuse_s = -math.inf
        self.last_z_fuse_s = -math.inf
        self.history: deque = deque(maxlen=200)  # [t_s, pos] of past estimates (0.8 s)
        self.stats = EstimatorStats()
        self.est = Estimate()
        self._have_xy = False
        self._have_z = False
        self._noise_buf = self.rng.standard_normal((0, 12))
        self._noise_i = 0

    def _noise(self) -> list:
        if self._noise_i >= len(self._noise_buf):
            self._noise_buf = self.rng.standard_normal((4096, 12))
            self._noise_i = 0
        row = self._noise_buf[self._noise_i].tolist()
        self._noise_i += 1
        return row

    # ------------------------------------------------------------------ vision input
    def on_vision(self, now_s: float, sample: VisionSample) -> bool:
        """Fuse one vision sample if EKF2_EV_CTRL asks for it; True when it was used."""
        ctrl = int(self.params["EKF2_EV_CTRL"])
        p = sample.pos_ned_m
        if not all(math.isfinite(c) for c in p):
            self.stats.rejected_not_finite += 1
            return False
        if sample.quality < int(self.params["EKF2_EV_QMIN"]):
            self.stats.rejected_quality += 1
            return False
        if self.own_position or not (ctrl & (EV_HPOS | EV_VPOS | EV_VEL)):
            self.stats.ignored_disabled += 1
            return False
        # delayed-horizon fusion: compare with the estimate at the measurement's time, correct
        # that state and carry the correction forward to now (as EKF2 does with EKF2_EV_DELAY)
        t_past = min(now_s, now_s - self.params["EKF2_EV_DELAY"] * 1e-3)
        past = self._past_position(t_past)
        dp, dv = [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]
        for j in range(3):
            use = (ctrl & EV_HPOS) if j < 2 else self._vision_height_allowed()
            if not use:
                continue
            have = self._have_xy if j < 2 else self._have_z
            if not have:
                self.pos[j] = p[j]  # initialise on the first sample (EKF2 resets to vision)
                continue
            r = p[j] - past[j]
            dp[j], dv[j] = POS_GAIN * r, VEL_GAIN * r
        if any(dp) or any(dv):
            lag = now_s - t_past
            for j in range(3):
                self.pos[j] += dp[j] + dv[j] * lag
                self.vel[j] += dv[j]
            for entry in reversed(self.history):
                if entry[0] < t_past:
                    break
                pos = entry[1]
                for j in range(3):
                    pos[j] += dp[j] + dv[j] * (entry[0] - t_past)
        if ctrl & EV_HPOS:
            self._have_xy = True
            self.last_xy_fuse_s = now_s
        if self._vision_height_allowed():
            self._have_z = True
            self.last_z_fuse_s = now_s
        if ctrl & EV_VEL and sample.vel_ned_m_s is not None and \
                all(math.isfinite(c) for c in sample.vel_ned_m_s):
            for j in range(3):
                self.vel[j] += 0.3 * (sample.vel_ned_m_s[j] - self.vel[j])
        self.stats.fused += 1
        return True

    def _vision_height_allowed(self) -> bool:
        """Vision gives the height when EKF2_EV_CTRL has vpos and EKF2_HGT_REF is vision."""
        return bool(int(self.params["EKF2_EV_CTRL"]) & EV_VPOS) and int(self.params["EKF2_HGT_REF"]) == 3

    def _past_position(self, t_s: float) -> list:
        if not self.history:
            return list(self.pos)
        for t, pos in reversed(self.history):
            if t <= t_s:
                return pos
        return self.history[0][1]

    # ------------------------------------------------------------------ propagation
    def update(self, t_s: float, dt_s: float, pos_true, vel_true, q_true, omega_true,
               acc_true, on_ground: bool) -> Estimate:
        """Propagate to t_s from the true plant state; returns the new estimate."""
        n = self._noise()
        dq = (1.0, 0.5 * n[0] * self.att_noise, 0.5 * n[1] * self.att_noise, 0.5 * n[2] * self.att_noise)
        q = q_normalise(q_mul(tuple(q_true), dq))
        g = self.gyro_noise
        rates = (omega_true[0] + n[3] * g, omega_true[1] + n[4] * g, omega_true[2] + n[5] * g)
        acc = [acc_true[j] + n[6 + j] * self.acc_noise for j in range(3)]
        attitude_valid = t_s >= self.attitude_init_s
        if self.own_position:
            # an EKF's position error wanders slowly (first-order Gauss-Markov, 1 cm, 2 s);
            # white noise per step would make every differentiated velocity ~1 m/s noisy
            a = math.exp(-dt_s / OWN_POS_ERR_TAU_S) if dt_s > 0 else 1.0
            k = OWN_POS_ERR_STD_M * math.sqrt(max(0.0, 1.0 - a * a))
            self._pos_err = [a * self._pos_err[j] + k * n[9 + j] for j in range(3)]
            self.pos = [float(pos_true[j]) + self._pos_err[j] for j in range(3)]
            self.vel = [float(vel_true[j]) + n[6 + j] * 0.01 for j in range(3)]
            xy_valid = z_valid = attitude_valid
        else:
            for j in range(3):
                self.pos[j] += self.vel[j] * dt_s + 0.5 * acc[j] * dt_s * dt_s
                self.vel[j] += acc[j] * dt_s
            if on_ground:  # zero-velocity update: on the ground the vehicle is not moving
                self.vel = [0.0, 0.0, 0.0]
            noaid_s = self.params["EKF2_NOAID_TOUT"] * 1e-6
            baro = float(pos_true[2]) + n[11] * self.baro_noise
            z_aided_s = self.last_z_fuse_s
            if not self._vision_height_allowed():
                # barometer height: EKF2_HGT_REF is not vision, or vision height not fused
                if not self._have_z:
                    self.pos[2] = baro
                    self._have_z = True
                self.pos[2] += 0.05 * (baro - self.pos[2])
                self.last_z_fuse_s = z_aided_s = t_s
            elif self._have_z and t_s - self.last_z_fuse_s > VISION_HEIGHT_LOST_S:
                # vision height stopped: EKF2 keeps fusing the barometer (EKF2_BARO_CTRL = 1, PX4's
                # default), so the height stays valid while the horizontal position dead-reckons
                err = baro - self.pos[2]  # second-order complementary filter: height and climb rate
                self.pos[2] += BARO_POS_GAIN_1_S * err * dt_s
                self.vel[2] += BARO_VEL_GAIN_1_S2 * err * dt_s
                z_aided_s = t_s
            xy_valid = attitude_valid and self._have_xy and (t_s - self.last_xy_fuse_s) <= noaid_s
            z_valid = attitude_valid and self._have_z and (t_s - z_aided_s) <= noaid_s
        if any(not math.isfinite(c) for c in self.pos + self.vel):
            # a diverged estimate is reset and reported invalid, never propagated as NaN
            self.pos, self.vel = [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]
            self._have_xy = self._have_z = False
            xy_valid = z_valid = False
        self.history.append([t_s, list(self.pos)])
        self.est = Estimate(t_s=t_s, q=q, rates_frd_rad_s=rates, pos_ned_m=tuple(self.pos),
                            vel_ned_m_s=tuple(self.vel), acc_ned_m_s2=tuple(acc),
                            attitude_valid=attitude_valid, xy_valid=xy_valid, z_valid=z_valid,
                            on_ground=bool(on_ground),
                            vision_fused_recently=(t_s - self.last_xy_fuse_s) < 0.5)
        return self.est
