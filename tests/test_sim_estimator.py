"""The onboard estimator: vision fusion as EKF2_EV_CTRL / EKF2_EV_DELAY / EKF2_HGT_REF say."""

from __future__ import annotations

import math

import pytest

from simulator.estimator import Estimator, VisionSample
from simulator.px4_params import ParamStore, build_specs

DT = 0.004


def fly(est: Estimator, seconds: float, latency_s: float = 0.0, vel=(1.0, 0.0, -0.2), vision_every: int = 3,
        vision=True, start=(0.0, 0.0, -1.0)):
    """Constant-velocity truth; vision samples (delayed by latency_s) every vision_every steps."""
    n = int(seconds / DT)
    t = 0.0
    history = []
    for k in range(n):
        t = (k + 1) * DT
        pos = tuple(start[j] + vel[j] * t for j in range(3))
        history.append((t, pos))
        est.update(t, DT, pos, vel, (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), False)
        if vision and k % vision_every == 0:
            t_cap = t - latency_s
            p_cap = tuple(start[j] + vel[j] * t_cap for j in range(3))
            est.on_vision(t, VisionSample(p_cap))
    return t, history[-1][1]


def store(**params) -> ParamStore:
    s = ParamStore(build_specs())
    s.apply(params)
    return s


def test_fused_vision_makes_the_position_valid_and_accurate():
    est = Estimator(store(), seed=1)
    fly(est, 0.5)
    assert not est.est.position_valid  # attitude (and so position) valid only after 1 s
    t, truth = fly(est, 3.0)
    assert est.est.position_valid
    assert math.dist(est.est.pos_ned_m, truth) < 0.03


def test_ekf2_ev_delay_compensates_the_measurement_latency():
    errs = {}
    for delay_ms in (0.0, 50.0):
        est = Estimator(store(EKF2_EV_DELAY=delay_ms), seed=2)
        _, truth = fly(est, 4.0, latency_s=0.05)
        errs[delay_ms] = abs(est.est.pos_ned_m[0] - truth[0])
    assert errs[50.0] < 0.01
    assert errs[0.0] > 3 * errs[50.0]


def test_ekf2_ev_ctrl_bits_select_what_is_fused():
    est = Estimator(store(EKF2_EV_CTRL=0), seed=3)
    fly(est, 3.0)
    assert not est.est.xy_valid and est.stats.ignored_disabled > 0
    est = Estimator(store(EKF2_EV_CTRL=1, EKF2_HGT_REF=0), seed=3)  # horizontal only, baro height
    _, truth = fly(est, 3.0)
    assert est.est.position_valid and abs(est.est.pos_ned_m[2] - truth[2]) < 0.3


def test_vision_height_needs_ekf2_hgt_ref_vision_otherwise_baro_is_used():
    est = Estimator(store(EKF2_EV_CTRL=15, EKF2_HGT_REF=3), seed=4)
    fly(est, 2.0)
    assert est._vision_height_allowed()
    est = Estimator(store(EKF2_EV_CTRL=15, EKF2_HGT_REF=0), seed=4)
    fly(est, 2.0)
    assert not est._vision_height_allowed() and est.est.z_valid


def test_position_goes_invalid_after_ekf2_noaid_tout_without_vision():
    est = Estimator(store(EKF2_NOAID_TOUT=1000000), seed=5)
    t, _ = fly(est, 2.0)
    assert est.est.xy_valid
    for k in range(int(1.2 / DT)):  # no more vision
        tt = t + (k + 1) * DT
        est.update(tt, DT, (0, 0, -1), (0, 0, 0), (1, 0, 0, 0), (0, 0, 0), (0, 0, 0), False)
    assert not est.est.xy_valid


def test_when_vision_stops_the_barometer_keeps_the_height_valid_and_following():
    est = Estimator(store(EKF2_NOAID_TOUT=1_000_000), seed=6)  # vision height (EKF2_HGT_REF 3)
    t0, _ = fly(est, 2.0, vel=(0.0, 0.0, 0.0))
    assert est.est.position_valid
    # vision stops while the vehicle descends at 0.5 m/s: EKF2 fuses the barometer (EKF2_BARO_CTRL 1)
    n, pos = int(3.0 / DT), -1.0
    for k in range(n):
        t = t0 + (k + 1) * DT
        pos += 0.5 * DT
        est.update(t, DT, (0.0, 0.0, pos), (0.0, 0.0, 0.5), (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0),
                   (0.0, 0.0, 0.0), False)
    e = est.est
    assert e.z_valid and not e.xy_valid  # the horizontal position expired after EKF2_NOAID_TOUT
    assert abs(e.pos_ned_m[2] - pos) < 0.1 and abs(e.vel_ned_m_s[2] - 0.5) < 0.1  # height and its rate


def test_bad_vision_samples_are_counted_not_fused():
    est = Estimator(store(EKF2_EV_QMIN=50), seed=6)
    fly(est, 1.2, vision=False)
    assert not est.on_vision(1.2, VisionSample((math.nan, 0.0, 0.0)))
    assert not est.on_vision(1.2, VisionSample((0.0, 0.0, 0.0), quality=10))
    assert est.stats.rejected_not_finite == 1 and est.stats.rejected_quality == 1
    assert not est.est.xy_valid


def test_own_position_needs_no_vision():
    est = Estimator(store(), own_position=True, seed=7)
    _, truth = fly(est, 1.5, vision=False)
    assert est.est.position_valid
    assert math.dist(est.est.pos_ned_m, truth) == pytest.approx(0.0, abs=0.05)
