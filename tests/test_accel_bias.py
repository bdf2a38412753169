"""The horizontal acceleration-bias estimate (offboard.agent.accel_bias) and its feed-forward."""

import math

import pytest

from offboard.agent.accel_bias import AccelBiasConfig, AccelBiasEstimator, commanded_accel_ned
from offboard.agent.cascade import Cascade, CascadeConfig, Origin
from offboard.agent.estimator import State
from offboard.agent.hover import HoverThrustEstimator
from offboard.mission import RefPoint

DT = 0.01


def test_commanded_accel_matches_the_fl_model():
    m, g = 0.65, 9.81
    t = m * g / (math.cos(0.1) * math.cos(0.0))
    ax, ay = commanded_accel_ned(0.0, -0.1, 0.0, m * g / math.cos(0.1), m)  # nose down: +x (north)
    assert ax == pytest.approx(g * math.tan(0.1), rel=1e-9) and ay == pytest.approx(0.0, abs=1e-12)
    ax, ay = commanded_accel_ned(0.1, 0.0, 0.0, t, m)  # right wing down: +y (east)
    assert ay == pytest.approx(g * math.tan(0.1), rel=1e-9) and ax == pytest.approx(0.0, abs=1e-12)
    ax, ay = commanded_accel_ned(0.0, -0.1, math.pi / 2, m * g / math.cos(0.1), m)  # facing east
    assert ay == pytest.approx(g * math.tan(0.1), rel=1e-9) and ax == pytest.approx(0.0, abs=1e-9)


def _closed_loop(d=(0.3, -0.2), steps=1500, airborne=True, cfg=AccelBiasConfig()):
    """A plant that makes the commanded acceleration (after a lag) plus a constant d, and a
    command that cancels the estimate: the estimate must converge to d."""
    est = AccelBiasEstimator(cfg)
    acc = [0.0, 0.0]
    for _ in range(steps):
        cmd = (-est.value[0], -est.value[1])
        acc = [acc[i] + DT / 0.1 * (cmd[i] + d[i] - acc[i]) for i in range(2)]
        est.update(cmd, tuple(acc), DT, airborne, False, 0.0)
    return est


def test_estimate_converges_to_a_constant_bias_in_closed_loop():
    est = _closed_loop()
    assert est.value[0] == pytest.approx(0.3, abs=0.01) and est.value[1] == pytest.approx(-0.2, abs=0.01)


def test_frozen_on_the_ground_and_while_limited():
    assert _closed_loop(airborne=False).value == (0.0, 0.0)
    est = AccelBiasEstimator()
    for _ in range(500):
        est.update((0.0, 0.0), (0.5, 0.5), DT, True, True, 0.0)  # limited command
    assert est.value == (0.0, 0.0) and est.updates == 0
    for _ in range(500):
        est.update((0.0, 0.0), (0.5, 0.5), DT, True, False, math.radians(40))  # steep tilt
    assert est.value == (0.0, 0.0)


def test_bounded_and_safe_on_bad_input():
    est = _closed_loop(d=(5.0, -5.0), steps=3000)
    lim = AccelBiasConfig().max_m_s2
    assert est.value == (pytest.approx(lim), pytest.approx(-lim))
    before = est.value
    for bad in (math.nan, math.inf, -1e300 * 10):
        est.update((bad, 0.0), (0.0, bad), DT, True, False, 0.0)
    assert est.value == before
    off = AccelBiasEstimator(AccelBiasConfig(enabled=False))
    off.update((0.0, 0.0), (1.0, 1.0), DT, True, False, 0.0)
    assert off.value == (0.0, 0.0) and off.updates == 0


def _state():
    return State(1.0, (0.0, 0.0, -1.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0),
                 (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))


def test_cascade_subtracts_the_bias_only_where_the_channels_fly_x_y():
    cas = Cascade(CascadeConfig(controller="sni"))
    hover = HoverThrustEstimator(0.5)
    origin = Origin((0.0, 0.0, 0.0), 0.0)
    ref = RefPoint(1.0, 0, "track", 0.0, 0.0, 1.0, 0.0, None, None, False)
    base = cas.step(_state(), ref, origin, DT, hover)
    cas.reset()
    biased = cas.step(_state(), ref, origin, DT, hover, (0.5, -0.3))
    assert biased.bias_used
    # the sent acceleration moves by minus the bias (no position error, so the channels give 0)
    assert biased.acc_cmd_ned[0] - base.acc_cmd_ned[0] == pytest.approx(-0.5, abs=0.02)
    assert biased.acc_cmd_ned[1] - base.acc_cmd_ned[1] == pytest.approx(0.3, abs=0.02)
    paper = RefPoint(1.0, 0, "track", 0.0, 0.0, 1.0, 0.0, 0.1, 0.0, False)  # roll prescribed
    cas.reset()
    p0 = cas.step(_state(), paper, origin, DT, hover)
    cas.reset()
    p1 = cas.step(_state(), paper, origin, DT, hover, (0.5, -0.3))
    assert not p1.bias_used and p1.quat_wxyz == p0.quat_wxyz


def test_cascade_cancels_the_linear_drag_with_the_estimated_velocity():
    """drag_per_s = D/m: the sent acceleration grows by D/m v on every axis (PX4 SIH: 1 /s),
    nothing at all with the paper's drag-free model (0)."""
    hover = HoverThrustEstimator(0.5)
    origin = Origin((0.0, 0.0, 0.0), 0.0)
    ref = RefPoint(1.0, 0, "track", 0.0, 0.0, 1.0, 0.0, None, None, False)
    vel = (0.6, -0.3, 0.2)  # NED: north-west and sinking
    s = State(1.0, (0.0, 0.0, -1.0), vel, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0),
              (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    base = Cascade(CascadeConfig(controller="sni")).step(s, ref, origin, DT, hover)
    drag = Cascade(CascadeConfig(controller="sni", drag_per_s=1.0)).step(s, ref, origin, DT, hover)
    thrust_acc = lambda c: commanded_accel_ned(*c.att_sp_rad, c.thrust_n, m)  # noqa: E731
    m = CascadeConfig().mass_kg
    assert thrust_acc(drag)[0] - thrust_acc(base)[0] == pytest.approx(0.6, abs=0.01)
    assert thrust_acc(drag)[1] - thrust_acc(base)[1] == pytest.approx(-0.3, abs=0.01)
    # net of the drag the vehicle makes what the channels asked: the bias estimate sees no drag
    assert drag.acc_cmd_ned == pytest.approx(base.acc_cmd_ned, abs=0.01)
    # sinking at 0.2 m/s the drag pushes up by 0.2 m/s^2: the thrust asks that much less
    vertical = lambda c: c.thrust_n * math.cos(c.att_sp_rad[0]) * math.cos(c.att_sp_rad[1]) / m  # noqa: E731
    assert vertical(base) - vertical(drag) == pytest.approx(0.2, abs=0.01)
