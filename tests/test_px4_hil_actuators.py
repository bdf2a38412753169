"""HIL_ACTUATOR_CONTROLS -> our rotors, motor by motor; the airframe file PX4 allocates with."""

from __future__ import annotations

import math
import os

os.environ.setdefault("MAVLINK20", "1")
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

from simulator.hil.actuators import PX4_TO_ROTOR, ActuatorMap  # noqa: E402
from simulator.hil.airframe import AIRFRAME_FILE, MOCAP_EKF2_FILE, airframe_params, load_params, parse_params  # noqa: E402
from simulator.mixer import Mixer  # noqa: E402
from simulator.params import PAPER_VEHICLE  # noqa: E402

V = PAPER_VEHICLE
ARMED = mavlink2.MAV_MODE_FLAG_SAFETY_ARMED | mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED


def wire(controls, mode=ARMED, t_usec=4000):
    """A HIL_ACTUATOR_CONTROLS as PX4 sends it, through real bytes."""
    tx = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    c = list(controls) + [0.0] * (16 - len(controls))
    return mavlink2.MAVLink(None).parse_buffer(tx.hil_actuator_controls_encode(t_usec, c, mode, 1).pack(tx))[0]


def px4_effectiveness(params: dict, ch: int) -> np.ndarray:
    """PX4's column for motor output ch at 1 (ActuatorEffectivenessRotors): thrust N, torque N m (FRD)."""
    ct, km = params[f"CA_ROTOR{ch}_CT"], params[f"CA_ROTOR{ch}_KM"]
    pos = np.array([params[f"CA_ROTOR{ch}_PX"], params[f"CA_ROTOR{ch}_PY"], 0.0])
    axis = np.array([0.0, 0.0, -1.0])
    moment = ct * np.cross(pos, axis) - ct * km * axis
    return np.array([ct, *moment])


@pytest.mark.parametrize("ch", range(4))
def test_each_px4_motor_drives_its_rotor_with_px4s_effect(ch):
    amap = ActuatorMap(V)
    controls = [0.0] * 4
    controls[ch] = 1.0
    cmd = amap.command(wire(controls))
    rotor = PX4_TO_ROTOR[ch]
    expected = np.zeros(4)
    expected[rotor - 1] = V.rotor_speed_max_rad_s
    assert cmd.armed and cmd.lockstep and cmd.time_usec == 4000
    assert cmd.rotor_speed_rad_s == pytest.approx(expected)
    # what our plant makes of that rotor (simulator.mixer) is what PX4's allocation assumes
    ours = Mixer(V).wrench_of(cmd.rotor_speed_rad_s)  # [thrust N, roll, pitch, yaw N m]
    px4 = px4_effectiveness(load_params(AIRFRAME_FILE), ch)
    assert ours == pytest.approx(px4, rel=1e-4, abs=1e-6)


def test_motor_order_is_px4_quad_plus():
    # PX4 motor 1 right, 2 left, 3 front, 4 back = our rotors 4 (right), 2 (left), 3 (front), 1 (back)
    assert PX4_TO_ROTOR == (4, 2, 3, 1)
    p = load_params(AIRFRAME_FILE)
    positions = [(p[f"CA_ROTOR{i}_PX"], p[f"CA_ROTOR{i}_PY"]) for i in range(4)]
    assert positions == [(0.0, 0.23), (0.0, -0.23), (0.23, 0.0), (-0.23, 0.0)]
    assert [p[f"PWM_MAIN_FUNC{i + 1}"] for i in range(4)] == [101, 102, 103, 104]


def test_output_range_is_thrust_fraction():
    amap = ActuatorMap(V)
    w = amap.command(wire([0.25, 0.0, 1.0, 0.5])).rotor_speed_rad_s
    t_max = V.kf_n_s2 * V.rotor_speed_max_rad_s ** 2
    thrust = V.kf_n_s2 * w ** 2
    assert thrust[PX4_TO_ROTOR[0] - 1] == pytest.approx(0.25 * t_max)  # THR_MDL_FAC 0: linear
    assert thrust[PX4_TO_ROTOR[3] - 1] == pytest.approx(0.5 * t_max)
    hover = [V.hover_thrust_norm] * 4
    assert Mixer(V).wrench_of(amap.rotor_speeds(hover))[0] == pytest.approx(V.weight_n)


def test_disarmed_nonfinite_and_out_of_range():
    amap = ActuatorMap(V)
    assert not amap.command(wire([1, 1, 1, 1], mode=mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)).armed
    assert amap.command(wire([1, 1, 1, 1], mode=0)).rotor_speed_rad_s == pytest.approx(np.zeros(4))
    w = amap.command(wire([math.nan, 2.0, -1.0, math.inf])).rotor_speed_rad_s
    assert w[PX4_TO_ROTOR[0] - 1] == 0.0 and w[PX4_TO_ROTOR[3] - 1] == 0.0  # non-finite: rotor stops
    assert w[PX4_TO_ROTOR[1] - 1] == V.rotor_speed_max_rad_s and w[PX4_TO_ROTOR[2] - 1] == 0.0  # clipped
    assert amap.nonfinite == 2


def test_shipped_airframe_file_is_derived_from_the_vehicle():
    shipped = load_params(AIRFRAME_FILE)
    derived = airframe_params(V)
    assert shipped.keys() == derived.keys()
    for k, v in derived.items():
        assert shipped[k] == pytest.approx(v, abs=1e-6), k
    assert shipped["CA_ROTOR0_KM"] == pytest.approx(-V.km_n_m_s2 / V.kf_n_s2, abs=1e-6)  # clockwise
    assert shipped["MPC_THR_HOVER"] == pytest.approx(V.hover_thrust_norm, abs=5e-4)
    assert isinstance(shipped["CA_ROTOR_COUNT"], int) and isinstance(shipped["CA_ROTOR0_PX"], float)
    ekf2 = load_params(MOCAP_EKF2_FILE)
    assert ekf2["EKF2_EV_CTRL"] == 15 and ekf2["EKF2_HGT_REF"] == 3


def test_param_file_errors_name_the_line():
    assert parse_params("# c\nparam set-default A_B 1\n\nparam set X 2.5e-3 # note\n") == {"A_B": 1, "X": 0.0025}
    with pytest.raises(ValueError, match="f:2"):
        parse_params("param set A 1\nset A 1\n", "f")
    with pytest.raises(ValueError, match="not a number"):
        parse_params("param set A one\n")
    with pytest.raises(ValueError, match="16 characters"):
        parse_params("param set ABCDEFGHIJKLMNOPQ 1\n")
