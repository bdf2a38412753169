"""Numba kernels of the rigid-body quadrotor: derivative, RK4 sub-steps, ground contact.

State vector x (17 floats):
    x[0:3]   position NED m            x[3:6]   velocity NED m/s
    x[6:10]  quaternion (w,x,y,z), FRD -> NED
    x[10:13] body rates FRD rad/s      x[13:17] rotor speeds rad/s (rotors 1..4)
Parameter vector p (see ``P_*`` indices), built by ``simulator.plant.param_vector``.

The equations are the paper's (3.1.12) written in NED/FRD with a quaternion; see
docs/model.md for the term-by-term correspondence.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

N_STATE = 17
(P_M, P_IXX, P_IYY, P_IZZ, P_JR, P_KM, P_KF, P_L, P_G, P_CDX, P_CDY, P_CDZ,
 P_CAX, P_CAY, P_CAZ, P_CPX, P_CPY, P_CPZ, P_WMIN, P_WMAX, P_TAU,
 P_E1, P_E2, P_E3, P_E4) = range(25)
N_PARAM = 25  # P_E1..P_E4: per-rotor efficiency on kf and km (1 = healthy; simulator.events)


@njit(cache=True)
def rotation_matrix(qw, qx, qy, qz, r):
    """Fill r (3x3) with the FRD -> NED rotation of the unit quaternion (w, x, y, z)."""
    r[0, 0] = 1.0 - 2.0 * (qy * qy + qz * qz)
    r[0, 1] = 2.0 * (qx * qy - qw * qz)
    r[0, 2] = 2.0 * (qx * qz + qw * qy)
    r[1, 0] = 2.0 * (qx * qy + qw * qz)
    r[1, 1] = 1.0 - 2.0 * (qx * qx + qz * qz)
    r[1, 2] = 2.0 * (qy * qz - qw * qx)
    r[2, 0] = 2.0 * (qx * qz - qw * qy)
    r[2, 1] = 2.0 * (qy * qz + qw * qx)
    r[2, 2] = 1.0 - 2.0 * (qx * qx + qy * qy)


@njit(cache=True)
def derivative(x, cmd, wind, p, lag, dx):
    """dx = f(x): (3.1.12) in NED/FRD. cmd: rotor speed command (rad/s), wind NED m/s.

    Forces (NED): gravity m g e_D, thrust -U1 along z_FRD, quadratic drag on the
    air-relative velocity in body axes.  Moments (FRD): mixer U2..U4, rotational drag
    -C_a omega, moment of the drag acting at the centre of pressure, gyroscopic
    -omega x (0, 0, Jr Omega_r), Coriolis -omega x I omega (Euler's equations).
    """
    r = np.empty((3, 3))
    qw, qx, qy, qz = x[6], x[7], x[8], x[9]
    rotation_matrix(qw, qx, qy, qz, r)
    wx, wy, wz = x[10], x[11], x[12]
    w1, w2, w3, w4 = x[13], x[14], x[15], x[16]
    kf = p[P_KF]
    km = p[P_KM]
    arm = p[P_L]
    m = p[P_M]
    # squared speeds weighted by each rotor's efficiency (thrust kf and drag km scale together)
    s1, s2, s3, s4 = p[P_E1] * w1 * w1, p[P_E2] * w2 * w2, p[P_E3] * w3 * w3, p[P_E4] * w4 * w4
    u1 = kf * (s1 + s2 + s3 + s4)
    u2 = arm * kf * (s2 - s4)
    u3 = arm * kf * (s3 - s1)
    u4 = km * (s1 - s2 + s3 - s4)
    omega_r = -w1 + w2 - w3 + w4  # net rotor speed along +z_FRD (1, 3 spin CCW from above)
    h = p[P_JR] * omega_r

    # air-relative velocity in body axes, quadratic drag there (FRD)
    van = x[3] - wind[0]
    vae = x[4] - wind[1]
    vad = x[5] - wind[2]
    vbx = r[0, 0] * van + r[1, 0] * vae + r[2, 0] * vad
    vby = r[0, 1] * van + r[1, 1] * vae + r[2, 1] * vad
    vbz = r[0, 2] * van + r[1, 2] * vae + r[2, 2] * vad
    fbx = -p[P_CDX] * vbx * abs(vbx)
    fby = -p[P_CDY] * vby * abs(vby)
    fbz = -p[P_CDZ] * vbz * abs(vbz) - u1

    dx[0] = x[3]
    dx[1] = x[4]
    dx[2] = x[5]
    dx[3] = (r[0, 0] * fbx + r[0, 1] * fby + r[0, 2] * fbz) / m
    dx[4] = (r[1, 0] * fbx + r[1, 1] * fby + r[1, 2] * fbz) / m
    dx[5] = (r[2, 0] * fbx + r[2, 1] * fby + r[2, 2] * fbz) / m + p[P_G]

    # quaternion kinematics q_dot = 0.5 q (x) (0, omega)
    dx[6] = 0.5 * (-qx * wx - qy * wy - qz * wz)
    dx[7] = 0.5 * (qw * wx + qy * wz - qz * wy)
    dx[8] = 0.5 * (qw * wy - qx * wz + qz * wx)
    dx[9] = 0.5 * (qw * wz + qx * wy - qy * wx)

    # moment of the drag force (without thrust) applied at the centre of pressure
    dfz = fbz + u1
    cpx, cpy, cpz = p[P_CPX], p[P_CPY], p[P_CPZ]
    mdx = cpy * dfz - cpz * fby
    mdy = cpz * fbx - cpx * dfz
    mdz = cpx * fby - cpy * fbx
    ixx, iyy, izz = p[P_IXX], p[P_IYY], p[P_IZZ]
    dx[10] = (u2 - p[P_CAX] * wx - h * wy - (izz - iyy) * wy * wz + mdx) / ixx
    dx[11] = (u3 - p[P_CAY] * wy + h * wx - (ixx - izz) * wx * wz + mdy) / iyy
    dx[12] = (u4 - p[P_CAZ] * wz - (iyy - ixx) * wx * wy + mdz) / izz

    if lag:
        tau = p[P_TAU]
        for i in range(4):
            dx[13 + i] = (cmd[i] - x[13 + i]) / tau
    else:
        for i in range(4):
            dx[13 + i] = 0.0


@njit(cache=True)
def _normalise_quaternion(x):
    n = math.sqrt(x[6] * x[6] + x[7] * x[7] + x[8] * x[8] + x[9] * x[9])
    for i in range(6, 10):
        x[i] /= n


@njit(cache=True)
def _settle_on_ground(x):
    """Touch-down: no penetration, no bounce, no sliding; attitude levelled, yaw kept."""
    x[2] = 0.0
    for i in range(3, 6):
        x[i] = 0.0
    for i in range(10, 13):
        x[i] = 0.0
    qw, qx, qy, qz = x[6], x[7], x[8], x[9]
    yaw = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
    x[6] = math.cos(0.5 * yaw)
    x[7] = 0.0
    x[8] = 0.0
    x[9] = math.sin(0.5 * yaw)


@njit(cache=True)
def integrate(x, on_ground, cmd, wind, p, h, n_sub, lag, acc):
    """Advance x in place by n_sub RK4 steps of h seconds; return the new on_ground flag.

    cmd is the (already saturated) rotor speed command held for the whole call; wind
    (NED m/s) likewise. acc (3) receives the NED acceleration at the end (0 on ground).
    """
    k1 = np.empty(N_STATE)
    k2 = np.empty(N_STATE)
    k3 = np.empty(N_STATE)
    k4 = np.empty(N_STATE)
    xt = np.empty(N_STATE)
    wmin = p[P_WMIN]
    wmax = p[P_WMAX]
    if not lag:
        for i in range(4):
            x[13 + i] = cmd[i]
    for _ in range(n_sub):
        if on_ground:
            derivative(x, cmd, wind, p, lag, k1)
            if k1[5] < 0.0:  # net force points up: lift-off
                on_ground = False
            else:  # resting: only the motors evolve (exact first-order step)
                if lag:
                    a = math.exp(-h / p[P_TAU])
                    for i in range(4):
                        x[13 + i] = cmd[i] + (x[13 + i] - cmd[i]) * a
                continue
        derivative(x, cmd, wind, p, lag, k1)
        for i in range(N_STATE):
            xt[i] = x[i] + 0.5 * h * k1[i]
        derivative(xt, cmd, wind, p, lag, k2)
        for i in range(N_STATE):
            xt[i] = x[i] + 0.5 * h * k2[i]
        derivative(xt, cmd, wind, p, lag, k3)
        for i in range(N_STATE):
            xt[i] = x[i] + h * k3[i]
        derivative(xt, cmd, wind, p, lag, k4)
        for i in range(N_STATE):
            x[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
        _normalise_quaternion(x)
        for i in range(13, 17):
            if x[i] < wmin:
                x[i] = wmin
            elif x[i] > wmax:
                x[i] = wmax
        if x[2] > 0.0:  # below the floor
            if x[5] >= 0.0:
                _settle_on_ground(x)
                on_ground = True
            else:
                x[2] = 0.0
    if on_ground:
        acc[0] = 0.0
        acc[1] = 0.0
        acc[2] = 0.0
    else:
        derivative(x, cmd, wind, p, lag, k1)
        acc[0] = k1[3]
        acc[1] = k1[4]
        acc[2] = k1[5]
    return on_ground
