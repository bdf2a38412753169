"""Z-N relay procedure on a plant with a known ultimate gain; Z-N rules; the PID law."""

import math

import numpy as np
import pytest
from scipy import signal

from offboard.control.channels import channel_specs
from offboard.control.pid import PIDController, PIDGains
from offboard.control.tuning import LinearChannelModel, step_response, tune_pid_linear
from offboard.control.ziegler_nichols import relay_experiment, zn_pid


def _plant_step_fn(num, den, dt):
    ss = signal.StateSpace(*signal.tf2ss(num, den)).to_discrete(dt)
    a, b, c = ss.A, ss.B[:, 0], ss.C[0]
    x = np.zeros(a.shape[0])

    def step(u):
        nonlocal x
        x = a @ x + b * u
        return float(c @ x)

    return step


@pytest.mark.parametrize("k", [1.0, 2.0])
def test_relay_finds_ultimate_gain_of_third_order_lag(k):
    """K/(s+1)^3: phase -180 deg at w_u = sqrt(3), |G(j w_u)| = K/8, so K_u = 8/K, T_u = 2 pi/sqrt(3).
    The describing-function estimate is within a few per cent (higher harmonics)."""
    dt = 0.002
    step = _plant_step_fn([k], np.polymul([1, 1], np.polymul([1, 1], [1, 1])), dt)
    r = relay_experiment(step, dt, relay_amplitude=1.0, duration_s=60.0)
    assert r.tu_s == pytest.approx(2 * math.pi / math.sqrt(3), rel=0.03)
    assert r.ku == pytest.approx(8.0 / k, rel=0.08)
    assert r.cycles >= 5


def test_relay_with_hysteresis_obeys_the_describing_function():
    """With hysteresis eps the cycle sits where G(j w) = -1/N(a) = -(pi/4d)(sqrt(a^2-eps^2) + j eps)."""
    dt = 0.002
    step = _plant_step_fn([1.0], [1, 3, 3, 1], dt)
    eps = 0.02
    r = relay_experiment(step, dt, relay_amplitude=1.0, duration_s=60.0, hysteresis=eps)
    w = 2 * math.pi / r.tu_s
    g = 1.0 / (1j * w + 1) ** 3
    predicted = -(math.pi / 4.0) * (math.sqrt(r.amplitude ** 2 - eps ** 2) + 1j * eps)
    assert abs(g - predicted) < 0.08 * abs(predicted)
    assert r.ku == pytest.approx(4.0 / (math.pi * math.sqrt(r.amplitude ** 2 - eps ** 2)))


def test_relay_reports_no_oscillation():
    dt = 0.01
    step = _plant_step_fn([1.0], [1.0, 1.0], dt)  # first order: the relay chatters, no cycle to measure
    with pytest.raises(ValueError):
        relay_experiment(lambda u: 0.0 * step(u), dt, 1.0, 5.0)


def test_classic_zn_rules():
    g = zn_pid(10.0, 2.0)
    assert (g.kp, g.ki, g.kd) == pytest.approx((6.0, 6.0 / 1.0, 6.0 * 2.0 / 8.0))
    assert zn_pid(10.0, 2.0, extra_kd=3.0).kd == pytest.approx(1.5 + 3.0)
    with pytest.raises(ValueError):
        zn_pid(math.nan, 1.0)


def test_zn_pid_on_rate_damped_channel_is_stable_and_has_no_offset():
    spec = channel_specs()["z"]
    tuned = tune_pid_linear(spec)
    assert tuned.relay.ku > 0 and tuned.relay.tu_s > 0
    c = PIDController(tuned.gains, v_limit=spec.v_limit)
    t, y, _ = step_response(c, LinearChannelModel(spec), spec.step, 8.0, load=0.5)
    assert abs(y[-1] - spec.step) < 0.01 * spec.step  # integral action removes the load offset


def test_pid_integrator_is_clamped_and_nan_safe():
    c = PIDController(PIDGains(1.0, 10.0, 0.0), v_limit=2.0)
    for _ in range(1000):
        v = c.update(1.0, 0.01)
    assert v == 2.0
    assert c._i * 10.0 <= 2.0 + 1e-12
    # after the error reverses the output leaves saturation quickly (no wind-up)
    outs = [c.update(-1.0, 0.01) for _ in range(30)]
    assert outs[-1] < 0.0
    assert c.update(math.nan, 0.01) == 0.0 and c.input_guard.nonfinite_events == 1


def test_hold_integration_takes_back_only_integration_toward_the_limit():
    """Conditional integration (pid.py): a downstream limit in the error's direction undoes the
    period's integration; a limit the other way, or none, keeps it."""
    g = PIDGains(kp=1.0, ki=10.0, kd=0.0)
    c = PIDController(g, v_limit=100.0)
    for _ in range(10):
        c.update(1.0, 0.01)
    i_free = c._i
    c.update(1.0, 0.01)
    c.hold_integration(+1.0)  # asked for more than it got: the positive error's integration is undone
    assert c._i == pytest.approx(i_free)
    c.update(1.0, 0.01)
    c.hold_integration(-1.0)  # limited the other way: integration toward it is kept
    assert c._i == pytest.approx(i_free + 0.01)
    c.hold_integration(+1.0)  # the same period limited toward the error after all: undone
    assert c._i == pytest.approx(i_free)
    c.hold_integration(+1.0)  # idempotent: a second call in the same period changes nothing more
    assert c._i == pytest.approx(i_free)
    held = PIDController(g, v_limit=100.0)
    for _ in range(200):  # a saturated downstream for 2 s: the held integrator does not wind up
        held.update(1.0, 0.01)
        held.hold_integration(+1.0)
    assert held._i == 0.0


def test_tyreus_luyben_row_and_the_rates_mode_choice():
    """Tyreus-Luyben (kp = Ku/2.2, Ti = 2.2 Tu, Td = Tu/6.3) is a row of the table; on the
    rates-mode channels `best` weighs both requirements and takes it (Z-N no-overshoot had the
    larger margin but twice the step overshoot), on x/y/h it is not a candidate."""
    from offboard.control.tuning import best_zn_rule, model_step_overshoot, pid_margins

    g = zn_pid(10.0, 2.0, rule="tyreus-luyben")
    assert g.kp == pytest.approx(10.0 / 2.2) and g.ki == pytest.approx(g.kp / 4.4)
    assert g.kd == pytest.approx(g.kp * 2.0 / 6.3)
    specs = channel_specs()
    sp = specs["roll_rate_mode"]
    t = tune_pid_linear(sp)
    assert best_zn_rule(t.relay, t.k_v, sp) == "tyreus-luyben"
    rows = {r: zn_pid(t.relay.ku, t.relay.tu_s, extra_kd=t.k_v, rule=r) for r in ("no-overshoot", "tyreus-luyben")}
    pm = {r: pid_margins(g, sp).phase_margin_deg for r, g in rows.items()}
    os_ = {r: model_step_overshoot(PIDController(g, v_limit=sp.v_limit), sp) for r, g in rows.items()}
    assert pm["no-overshoot"] > pm["tyreus-luyben"] > 25.0  # by margin alone the other row would win
    assert os_["tyreus-luyben"] < 0.6 * os_["no-overshoot"]
    assert "tyreus-luyben" not in specs["x"].zn_candidates
