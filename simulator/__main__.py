"""``python -m simulator``: run the MAVLink simulator in this process until Ctrl-C.

The same options serve ``fqlsni sim`` (``offboard.commands.sim``). Module-level imports stay
light so that building the CLI parser is cheap; the vehicle is imported in ``run``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import sys


def _param_pair(text: str) -> tuple[str, float]:
    name, sep, value = text.partition("=")
    if not sep or not name.strip():
        raise argparse.ArgumentTypeError(f"expected NAME=VALUE, got {text!r}")
    try:
        v = float(value)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"{name}: value {value!r} is not a number") from exc
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"{name}: value must be finite")
    return name.strip().upper(), v


def _sysid(text: str) -> int:
    try:
        v = int(text, 0)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a MAVLink system id 1..255, got {text!r}") from None
    if not 1 <= v <= 255:
        raise argparse.ArgumentTypeError(f"a MAVLink system id is 1..255, got {v}")
    return v


def _event(text: str):
    from simulator.events import parse_event_text
    try:
        return parse_event_text(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The simulator's options (shared by ``python -m simulator`` and ``fqlsni sim``)."""
    p.add_argument("--speed", type=float, default=1.0, help="simulated time per wall time (K x real time)")
    p.add_argument("--wind", default="none", choices=("none", "dryden", "gust", "both", "steady", "all"))
    p.add_argument("--uncertainty", type=float, default=0.0,
                   help="bias on mass and inertias of the true plant, e.g. 0.15")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--sysid", type=int, default=1, help="MAVLink system id of the vehicle")
    p.add_argument("--own-position", action="store_true",
                   help="the vehicle estimates its own position (no pose forwarding needed)")
    p.add_argument("--vehicle", default=None, help="TOML file with vehicle parameters")
    p.add_argument("--preflight-s", type=float, default=None, metavar="S",
                   help="boot: arming refused (PX4's 'Resolve system health failures first'), no attitude "
                        "telemetry until shortly before, for S simulated seconds (default 36.5, PX4 v1.15.4 "
                        "SIH as measured; the built-in simulator of `fqlsni fly` uses 3)")
    p.add_argument("--event", action="append", type=_event, default=[], metavar="T:KIND[:K=V,...]",
                   help="timed plant event at T s simulated time since boot (repeatable; simulator.events), "
                        "e.g. 10:rotor:rotor=1,efficiency=0.75 or 8:payload:mass_fraction=0.4")
    g = p.add_argument_group("ports (PX4 SITL layout by default, loopback only)")
    g.add_argument("--host", default="127.0.0.1", help="address of the clients")
    g.add_argument("--bind", default="127.0.0.1", help="address the vehicle binds (0.0.0.0 to expose)")
    g.add_argument("--offboard-port", type=int, default=14540, help="offboard-API client port")
    g.add_argument("--vehicle-port", type=int, default=14580, help="the vehicle's own offboard-link port")
    g.add_argument("--gcs-port", type=int, default=14550, help="ground station port (0: no GCS link)")
    g.add_argument("--gcs-local-port", type=int, default=0, help="vehicle's GCS-link port (0: any)")
    g.add_argument("--pose-port", type=int, default=14560, help="mocap stream destination (0: none)")
    g.add_argument("--pose-noise-m", type=float, default=3e-4, help="mocap position noise std, m")
    g.add_argument("--pose-noise-deg", type=float, default=0.15, help="mocap attitude noise std, deg")
    s = p.add_argument_group("security and logs")
    s.add_argument("--allow-sysid", action="append", type=_sysid, default=[], metavar="N",
                   help="only system N may send to the vehicle (repeatable; default: anyone, as PX4)")
    s.add_argument("--signing-key", default=None, metavar="FILE",
                   help="MAVLink 2 signing key file (64 hex characters, mode 0600; PX4's SD-card key): "
                        "with a key every frame is signed and unsigned input rejected; missing or all-zero: "
                        "no signing until SETUP_SIGNING stores a key there")
    s.add_argument("--truth-log", default=None, metavar="FILE",
                   help="write the plant's true state to FILE (CSV, 50 Hz simulated) and events to "
                        "FILE.events.jsonl")
    f = p.add_argument_group("fault injection")
    f.add_argument("--fault-pose-rate-hz", type=float, default=100.0)
    f.add_argument("--fault-pose-latency-ms", type=float, default=None)
    f.add_argument("--fault-pose-dropout", type=float, default=0.0, help="probability per frame")
    f.add_argument("--fault-link-delay-ms", type=float, default=0.0, help="one-way, each direction")
    f.add_argument("--fault-link-loss", type=float, default=0.0, help="probability per datagram")
    f.add_argument("--fault-no-heartbeat", action="store_true")
    f.add_argument("--param", action="append", type=_param_pair, default=[], metavar="NAME=VALUE",
                   help="set a PX4 parameter at boot (repeatable)")
    from simulator.hil.cli import add_hil_arguments
    add_hil_arguments(p)


def sim_config_from_args(args):
    """A validated ``simulator.launch.SimConfig`` from parsed arguments."""
    from simulator.boot import PX4_SIH_PREFLIGHT_S
    from simulator.launch import FaultConfig, SimConfig
    faults = FaultConfig(pose_rate_hz=args.fault_pose_rate_hz, pose_latency_ms=args.fault_pose_latency_ms,
                         pose_dropout=args.fault_pose_dropout, link_delay_ms=args.fault_link_delay_ms,
                         link_loss=args.fault_link_loss, no_heartbeat=args.fault_no_heartbeat,
                         param_overrides=dict(args.param))
    return SimConfig(speed=args.speed, wind=args.wind, uncertainty=args.uncertainty, seed=args.seed,
                     sysid=args.sysid, offboard_port=args.offboard_port, vehicle_port=args.vehicle_port,
                     gcs_port=args.gcs_port, gcs_local_port=args.gcs_local_port, pose_port=args.pose_port,
                     host=args.host, bind_host=args.bind, own_position=args.own_position,
                     pose_position_std_m=args.pose_noise_m, pose_attitude_std_deg=args.pose_noise_deg,
                     vehicle_file=args.vehicle, faults=faults, allow_sysids=tuple(args.allow_sysid),
                     signing_key=args.signing_key, truth_log=args.truth_log,
                     preflight_s=PX4_SIH_PREFLIGHT_S if args.preflight_s is None else args.preflight_s).validate()


def vehicle_config(sim):
    """simulator.vehicle.VehicleConfig for a SimConfig."""
    from simulator.params import PAPER_VEHICLE, load_vehicle
    from simulator.pose_stream import PoseStreamConfig
    from simulator.sensors import MocapConfig
    from simulator.vehicle import VehicleConfig
    f = sim.faults
    nominal = MocapConfig()
    mocap = MocapConfig(position_std_m=sim.pose_position_std_m,
                        attitude_std_rad=math.radians(sim.pose_attitude_std_deg),
                        latency_s=nominal.latency_s if f.pose_latency_ms is None else f.pose_latency_ms * 1e-3,
                        dropout_probability=f.pose_dropout)
    pose = None if sim.pose_port == 0 else PoseStreamConfig(rate_hz=f.pose_rate_hz, host=sim.host,
                                                            port=sim.pose_port, mocap=mocap)
    return VehicleConfig(
        vehicle=load_vehicle(sim.vehicle_file) if sim.vehicle_file else PAPER_VEHICLE,
        uncertainty=sim.uncertainty, wind=sim.wind, seed=sim.seed, speed=sim.speed, sysid=sim.sysid,
        host=sim.host, bind_host=sim.bind_host, vehicle_port=sim.vehicle_port,
        offboard_port=sim.offboard_port, gcs_local_port=sim.gcs_local_port, gcs_port=sim.gcs_port,
        own_position=sim.own_position, pose=pose, link_delay_s=f.link_delay_ms * 1e-3,
        link_loss=f.link_loss, no_heartbeat=f.no_heartbeat, param_overrides=dict(f.param_overrides),
        allow_sysids=frozenset(sim.allow_sysids) if sim.allow_sysids else None,
        signing_key=sim.signing_key, truth_log=sim.truth_log, preflight_s=sim.preflight_s)


def run(args) -> int:
    """Run the vehicle until SIGINT/SIGTERM; print where it listens and, at the end, stats."""
    from simulator.launch import READY_TAG, STATS_TAG
    if getattr(args, "px4", None):  # PX4 SITL is the firmware, our plant its physics (simulator.hil)
        from simulator.hil.cli import run_hil
        return run_hil(args)
    try:
        sim = sim_config_from_args(args)
        vcfg = vehicle_config(sim)
        if getattr(args, "event", None):
            import dataclasses
            vcfg = dataclasses.replace(vcfg, events=tuple(args.event))
        from simulator.vehicle import SimVehicle
        vehicle = SimVehicle(vcfg)
    except (ValueError, OSError) as exc:
        print(f"fqlsni sim: {exc}", file=sys.stderr)
        return 2

    def on_ready(v) -> None:
        ep = v.endpoints()
        print(f"{READY_TAG} {json.dumps(ep)}", flush=True)
        print(f"simulated PX4 quadrotor sysid {sim.sysid}, speed x{sim.speed:g}, wind {sim.wind}, "
              f"uncertainty {sim.uncertainty:g}", file=sys.stderr)
        print(f"  boot:         preflight {sim.preflight_s:g} s (simulated): arming refused, no ATTITUDE until "
              f"{v.boot.attitude_ready_s:g} s (--preflight-s)", file=sys.stderr)
        print(f"  offboard API: vehicle {sim.bind_host}:{ep['vehicle_port']} -> client "
              f"udpin://{sim.host}:{sim.offboard_port}", file=sys.stderr)
        if sim.gcs_port:
            print(f"  GCS link:     vehicle {sim.bind_host}:{ep['gcs_local_port']} -> "
                  f"{sim.host}:{sim.gcs_port}", file=sys.stderr)
        if sim.pose_port:
            print(f"  mocap pose:   ATT_POS_MOCAP sysid 200 at {sim.faults.pose_rate_hz:g} Hz -> "
                  f"udpin://{sim.host}:{sim.pose_port}", file=sys.stderr)
        if sim.signing_key:
            state = "on (every frame signed, unsigned input rejected)" if v.signing.active else \
                "off: no key in the file yet (SETUP_SIGNING stores one there)"
            print(f"  signing:      {state}; key {sim.signing_key}", file=sys.stderr)
        else:
            print("  signing:      off (no --signing-key; SETUP_SIGNING keeps a key in memory only)",
                  file=sys.stderr)
        who = ", ".join(str(s) for s in sim.allow_sysids) if sim.allow_sysids else "anyone (as PX4)"
        print(f"  senders:      {who}", file=sys.stderr)
        if sim.truth_log:
            print(f"  truth log:    {sim.truth_log} (+ .events.jsonl)", file=sys.stderr)
        print("  Ctrl-C stops.", file=sys.stderr, flush=True)

    signal.signal(signal.SIGTERM, lambda *_: vehicle.stop())
    # started by simulator.launch: exit if that parent dies without stopping us
    parent = int(os.environ.get("FQLSNI_SIM_PARENT_PID", "0") or 0)
    orphaned = (lambda: os.getppid() != parent) if parent else None
    code = 0
    try:
        vehicle.run(on_ready=on_ready, should_stop=orphaned)
    except KeyboardInterrupt:
        pass
    finally:
        vehicle.close()
        stats = vehicle.stats()
        try:
            print(f"{STATS_TAG} {json.dumps(stats)}", flush=True)
            print(f"simulator stopped at t={vehicle.clock.now_s:.2f} s (simulated)", file=sys.stderr, flush=True)
        except OSError:
            pass  # the launcher is gone (broken pipe): nothing left to tell
    return code


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m simulator", description="PX4-compatible MAVLink quadrotor simulator")
    add_arguments(p)
    return run(p.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
