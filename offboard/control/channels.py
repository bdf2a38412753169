"""The scalar channels the controllers serve, with what the offline tuning needs to know.

U-level channels (the paper's, after the feedback linearisation (3.1.17)): roll, pitch,
yaw (rad, v in rad/s^2) and z (height-up h = -d, m, v in m/s^2). Agent outer-loop
channels: x (north), y (east) and h (height up), m, v = desired acceleration m/s^2 that
PX4's attitude/thrust loop realises with a lag. Rates-mode attitude channels
(``roll_rate_mode``, ``pitch_rate_mode``, ``yaw_rate_mode``): the agent's attitude channels
when it sends body rates, v in rad/s^2 integrated by the agent into a rate command.

Tuning model of a channel: v -> y is

    gain (lead_s s + 1) / (lag_s s + 1) e^{-delay_s s} / s^2,

sampled with a zero-order hold at the control rate (the delay rounded to whole periods),
v saturated at +/- v_limit.
* U-level: gain 1, the rotor lag of the nominal vehicle (motor_tau_s), no delay.
* x, y, h: gain, lag and delay identified over MAVLink from commanded to measured
  acceleration (``offboard/config/inner_loop.toml``, written by ``fqlsni tune --identify``;
  docs/agent.md): PX4's attitude loop, the pose latency, the link and the agent's period.
* rates mode: the identified body-rate loop (rate setpoint -> rate) behind the agent's
  rate-command lead (lead_s s + 1), lead_s = the identified rate-loop lag (the cascade
  reads it back from gains.toml), so the model is gain e^{-delay s}/s^2.
v limits: roll/pitch/yaw/z use ``authority`` (60 %) of the torque/thrust the mixer can
add around hover (all four rotors between 0 and their maximum speed); x/y use
g tan(25 deg) (the agent's tilt limit), h 0.4 g; the rates-mode channels those of roll,
pitch, yaw.
Requirements: the U-level channels keep the paper-comparison tuning (soft 10 % overshoot
allowance). x, y, h must meet, on their identified model, overshoot <= 10 % after a
saturating 1 m step (``AGENT_MAX_OVERSHOOT``: the feed-forward is zero for a step, which
is a disturbance/recovery case), <= 5 % after a minimum-jerk 1 m move in ``AGENT_RAMP_S``
(a mission leg) flown with the reference-acceleration feed-forward through the model
(``AGENT_MAX_LEG_OVERSHOOT``), and a phase
margin >= ``AGENT_MIN_PHASE_MARGIN_DEG`` (>= 15 deg less at the corners of the fuzzy-SNI
schedule). The rates-mode channels must meet the same phase margin, with the U-level
(soft 10 %) step-overshoot allowance.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from simulator.params import VehicleParams

U_CHANNELS = ("roll", "pitch", "yaw", "z")
AGENT_CHANNELS = ("x", "y", "h")
RATE_MODE_CHANNELS = ("roll_rate_mode", "pitch_rate_mode", "yaw_rate_mode")
ALL_CHANNELS = U_CHANNELS + AGENT_CHANNELS + RATE_MODE_CHANNELS

AGENT_MAX_OVERSHOOT = 0.10  # overshoot after a saturating 1 m step (a disturbance/recovery case)
AGENT_MAX_LEG_OVERSHOOT = 0.05  # overshoot after a mission leg flown WITH reference feed-forward
AGENT_MIN_PHASE_MARGIN_DEG = 45.0  # phase margin they need at the tuned gains
AGENT_RAMP_S = 3.0  # the mission-leg test move: `step` (1 m) in 3 s, minimum jerk, as the square's legs
AGENT_OVERSHOOT_PENALTY = 1e5  # weight of max(0, OS - OS_max)^2: a requirement, not a preference
U_OVERSHOOT_PENALTY = 10.0  # the paper-comparison channels' soft allowance


def rate_mode_channel(axis: str) -> str:
    """The rates-mode channel name of an attitude axis (roll -> roll_rate_mode)."""
    return f"{axis}_rate_mode"


@dataclass(frozen=True)
class ChannelSpec:
    """One channel: units, tuning model, limit, tuning step size and requirements."""

    name: str
    unit: str  # of the output y (rad or m); v is unit/s^2
    lag_s: float
    v_limit: float
    step: float  # reference step used by the offline tuning (unit)
    max_overshoot: float  # overshoot the tuning tolerates before penalising (fraction)
    effort_weight: float  # weight of the effort/smoothness term in the tuning cost
    noise_std: float  # measurement noise on y in the tuning runs (unit)
    load_fraction: float = 0.1  # input load step (fraction of v_limit) in the tuning runs
    gain: float = 1.0  # DC gain of the inner loop v -> y''
    delay_s: float = 0.0  # dead time of the inner loop (rounded to control periods)
    lead_s: float = 0.0  # lead (lead_s s + 1) in front of the lag (the rates-mode rate command)
    overshoot_penalty: float = U_OVERSHOOT_PENALTY  # weight of max(0, OS - max_overshoot)^2
    min_phase_margin_deg: float = 0.0  # 0: no phase-margin requirement
    zn_rule: str = "classic"  # Ziegler-Nichols PID rule: classic | no-overshoot | tyreus-luyben | best (tuning.best_zn_rule)
    # the rows zn_rule = "best" chooses from. x, y, h: the Z-N rows only; Tyreus-Luyben's
    # integral (Ti = 2.2 Tu, ~6x weaker) would remove a steady bias ~6x slower, and the PID has no
    # bias observer beside it (their mission-leg overshoot differs by < 0.5 % between the rows)
    zn_candidates: tuple[str, ...] = ("classic", "no-overshoot")
    ramp_s: float = 0.0  # > 0: also require <= ramp_max_overshoot after a move of `step` over ramp_s
    ramp_max_overshoot: float | None = None  # None: max_overshoot
    # the move is minimum jerk and its r'' is fed forward through the model (the agent's law
    # v = r'' + C(e)); False: a constant-speed ramp, feedback only
    ramp_feedforward: bool = False
    model_source: str = "nominal vehicle"


def channel_specs(params: VehicleParams | None = None, authority: float = 0.6,
                  max_tilt_rad: float = math.radians(25.0), inner_loop=None) -> dict[str, ChannelSpec]:
    """The channel specs for a nominal vehicle (default: the paper's) and an identified inner
    loop (``offboard.control.identify.InnerLoopModel``, a path, or None: the packaged
    ``offboard/config/inner_loop.toml``)."""
    from offboard.control.identify import InnerLoopModel, load_inner_loop

    il = inner_loop if isinstance(inner_loop, InnerLoopModel) else load_inner_loop(inner_loop)
    p = params if params is not None else VehicleParams()
    w2h = p.weight_n / (4.0 * p.kf_n_s2)
    w2max = p.rotor_speed_max_rad_s ** 2
    w2min = p.rotor_speed_min_rad_s ** 2
    dw2 = min(w2max - w2h, w2h - w2min)  # symmetric squared-speed swing around hover
    roll_acc = authority * 2.0 * p.arm_m * p.kf_n_s2 * dw2 / p.ixx_kg_m2
    pitch_acc = authority * 2.0 * p.arm_m * p.kf_n_s2 * dw2 / p.iyy_kg_m2
    yaw_acc = authority * 4.0 * p.km_n_m_s2 * dw2 / p.izz_kg_m2
    z_acc = authority * min(p.max_thrust_n - p.weight_n, p.weight_n) / p.mass_kg
    lag = p.motor_tau_s
    g = p.g_m_s2
    xy_acc = g * math.tan(max_tilt_rad)
    specs = {
        "roll": ChannelSpec("roll", "rad", lag, roll_acc, 0.3, 0.10, 0.02, 1e-3),
        "pitch": ChannelSpec("pitch", "rad", lag, pitch_acc, 0.3, 0.10, 0.02, 1e-3),
        "yaw": ChannelSpec("yaw", "rad", lag, yaw_acc, 0.5, 0.10, 0.02, 1e-3),
        "z": ChannelSpec("z", "m", lag, z_acc, 0.5, 0.10, 0.02, 1e-3),
    }
    agent = dict(max_overshoot=AGENT_MAX_OVERSHOOT, overshoot_penalty=AGENT_OVERSHOOT_PENALTY,
                 min_phase_margin_deg=AGENT_MIN_PHASE_MARGIN_DEG, zn_rule="best", model_source=il.source)
    for ch, v_lim in (("x", xy_acc), ("y", xy_acc), ("h", 0.4 * g)):
        f = il.accel[ch]
        specs[ch] = ChannelSpec(ch, "m", f.lag_s, v_lim, 1.0, effort_weight=0.05, noise_std=2e-3,
                                gain=f.gain, delay_s=f.delay_s, ramp_s=AGENT_RAMP_S,
                                ramp_max_overshoot=AGENT_MAX_LEG_OVERSHOOT, ramp_feedforward=True, **agent)
    # rates mode: the phase-margin requirement, the U-level (paper) step allowance: the attitude
    # loops are type 2 with a delay, so a small linear step must overshoot somewhat, and the
    # paper's pitch reference is a square wave
    for axis, v_lim, step in (("roll", roll_acc, 0.3), ("pitch", pitch_acc, 0.3), ("yaw", yaw_acc, 0.5)):
        f, name = il.rate[axis], rate_mode_channel(axis)
        specs[name] = ChannelSpec(name, "rad", f.lag_s, v_lim, step, 0.10, effort_weight=0.02, noise_std=2e-3,
                                  gain=f.gain, delay_s=f.delay_s, lead_s=f.lag_s,
                                  min_phase_margin_deg=AGENT_MIN_PHASE_MARGIN_DEG, zn_rule="best",
                                  zn_candidates=("classic", "no-overshoot", "tyreus-luyben"),
                                  model_source=il.source)
    return specs
