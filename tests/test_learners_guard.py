"""Every learner under adversarial errors stays in the guard box of gains.toml with a
Hurwitz (and sampled, lagged: Schur-stable) closed loop at every step; every box keeps its
channel's phase-margin floor; `fql-stiffness` flies `square` through the MAVLink path with
its adapted gains in flight.csv and tracks it as well as the fixed SNI."""

import csv
import itertools
import json
import math

import numpy as np
import pytest

from offboard.cli import main
from offboard.control import make_channel_controller
from offboard.control.channels import channel_specs
from offboard.control.fql_stiffness import StiffnessConfig, firing, prior_table
from offboard.control.gains import load_gains
from offboard.control.guard_box import box_min_phase_margin, guard_box, phase_margin_floor_deg
from offboard.control.ni_check import closed_loop_hurwitz
from offboard.control.sni import SNIGains
from offboard.control.tuning import closed_loop_radius, sni_margins

LEARNERS = ("fql-sni", "fuzzy-sni", "fql-stiffness")


def adversarial_errors(n_each: int = 300):
    """NaN and inf, +-1e9, alternating signs at growing amplitude, a stuck sensor, and a slow
    huge ramp, each for n_each periods, interleaved with ordinary errors."""
    rng = np.random.default_rng(7)
    seq = []
    seq += [math.nan, math.inf, -math.inf] * (n_each // 3)
    seq += [1e9, -1e9] * (n_each // 2)
    seq += [(-1) ** k * 10.0 ** (k % 12 - 3) for k in range(n_each)]
    seq += [0.37] * n_each  # a sensor stuck at an offset
    seq += list(rng.normal(0.0, 0.05, n_each))
    seq += [1e300 * (k % 2) for k in range(n_each)]  # finite but enormous
    seq += list(np.linspace(0.0, 1e6, n_each))
    return seq


@pytest.mark.parametrize("kind", LEARNERS)
@pytest.mark.parametrize("channel", ("roll", "z", "x"))
def test_adversarial_errors_never_leave_the_box_and_keep_the_loop_stable(kind, channel):
    table = load_gains()[channel]
    spec = channel_specs()[channel]
    guard = table.guard
    c = make_channel_controller(kind, channel, seed=3)
    radius_cache = {}
    for e in adversarial_errors():
        v = c.update(e, 0.01)
        assert math.isfinite(v) and abs(v) <= table.v_limit
        g = c.gains()
        gamma, tau, beta = g["gamma"], g["tau_s"], g["beta"]
        assert guard.contains(gamma, tau, beta), (e, g)
        assert closed_loop_hurwitz(gamma, tau, beta)
        key = (round(gamma, 6), round(tau, 9), round(beta - gamma, 6))
        if key not in radius_cache:  # the sampled, lagged loop of the tuning model at these gains
            radius_cache[key] = closed_loop_radius(SNIGains(gamma, tau, beta - gamma), spec)
        assert radius_cache[key] < 1.0, (g, radius_cache[key])
    assert c.nonfinite_events >= 300
    if kind == "fql-stiffness":  # it walks its gains into the box edges: there it is projected
        assert c.sni.projections > 0


def test_every_declared_box_keeps_its_phase_margin_floor():
    """On a grid over each box (finer than the tuning's), the SNI law keeps the phase margin
    gains.toml declares for the channel, on its sampled tuning (identified) loop: 30 deg for
    the channels tuned to 45 deg, the tuned margin - 15 deg for the others."""
    specs = channel_specs()
    for ch, t in load_gains().items():
        gd, spec = t.guard, specs[ch]
        floor = phase_margin_floor_deg(spec, sni_margins(t.sni, spec).phase_margin_deg)
        assert t.guard_pm_floor_deg == pytest.approx(floor, abs=1e-6), ch
        if spec.min_phase_margin_deg > 0:
            assert floor == pytest.approx(30.0), ch
        pm, at = box_min_phase_margin((gd.gamma_min, gd.gamma_max), (gd.tau_min_s, gd.tau_max_s),
                                      (gd.kappa_min, gd.kappa_max), spec, grid=(9, 5, 17))
        assert pm >= floor, (ch, pm, floor, at)


@pytest.mark.parametrize("channel", ("roll", "x", "yaw_rate_mode"))
def test_the_declared_box_is_the_one_the_tuning_code_writes(channel):
    t, spec = load_gains()[channel], channel_specs()[channel]
    box = guard_box(t.sni, spec, sni_margins(t.sni, spec).phase_margin_deg)
    gd = t.guard
    got = (gd.gamma_min, gd.gamma_max, gd.tau_min_s, gd.tau_max_s, gd.kappa_min, gd.kappa_max)
    want = tuple(box[k] for k in ("gamma_min", "gamma_max", "tau_min_s", "tau_max_s", "kappa_min", "kappa_max"))
    assert got == pytest.approx(want, rel=1e-9)
    assert t.guard_pm_floor_deg == pytest.approx(box["phase_margin_floor_deg"], rel=1e-9)


def test_every_corner_of_every_declared_box_is_stable():
    """The box gains.toml declares (the one bound on every learner) is stable at all 8 corners."""
    specs = channel_specs()
    for ch, t in load_gains().items():
        gd = t.guard
        assert math.isfinite(gd.kappa_max) and gd.kappa_max >= 1.25 * t.sni.kappa
        for g, tau, k in itertools.product((gd.gamma_min, gd.gamma_max), (gd.tau_min_s, gd.tau_max_s),
                                           (gd.kappa_min, gd.kappa_max)):
            assert closed_loop_radius(SNIGains(g, tau, k), specs[ch]) < 1.0, ch


def test_rule_base_and_prior():
    assert sum(firing(0.4, 1.7)) == pytest.approx(1.0)
    assert firing(0.0, 0.0)[0] == 1.0 and firing(5.0, 5.0)[8] == 1.0
    q = prior_table(0.3)
    assert q[3 * 2 + 0][2] == 0.3 and q[3 * 1 + 1][2] == 0.3  # offset, quiet: raise
    assert q[0][1] == 0.3 and q[3 * 2 + 2][1] == 0.3  # quiet or moving a lot: hold
    with pytest.raises(ValueError, match="window_s"):
        StiffnessConfig(window_s=0.0)


def test_stiffness_learner_raises_kappa_under_a_steady_load_only():
    """A channel with a persistent 3 e_n offset: kappa walks up to the box; with no error it stays."""
    c = make_channel_controller("fql-stiffness", "z", seed=1)
    gd = c.guard
    for _ in range(300):
        c.update(0.075, 0.01)  # 7.5 cm steady offset (e_n = 2.5 cm)
    assert c.gains()["kappa"] == pytest.approx(gd.kappa_max)
    quiet = make_channel_controller("fql-stiffness", "z", seed=1, stiffness=StiffnessConfig(epsilon=0.0))
    k0 = quiet.gains()["kappa"]
    for _ in range(300):
        quiet.update(0.0, 0.01)
    assert quiet.gains()["kappa"] == k0


@pytest.mark.timeout(90)
def test_fly_square_with_fql_stiffness_records_its_gains(tmp_path):
    rc = main(["fly", "square", "--controller", "fql-stiffness", "--speed", "3", "--track-scale", "0.3",
               "--no-live", "--no-plots", "--log", str(tmp_path)])
    s = json.loads((tmp_path / "summary.json").read_text())
    assert rc == 0 and s["status"] == "completed" and s["controller"] == "fql-stiffness"
    with open(tmp_path / "flight.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    for ch in ("x", "y", "h"):
        for k in ("gamma", "kappa", "a_kappa"):
            assert f"gain_{ch}_{k}" in rows[0]
    kappa = np.array([float(r["gain_x_kappa"]) for r in rows if r["gain_x_kappa"] not in ("", "nan")])
    gd = load_gains()["x"].guard
    # the CSV holds 6 significant digits
    assert kappa.size > 100 and np.all((kappa >= gd.kappa_min * (1 - 1e-5)) & (kappa <= gd.kappa_max * (1 + 1e-5)))
    assert kappa.max() > kappa[0]  # it adapted
    # tracking: the fixed SNI flies this mission (seed 0, x3, track scale 0.3) at x RMSE
    # 0.005 m, y 0.001 m (docs/results.md); the learner must stay within 2x of the larger,
    # and never leave the reference by more than 5 cm (the defect was an 0.8 m overshoot)
    for ch in ("x", "y"):
        assert s["metrics"][ch]["rmse"] < 0.010, (ch, s["metrics"][ch])
        err = np.array([float(r[ch]) - float(r[f"ref_{ch}"]) for r in rows
                        if r["phase"] not in ("takeoff", "land") and r[ch] not in ("", "nan")])
        assert err.size > 100 and np.max(np.abs(err)) < 0.05, (ch, np.max(np.abs(err)))
