"""``fqlsni sim --px4 tcp://127.0.0.1:4560``: the options and the run (docs/px4_hil.md).

The other ``fqlsni sim`` options keep their meaning where they apply to PX4's physics:
``--speed`` (0: as fast as possible), ``--wind``, ``--uncertainty``, ``--seed``, ``--vehicle``,
``--event``, ``--host``/``--pose-port``/``--pose-noise-*``/``--fault-pose-*`` (the mocap stream).
The built-in firmware's options (ports of its MAVLink links, signing, ``--param``...) do not:
PX4 is the firmware.
"""

from __future__ import annotations

import json
import math
import signal
import sys



def add_hil_arguments(p) -> None:
    g = p.add_argument_group("PX4 SITL on our physics (--px4; docs/px4_hil.md)")
    g.add_argument("--px4", default=None, metavar="tcp://HOST:PORT",
                   help="be PX4's simulator_mavlink backend: listen there (PX4 connects, tcp://127.0.0.1:4560), "
                        "lockstep; PX4 is the firmware")
    g.add_argument("--px4-gps", choices=("on", "none"), default="on",
                   help="HIL_GPS at 10 Hz (on) or no GNSS at all, a vision-only lab (none: also EKF2_GPS_CTRL 0)")
    g.add_argument("--px4-params", action="append", default=None, metavar="FILE|none",
                   help="PX4 parameter file to apply over MAVLink once PX4 is up (repeatable; default "
                        "simulator/vehicles/px4_paper_hil.params and px4_mocap_ekf2.params; 'none': apply nothing)")
    g.add_argument("--px4-param-url", default="udpin://127.0.0.1:14550",
                   help="where PX4's MAVLink is heard for the parameters (its GCS link)")
    g.add_argument("--px4-stall-s", type=float, default=1.0,
                   help="wall seconds without PX4's controls before a stall is reported")
    g.add_argument("--px4-abort-s", type=float, default=20.0,
                   help="wall seconds of stall after which the run ends (exit 3)")
    g.add_argument("--px4-connect-timeout-s", type=float, default=300.0,
                   help="how long to wait for PX4 to connect (exit 3)")
    g.add_argument("--duration-s", type=float, default=None, help="stop after this much simulated time")


def hil_config_from_args(args):
    """A validated HilConfig; ValueError naming the bad option."""
    from simulator.hil.airframe import AIRFRAME_FILE, MOCAP_EKF2_FILE
    from simulator.hil.lockstep import LockstepConfig
    from simulator.hil.loop import HilConfig
    from simulator.params import PAPER_VEHICLE, load_vehicle
    from simulator.pose_stream import PoseStreamConfig
    from simulator.sensors import MocapConfig

    nominal = MocapConfig()
    mocap = MocapConfig(position_std_m=args.pose_noise_m, attitude_std_rad=math.radians(args.pose_noise_deg),
                        latency_s=nominal.latency_s if args.fault_pose_latency_ms is None
                        else args.fault_pose_latency_ms * 1e-3,
                        dropout_probability=args.fault_pose_dropout)
    pose = None if args.pose_port == 0 else PoseStreamConfig(rate_hz=args.fault_pose_rate_hz, host=args.host,
                                                             port=args.pose_port, mocap=mocap)
    files = args.px4_params if args.px4_params is not None else [str(AIRFRAME_FILE), str(MOCAP_EKF2_FILE)]
    files = [f for f in files if f != "none"]
    cfg = HilConfig(url=args.px4, vehicle=load_vehicle(args.vehicle) if args.vehicle else PAPER_VEHICLE,
                    uncertainty=args.uncertainty, wind=args.wind, seed=args.seed, speed=args.speed,
                    gps=args.px4_gps == "on", events=tuple(args.event), pose=pose,
                    lockstep=LockstepConfig(args.px4_stall_s, args.px4_abort_s, args.px4_connect_timeout_s),
                    param_files=tuple(files), param_url=args.px4_param_url if files or args.px4_gps == "none"
                    else None, duration_s=args.duration_s)
    cfg.validate()
    cfg.px4_params()  # a bad parameter file is a start-up error
    return cfg


def run_hil(args) -> int:
    """Serve PX4 until it leaves, a stall, SIGINT/SIGTERM or --duration-s; print stats."""
    from simulator.hil.loop import HilSimulator
    from simulator.launch import READY_TAG, STATS_TAG

    def log(text: str) -> None:
        print(text, file=sys.stderr, flush=True)

    try:
        cfg = hil_config_from_args(args)
        sim = HilSimulator(cfg, log)
    except (ValueError, OSError) as exc:
        print(f"fqlsni sim: {exc}", file=sys.stderr)
        return 2

    def on_ready(s) -> None:
        ep = s.endpoints()
        print(f"{READY_TAG} {json.dumps(ep)}", flush=True)
        log(f"our physics for PX4 SITL: listening on {ep['px4_url']} (simulator_mavlink connects), lockstep, "
            f"speed {'max' if cfg.speed == 0 else f'x{cfg.speed:g}'}, wind {cfg.wind}, uncertainty {cfg.uncertainty:g}, "
            f"GPS {'on' if cfg.gps else 'none'}, {len(cfg.events)} plant event(s)")
        if cfg.pose is not None:
            log(f"  mocap pose: ATT_POS_MOCAP sysid 200 at {cfg.pose.rate_hz:g} Hz -> udpin://{cfg.pose.host}:"
                f"{cfg.pose.port} (time stamps = PX4's clock)")
        if s.params_to_apply:
            log(f"  PX4 params: {len(s.params_to_apply)} from {', '.join(cfg.param_files) or '(none)'} "
                f"over {cfg.param_url}")
        log("  Ctrl-C stops.")

    signal.signal(signal.SIGTERM, lambda *_: sim.stop())
    code = 0
    try:
        code = sim.run(on_ready=on_ready)
    except KeyboardInterrupt:
        sim.stop()
    stats = sim.stats()
    try:
        print(f"{STATS_TAG} {json.dumps(stats)}", flush=True)
        speed = f"x{stats['speed_achieved']} over the locked run" if stats["speed_achieved"] else "never locked"
        log(f"simulator stopped at t={sim.t_s:.2f} s (simulated): {stats['ended']}; {speed}")
    except OSError:
        pass
    return code
