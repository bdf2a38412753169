"""The FL's mass estimate of fql-stiffness in `fqlsni compare` (offboard.control.hover_model)."""

import math

import pytest

from offboard.agent.hover import HoverConfig
from offboard.compare import run_scenario, scenario_loop, uses_hover_model
from offboard.control.fql_stiffness import StiffnessConfig
from offboard.control.hover_model import HoverModel
from offboard.scenario import load_scenario
from simulator.params import PAPER_VEHICLE

G = PAPER_VEHICLE.g_m_s2
M = PAPER_VEHICLE.mass_kg


def test_estimate_converges_to_the_true_mass_from_the_vertical_balance():
    """A plant 1.3 x heavier than the model, hovering on a thrust that accelerates it as
    physics says: the estimate goes to 1.3 m_nom within a few tau_s."""
    hm = HoverModel(PAPER_VEHICLE, HoverConfig(tau_s=0.5))
    for _ in range(500):  # 5 s at 100 Hz
        thrust_n = 1.1 * M * G
        acc_up = thrust_n * math.cos(0.05) ** 2 / (1.3 * M) - G  # the true plant's answer: it sinks
        hm.update(thrust_n, 0.05, -0.05, acc_up, 0.01, saturated=False)
    assert hm.mass_kg == pytest.approx(1.3 * M, rel=2e-3)


def test_estimate_is_frozen_while_the_mixer_saturates_and_bounded():
    hm = HoverModel(PAPER_VEHICLE)
    for _ in range(300):
        hm.update(0.5 * M * G, 0.0, 0.0, -9.0, 0.01, saturated=True)
    assert hm.mass_kg == M and hm.estimator.updates == 0
    for _ in range(3000):  # a measurement far beyond the bound: 35 % at most (HoverConfig.max_change)
        hm.update(2.0 * M * G, 0.0, 0.0, -5.0, 0.01, saturated=False)
    assert hm.mass_kg == pytest.approx(1.35 * M)


def test_thrust_budget_is_the_declared_one_in_newtons():
    """With m_hat > m_nom, the largest v_z asks the FL for exactly m_nom (g + v_limit)."""
    hm = HoverModel(PAPER_VEHICLE, v_limit_m_s2=5.886)
    hm.estimator.value = 0.5 * 1.3  # m_hat = 1.3 m_nom
    v = hm.limit_v_z(5.886)
    assert hm.mass_kg * (G + v) == pytest.approx(M * (G + 5.886))
    assert hm.limit_v_z(-1.0) == -1.0 and hm.capped == 1
    assert HoverModel(PAPER_VEHICLE).limit_v_z(1e6) == 1e6  # no declared limit, no cap


def test_only_fql_stiffness_estimates_and_its_switch_turns_it_off():
    assert uses_hover_model("fql-stiffness", None)
    assert not uses_hover_model("fql-stiffness", StiffnessConfig(adapt_hover=False))
    assert not any(uses_hover_model(k, None) for k in ("sni", "fql-sni", "fuzzy-sni", "pid"))
    assert scenario_loop(load_scenario("nominal")).hover is None


def test_heavy_plant_estimate_in_the_loop_and_what_it_buys():
    """mistuned-heavy (true mass 1.3 m_nom): the estimate reaches the true mass, the fixed
    SNI with it tracks z better than without, and the paper's kinds keep the nominal mass."""
    sc = load_scenario("mistuned-heavy").with_duration(6.0)
    fixed = run_scenario(sc, "sni")
    est = run_scenario(sc, "sni", hover_model=True)
    learner = run_scenario(sc, "fql-stiffness")
    off = run_scenario(sc, "fql-stiffness", stiffness=StiffnessConfig(adapt_hover=False))
    assert fixed.diagnostics["z"]["fl_mass_ratio_final"] == 1.0
    assert off.diagnostics["z"]["fl_mass_ratio_final"] == 1.0
    assert est.diagnostics["z"]["fl_mass_ratio_final"] == pytest.approx(1.3, abs=0.02)  # drag: 1.289 at 6 s
    assert learner.diagnostics["z"]["fl_mass_ratio_final"] == pytest.approx(1.3, abs=0.02)
    assert est.metrics["z"]["rmse"] < 0.9 * fixed.metrics["z"]["rmse"]  # 6 s: -14 % (20 s: -28 %)
    offset = {k: abs(r.ref["z"][-1] - r.meas["z"][-1]) for k, r in (("fixed", fixed), ("est", est))}
    assert offset["fixed"] > 0.05 and offset["est"] < 0.2 * offset["fixed"]  # 0.3 g / kappa, then ~0
    assert learner.metrics["z"]["rmse"] < off.metrics["z"]["rmse"]
    assert all(math.isfinite(r.metrics["z"]["rmse"]) and not r.diverged for r in (fixed, est, learner, off))
