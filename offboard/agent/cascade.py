"""The control cascade of one period: state + references -> setpoint. No I/O, no clock.

Attitude setpoints (``setpoint = "attitude"``): the x, y and h channel controllers turn the
position errors into a desired NED acceleration ``(v_x, v_y, -v_h)``; the translational
feedback linearisation gives collective thrust and attitude (yaw from the mission); the
thrust is normalised with the hover-thrust estimate. When the mission prescribes roll and
pitch (the paper scenario) those are the attitude targets instead, plus a weak position
keeper (PD, at most ``keeper_tilt_max_rad``) that stops the drift, and the thrust is
``m (g + v_h) / (cos roll cos pitch)`` (the altitude row of (3.1.17)).

Reference feed-forward (the feedback-linearised tracking law ``v = r'' + C(e)``): the
mission's analytic reference accelerations (``RefPoint.ddx/ddy/ddh``), taken
``ff_preview_s`` ahead (the identified lag + delay of the channel's inner loop, from
gains.toml: an approximate inverse of it), are added to the x, y and altitude channel
outputs. The horizontal feed-forward vector is limited to ``ff_fraction`` of g tan(tilt_max)
and the vertical one to ``ff_fraction`` of the thrust margin to the limits, so the
feed-forward alone can never reach a tilt or thrust limit; the sum then goes through the
usual limiting of ``attitude_thrust``. Steps have r'' = 0: the feedback alone handles them.

Translational drag (``drag_per_s`` = D/m): when the vehicle's model has a linear drag
``-D v`` (PX4's SIH quadrotor: SIH_KDV = 1 N s/m on 1 kg, an acceleration of 0.7 m/s^2 at the
square's 0.7 m/s), the FL inverts it too: ``drag_per_s * v`` (estimated NED velocity) is added
to the desired acceleration of every translational channel, so the channels again see double
integrators. The paper's model has none (0).

Rates setpoints (``setpoint = "rates"``): as above for the attitude targets, then the
attitude channels (roll, pitch, yaw: the paper's SNI structure, gains of the rates-mode
channels ``roll_rate_mode`` ... tuned on the identified rate loop) give angular
accelerations v; a leaky integrator turns them into Euler-rate commands, led by
``rate_lead_s`` times v (the identified lag of the vehicle's rate loop, which the channels
were tuned with), converted to FRD body rates. The altitude channel is ``h`` in both setpoint kinds: the
collective thrust takes the same path to the motors in both (PX4: the thrust of
SET_ATTITUDE_TARGET goes to the rate controller's allocation either way), so it is tuned on
the same identified thrust response (``accel.h``). Until this round rates mode flew the
paper's ``z`` tables, tuned on the nominal model without any inner-loop lag; their Z-N PID
(17 rad/s crossover, 16 deg margin) oscillated on PX4 SIH from take-off.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from offboard.agent.accel_bias import commanded_accel_ned
from offboard.agent.estimator import State, euler_to_body_rates
from offboard.agent.hover import HoverThrustEstimator
from offboard.control.translational_fl import TranslationalLimits, attitude_thrust, quat_from_euler
from offboard.mission import Limits, RefPoint


ATTITUDE_AXES = ("roll", "pitch", "yaw")


def wrap_pi(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


@dataclass(frozen=True)
class Origin:
    """The pose at arming: references are relative to it."""

    pos_ned_m: tuple[float, float, float]
    yaw_rad: float


@dataclass(frozen=True)
class CascadeConfig:
    controller: str = "fql-sni"
    setpoint: str = "attitude"
    mass_kg: float = 0.65  # nominal (the controller's model)
    g_m_s2: float = 9.81
    limits: Limits = Limits()
    seed: int = 0
    keeper_kp_1_s2: float = 0.6
    keeper_kd_1_s: float = 1.2
    rate_leak_tau_s: float = 0.5  # pulls the integrated rate command toward the measured rate
    # lead of the rate command per axis (s); None: the lead each rates-mode channel was tuned
    # with (gains.toml, = the identified rate-loop lag, docs/agent.md)
    rate_lead_s: tuple[float, float, float] | None = None
    max_rate_rad_s: tuple[float, float, float] = (3.0, 3.0, 1.5)
    feedforward: bool = True  # add the reference acceleration r'' to the x, y, altitude channels
    ff_fraction: float = 0.5  # feed-forward limit: this fraction of the tilt / thrust authority
    # preview of the feed-forward per channel x, y, alt (s); None: the one each channel was
    # tuned with (gains.toml ``ff_preview_s`` = identified lag + delay; 0 if absent)
    ff_preview_s: tuple[float, float, float] | None = None
    gains_path: str | None = None  # gains.toml to fly (None: the packaged one; `fqlsni fly --gains`)
    # linear translational drag per unit mass D/m (1/s) of the model m r'' = T + m g - D v: the
    # FL cancels it with the estimated NED velocity (0: the paper's drag-free model; PX4 SIH:
    # SIH_KDV / SIH_MASS = 1.0 /s, read from the vehicle by the agent)
    drag_per_s: float = 0.0


@dataclass
class Command:
    """One period's output: what to send and why (for the log)."""

    kind: str  # 'attitude' or 'rates'
    quat_wxyz: tuple[float, float, float, float]
    rates_frd_rad_s: tuple[float, float, float]
    thrust_norm: float
    thrust_n: float
    att_sp_rad: tuple[float, float, float]  # roll, pitch, yaw targets
    refs_abs: dict[str, float]  # x, y, z (NED m), roll, pitch, yaw (rad): absolute references
    v: dict[str, float] = field(default_factory=dict)  # channel virtual inputs
    limited: bool = False
    saturated: bool = False
    ff: dict[str, float] = field(default_factory=dict)  # x, y, alt feed-forward (limited), m/s^2
    # horizontal NED acceleration the sent attitude and thrust ask for, less the modelled drag
    # (m/s^2): what the vehicle should make, for the bias estimate
    acc_cmd_ned: tuple[float, float] = (0.0, 0.0)
    bias_used: bool = False  # the acceleration-bias feed-forward acted (x/y channels flown)


class Cascade:
    def __init__(self, cfg: CascadeConfig, channels: dict | None = None):
        from offboard.control import make_channel_controller  # controllers: another module's job
        from offboard.control.channels import rate_mode_channel

        self.cfg = cfg
        rates = cfg.setpoint == "rates"
        names = ["x", "y", "h"] + (list(ATTITUDE_AXES) if rates else [])
        self.alt_channel = "h"
        # log/lookup name -> gains.toml channel (rates mode: the attitude axes' rates-mode tables)
        source = {n: rate_mode_channel(n) if rates and n in ATTITUDE_AXES else n for n in names}
        self.ch = channels or {n: make_channel_controller(cfg.controller, source[n], seed=cfg.seed + i,
                                                          gains_path=cfg.gains_path)
                               for i, n in enumerate(names)}
        self.rate_lead_s = (0.0, 0.0, 0.0)
        if rates:
            if cfg.rate_lead_s is not None:
                self.rate_lead_s = tuple(float(x) for x in cfg.rate_lead_s)
            else:
                from offboard.control.gains import load_gains

                table = load_gains(cfg.gains_path)
                self.rate_lead_s = tuple(table[rate_mode_channel(n)].lead_s for n in ATTITUDE_AXES)
        self._rate_cmd = [0.0, 0.0, 0.0]
        if cfg.ff_preview_s is not None:
            self.ff_preview_s = tuple(float(x) for x in cfg.ff_preview_s)
        else:
            from offboard.control.gains import load_gains

            table = load_gains(cfg.gains_path)
            self.ff_preview_s = tuple(table[n].ff_preview_s for n in ("x", "y", self.alt_channel))

    def reset(self) -> None:
        for c in self.ch.values():
            c.reset()
        self._rate_cmd = [0.0, 0.0, 0.0]

    def gains(self) -> dict[str, dict[str, float]]:
        return {n: c.gains() for n, c in self.ch.items()}

    def step(self, s: State, r: RefPoint, origin: Origin, dt_s: float,
             hover: HoverThrustEstimator, bias_ned_m_s2: tuple[float, float] = (0.0, 0.0)) -> Command:
        """One period. ``bias_ned_m_s2``: the estimated horizontal acceleration bias
        (offboard.agent.accel_bias), subtracted from the x/y channel outputs when they fly and
        have no integral action of their own (every kind but the Z-N PID)."""
        cfg, lim = self.cfg, self.cfg.limits
        m, g = cfg.mass_kg, cfg.g_m_s2
        x0, y0, d0 = origin.pos_ned_m
        x_ref, y_ref, d_ref = x0 + r.x, y0 + r.y, d0 - r.h
        yaw_ref = wrap_pi(origin.yaw_rad + r.yaw)
        x, y, d = s.pos_ned_m
        h = d0 - d
        v = {"x": self.ch["x"].update(x_ref - x, dt_s), "y": self.ch["y"].update(y_ref - y, dt_s)}
        v_alt = self.ch[self.alt_channel].update(r.h - h, dt_s)
        v[self.alt_channel] = v_alt
        t_max_n = lim.thrust_max_norm / hover.value * m * g
        t_min_n = lim.thrust_min_norm / hover.value * m * g
        ff = self.feedforward(r, t_min_n, t_max_n)
        ax, ay = v["x"] + ff["x"], v["y"] + ff["y"]
        # the Z-N PID integrates the error itself: a bias observer beside it integrates the same
        # error twice (the rates-mode PID then oscillated until the pose gate lost the track)
        bias_used = r.roll is None and r.pitch is None and cfg.controller != "pid"
        if bias_used:
            ax, ay = ax - bias_ned_m_s2[0], ay - bias_ned_m_s2[1]
        v_alt += ff[self.alt_channel]
        if cfg.drag_per_s:  # the FL's drag term: r'' = T/m + g - (D/m) v, solved for T
            vn, ve, vd = s.vel_ned_m_s
            ax, ay, v_alt = ax + cfg.drag_per_s * vn, ay + cfg.drag_per_s * ve, v_alt - cfg.drag_per_s * vd
        roll_m, pitch_m, yaw_m = s.euler_rad
        limited = False
        if r.roll is None and r.pitch is None:
            at = attitude_thrust((ax, ay, -v_alt), yaw_ref, m, g,
                                 TranslationalLimits(t_min_n, t_max_n, lim.tilt_max_rad))
            roll_sp, pitch_sp, yaw_sp = at.roll_rad, at.pitch_rad, yaw_ref
            thrust_n, q, limited = at.thrust_n, at.quat_wxyz, at.limited
        else:
            kr, kp = self._keeper(x_ref - x, y_ref - y, s, yaw_m)
            roll_sp = (r.roll or 0.0) + kr
            pitch_sp = (r.pitch or 0.0) + kp
            roll_sp = max(-lim.tilt_max_rad, min(lim.tilt_max_rad, roll_sp))
            pitch_sp = max(-lim.tilt_max_rad, min(lim.tilt_max_rad, pitch_sp))
            yaw_sp = yaw_ref
            c = max(math.cos(roll_m) * math.cos(pitch_m), 0.5)
            thrust_n = m * (g + v_alt) / c
            if thrust_n > t_max_n or thrust_n < t_min_n:
                thrust_n, limited = min(max(thrust_n, t_min_n), t_max_n), True
            q = quat_from_euler(roll_sp, pitch_sp, yaw_sp)
        thrust_norm = hover.to_norm(thrust_n, m)
        saturated = not (lim.thrust_min_norm < thrust_norm < lim.thrust_max_norm)
        thrust_norm = min(max(thrust_norm, lim.thrust_min_norm), lim.thrust_max_norm)
        acx, acy = commanded_accel_ned(roll_sp, pitch_sp, yaw_sp, thrust_n, m)
        if limited or saturated:
            self._hold_translational(ax, ay, acx, acy, thrust_n, t_min_n, t_max_n, saturated, thrust_norm)
        rates = (0.0, 0.0, 0.0)
        if cfg.setpoint == "rates":
            errs = (roll_sp - roll_m, pitch_sp - pitch_m, wrap_pi(yaw_sp - yaw_m))
            k = min(dt_s / cfg.rate_leak_tau_s, 1.0)
            lead = [0.0, 0.0, 0.0]
            for i, n in enumerate(ATTITUDE_AXES):
                vi = self.ch[n].update(errs[i], dt_s)
                v[n] = vi
                cmd = self._rate_cmd[i] + vi * dt_s
                cmd += k * (s.euler_rates_rad_s[i] - cmd)
                mr = cfg.max_rate_rad_s[i]
                if abs(cmd) > mr:  # the rate command is clipped: what v asked for is not flown
                    _hold(self.ch[n], cmd)
                self._rate_cmd[i] = max(-mr, min(mr, cmd))
                lead[i] = max(-mr, min(mr, self._rate_cmd[i] + self.rate_lead_s[i] * vi))
            rates = euler_to_body_rates(s.euler_rad, lead)
        refs = {"x": x_ref, "y": y_ref, "z": d_ref, "roll": roll_sp, "pitch": pitch_sp, "yaw": yaw_sp}
        if cfg.drag_per_s:  # what the vehicle should make: the thrust's acceleration less the drag
            acx, acy = acx - cfg.drag_per_s * s.vel_ned_m_s[0], acy - cfg.drag_per_s * s.vel_ned_m_s[1]
        return Command(cfg.setpoint, q, rates, thrust_norm, thrust_n, (roll_sp, pitch_sp, yaw_sp),
                       refs, v, limited, saturated, ff=ff, acc_cmd_ned=(acx, acy), bias_used=bias_used)

    def _hold_translational(self, ax: float, ay: float, acx: float, acy: float, thrust_n: float,
                            t_min_n: float, t_max_n: float, saturated: bool, thrust_norm: float) -> None:
        """Tell the x, y, h channels which of their requests the tilt and thrust limits cut
        (``hold_integration``: the Z-N PID's conditional integration; no-op for the SNI kinds)."""
        if math.hypot(acx, acy) < math.hypot(ax, ay) - 1e-6:  # the horizontal request was shrunk
            _hold(self.ch["x"], ax)
            _hold(self.ch["y"], ay)
        lim = self.cfg.limits
        if thrust_n >= t_max_n - 1e-9 or (saturated and thrust_norm >= lim.thrust_max_norm):
            _hold(self.ch[self.alt_channel], 1.0)
        elif thrust_n <= t_min_n + 1e-9 or (saturated and thrust_norm <= lim.thrust_min_norm):
            _hold(self.ch[self.alt_channel], -1.0)

    def feedforward(self, r: RefPoint, t_min_n: float, t_max_n: float) -> dict[str, float]:
        """The limited reference-acceleration feed-forward {x, y, alt channel} (m/s^2)."""
        cfg, lim = self.cfg, self.cfg.limits
        out = {"x": 0.0, "y": 0.0, self.alt_channel: 0.0}
        if not cfg.feedforward:
            return out
        ax, ay, ah = r.ddx, r.ddy, r.ddh
        if not (math.isfinite(ax) and math.isfinite(ay) and math.isfinite(ah)):
            return out
        if r.roll is None and r.pitch is None:  # x/y are flown only without roll/pitch references
            a_max = cfg.ff_fraction * cfg.g_m_s2 * math.tan(lim.tilt_max_rad)
            n = math.hypot(ax, ay)
            k = a_max / n if n > a_max else 1.0
            out["x"], out["y"] = ax * k, ay * k
        m, g = cfg.mass_kg, cfg.g_m_s2
        up = cfg.ff_fraction * max(t_max_n / m - g, 0.0)
        down = cfg.ff_fraction * max(g - t_min_n / m, 0.0)
        out[self.alt_channel] = max(-down, min(up, ah))
        return out

    def _keeper(self, ex: float, ey: float, s: State, yaw: float) -> tuple[float, float]:
        """Weak PD position hold -> (roll, pitch) corrections, each within keeper_tilt_max_rad."""
        cfg = self.cfg
        an = cfg.keeper_kp_1_s2 * ex - cfg.keeper_kd_1_s * s.vel_ned_m_s[0]
        ae = cfg.keeper_kp_1_s2 * ey - cfg.keeper_kd_1_s * s.vel_ned_m_s[1]
        a_fwd = math.cos(yaw) * an + math.sin(yaw) * ae
        a_right = -math.sin(yaw) * an + math.cos(yaw) * ae
        lim = cfg.limits.keeper_tilt_max_rad
        pitch = max(-lim, min(lim, -math.atan2(a_fwd, cfg.g_m_s2)))
        roll = max(-lim, min(lim, math.atan2(a_right, cfg.g_m_s2)))
        return roll, pitch


def _hold(channel, limited_sign: float) -> None:
    """``channel.hold_integration(sign)`` where the kind has an integrator (the Z-N PID)."""
    hold = getattr(channel, "hold_integration", None)
    if hold is not None:
        hold(limited_sign)


def idle_command(yaw_rad: float, thrust_norm: float) -> tuple[tuple[float, float, float, float], float]:
    """Level attitude at a heading with a given thrust: the pre-arm stream and the hold."""
    return quat_from_euler(0.0, 0.0, yaw_rad), thrust_norm
