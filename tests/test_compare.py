"""The comparison harness and `fqlsni compare`, the factory and its gains file."""

import csv
import math

import numpy as np
import pytest

from offboard.cli import main
from offboard.compare import PaperLoop, make_wind_field, relay_on_plant, run_scenario, scenario_loop
from offboard.control import KINDS, ChannelController, make_channel_controller
from offboard.control.channels import ALL_CHANNELS, channel_specs
from offboard.control.gains import load_gains
from offboard.control.tuning import tune_pid_linear, tune_sni
from offboard.scenario import load_scenario


@pytest.mark.parametrize("kind", KINDS)
def test_every_controller_flies_the_nominal_scenario(kind):
    s = load_scenario("nominal").with_duration(6.0)
    r = run_scenario(s, kind, seed=0)
    assert not r.diverged
    assert r.metrics["roll"]["rmse"] < 0.05  # follows the 0.2 rad sine
    assert abs(r.ref["z"][-1] - r.meas["z"][-1]) < 0.02  # reached and holds 1.5 m
    assert abs(r.ref["yaw"][-1] - r.meas["yaw"][-1]) < 0.02
    for ch in ("roll", "pitch", "yaw", "z"):
        assert all(math.isfinite(r.metrics[ch][m]) for m in ("rmse", "so"))


def test_disturbed_loop_biases_only_the_true_plant():
    s = load_scenario("disturbed")
    loop = PaperLoop(bias_fraction=s.bias_fraction, wind=make_wind_field(s, 0))
    assert loop.plant.params.mass_kg == pytest.approx(1.15 * loop.fl.params.mass_kg)
    assert loop.plant.params.ixx_kg_m2 == pytest.approx(1.15 * loop.fl.params.ixx_kg_m2)
    assert loop.fl.params.mass_kg == pytest.approx(0.65)
    r = run_scenario(s.with_duration(8.0), "sni", seed=1)
    speed = np.linalg.norm(r.wind, axis=1)
    assert speed.max() <= 5.0 + 1e-9 and speed.max() > 2.0
    # without integral action the unmodelled 15 % mass leaves a height offset; the PID removes it
    sni_offset = abs(r.ref["z"][-1] - r.meas["z"][-1])
    pid = run_scenario(s.with_duration(8.0), "pid", seed=1)
    assert sni_offset > 0.01
    assert abs(pid.ref["z"][-1] - pid.meas["z"][-1]) < sni_offset


def test_runs_are_seeded():
    s = load_scenario("disturbed").with_duration(3.0)
    a, b, c = (run_scenario(s, "fql-sni", seed=k) for k in (4, 4, 5))
    assert np.array_equal(a.meas["roll"], b.meas["roll"])
    assert not np.array_equal(a.meas["roll"], c.meas["roll"])


def test_relay_on_the_plant_agrees_with_the_tuning_model():
    spec = channel_specs()["roll"]
    lin = tune_pid_linear(spec)
    plant = relay_on_plant(spec, lin.k_v, duration_s=15.0)
    # measured: roll Ku 297.9 (plant) vs 297.4 (model), Tu 0.360 s both
    assert plant.ku == pytest.approx(lin.relay.ku, rel=0.05)
    assert plant.tu_s == pytest.approx(lin.relay.tu_s, rel=0.05)


def test_factory_builds_every_kind_and_channel():
    for kind in KINDS:
        for ch in ALL_CHANNELS:
            c = make_channel_controller(kind, ch, seed=3)
            assert isinstance(c, ChannelController)
            v = c.update(0.1, 0.01)
            assert math.isfinite(v) and v > 0  # positive error pushes the output up
            assert c.update(math.nan, 0.01) == 0.0 and c.nonfinite_events == 1
            assert all(math.isfinite(x) for x in c.gains().values())
    with pytest.raises(ValueError, match="unknown controller kind"):
        make_channel_controller("lqr", "roll")
    with pytest.raises(ValueError, match="unknown channel"):
        make_channel_controller("sni", "wobble")


def test_broken_gains_file_is_a_clear_error(tmp_path):
    text = (load_gains.__globals__["DEFAULT_GAINS_PATH"]).read_text()
    bad = tmp_path / "gains.toml"
    bad.write_text(text.replace("[roll.sni]\ngamma = ", "[roll.sni]\ngamma = -"))
    with pytest.raises(ValueError, match=r"roll\.sni.*gamma"):
        make_channel_controller("sni", "roll", gains_path=bad)
    with pytest.raises(ValueError, match="not found"):
        make_channel_controller("sni", "roll", gains_path=tmp_path / "missing.toml")


def test_packaged_gains_are_what_the_tuning_produces():
    """gains.toml is generated: re-running the (deterministic) SNI tuning of two channels
    reproduces the committed numbers."""
    g = load_gains()
    specs = channel_specs()
    for ch in ("z", "yaw"):
        t = tune_sni(specs[ch])
        assert (t.gains.gamma, t.gains.tau_s, t.gains.kappa) == pytest.approx(
            (g[ch].sni.gamma, g[ch].sni.tau_s, g[ch].sni.kappa), rel=1e-9)


def test_compare_command_writes_csv_and_figures(tmp_path, capsys):
    out = tmp_path / "cmp"
    rc = main(["compare", "--scenario", "both", "--duration", "3", "--out", str(out), "--processes", "2"])
    assert rc == 0
    with open(out / "metrics.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert list(rows[0].keys()) == ["scenario", "controller", "channel", "seed", "rmse", "so", "settling_s", "tv",
                                    "gamma_final", "tau_final_s", "kappa_final", "projections", "guard_violations",
                                    "mean_abs_action", "fl_mass_ratio_final"]
    assert len(rows) == 2 * 5 * 4
    # the FL's mass: the paper's nominal one, except fql-stiffness's estimate (z row only)
    z_ratio = {(r["scenario"], r["controller"]): float(r["fl_mass_ratio_final"]) for r in rows if r["channel"] == "z"}
    assert all(v == 1.0 for (_, c), v in z_ratio.items() if c != "fql-stiffness")
    assert z_ratio[("disturbed", "fql-stiffness")] > 1.03  # the +15 % mass of the disturbed plant, 3 s in
    assert all(r["guard_violations"] in ("0", "0.0") for r in rows if r["controller"] != "pid")
    assert {r["controller"] for r in rows} == set(KINDS)
    for name in ("tracking_nominal", "controls_disturbed", "wind_disturbed", "membership", "rmse_windows_nominal"):
        assert (out / f"{name}.png").stat().st_size > 10_000
    text = capsys.readouterr().out
    assert "Table II layout" in text and "Table III layout" in text
    paired = (out / "paired.md").read_text()
    assert "Wilcoxon" in paired and "hit channels" in paired and "| rad |" in paired


def test_compare_sweep_and_bad_arguments(tmp_path, capsys):
    out = tmp_path / "sw"
    assert main(["compare", "--scenario", "nominal", "--duration", "2", "--out", str(out), "--sweep", "eta",
                 "--no-plots", "--processes", "1"]) == 0
    with open(out / "sweep_eta.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 5 * 4 and {r["param"] for r in rows} == {f"eta={v}" for v in (0.01, 0.05, 0.1, 0.2, 0.5)}
    assert main(["compare", "--scenario", "nowhere", "--out", str(out)]) == 2
    assert "cannot read scenario" in capsys.readouterr().out


def test_exact_fl_option_flies_and_bad_option_is_rejected():
    s = load_scenario("nominal").with_duration(4.0)
    r = run_scenario(s, "sni", fl="exact")
    assert not r.diverged and abs(r.ref["z"][-1] - r.meas["z"][-1]) < 0.02
    with pytest.raises(ValueError, match="feedback linearisation"):
        PaperLoop(fl="approximate")


def test_new_scenarios_fly_with_events_and_their_gains(tmp_path):
    """payload / motor-fault carry their events into the run; mistuned flies its own gains file;
    `--controllers` and `--stiffness` select the controllers and an ablation."""
    r = run_scenario(load_scenario("motor-fault").with_duration(10.5), "fql-stiffness", seed=0)
    assert [(pytest.approx(10.0, abs=1e-9), "rotor")] == [(t, e.kind) for t, e in r.events] and not r.diverged
    mis = load_scenario("mistuned").with_duration(1.0)
    r = run_scenario(mis, "sni")
    assert r.gains["roll"][0, 0] == pytest.approx(load_gains(mis.gains_path)["roll"].sni.gamma)
    assert r.gains["roll"][0, 0] != pytest.approx(load_gains()["roll"].sni.gamma)
    out = tmp_path / "abl"
    assert main(["compare", "--scenario", "nominal,payload", "--duration", "2", "--controllers", "sni,fql-stiffness",
                 "--stiffness", "adapt_kappa=false", "--no-plots", "--out", str(out), "--processes", "1"]) == 0
    with open(out / "metrics.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert {r["controller"] for r in rows} == {"sni", "fql-stiffness"}
    k0 = load_gains()["z"].sni.kappa
    assert all(float(r["kappa_final"]) == pytest.approx(k0, rel=1e-5) for r in rows if r["channel"] == "z")
    assert main(["compare", "--scenario", "nominal", "--stiffness", "bogus=1", "--out", str(out)]) == 2


def test_mistuned_heavy_plant_is_the_heavy_vehicle_and_the_controller_is_not_told():
    """The run's true plant carries the scenario's vehicle (mass, inertia, rotor lag in the
    integrator's parameters, hovering at its rotor speed); FL and mixer keep the paper's."""
    from simulator import _dynamics as dyn
    from simulator.params import PAPER_VEHICLE

    heavy = load_scenario("mistuned-heavy")
    loop = scenario_loop(heavy)
    p = loop.plant._p
    assert (p[dyn.P_M], p[dyn.P_IXX], p[dyn.P_IYY], p[dyn.P_IZZ], p[dyn.P_TAU]) == (0.845, 0.015, 0.015, 0.026, 0.04)
    assert loop.plant.motor_lag
    assert loop.rotor == pytest.approx([heavy.plant_vehicle.hover_rotor_speed_rad_s] * 4)
    assert loop.nominal == PAPER_VEHICLE and loop.fl.params == PAPER_VEHICLE
    assert scenario_loop(load_scenario("nominal")).plant._p[dyn.P_M] == PAPER_VEHICLE.mass_kg
    r = run_scenario(heavy.with_duration(1.0), "sni")  # the nominal FL under-thrusts: it sinks
    assert not r.diverged and r.meas["z"][-1] < 1.0 - 0.03
