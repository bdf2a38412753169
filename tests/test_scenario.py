"""Scenario files: the packaged ones load, references have the documented shapes, broken
files give errors that name the file and the key."""

import numpy as np
import pytest

from offboard.scenario import SCENARIO_DIR, load_scenario, parse_scenario

GOOD = {
    "scenario": {"name": "t", "duration_s": 10.0},
    "reference": {
        "roll": {"kind": "sine", "amplitude": 0.2, "period_s": 4.0},
        "pitch": {"kind": "square", "amplitude": 0.1, "period_s": 2.0, "start_s": 1.0, "cycles": 2},
        "yaw": {"kind": "step", "amplitude": 0.5, "start_s": 1.0},
        "z": {"kind": "step", "initial": 1.0, "amplitude": 0.5, "start_s": 1.0},
    },
}


def _copy():
    import copy
    return copy.deepcopy(GOOD)


def test_packaged_scenarios_load_and_differ_only_in_disturbance():
    nom, dist = load_scenario("nominal"), load_scenario("disturbed")
    assert nom.bias_fraction == 0.0 and nom.wind is None
    assert dist.bias_fraction == pytest.approx(0.15)
    assert dist.wind is not None and dist.wind.dryden is not None and dist.wind.gust is not None
    assert dist.wind.max_speed_m_s == pytest.approx(5.0)
    assert nom.references == dist.references
    assert load_scenario(SCENARIO_DIR / "nominal.toml") == nom


def test_reference_shapes():
    s = parse_scenario(_copy())
    t = np.arange(0, 10, 0.01)
    roll, pitch = s.references["roll"].values(t), s.references["pitch"].values(t)
    yaw, z = s.references["yaw"].values(t), s.references["z"].values(t)
    assert roll[100] == pytest.approx(0.2)  # sin(2 pi * 1/4)
    assert np.all(pitch[t < 1.0] == 0.0) and np.all(pitch[(t >= 5.0)] == 0.0)
    assert set(np.round(pitch[(t > 1.0) & (t < 5.0)], 9)) == {0.1, -0.1}
    assert np.all(yaw[t < 1.0] == 0.0) and np.all(yaw[t >= 1.0] == 0.5)
    assert z[0] == 1.0 and z[-1] == 1.5  # altitude held at 1.5 m after 1 s
    assert s.references["pitch"].settle_from_s == 5.0 and s.references["z"].settle_from_s == 1.0


def test_square_wave_edges_fall_on_the_half_periods():
    """sign(sin(pi)) is a rounding question; the edges must not slip by one sample."""
    s = load_scenario("nominal")
    t = np.arange(2000) * 0.01
    r = s.references["pitch"].values(t)
    edges = t[np.flatnonzero(np.diff(r) != 0) + 1]
    np.testing.assert_allclose(edges, [1.0, 4.0, 7.0, 10.0, 13.0], atol=1e-9)
    half = (t >= 1.0) & (t < 4.0)
    assert np.all(r[half] == 0.2) and np.all(r[(t >= 4.0) & (t < 7.0)] == -0.2)


@pytest.mark.parametrize("mutate, words", [
    (lambda d: d["reference"]["roll"].update(kind="triangle"), ["reference.roll", "kind"]),
    (lambda d: d["reference"].pop("z"), ["reference.z"]),
    (lambda d: d["reference"]["yaw"].update(amplitude=float("nan")), ["reference.yaw", "amplitude"]),
    (lambda d: d["scenario"].update(duration_s=-1.0), ["duration_s", "> 0"]),
    (lambda d: d["scenario"].update(speed=3), ["unknown key", "speed"]),
    (lambda d: d["reference"]["pitch"].update(cycles=1.5), ["cycles"]),
    (lambda d: d.update(disturbance={"bias_fraction": -0.95}), ["bias_fraction"]),
    (lambda d: d.update(disturbance={"gust": {"length_m": 0.0}}), ["length_m"]),
    (lambda d: d.update(disturbance={"wind": {"steady_ned_m_s": [1.0, 2.0]}}), ["steady_ned_m_s"]),
    (lambda d: d.update(disturbance={"gust": 3}), ["gust", "must be a table"]),
    (lambda d: d.update(disturbance={"wind": "strong"}), ["wind", "must be a table"]),
    (lambda d: d["scenario"].update(duration_s=0.001), ["duration_s", "one control period"]),
    (lambda d: d["scenario"].update(physics_rate_hz=1e12), ["physics_rate_hz"]),
])
def test_broken_documents_name_the_problem(mutate, words):
    d = _copy()
    mutate(d)
    with pytest.raises(ValueError) as exc:
        parse_scenario(d, "my.toml")
    msg = str(exc.value)
    for w in words:
        assert w in msg


def test_broken_file_and_unknown_name(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[scenario\nname = 1")
    with pytest.raises(ValueError, match="not valid TOML"):
        load_scenario(bad)
    with pytest.raises(ValueError, match="packaged scenarios: disturbed, mistuned, mistuned-heavy, motor-fault, "
                                         "nominal, payload, turbulence"):
        load_scenario("no-such-scenario")


def test_duration_override():
    s = load_scenario("nominal").with_duration(3.0)
    assert s.duration_s == 3.0
    with pytest.raises(ValueError):
        s.with_duration(0.0)
    with pytest.raises(ValueError, match="one control period"):
        s.with_duration(0.001)


# ----------------------------------------------------------------------------- issue 13 scenarios
def test_new_scenarios_load_with_their_disturbances():
    from simulator.events import PlantEvent

    pay, mot, mis, tur = (load_scenario(n) for n in ("payload", "motor-fault", "mistuned", "turbulence"))
    nom = load_scenario("nominal")
    for s in (pay, mot, mis, tur):
        assert s.references == nom.references and s.duration_s == 20.0
    assert pay.events == (PlantEvent(8.0, "payload", mass_fraction=0.4, offset_frd_m=(0.0, 0.0, 0.15)),
                          PlantEvent(14.0, "payload", mass_fraction=0.0))
    assert mot.events == (PlantEvent(10.0, "rotor", rotor=1, efficiency=0.75),)
    assert mis.gains_path is not None and mis.gains_path.endswith("mistuned/gains.toml") and not mis.events
    assert tur.bias_fraction == pytest.approx(0.15) and tur.wind.max_speed_m_s == pytest.approx(10.0)
    assert tur.wind.dryden.wind_speed_20ft_m_s == pytest.approx(15.0)
    assert np.linalg.norm(tur.wind.gust.amplitude_ned_m_s) == pytest.approx(5.0)


def test_mistuned_heavy_flies_the_packaged_gains_on_the_heavy_vehicle():
    heavy, nom = load_scenario("mistuned-heavy"), load_scenario("nominal")
    assert heavy.references == nom.references and heavy.duration_s == 20.0
    assert heavy.gains_path is None and not heavy.events and heavy.wind is None and heavy.bias_fraction == 0.0
    assert heavy.vehicle_path.endswith("mistuned/vehicle.toml")
    v = heavy.plant_vehicle
    assert (v.mass_kg, v.ixx_kg_m2, v.iyy_kg_m2, v.izz_kg_m2, v.motor_tau_s) == (0.845, 0.015, 0.015, 0.026, 0.04)
    assert nom.vehicle_path is None and nom.plant_vehicle is None


@pytest.mark.parametrize("value, words", [
    (3, "'vehicle' must be a file name"),
    ("", "'vehicle' must be a file name"),
    ("no-such-vehicle.toml", "'vehicle': vehicle file .* not found"),
    ("bad_vehicle.toml", r"\[scenario\]: 'vehicle': .*unknown vehicle key 'wingspan_m'"),
    ("weak_vehicle.toml", r"\[scenario\]: 'vehicle': .*does not lift the weight"),
])
def test_broken_vehicle_key_is_named(tmp_path, value, words):
    (tmp_path / "bad_vehicle.toml").write_text("[vehicle]\nwingspan_m = 1.0\n")
    (tmp_path / "weak_vehicle.toml").write_text("[vehicle]\nmass_kg = 2.0\n")
    doc = _copy()
    doc["scenario"]["vehicle"] = value
    with pytest.raises(ValueError, match=words):
        parse_scenario(doc, str(tmp_path / "x.toml"))


@pytest.mark.parametrize("event, words", [
    ({"t_s": 1.0, "kind": "payload"}, "mass_fraction"),
    ({"t_s": 1.0, "kind": "rotor", "rotor": 5, "efficiency": 0.7}, "rotor must be 1..4"),
    ({"t_s": 1.0, "kind": "rotor", "rotor": 1, "efficiency": 0.7, "mass_fraction": 1}, "unknown key"),
    ({"t_s": -1.0, "kind": "payload", "mass_fraction": 0.1}, "t_s"),
    ({"t_s": 1.0, "kind": "teleport"}, "kind"),
])
def test_broken_events_name_the_problem(event, words):
    doc = _copy()
    doc["event"] = [event]
    with pytest.raises(ValueError, match=words):
        parse_scenario(doc, "x.toml")


def _fly_events(scenario, until_s):
    from offboard.compare import PaperLoop

    loop = PaperLoop(events=scenario.events)
    seen = []
    while loop.t_s < until_s - 1e-9:
        before = (loop.plant.params.mass_kg, loop.plant.params.ixx_kg_m2, loop.plant.rotor_efficiency)
        loop.step(0.0, 0.0, 0.0, 0.0, scenario.dt_s)
        after = (loop.plant.params.mass_kg, loop.plant.params.ixx_kg_m2, loop.plant.rotor_efficiency)
        if after != before:
            seen.append((round(loop.t_s - scenario.dt_s, 6), after))
    return loop, seen


def test_payload_event_changes_mass_and_inertia_at_its_time():
    loop, seen = _fly_events(load_scenario("payload"), 14.05)
    m0, ixx0 = 0.65, 7.5e-3
    m_p = 0.4 * m0
    # the step that starts at 8.00 s and the one at 14.00 s (the control grid holds both times)
    assert [t for t, _ in seen] == [8.0, 14.0]
    assert seen[0][1][0] == pytest.approx(m0 + m_p) and seen[0][1][1] == pytest.approx(ixx0 + m_p * 0.15 ** 2)
    assert seen[1][1][0] == pytest.approx(m0) and seen[1][1][1] == pytest.approx(ixx0)
    assert loop.plant.params.izz_kg_m2 == pytest.approx(1.3e-2)


def test_rotor_event_degrades_one_rotor_in_the_plant_state():
    loop, seen = _fly_events(load_scenario("motor-fault"), 10.05)
    assert seen == [(10.0, (0.65, 7.5e-3, (0.75, 1.0, 1.0, 1.0)))]
    assert loop.plant._p[-4:].tolist() == [0.75, 1.0, 1.0, 1.0]  # what the numba kernel reads
    # rotor 1 (back) now lifts less: the same equal rotor speeds pitch the vehicle nose-up (+y FRD)
    dx = loop.plant.derivative(loop.plant.state, np.full(4, 300.0))
    assert dx[11] > 1.0  # rad/s^2 about +y FRD
