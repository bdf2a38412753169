"""Offline tuning: initial SNI gains by optimisation, PID gains by a Z-N relay experiment.

Tuning model of a channel (see :mod:`offboard.control.channels`): the FL'd plant
gain (lead s + 1)/(lag s + 1) e^{-delay s}/s^2 (U level: 1/s^2 with the rotor lag; agent
channels: the inner loop identified over MAVLink), ZOH-sampled at the control rate by
``scipy.signal.cont2discrete``, the delay as whole control periods, v saturated at +/- v_limit.

SNI (the paper: "tuned offline by minimising the tracking error function"):
  start  triple closed-loop pole at -p0, p0 = 1/(4 (lag + delay + dt)); matching
         tau s^3 + s^2 + beta tau s + kappa = tau (s + p0)^3 gives
         tau = 1/(3 p0), beta = 3 p0^2, kappa = p0^2/3, gamma = beta - kappa;
  run    a step of amplitude A, then from half time an input load of 10 % of v_limit
         (the FL's model error acts like one), seeded measurement noise on y, over
         2 T with T = max(2 s, 15 / p0);
  cost   J = sum(t' |e| dt) / (A T^2)      (t' = time since the step / the load)
           + w_u [mean (v/v_limit)^2 + 100 mean (dv/v_limit)^2]
           + w_os max(0, OS - OS_max)^2 + box penalty + phase-margin penalty;
         (w_os = 10 for the U-level channels, 1e5 for the agent's: there <= 10 % after the
         saturating step and <= 5 % after a minimum-jerk mission leg flown with reference
         feed-forward, ``ramp_response(feedforward=True)``, are requirements; agent
         channels must also keep a phase margin >= PM_min at the
         tuned gains, and >= PM_min - 15 deg at the corners of the fuzzy-SNI schedule
         gamma, kappa x [0.75, 1.25]: penalty 10 (deficit / 10 deg)^2);
  solver scipy.optimize.minimize(Nelder-Mead) over log(gamma, tau, kappa), tau >= 2 dt:
         deterministic (fixed start, fixed noise seed);
  box    the NI guard box (gamma, tau in [x0/1.5, 1.5 x0], kappa in [0.75, 1.25] kappa0)
         must keep the sampled, lagged loop stable at all 8 corners (else J = 1e6) and
         should decay there at >= 0.1 p0 (soft penalty); if the final corners are not
         stable the span shrinks to 1.25, then 1.1.
PID: relay experiment (Astrom-Hagglund) on the channel with the rate loop k_v = p0 closed
  around it, then Z-N (``spec.zn_rule``: classic for the U level; for the agent's channels the
  Z-N table row, classic or "no overshoot", that best meets their requirement,
  ``best_zn_rule``), k_v folded into kd (see ziegler_nichols.py).
Margins: ``sni_margins`` / ``pid_margins`` evaluate the sampled loop C(z) P(z) on the unit circle (phase
  margin at every 0 dB crossing, the smallest reported; gain margin at -180 deg).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
from scipy import optimize, signal

from offboard.control.channels import ChannelSpec
from offboard.control.ni_check import NIGuard
from offboard.control.pid import PIDGains
from offboard.control.sni import SNIController, SNIGains, lowpass_bilinear
from offboard.control.ziegler_nichols import RelayResult, relay_experiment, zn_pid

CONTROL_DT_S = 0.01
TUNING_SEED = 20260101  # fixed: the tuning is deterministic
GUARD_SPAN = 1.5  # gamma, tau may be adapted within [x0 / 1.5, 1.5 x0]
MIN_DECAY_FRACTION = 0.1  # every corner of that box must decay at least at 0.1 p0 (1/s)
KAPPA_MARGIN = 0.75  # the guard keeps beta - gamma >= 0.75 kappa0 (fuzzy-SNI schedules 0.75..1.25)
TAU_MIN_STEPS = 2.0  # tau >= 2 dt: below that the low-pass part stops being one
# The [ch.guard] box every learner is held in: offboard/control/guard_box.py.


def delay_steps(spec: ChannelSpec, dt_s: float = CONTROL_DT_S) -> int:
    """The inner-loop delay of ``spec`` in whole control periods (rounded)."""
    return int(round(spec.delay_s / dt_s))


def ff_preview_s(spec: ChannelSpec, dt_s: float = CONTROL_DT_S) -> float:
    """Preview of the reference feed-forward: lag + delay (whole periods) of the inner loop,
    so r''(t + preview) through the lag and delay arrives about when r''(t) is wanted."""
    return spec.lag_s + delay_steps(spec, dt_s) * dt_s


def channel_model(spec: ChannelSpec, dt_s: float = CONTROL_DT_S) -> tuple[np.ndarray, np.ndarray]:
    """ZOH discretisation (Ad, Bd) of the channel's tuning model, x[0] = y, x[1] = y'.

    gain (lead s + 1)/(lag s + 1)/s^2 as x = [y, y', a], a' = (v - a)/lag,
    y'' = gain ((1 - lead/lag) a + (lead/lag) v); then ``delay_steps`` input delays appended
    as a shift register (state [x, v_{k-1}, ..., v_{k-n}]). Gain 1, no lead, no delay is
    exactly :func:`lagged_double_integrator`.
    """
    if spec.gain == 1.0 and spec.lead_s == 0.0:
        ad, bd = lagged_double_integrator(spec.lag_s, dt_s)
    else:
        if not spec.lag_s > 0:
            raise ValueError(f"{spec.name}: a gain or lead needs lag_s > 0")
        r = spec.lead_s / spec.lag_s
        a = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, spec.gain * (1.0 - r)], [0.0, 0.0, -1.0 / spec.lag_s]])
        b = np.array([[0.0], [spec.gain * r], [1.0 / spec.lag_s]])
        c = np.zeros((1, 3))
        c[0, 0] = 1.0
        ad, bd3, *_ = signal.cont2discrete((a, b, c, np.zeros((1, 1))), dt_s, method="zoh")
        bd = bd3[:, 0]
    n_d = delay_steps(spec, dt_s)
    if n_d == 0:
        return ad, bd
    n = ad.shape[0]
    big = np.zeros((n + n_d, n + n_d))
    big[:n, :n] = ad
    big[:n, n + n_d - 1] = bd  # the oldest input drives the plant
    for i in range(1, n_d):
        big[n + i, n + i - 1] = 1.0
    b_big = np.zeros(n + n_d)
    b_big[n] = 1.0
    return big, b_big


def lagged_double_integrator(lag_s: float, dt_s: float = CONTROL_DT_S) -> tuple[np.ndarray, np.ndarray]:
    """ZOH discretisation (Ad, Bd) of x = [y, y', a], a' = (v - a)/lag, y'' = a (lag 0: no lag state)."""
    if lag_s > 0:
        a = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, -1.0 / lag_s]])
        b = np.array([[0.0], [0.0], [1.0 / lag_s]])
    else:
        a = np.array([[0.0, 1.0], [0.0, 0.0]])
        b = np.array([[0.0], [1.0]])
    c = np.zeros((1, a.shape[0]))
    c[0, 0] = 1.0
    ad, bd, *_ = signal.cont2discrete((a, b, c, np.zeros((1, 1))), dt_s, method="zoh")
    return ad, bd[:, 0]


class LinearChannelModel:
    """The tuning model, stepped in pure Python: ``step(v) -> y`` (v saturated)."""

    def __init__(self, spec: ChannelSpec, dt_s: float = CONTROL_DT_S) -> None:
        ad, bd = channel_model(spec, dt_s)
        self.ad = ad.tolist()
        self.bd = bd.tolist()
        self.n = len(self.bd)
        self.v_limit = spec.v_limit
        self.ff_preview_s = ff_preview_s(spec, dt_s)
        self.reset()

    def reset(self) -> None:
        self.x = [0.0] * self.n

    @property
    def y(self) -> float:
        return self.x[0]

    @property
    def ydot(self) -> float:
        return self.x[1]

    def step(self, v: float) -> float:
        lim = self.v_limit
        v = -lim if v < -lim else (lim if v > lim else v)
        x = self.x
        self.x = [sum(r[j] * x[j] for j in range(self.n)) + b * v for r, b in zip(self.ad, self.bd)]
        return self.x[0]


def step_response(controller, model: LinearChannelModel, amplitude: float, duration_s: float,
                  dt_s: float = CONTROL_DT_S, load: float = 0.0, noise_std: float = 0.0,
                  seed: int = TUNING_SEED) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Closed-loop step of ``amplitude`` from rest: (t, y, v) arrays.

    From half-time on, a constant ``load`` (v units) adds to the plant input (the residual
    of an imperfect linearisation acts like this); the controller sees y plus seeded
    Gaussian noise of ``noise_std``.
    """
    controller.reset()
    model.reset()
    n = int(round(duration_s / dt_s))
    noise = (noise_std * np.random.default_rng(seed).standard_normal(n)).tolist()
    ys, vs = np.empty(n), np.empty(n)
    y = 0.0
    lim = model.v_limit
    half = n // 2
    for k in range(n):
        v = controller.update(amplitude - y - noise[k], dt_s)
        v = -lim if v < -lim else (lim if v > lim else v)
        vs[k] = v
        y = model.step(v + (load if k >= half else 0.0))
        ys[k] = y
        if not math.isfinite(y) or abs(y) > 100.0 * amplitude:
            ys[k:] = math.inf
            vs[k:] = lim
            break
    return dt_s * np.arange(1, n + 1), ys, vs


def ramp_response(controller, model: LinearChannelModel, amplitude: float, ramp_s: float, duration_s: float,
                  dt_s: float = CONTROL_DT_S, feedforward: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Closed loop from rest following a move of ``amplitude`` over ``ramp_s`` (a mission leg),
    started after 0.5 s and held: (t, r, y). ``feedforward``: the move is minimum jerk (the
    square mission's legs) and the agent's law v = r''(t + preview) + C(e) is applied, the
    analytic r'' going through the model (lag, delay, saturation) like the feedback, with the
    preview ``ff_preview_s(model's spec)`` = lag + delay that approximately inverts the inner
    loop (the agent does the same); else a constant-speed ramp, feedback only."""
    controller.reset()
    model.reset()
    n = int(round(duration_s / dt_s))
    t = dt_s * np.arange(n)
    a = np.clip((t - 0.5) / ramp_s, 0.0, 1.0)
    if feedforward:
        r = amplitude * a ** 3 * (10 - 15 * a + 6 * a * a)
        ap = np.clip((t + model.ff_preview_s - 0.5) / ramp_s, 0.0, 1.0)
        ff = (amplitude / ramp_s ** 2 * 60.0 * ap * (1 - ap) * (1 - 2 * ap)).tolist()
    else:
        r = amplitude * a
        ff = [0.0] * n
    ys = np.empty(n)
    y = 0.0
    for k in range(n):
        y = model.step(controller.update(float(r[k]) - y, dt_s) + ff[k])
        ys[k] = y
        if not math.isfinite(y) or abs(y) > 100.0 * amplitude:
            ys[k:] = math.inf
            break
    return t, r, ys


def ramp_cost(t: np.ndarray, r: np.ndarray, y: np.ndarray, spec: ChannelSpec) -> tuple[float, float]:
    """(normalised ITAE + overshoot penalty, overshoot) of a ``ramp_response`` record."""
    if not np.all(np.isfinite(y)):
        return 1e6, math.inf
    dt = float(t[1] - t[0])
    T = float(t[-1])
    itae = float(np.sum(t * np.abs(r - y)) * dt) / (spec.step * T * T)
    overshoot = max(0.0, float(np.max(y)) / spec.step - 1.0)
    os_max = spec.max_overshoot if spec.ramp_max_overshoot is None else spec.ramp_max_overshoot
    return itae + spec.overshoot_penalty * max(0.0, overshoot - os_max) ** 2, overshoot


def tracking_cost(t: np.ndarray, y: np.ndarray, v: np.ndarray, spec: ChannelSpec, amplitude: float) -> float:
    """J = normalised ITAE + effort + overshoot penalty (see the module docstring)."""
    if not np.all(np.isfinite(y)):
        return 1e6
    dt = float(t[1] - t[0])
    half = t.size // 2
    T = float(t[half - 1])
    tt = np.concatenate([t[:half], t[half:] - t[half - 1]])  # time since each event
    itae = float(np.sum(tt * np.abs(amplitude - y)) * dt) / (amplitude * T * T)
    dv = np.diff(v) / spec.v_limit
    effort = float(np.mean((v / spec.v_limit) ** 2)) + float(np.mean(dv * dv)) * 100.0
    overshoot = max(0.0, float(np.max(y[:half])) / amplitude - 1.0)
    return itae + spec.effort_weight * effort + spec.overshoot_penalty * max(0.0, overshoot - spec.max_overshoot) ** 2


def step_overshoot(y: np.ndarray, amplitude: float) -> float:
    """Overshoot of the step part (first half) of a ``step_response`` record (fraction)."""
    half = y.size // 2
    return max(0.0, float(np.max(y[:half])) / amplitude - 1.0) if np.all(np.isfinite(y)) else math.inf


def p0_of(spec: ChannelSpec, dt_s: float = CONTROL_DT_S) -> float:
    """Design speed p0 = 1/(4 (lag + delay + dt)) rad/s used for the start point and the rate loop."""
    return 1.0 / (4.0 * (spec.lag_s + delay_steps(spec, dt_s) * dt_s + dt_s))


def triple_pole_gains(p0: float) -> SNIGains:
    """tau s^3 + s^2 + beta tau s + kappa = tau (s + p0)^3 (pole placement start)."""
    tau = 1.0 / (3.0 * p0)
    beta = 3.0 * p0 * p0
    kappa = p0 * p0 / 3.0
    return SNIGains(gamma=beta - kappa, tau_s=tau, kappa=kappa)


def closed_loop_radius(gains: SNIGains, spec: ChannelSpec, dt_s: float = CONTROL_DT_S) -> float:
    """Spectral radius of the sampled, lagged, unsaturated SNI loop (< 1: stable)."""
    ad, bd = channel_model(spec, dt_s)
    n = ad.shape[0]
    a, b = lowpass_bilinear(gains.tau_s, dt_s)
    c = np.zeros(n)
    c[0] = 1.0
    beta, gamma = gains.beta, gains.gamma
    # state z = [x, f_{k-1}, e_{k-1}];  e = -c x;  f = a f_prev + b (e + e_prev);  v = beta e - gamma f
    m = np.zeros((n + 2, n + 2))
    e_row = np.concatenate([-c, [0.0, 0.0]])
    f_row = a * np.eye(n + 2)[n] + b * (e_row + np.eye(n + 2)[n + 1])
    v_row = beta * e_row - gamma * f_row
    m[:n] = np.hstack([ad, np.zeros((n, 2))]) + np.outer(bd, v_row)
    m[n] = f_row
    m[n + 1] = e_row
    return float(np.max(np.abs(np.linalg.eigvals(m))))


@dataclass(frozen=True)
class LoopMargins:
    """Stability margins of a sampled loop C(z) P(z) (e = r - y, v = C e, y = P v)."""

    phase_margin_deg: float  # smallest over the 0 dB crossings (inf: no crossing)
    crossover_rad_s: float  # where that margin is taken
    gain_margin_db: float  # at the lowest -180 deg crossing above the gain crossover (inf: none)


MARGIN_GRID = np.logspace(-2.0, math.log10(math.pi / CONTROL_DT_S) - 1e-3, 1500)


def plant_frequency_response(spec: ChannelSpec, w_rad_s: np.ndarray, dt_s: float = CONTROL_DT_S) -> np.ndarray:
    """P(e^{j w dt}) of the sampled tuning model (delay included), v -> y."""
    ad, bd = channel_model(spec, dt_s)
    n = ad.shape[0]
    z = np.exp(1j * w_rad_s * dt_s)
    c = np.zeros(n)
    c[0] = 1.0
    return np.array([c @ np.linalg.solve(zk * np.eye(n) - ad, bd) for zk in z])


def sni_frequency_response(gains: SNIGains, w_rad_s: np.ndarray, dt_s: float = CONTROL_DT_S) -> np.ndarray:
    """C(z) of the implemented SNI law: beta - gamma b (1 + z^-1)/(1 - a z^-1)."""
    a, b = lowpass_bilinear(gains.tau_s, dt_s)
    zi = np.exp(-1j * w_rad_s * dt_s)
    return gains.beta - gains.gamma * b * (1.0 + zi) / (1.0 - a * zi)


def pid_frequency_response(gains: PIDGains, w_rad_s: np.ndarray, dt_s: float = CONTROL_DT_S) -> np.ndarray:
    """C(z) of the implemented PID (backward-Euler integral, filtered backward-difference D)."""
    zi = np.exp(-1j * w_rad_s * dt_s)
    tf = gains.kd / (gains.kp * gains.n_filter)
    return gains.kp + gains.ki * dt_s / (1.0 - zi) + gains.kd * (1.0 - zi) / ((tf + dt_s) - tf * zi)


def margins_of(loop: np.ndarray, w_rad_s: np.ndarray) -> LoopMargins:
    """Phase margin (every 0 dB crossing, the worst) and gain margin of L(j w) on a grid."""
    mag = np.abs(loop)
    ph = np.unwrap(np.angle(loop))
    pm, wc = math.inf, math.nan
    for k in np.flatnonzero((mag[:-1] - 1.0) * (mag[1:] - 1.0) <= 0.0):
        f = (1.0 - mag[k]) / (mag[k + 1] - mag[k]) if mag[k + 1] != mag[k] else 0.0
        phase = ph[k] + f * (ph[k + 1] - ph[k])
        m = (math.degrees(phase) + 180.0) % 360.0
        m = m - 360.0 if m > 180.0 else m
        if m < pm:
            pm, wc = m, float(w_rad_s[k] + f * (w_rad_s[k + 1] - w_rad_s[k]))
    gm = math.inf
    shifted = (ph + np.pi) / (2 * np.pi)
    for k in np.flatnonzero(np.floor(shifted[:-1]) != np.floor(shifted[1:])):
        if math.isfinite(wc) and w_rad_s[k] < wc:
            continue
        gm = min(gm, -20.0 * math.log10(max(mag[k], 1e-300)))
        break
    return LoopMargins(pm, wc, gm)


def sni_margins(gains: SNIGains, spec: ChannelSpec, dt_s: float = CONTROL_DT_S,
                plant: np.ndarray | None = None) -> LoopMargins:
    """Margins of the SNI law on the channel's sampled tuning model."""
    p = plant_frequency_response(spec, MARGIN_GRID, dt_s) if plant is None else plant
    return margins_of(sni_frequency_response(gains, MARGIN_GRID, dt_s) * p, MARGIN_GRID)


def pid_margins(gains: PIDGains, spec: ChannelSpec, dt_s: float = CONTROL_DT_S) -> LoopMargins:
    """Margins of the PID law on the channel's sampled tuning model."""
    p = plant_frequency_response(spec, MARGIN_GRID, dt_s)
    return margins_of(pid_frequency_response(gains, MARGIN_GRID, dt_s) * p, MARGIN_GRID)


SCHEDULE_CORNERS = ((0.75, 0.75), (0.75, 1.25), (1.25, 0.75), (1.25, 1.25))  # gamma, kappa factors
CORNER_PM_RELIEF_DEG = 15.0  # the schedule's corners may have this much less phase margin


def margin_penalty(gains: SNIGains, spec: ChannelSpec, plant: np.ndarray, dt_s: float = CONTROL_DT_S) -> float:
    """10 (deficit / 10 deg)^2 summed over the tuned gains (PM >= spec.min_phase_margin_deg)
    and the fuzzy-SNI schedule corners (PM >= that - CORNER_PM_RELIEF_DEG)."""
    need = spec.min_phase_margin_deg
    if need <= 0:
        return 0.0
    pen = 0.0
    cases = [((1.0, 1.0), need)] + [(c, need - CORNER_PM_RELIEF_DEG) for c in SCHEDULE_CORNERS]
    for (fg, fk), req in cases:
        m = sni_margins(SNIGains(gains.gamma * fg, gains.tau_s, gains.kappa * fk), spec, dt_s, plant)
        pen += 10.0 * (max(0.0, req - m.phase_margin_deg) / 10.0) ** 2
    return pen


@dataclass(frozen=True)
class SNITuning:
    gains: SNIGains
    cost: float
    start: SNIGains
    guard: NIGuard
    span: float
    worst_radius: float
    evaluations: int


def guard_for(gains: SNIGains, span: float) -> NIGuard:
    return NIGuard.around(gains.gamma, gains.tau_s, gains.kappa, span=span, kappa_margin=KAPPA_MARGIN)


def _corner_radius(gains: SNIGains, spec: ChannelSpec, span: float, dt_s: float) -> float:
    worst = 0.0
    for fg, ft, fk in itertools.product((1 / span, span), (1 / span, span), (KAPPA_MARGIN, 1.25)):
        g = SNIGains(gains.gamma * fg, gains.tau_s * ft, gains.kappa * fk)
        worst = max(worst, closed_loop_radius(g, spec, dt_s))
    return worst


def tune_sni(spec: ChannelSpec, dt_s: float = CONTROL_DT_S, maxiter: int = 400,
             kappa_fixed: float | None = None) -> SNITuning:
    """Minimise the step-tracking cost on the channel's tuning model (deterministic).

    ``kappa_fixed`` (e.g. 1.0, the paper's beta = gamma + 1) optimises gamma and tau only;
    the decay-rate requirement on the adaptation box is then dropped (a small fixed kappa
    cannot meet it), only stability of the box corners is kept.
    """
    p0 = p0_of(spec, dt_s)
    start = triple_pole_gains(p0)
    if kappa_fixed is not None:
        if not (math.isfinite(kappa_fixed) and kappa_fixed > 0):
            raise ValueError(f"kappa_fixed must be > 0, got {kappa_fixed!r}")
        start = SNIGains(start.gamma, start.tau_s, float(kappa_fixed))
    duration = 2.0 * max(2.0, 15.0 / p0)
    model = LinearChannelModel(spec, dt_s)
    plant = plant_frequency_response(spec, MARGIN_GRID, dt_s) if spec.min_phase_margin_deg > 0 else None

    def unpack(logx: np.ndarray) -> tuple[float, float, float]:
        x = np.exp(logx)
        if kappa_fixed is not None:
            return float(x[0]), float(x[1]), float(kappa_fixed)
        return float(x[0]), float(x[1]), float(x[2])

    def cost(logx: np.ndarray) -> float:
        g, t, k = unpack(logx)
        if not (t >= TAU_MIN_STEPS * dt_s and g > 0 and k > 0):
            return 1e6
        gains = SNIGains(g, t, k)
        radius = _corner_radius(gains, spec, GUARD_SPAN, dt_s)
        if radius >= 1.0:
            return 1e6
        penalty = 0.0
        if kappa_fixed is None:
            # soft constraint: every corner of the adaptation box decays at >= 0.1 p0
            decay = -math.log(radius) / dt_s
            penalty = 10.0 * max(0.0, 1.0 - decay / (MIN_DECAY_FRACTION * p0))
        if plant is not None:
            penalty += margin_penalty(gains, spec, plant, dt_s)
        ctrl = SNIController(gains, guard=NIGuard(g, g, t, t, k))
        tt, y, v = step_response(ctrl, model, spec.step, duration, dt_s,
                                 load=spec.load_fraction * spec.v_limit, noise_std=spec.noise_std)
        if spec.ramp_s > 0:
            penalty += ramp_cost(*ramp_response(ctrl, model, spec.step, spec.ramp_s, duration / 2 + spec.ramp_s,
                                                dt_s, spec.ramp_feedforward), spec)[0]
        return tracking_cost(tt, y, v, spec, spec.step) + penalty

    x0 = np.log([start.gamma, start.tau_s] + ([] if kappa_fixed is not None else [start.kappa]))
    res = optimize.minimize(cost, x0, method="Nelder-Mead",
                            options={"maxiter": maxiter, "xatol": 1e-3, "fatol": 1e-7})
    best = res.x if res.fun <= cost(x0) else x0
    gains = SNIGains(*unpack(best))
    span, worst = GUARD_SPAN, _corner_radius(gains, spec, GUARD_SPAN, dt_s)
    for s in (1.25, 1.1):
        if worst < 1.0:
            break
        span, worst = s, _corner_radius(gains, spec, s, dt_s)
    if worst >= 1.0:
        raise ValueError(f"{spec.name}: no stable guard box around the tuned gains {gains}")
    return SNITuning(gains, float(min(res.fun, cost(x0))), start, guard_for(gains, span), span,
                     worst, int(res.nfev))


@dataclass(frozen=True)
class PIDTuning:
    gains: PIDGains
    relay: RelayResult
    k_v: float


def tune_pid_linear(spec: ChannelSpec, dt_s: float = CONTROL_DT_S, relay_fraction: float = 0.1,
                    duration_s: float = 60.0) -> PIDTuning:
    """Relay experiment on the tuning model with the rate loop k_v = p0, then Z-N."""
    k_v = p0_of(spec, dt_s)
    model = LinearChannelModel(spec, dt_s)

    def plant_step(u: float) -> float:
        return model.step(u - k_v * model.ydot)

    relay = relay_experiment(plant_step, dt_s, relay_fraction * spec.v_limit, duration_s)
    rule = spec.zn_rule if spec.zn_rule != "best" else best_zn_rule(relay, k_v, spec, dt_s)
    return PIDTuning(zn_pid(relay.ku, relay.tu_s, extra_kd=k_v, rule=rule), relay, k_v)


def model_step_overshoot(controller, spec: ChannelSpec, dt_s: float = CONTROL_DT_S) -> float:
    """Step overshoot (fraction) of ``controller`` on the channel's tuning model: a step of
    ``spec.step``, no load, no noise, v saturated (what the requirement is checked on)."""
    duration = 2.0 * max(2.0, 15.0 / p0_of(spec, dt_s))
    _, y, _ = step_response(controller, LinearChannelModel(spec, dt_s), spec.step, duration, dt_s)
    return step_overshoot(y, spec.step)


def best_zn_rule(relay: RelayResult, k_v: float, spec: ChannelSpec, dt_s: float = CONTROL_DT_S) -> str:
    """``zn_rule = "best"``: the row of the relay-tuning table (``spec.zn_candidates`` of Z-N
    classic, Z-N no-overshoot, Tyreus-Luyben) that best meets the channel's requirement on its tuning model: the smaller
    overshoot after the mission move (``ramp_s`` > 0: x, y, h), else (the rates-mode channels)
    the smaller miss of both requirements, (PM deficit / required PM)^2 + (step overshoot
    beyond ``max_overshoot``)^2. No row meets 45 deg on the rate loops (Z-N's Ti = Tu/2 costs
    the phase): by phase margin alone Z-N no-overshoot won (37 deg) with a 56 % step overshoot,
    which oscillated on PX4 SIH; Tyreus-Luyben has 32 deg and 28 %."""
    from offboard.control.pid import PIDController
    from offboard.control.ziegler_nichols import ZN_RULES

    def score(rule: str) -> float:
        pg = zn_pid(relay.ku, relay.tu_s, extra_kd=k_v, rule=rule)
        if spec.ramp_s > 0:
            dur = max(2.0, 15.0 / p0_of(spec, dt_s)) + spec.ramp_s
            rec = ramp_response(PIDController(pg, v_limit=spec.v_limit), LinearChannelModel(spec, dt_s),
                                spec.step, spec.ramp_s, dur, dt_s, spec.ramp_feedforward)
            return ramp_cost(*rec, spec)[1]
        pm_req = spec.min_phase_margin_deg
        pm_miss = max(0.0, pm_req - pid_margins(pg, spec, dt_s).phase_margin_deg) / pm_req if pm_req > 0 else 0.0
        os_miss = max(0.0, model_step_overshoot(PIDController(pg, v_limit=spec.v_limit), spec, dt_s)
                      - spec.max_overshoot)
        return pm_miss ** 2 + os_miss ** 2

    unknown = [r for r in spec.zn_candidates if r not in ZN_RULES]
    if unknown or not spec.zn_candidates:
        raise ValueError(f"{spec.name}: zn_candidates {spec.zn_candidates!r} must be rows of {sorted(ZN_RULES)}")
    return min(spec.zn_candidates, key=score)


def tune_channel(spec: ChannelSpec, dt_s: float = CONTROL_DT_S, pid_relay=None,
                 kappa_fixed: float | None = None) -> dict:
    """Tune one channel; returns its gains.toml table. ``pid_relay(spec, k_v, sni)`` overrides
    the relay experiment (e.g. on the nonlinear plant) and must return a RelayResult."""
    sni = tune_sni(spec, dt_s, kappa_fixed=kappa_fixed)
    if pid_relay is None:
        pid = tune_pid_linear(spec, dt_s)
        relay, k_v, method = pid.relay, pid.k_v, "relay on the tuning model"
    else:
        k_v = p0_of(spec, dt_s)
        relay, method = pid_relay(spec, k_v, sni), "relay on the nominal nonlinear plant"
    rule = spec.zn_rule if spec.zn_rule != "best" else best_zn_rule(relay, k_v, spec, dt_s)
    pg = zn_pid(relay.ku, relay.tu_s, extra_kd=k_v, rule=rule)
    g = sni.gains
    from offboard.control.guard_box import guard_box
    from offboard.control.pid import PIDController

    sm, pm = sni_margins(g, spec, dt_s), pid_margins(pg, spec, dt_s)
    sni_os = model_step_overshoot(SNIController(g, guard=sni.guard, v_limit=spec.v_limit), spec, dt_s)
    ramp = {}
    if spec.ramp_s > 0:
        dur = max(2.0, 15.0 / p0_of(spec, dt_s)) + spec.ramp_s
        ramp = {"model_ramp_overshoot": ramp_cost(*ramp_response(
                    SNIController(g, guard=sni.guard, v_limit=spec.v_limit), LinearChannelModel(spec, dt_s),
                    spec.step, spec.ramp_s, dur, dt_s, spec.ramp_feedforward), spec)[1]}
        pid_ramp = {"model_ramp_overshoot": ramp_cost(*ramp_response(
                    PIDController(pg, v_limit=spec.v_limit), LinearChannelModel(spec, dt_s),
                    spec.step, spec.ramp_s, dur, dt_s, spec.ramp_feedforward), spec)[1]}
    pid_os = model_step_overshoot(PIDController(pg, v_limit=spec.v_limit), spec, dt_s)
    return {
        "sni": {"gamma": g.gamma, "tau_s": g.tau_s, "kappa": g.kappa, "beta": g.beta,
                "guard_span": sni.span, "kappa_margin": KAPPA_MARGIN, "cost": sni.cost,
                "worst_corner_radius": sni.worst_radius, "evaluations": sni.evaluations,
                "phase_margin_deg": sm.phase_margin_deg, "crossover_rad_s": sm.crossover_rad_s,
                "gain_margin_db": sm.gain_margin_db, "model_overshoot": sni_os, **ramp},
        "pid": {"kp": pg.kp, "ki": pg.ki, "kd": pg.kd, "n_filter": pg.n_filter, "ku": relay.ku,
                "tu_s": relay.tu_s, "k_v": k_v, "relay_cycles": relay.cycles, "method": method,
                "zn_rule": rule, "phase_margin_deg": pm.phase_margin_deg,
                "crossover_rad_s": pm.crossover_rad_s, "gain_margin_db": pm.gain_margin_db,
                "model_overshoot": pid_os, **(pid_ramp if ramp else {})},
        "limits": {"v_limit": spec.v_limit, "e_scale": spec.step, "lag_s": spec.lag_s,
                   "gain": spec.gain, "delay_s": spec.delay_s, "lead_s": spec.lead_s,
                   "max_overshoot": spec.max_overshoot,
                   "min_phase_margin_deg": spec.min_phase_margin_deg, "ramp_s": spec.ramp_s,
                   **({"ramp_max_overshoot": spec.ramp_max_overshoot, "ramp_feedforward": True,
                       "ff_preview_s": ff_preview_s(spec, dt_s)} if spec.ramp_feedforward else {}),
                   "model": spec.model_source},
        "guard": guard_box(g, spec, sm.phase_margin_deg, dt_s),
    }
