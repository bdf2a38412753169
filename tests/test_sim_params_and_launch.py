"""PX4 parameter table rules, the launcher's lifecycle and the ``fqlsni sim`` command line."""

from __future__ import annotations

import math
import subprocess
import sys
import time

import pytest

from simulator.launch import FaultConfig, SimConfig, SimulatorError, free_udp_port, start_simulator
from simulator.px4_params import (MAV_PARAM_TYPE_INT32, MAV_PARAM_TYPE_REAL32, ParamError, ParamStore,
                                  build_specs, decode_value, encode_value)

pytestmark = pytest.mark.timeout(90)


def test_int_parameters_travel_bytewise_as_px4_sends_them():
    store = ParamStore(build_specs())
    spec = store.by_name["EKF2_EV_CTRL"]
    wire = encode_value(spec, 15)
    assert wire != 15.0  # the float field carries the int32's bytes
    assert decode_value(spec, wire, MAV_PARAM_TYPE_INT32) == 15
    assert decode_value(spec, 7.0, MAV_PARAM_TYPE_REAL32) == 7  # a plain float is accepted too
    fspec = store.by_name["COM_OF_LOSS_T"]
    assert encode_value(fspec, 1.25) == 1.25


@pytest.mark.parametrize("name,value", [
    ("COM_OF_LOSS_T", math.nan), ("COM_OF_LOSS_T", -1.0), ("COM_OBL_RC_ACT", 8), ("COM_OBL_RC_ACT", 1.5),
    ("MC_ROLL_P", math.inf), ("NOT_A_PARAM", 1.0), ("MPC_THR_HOVER", 0.95),
])
def test_bad_parameter_values_are_refused_and_the_old_value_kept(name, value):
    store = ParamStore(build_specs())
    before = dict(store.values)
    with pytest.raises(ParamError):
        store.set(name, value)
    assert store.values == before and store.version == 0


def test_px4_defaults_of_the_parameters_the_firmware_uses():
    store = ParamStore(build_specs(hover_thrust_norm=0.454))
    assert store["COM_OF_LOSS_T"] == 1.0 and store["COM_OBL_RC_ACT"] == 0
    assert store["EKF2_EV_CTRL"] == 15 and store["EKF2_HGT_REF"] == 3
    assert store["MC_ROLLRATE_P"] == 0.15 and store["MC_ROLL_P"] == 6.5
    assert store["MPC_THR_HOVER"] == 0.454
    assert len(store) == len({s.name for s in store.specs})


def test_start_and_stop_are_clean_and_report_stats():
    cfg = SimConfig(speed=5.0, offboard_port=free_udp_port(), vehicle_port=free_udp_port(), gcs_port=0,
                    pose_port=0)
    with start_simulator(cfg) as sim:
        assert sim.alive()
        assert sim.offboard_url == f"udpin://127.0.0.1:{cfg.offboard_port}"
        assert sim.vehicle_address == ("127.0.0.1", cfg.vehicle_port)
        time.sleep(0.5)
    assert sim.returncode == 0
    assert sim.stats is not None and sim.stats["sim_time_s"] > 0


def test_a_port_in_use_is_a_clear_startup_error():
    import socket
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        busy = s.getsockname()[1]
        cfg = SimConfig(offboard_port=free_udp_port(), vehicle_port=busy, gcs_port=0, pose_port=0,
                        ready_timeout_s=20.0)
        with pytest.raises(SimulatorError, match="did not come up"):
            start_simulator(cfg)


@pytest.mark.parametrize("bad", [dict(speed=0.0), dict(speed=math.nan), dict(wind="hurricane"),
                                 dict(sysid=0), dict(offboard_port=70000),
                                 dict(faults=FaultConfig(link_loss=2.0))])
def test_bad_sim_config_is_a_value_error(bad):
    with pytest.raises(ValueError):
        SimConfig(**bad).validate()


def test_cli_rejects_bad_options_with_a_message():
    r = subprocess.run([sys.executable, "-m", "simulator", "--speed", "-3", "--offboard-port",
                        str(free_udp_port()), "--vehicle-port", "0", "--gcs-port", "0", "--pose-port", "0"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "speed" in r.stderr
    r = subprocess.run([sys.executable, "-m", "simulator", "--param", "COM_OF_LOSS_T"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "NAME=VALUE" in r.stderr


def test_fqlsni_sim_parser_has_the_documented_options():
    from offboard.cli import build_parser
    args = build_parser().parse_args(["sim", "--speed", "3", "--wind", "both", "--uncertainty", "0.15",
                                      "--seed", "4", "--sysid", "2", "--own-position",
                                      "--fault-pose-rate-hz", "20", "--fault-link-loss", "0.1",
                                      "--param", "COM_OBL_RC_ACT=4", "--fault-no-heartbeat"])
    from simulator.__main__ import sim_config_from_args
    cfg = sim_config_from_args(args)
    assert (cfg.speed, cfg.wind, cfg.uncertainty, cfg.seed, cfg.sysid, cfg.own_position) == \
        (3.0, "both", 0.15, 4, 2, True)
    assert cfg.faults.pose_rate_hz == 20 and cfg.faults.link_loss == 0.1 and cfg.faults.no_heartbeat
    assert cfg.faults.param_overrides == {"COM_OBL_RC_ACT": 4.0}
    assert (cfg.offboard_port, cfg.vehicle_port, cfg.gcs_port, cfg.pose_port) == (14540, 14580, 14550, 14560)


def test_security_and_log_options_round_trip_through_the_cli_and_to_argv(tmp_path):
    from offboard.cli import build_parser
    from simulator.__main__ import sim_config_from_args, vehicle_config
    from sitl_bridge.signing import generate_key, write_key
    key, truth = tmp_path / "v.key", tmp_path / "truth.csv"
    write_key(key, generate_key())
    argv = ["--allow-sysid", "245", "--allow-sysid", "246", "--signing-key", str(key), "--truth-log", str(truth)]
    cfg = sim_config_from_args(build_parser().parse_args(["sim", *argv]))
    assert (cfg.allow_sysids, cfg.signing_key, cfg.truth_log) == ((245, 246), str(key), str(truth))
    assert all(a in cfg.to_argv() for a in argv)
    v = vehicle_config(cfg)
    assert (v.allow_sysids, v.signing_key, v.truth_log) == (frozenset({245, 246}), str(key), str(truth))
    assert vehicle_config(SimConfig()).allow_sysids is None  # default: anyone, as PX4
    key.chmod(0o644)
    with pytest.raises(ValueError, match="chmod 600"):
        cfg.validate()
    for bad in (dict(allow_sysids=(0,)), dict(allow_sysids=(256,)), dict(truth_log="/no/such/dir/t.csv"),
                dict(signing_key="/no/such/dir/k.key")):
        with pytest.raises(ValueError):
            SimConfig(**bad).validate()
