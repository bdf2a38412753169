"""The paper's experiment on the plant directly: FL + channel controllers at 100 Hz.

One run: a scenario (references, wind, bias of the true plant), a controller kind for the
four channels roll, pitch, yaw, z (height up), a seed (wind and FQL exploration). The loop,
per control period dt (frames: plant NED/FRD; channel measurements Euler ZYX and h = -d):

    measure (roll, pitch, yaw, h, Euler rates, rotor speeds) of the true plant
    (the scenario's ``vehicle`` or the paper's, with its bias)
    e = r - y per channel (yaw wrapped to [-pi, pi))
    v = controller.update(e, dt)                     (offboard.control)
    U = FL(v, state) with the NOMINAL model          (3.1.17)
    rotor speeds = nominal mixer^-1(U)  -> true plant step with the wind at t
    (timed plant events of the scenario, simulator.events, applied before the step they fall in)

Also the relay experiment of the Z-N tuning on the nominal plant (:func:`relay_on_plant`),
and the sweep table and CSV/Markdown helpers of ``fqlsni compare``
(the runs are flown by :mod:`offboard.study`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from offboard import metrics
from offboard.agent.hover import HoverConfig
from offboard.control import make_channel_controller
from offboard.control.channels import ChannelSpec, channel_specs
from offboard.control.feedback_linearisation import FeedbackLinearisation
from offboard.control.fql import FQLConfig
from offboard.control.fql_stiffness import StiffnessConfig
from offboard.control.gains import load_gains
from offboard.control.hover_model import HoverModel
from offboard.control.sni import SNIController
from offboard.control.tuning import p0_of, triple_pole_gains
from offboard.control.ziegler_nichols import RelayResult, relay_experiment
from offboard.scenario import PAPER_CHANNELS, Scenario
from simulator.events import EventSchedule
from simulator.mixer import Mixer
from simulator.params import VehicleParams
from simulator.plant import PlantState, Quadrotor
from simulator.wind import WindField

CONTROLLERS = ("fql-sni", "fuzzy-sni", "sni", "pid", "fql-stiffness")
ADAPTIVE = ("fql-sni", "fuzzy-sni", "fql-stiffness")  # compared against the fixed SNI (offboard.statistics)
FL_MODES = ("paper", "exact")  # (3.1.17) as written, or with the Euler kinematics inverted too
TWO_PI = 2.0 * math.pi


def _wrap(a: float) -> float:
    return (a + math.pi) % TWO_PI - math.pi


class PaperLoop:
    """The true plant + the controller's nominal FL and mixer, one control period per ``step``."""

    def __init__(self, nominal: VehicleParams | None = None, bias_fraction: float = 0.0,
                 wind: WindField | None = None, physics_rate_hz: float = 1000.0,
                 initial_altitude_m: float = 1.0, fl: str = "paper", events=(),
                 plant: VehicleParams | None = None, hover: HoverConfig | None = None,
                 z_v_limit_m_s2: float = math.inf) -> None:
        """``nominal``: the controller's model (FL, mixer; default the paper's vehicle);
        ``plant``: the true vehicle before the bias and the events (default ``nominal``);
        ``hover``: re-estimate the FL's mass in flight (:class:`HoverModel`, within the z
        channel's thrust budget ``z_v_limit_m_s2``; None: the paper's fixed nominal mass)."""
        if fl not in FL_MODES:
            raise ValueError(f"unknown feedback linearisation {fl!r} (known: {', '.join(FL_MODES)})")
        self.fl_mode = fl
        self.nominal = nominal if nominal is not None else VehicleParams()
        base = plant if plant is not None else self.nominal
        true_params = base.with_bias(bias_fraction) if bias_fraction else base
        # start hovering: rotors at the TRUE plant's hover speed (trimmed before t = 0)
        start = PlantState.hovering(true_params, altitude_m=initial_altitude_m)
        self.plant = Quadrotor(true_params, physics_rate_hz=physics_rate_hz, state=start)
        self.events = EventSchedule(events, true_params)
        self.fl = FeedbackLinearisation(self.nominal)
        self.mixer = Mixer(self.nominal)
        self.hover = HoverModel(self.nominal, hover, z_v_limit_m_s2) if hover is not None else None
        self.wind = wind
        self.t_s = 0.0
        self.measure()

    def measure(self) -> None:
        """Refresh the channel measurements from the plant (Euler ZYX, h = -d)."""
        s = self.plant.state
        self.euler = s.euler_rad()
        self.rates = s.euler_rates_rad_s()
        self.h_m = -float(s.pos_ned_m[2])
        self.h_dot = -float(s.vel_ned_m_s[2])
        self.rotor = s.rotor_speed_rad_s
        self.omega_r = float(-self.rotor[0] + self.rotor[1] - self.rotor[2] + self.rotor[3])
        self.state = s

    def outputs(self) -> tuple[float, float, float, float]:
        """(roll, pitch, yaw, h) now."""
        return (self.euler[0], self.euler[1], self.euler[2], self.h_m)

    def step(self, v_roll: float, v_pitch: float, v_yaw: float, v_z: float, dt_s: float):
        """Apply the virtual inputs for one period; returns (U, wind_ned)."""
        if self.hover is not None:
            v_z = self.hover.limit_v_z(v_z)
        if self.fl_mode == "paper":
            r = self.rates
            u = self.fl.wrench(v_z, v_roll, v_pitch, v_yaw, self.euler[0], self.euler[1], r[0], r[1], r[2],
                               self.omega_r)
        else:
            w_b = self.state.omega_frd_rad_s
            u = self.fl.wrench_exact(v_z, v_roll, v_pitch, v_yaw, self.euler[0], self.euler[1],
                                     float(w_b[0]), float(w_b[1]), float(w_b[2]), self.omega_r)
        w = self.mixer.rotor_speeds_for(u)
        wind = self.wind.at(self.t_s) if self.wind is not None else (0.0, 0.0, 0.0)
        if self.events.pending:
            self.events.apply_due(self.plant, self.t_s)
        h_dot_before = self.h_dot
        self.plant.step(w, dt_s, wind)
        self.t_s += dt_s
        self.measure()
        if self.hover is not None:
            self.fl.m = self.hover.update(u[0], self.euler[0], self.euler[1],
                                          (self.h_dot - h_dot_before) / dt_s, dt_s, self.mixer.saturated)
        return u, wind


@dataclass
class RunResult:
    """One run's records (rows = control periods) and its metrics per channel."""

    scenario: str
    controller: str
    seed: int
    t_s: np.ndarray
    ref: dict[str, np.ndarray]
    meas: dict[str, np.ndarray]
    u: np.ndarray  # (n, 4) U1 N, U2..U4 N m
    v: np.ndarray  # (n, 4) v_roll, v_pitch, v_yaw, v_z
    wind: np.ndarray  # (n, 3) NED m/s
    gains: dict[str, np.ndarray]  # per channel: (n, 3) gamma-like, tau-like, kappa (for logs/plots)
    metrics: dict[str, dict[str, float]] = field(default_factory=dict)
    diagnostics: dict[str, dict[str, float]] = field(default_factory=dict)  # per channel (learner_diagnostics)
    events: list = field(default_factory=list)  # (plant time s, PlantEvent) fired
    diverged: bool = False
    nonfinite_events: int = 0


def make_wind_field(scenario: Scenario, seed: int) -> WindField | None:
    return None if scenario.wind is None else WindField(scenario.wind, dt_s=scenario.dt_s, seed=seed)


def scenario_loop(scenario: Scenario, seed: int = 0, fl: str = "paper",
                  hover: HoverConfig | None = None, z_v_limit_m_s2: float = math.inf) -> PaperLoop:
    """The loop of one run: the scenario's true plant (its ``vehicle`` or the paper's, its bias,
    events and the seed's wind: paired design, the same for every controller), the paper's
    vehicle as the controller's FL and mixer model."""
    return PaperLoop(bias_fraction=scenario.bias_fraction, wind=make_wind_field(scenario, seed),
                     physics_rate_hz=scenario.physics_rate_hz, initial_altitude_m=scenario.initial_altitude_m,
                     fl=fl, events=scenario.events, plant=scenario.plant_vehicle, hover=hover,
                     z_v_limit_m_s2=z_v_limit_m_s2)


def _gain_triple(g: dict) -> tuple[float, float, float]:
    if "gamma" in g:
        return g["gamma"], g["tau_s"], g["kappa"]
    return g.get("kp", math.nan), g.get("kd", math.nan), g.get("ki", math.nan)


def _gain_reader(ctrl):
    """A call returning the (gamma, tau, kappa)-like triple of ``ctrl`` now: the SNI's
    attributes directly where there is one (no gains() dict per step), else _gain_triple."""
    sni = getattr(ctrl, "sni", ctrl)
    if isinstance(sni, SNIController):
        return lambda: (sni.gamma, sni.tau_s, sni.kappa)
    return lambda: _gain_triple(ctrl.gains())


def _padded(rows: list, shape: tuple, fill: float) -> np.ndarray:
    """The recorded rows, padded with ``fill`` to ``shape`` (a run that diverged stops early)."""
    out = np.full(shape, fill)
    if rows:
        out[:len(rows)] = rows
    return out


DIAGNOSTIC_COLUMNS = ("gamma_final", "tau_final_s", "kappa_final", "projections", "guard_violations",
                      "mean_abs_action", "fl_mass_ratio_final")


def learner_diagnostics(ctrl, record: np.ndarray, guard) -> dict[str, float]:
    """Final gains, guard projections, steps whose recorded gains left the guard box (must be
    0) and the mean |action| of one channel's controller (NaN where they do not apply)."""
    fin = record[np.all(np.isfinite(record), axis=1)]
    last = fin[-1] if fin.size else np.full(3, math.nan)
    out = dict.fromkeys(DIAGNOSTIC_COLUMNS, math.nan)
    sni = getattr(ctrl, "sni", ctrl if hasattr(ctrl, "projections") else None)
    if sni is None:
        return out  # PID
    out.update(gamma_final=float(last[0]), tau_final_s=float(last[1]), kappa_final=float(last[2]),
               projections=float(sni.projections))
    g, t, k = fin[:, 0], fin[:, 1], fin[:, 2]
    tol = 1e-12
    outside = ((g < guard.gamma_min * (1 - tol)) | (g > guard.gamma_max * (1 + tol)) | (t < guard.tau_min_s * (1 - tol))
               | (t > guard.tau_max_s * (1 + tol)) | (k < guard.kappa_min * (1 - tol)) | (k > guard.kappa_max * (1 + tol)))
    out["guard_violations"] = float(np.count_nonzero(outside))
    if hasattr(ctrl, "learner"):
        out["mean_abs_action"] = ctrl.learner.mean_abs_action
    elif hasattr(ctrl, "agent"):  # fql-sni: mean |a_gamma| in % of gamma0
        out["mean_abs_action"] = ctrl.abs_action_sum / ctrl.steps if ctrl.steps else 0.0
    return out


def uses_hover_model(kind: str, stiffness: StiffnessConfig | None) -> bool:
    """Whether the controller kind re-estimates the FL's mass (only fql-stiffness, unless its
    ``adapt_hover`` is off): :mod:`offboard.control.hover_model`."""
    return kind == "fql-stiffness" and (stiffness or StiffnessConfig()).adapt_hover


def run_scenario(scenario: Scenario, kind: str, seed: int = 0, fql: FQLConfig | None = None,
                 gains_path=None, fl: str = "paper", stiffness: StiffnessConfig | None = None,
                 hover_model: bool | None = None) -> RunResult:
    """Fly ``scenario`` with ``kind`` controllers on all four channels (seeded); ``gains_path``
    selects another gains file than the scenario's (default: the packaged one), ``fl`` the
    linearisation (FL_MODES), ``stiffness`` the fql-stiffness settings (ablations),
    ``hover_model`` forces the FL mass estimate on or off for any kind (None: the kind's own,
    :func:`uses_hover_model`; True with ``sni`` is the reference "fixed gains + the estimate")."""
    if kind not in CONTROLLERS:
        raise ValueError(f"unknown controller {kind!r} (known: {', '.join(CONTROLLERS)})")
    dt = scenario.dt_s
    n = int(round(scenario.duration_s / dt))
    t = np.arange(n) * dt
    refs = {ch: scenario.references[ch].values(t) for ch in PAPER_CHANNELS}
    ref_l = [refs[ch].tolist() for ch in PAPER_CHANNELS]
    # FQL exploration seeds differ per channel but derive from the run seed
    gains_path = gains_path or scenario.gains_path
    ctrls = [make_channel_controller(kind, ch, seed=seed * 16 + i, fql=fql, gains_path=gains_path,
                                     stiffness=stiffness)
             for i, ch in enumerate(PAPER_CHANNELS)]
    if hover_model is None:
        hover_model = uses_hover_model(kind, stiffness)
    table = load_gains(gains_path)
    loop = scenario_loop(scenario, seed, fl, hover=HoverConfig(rate_hz=1.0 / dt) if hover_model else None,
                         z_v_limit_m_s2=table["z"].v_limit)
    rec_m, rec_u, rec_v, rec_w, rec_g = [], [], [], [], []  # lists: cheaper per step than array rows
    readers = [_gain_reader(c) for c in ctrls]
    r_roll, r_pitch, r_yaw, r_z = readers
    diverged = False
    c_roll, c_pitch, c_yaw, c_z = ctrls
    plant = loop.plant
    for k in range(n):
        roll, pitch, yaw, h = loop.outputs()
        rec_m.append((roll, pitch, yaw, h))
        if not (abs(roll) < 3.0 and abs(pitch) < 1.5 and abs(h) < 1e3) or plant.on_ground:
            diverged = True  # flipped, flew away or crashed: the record stops here (NaN after)
            break
        vr = c_roll.update(ref_l[0][k] - roll, dt)
        vp = c_pitch.update(ref_l[1][k] - pitch, dt)
        vy = c_yaw.update(_wrap(ref_l[2][k] - yaw), dt)
        vz = c_z.update(ref_l[3][k] - h, dt)
        u, wind = loop.step(vr, vp, vy, vz, dt)
        rec_u.append(u)
        rec_v.append((vr, vp, vy, vz))
        rec_w.append(wind)
        rec_g.append((r_roll(), r_pitch(), r_yaw(), r_z()))
    meas = _padded(rec_m, (n, 4), math.nan)
    u_rec = _padded(rec_u, (n, 4), math.nan)
    v_rec = _padded(rec_v, (n, 4), math.nan)
    w_rec = _padded(rec_w, (n, 3), 0.0)
    g_rec = _padded(rec_g, (n, 4, 3), math.nan)
    meas_d = {ch: meas[:, i] for i, ch in enumerate(PAPER_CHANNELS)}
    res = RunResult(scenario.name, kind, seed, t, refs, meas_d, u_rec, v_rec, w_rec,
                    {ch: g_rec[:, i] for i, ch in enumerate(PAPER_CHANNELS)}, diverged=diverged,
                    nonfinite_events=sum(c.input_guard.nonfinite_events for c in ctrls),
                    events=list(loop.events.fired))
    res.diagnostics = {ch: learner_diagnostics(c, g_rec[:, i], table[ch].guard)
                       for i, (ch, c) in enumerate(zip(PAPER_CHANNELS, ctrls))}
    res.diagnostics["z"]["fl_mass_ratio_final"] = loop.fl.m / loop.nominal.mass_kg
    res.metrics = run_metrics(scenario, res)
    return res


U_COLUMN = {"z": 0, "roll": 1, "pitch": 2, "yaw": 3}  # the U entry each channel commands


def run_metrics(scenario: Scenario, res: RunResult) -> dict[str, dict[str, float]]:
    """RMSE (4.1) and SO (4.2) over the whole run; settling time from each channel's last
    reference event (step time, end of the square wave), band of offboard.metrics; and the
    control smoothness tv = total variation of the channel's U (U1 for z, U2..U4)."""
    out = {}
    for ch in PAPER_CHANNELS:
        m = metrics.channel_summary(res.t_s, res.ref[ch], res.meas[ch], ch)
        t0 = scenario.references[ch].settle_from_s
        sel = res.t_s >= t0
        e = metrics.tracking_error(res.ref[ch][sel], res.meas[ch][sel], wrap=(ch == "yaw"))
        if np.all(np.isfinite(e)) and e.size:
            band = metrics.settling_band(res.ref[ch], ch)
            m["settling_s"] = metrics.settling_time(res.t_s[sel], e, band)
        else:
            m["settling_s"] = math.nan
        u = res.u[:, U_COLUMN[ch]]
        m["tv"] = float(metrics.total_variation(u)) if np.all(np.isfinite(u)) else math.nan
        out[ch] = m
    return out


# ----------------------------------------------------------------------------- Z-N on the plant
def relay_on_plant(spec: ChannelSpec, k_v: float, _sni_tuning=None, relay_fraction: float = 0.1,
                   duration_s: float = 30.0, vehicle: VehicleParams | None = None) -> RelayResult:
    """Astrom-Hagglund relay on one U-level channel of the NOMINAL nonlinear plant.

    The channel gets v = relay - k_v dy/dt (the documented rate loop); the three other
    channels hold hover with SNI controllers at their pole-placement start gains
    (:func:`offboard.control.tuning.triple_pole_gains`), so the experiment does not depend
    on the outcome of the SNI optimisation. ``vehicle``: that vehicle instead of the paper's.
    """
    if spec.name not in PAPER_CHANNELS:
        raise ValueError(f"relay_on_plant is for the U-level channels, not {spec.name!r}")
    specs = channel_specs(vehicle)
    hold = {ch: SNIController(triple_pole_gains(p0_of(specs[ch])), v_limit=specs[ch].v_limit)
            for ch in PAPER_CHANNELS if ch != spec.name}
    loop = PaperLoop(nominal=vehicle)  # ``vehicle``: tuning another vehicle (its own model and plant)
    h0 = loop.h_m
    dt = 0.01
    idx = PAPER_CHANNELS.index(spec.name)

    def plant_step(u: float) -> float:
        roll, pitch, yaw, h = loop.outputs()
        y = (roll, pitch, yaw, h - h0)
        ydot = (loop.rates[0], loop.rates[1], loop.rates[2], loop.h_dot)
        v = [0.0, 0.0, 0.0, 0.0]
        for i, ch in enumerate(PAPER_CHANNELS):
            if i == idx:
                v[i] = max(-spec.v_limit, min(spec.v_limit, u - k_v * ydot[i]))
            else:
                v[i] = hold[ch].update(-y[i], dt)
        loop.step(v[0], v[1], v[2], v[3], dt)
        out = loop.outputs()
        return out[idx] - (h0 if idx == 3 else 0.0)

    return relay_experiment(plant_step, dt, relay_fraction * spec.v_limit, duration_s)


# ----------------------------------------------------------------------------- sweeps, tables, CSV
# the runs themselves are flown by offboard.study (fqlsni compare and sweep)
SWEEPS = {
    "eta": ("eta", (0.01, 0.05, 0.1, 0.2, 0.5)),
    "sigma": ("sigma", (0.1, 0.3, 0.5, 0.7, 0.9)),
    "explore": ("explore_time_s", (0.0, 0.3, 0.7, 1.5, 3.0)),
}


METRICS = ("so", "settling_s", "rmse", "tv")
CSV_COLUMNS = ("scenario", "controller", "channel", "seed", "rmse", "so", "settling_s")


def write_metrics_csv(path, rows: list[dict], extra: tuple[str, ...] = ()) -> None:
    import csv

    cols = CSV_COLUMNS + tuple(extra)
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=cols, extrasaction="ignore")
        w.writeheader()
        for row in rows:
            w.writerow({k: (f"{row[k]:.6g}" if isinstance(row[k], float) else row[k]) for k in cols})


@dataclass(frozen=True)
class Stat:
    """Mean and sample standard deviation over seeds of the finite values; n_nan counts the rest."""

    mean: float
    std: float
    n: int
    n_nan: int

    def text(self, digits: int = 3) -> str:
        if self.n == 0:
            return "n/s"  # never settled (or diverged) in every seed
        s = f"{self.mean:.{digits}g}"
        if self.n > 1 and self.std > 1e-9 * max(abs(self.mean), 1e-12):
            s += f" ± {self.std:.2g}"
        if self.n_nan:
            s += f" ({self.n_nan} n/s)"
        return s


def aggregate(rows: list[dict]) -> dict[tuple[str, str, str, str], Stat]:
    """{(scenario, controller, channel, metric): Stat} over seeds."""
    groups: dict[tuple, list[float]] = {}
    for row in rows:
        for m in METRICS:
            groups.setdefault((row["scenario"], row["controller"], row["channel"], m), []).append(row[m])
    out = {}
    for key, vals in groups.items():
        a = np.asarray(vals, dtype=float)
        fin = a[np.isfinite(a)]
        out[key] = Stat(float(fin.mean()) if fin.size else math.nan,
                        float(fin.std(ddof=1)) if fin.size > 1 else 0.0, int(fin.size), int(a.size - fin.size))
    return out


PAPER_LABELS = {"fql-sni": "FQL-SNI", "fuzzy-sni": "Fuzzy-SNI", "sni": "SNI", "pid": "PID",
                "fql-stiffness": "FQL-stiffness"}
CHANNEL_UNITS = {"roll": "rad", "pitch": "rad", "yaw": "rad", "z": "m"}
METRIC_NAMES = {"so": "SO", "settling_s": "t_s", "rmse": "RMSE", "tv": "TV(U)"}
U_UNITS = {"z": "N", "roll": "N m", "pitch": "N m", "yaw": "N m"}


def markdown_tables(stats: dict, scenario_names, seeds: int, kinds=CONTROLLERS) -> str:
    """The comparison in the layout of the paper's Tables II/III, as Markdown."""
    out = []
    for name in scenario_names:
        out.append(f"**{name}** ({seeds} seed(s), mean ± sample std; n/s = never settled)\n")
        out.append("| channel | metric | " + " | ".join(PAPER_LABELS[c] for c in kinds) + " | units |")
        out.append("|---|---|" + "---:|" * len(kinds) + "---|")
        for ch in PAPER_CHANNELS:
            for m in METRICS:
                cells = [stats[(name, c, ch, m)].text() for c in kinds]
                unit = {"settling_s": "s", "tv": U_UNITS[ch]}.get(m, CHANNEL_UNITS[ch])
                out.append(f"| {ch} | {METRIC_NAMES[m]} | " + " | ".join(cells) + f" | {unit} |")
        out.append("")
    return "\n".join(out)
