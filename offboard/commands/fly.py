"""``fqlsni fly``: fly a mission with the FL + FQL-SNI offboard agent over MAVLink.

Without --connect it starts the built-in simulated vehicle on loopback (free ports) and
flies against it exactly as against a real vehicle: the agent receives the VICON-style
pose stream, forwards it to the vehicle as vision ODOMETRY and streams SET_ATTITUDE_TARGET.
"""

from __future__ import annotations

DEFAULT_MISSION = "square"
DEFAULT_SIM_SPEED = 3.0  # built-in simulator: what the agent keeps up with on 2 loaded cores
# the built-in vehicle is set up as docs/px4_sitl.md tells a lab to set up theirs: offboard loss -> Land
BUILTIN_PARAMS = {"COM_OBL_RC_ACT": 4}


def add_parser(subparsers) -> None:
    from offboard.commands._mocap_options import POSE_HELP

    p = subparsers.add_parser(
        "fly", help="fly a mission (built-in simulator unless --connect)",
        description="Fly a mission with the offboard agent. With no --connect the built-in "
                    "MAVLink simulator is started on loopback and flown over real UDP.")
    p.add_argument("mission", nargs="?", default=DEFAULT_MISSION,
                   help=f"built-in mission name (see `fqlsni missions`) or a mission .toml file "
                        f"(default {DEFAULT_MISSION})")
    p.add_argument("--connect", metavar="URL", default=None,
                   help="vehicle link, e.g. udpin://0.0.0.0:14540 (PX4 SITL); default: built-in simulator")
    p.add_argument("--controller", choices=("fql-sni", "fuzzy-sni", "sni", "pid", "fql-stiffness"), default=None,
                   help="tracking controller (default: the mission's)")
    p.add_argument("--setpoint", choices=("attitude", "rates"), default=None,
                   help="attitude quaternion + thrust, or body rates + thrust (default: the mission's)")
    p.add_argument("--pose", default=None, metavar="SOURCE",
                   help="mocap (simulator stream) | mocap:URL | mocap-local:URL | vehicle | "
                        "plugin:module:factory (default: mocap with the simulator, vehicle with --connect), "
                        + POSE_HELP)
    p.add_argument("--speed", type=float, default=None,
                   help=f"simulation speed factor (default {DEFAULT_SIM_SPEED:g} for the built-in "
                        "simulator, 1 with --connect: match PX4_SIM_SPEED_FACTOR)")
    p.add_argument("--log", metavar="DIR", default=None, help="log directory (default runs/<timestamp>)")
    p.add_argument("--wind", default="none", choices=("none", "dryden", "gust", "both", "steady", "all"),
                   help="built-in simulator wind: none (default), dryden, gust, both, steady, all")
    p.add_argument("--uncertainty", type=float, default=0.0,
                   help="built-in simulator: bias of mass and inertias the controller does not know "
                        "(default 0; 0.15 = the paper's)")
    p.add_argument("--seed", type=int, default=0, help="simulator and FQL exploration seed (default 0)")
    p.add_argument("--track-scale", type=float, default=1.0,
                   help="scale the duration of track and hold phases (default 1; shorter test flights)")
    p.add_argument("--hover-thrust", type=float, default=None,
                   help="normalised hover thrust to start from (default: read MPC_THR_HOVER)")
    p.add_argument("--ready-timeout", type=float, default=90.0, metavar="S",
                   help="seconds to wait for the vehicle to be ready to arm (HEARTBEAT, SYS_STATUS pre-arm "
                        "bit, attitude estimate; PX4 SITL takes ~36 s after boot), with a progress line (default 90)")
    p.add_argument("--command-retry", type=float, default=8.0, metavar="S",
                   help="vehicle seconds to keep asking for OFFBOARD/arming once the vehicle is ready (default 8)")
    p.add_argument("--gains", metavar="FILE", default=None,
                   help="gains file to fly (default: the packaged gains.toml; `fqlsni tune --identify --out FILE` "
                        "writes one for your vehicle)")
    p.add_argument("--drag-per-s", default=None, metavar="X|auto", type=_drag_arg,
                   help="linear translational drag per unit mass (1/s) the feedback linearisation "
                        "cancels; auto reads SIH_KDV / SIH_MASS from a PX4 SIH vehicle (1.0 /s), 0 "
                        "without them (default: auto with --connect, 0 for the built-in simulator, "
                        "whose model has none)")
    p.add_argument("--no-accel-bias", action="store_true",
                   help="no horizontal acceleration-bias feed-forward (docs/agent.md; for comparison)")
    p.add_argument("--accel-bias-tau-s", type=float, default=None, metavar="S",
                   help="time constant of the horizontal acceleration-bias estimate, > 0 (default 1 s "
                        "with --pose vehicle, whose estimate is filtered; 2 s with motion-capture poses; "
                        "docs/agent.md)")
    p.add_argument("--mocap-sysid", type=int, default=None, metavar="N",
                   help="MAVLink system id of the motion-capture sender (default: the first sender's, then pinned)")
    p.add_argument("--mocap-compid", type=int, default=None, metavar="N",
                   help="component id of the motion-capture sender (default: the first sender's, then pinned)")
    p.add_argument("--signing-key", metavar="FILE", default=None,
                   help="MAVLink 2 signing key file (64 hex characters, mode 0600; `fqlsni keygen`): every "
                        "frame to the vehicle signed, unsigned/wrongly signed frames from it rejected; the "
                        "built-in simulator uses the same key (docs/security.md)")
    p.add_argument("--mocap-signed", action="store_true",
                   help="accept only motion-capture frames signed with --signing-key (on by default with the "
                        "built-in simulator and a key: it signs its pose stream)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--offboard-loss-land", action="store_true",
                   help="set COM_OBL_RC_ACT = 4 (Land) before arming when the vehicle would not land without "
                        "the agent")
    g.add_argument("--allow-unsafe-offboard-loss", action="store_true",
                   help="arm even when the vehicle's offboard-loss action would not land it without the agent")
    p.add_argument("--no-live", action="store_true", help="no live display (also when not a terminal)")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    from offboard.commands._mocap_options import add_mocap_arguments
    add_mocap_arguments(p)
    p.set_defaults(func=run)


def _default_log_dir(mission: str, controller: str):
    import datetime
    from pathlib import Path

    stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S")
    base = Path("runs") / f"{stamp}-{mission}-{controller}"
    p, k = base, 1
    while p.exists():
        k += 1
        p = base.with_name(f"{base.name}-{k}")
    return p


def _num(v) -> str:
    return "-" if v is None else f"{v:.3f}"


def run(args) -> int:
    import contextlib
    import json
    import math
    import signal
    from pathlib import Path

    from rich.console import Console

    from offboard.agent import Agent, AgentConfig
    from offboard.agent.accel_bias import AccelBiasConfig
    from offboard.agent.verdict import EXIT_CODES
    from offboard.agent.pose_sources import open_pose_source
    from offboard.commands._fly_view import LiveView, metrics_table
    from offboard.mission import MissionError, resolve
    from simulator.params import PAPER_VEHICLE, load_vehicle
    from sitl_bridge.connection import LinkError, connect
    from sitl_bridge.signing import SigningKeyError

    console = Console(stderr=False)
    try:
        mission = resolve(args.mission)
    except MissionError as exc:
        console.print(f"[red]mission error:[/] {exc}")
        return EXIT_CODES["bad_input"]
    if args.track_scale <= 0 or not math.isfinite(args.track_scale):
        console.print("[red]--track-scale must be > 0[/]")
        return EXIT_CODES["bad_input"]
    if args.track_scale != 1.0:
        mission = mission.shortened(args.track_scale)
    controller = args.controller or mission.controller
    setpoint = args.setpoint or mission.setpoint
    builtin = args.connect is None
    speed = args.speed if args.speed is not None else (DEFAULT_SIM_SPEED if builtin else 1.0)
    if not (0 < speed <= 100 and math.isfinite(speed)):
        console.print("[red]--speed must be in (0, 100][/]")
        return EXIT_CODES["bad_input"]
    if not (math.isfinite(args.command_retry) and 0 < args.command_retry <= 600):
        console.print("[red]--command-retry must be in (0, 600] s[/]")
        return EXIT_CODES["bad_input"]
    if not (math.isfinite(args.ready_timeout) and 0 < args.ready_timeout <= 3600):
        console.print("[red]--ready-timeout must be in (0, 3600] s[/]")
        return EXIT_CODES["bad_input"]
    try:
        vehicle = PAPER_VEHICLE if mission.vehicle == "paper" else load_vehicle(
            mission.vehicle if mission.vehicle.endswith(".toml") else
            Path(__file__).resolve().parents[2] / "simulator" / "vehicles" / f"{mission.vehicle}.toml")
    except ValueError as exc:
        console.print(f"[red]vehicle error:[/] {exc}")
        return EXIT_CODES["bad_input"]
    if args.signing_key is not None:
        from sitl_bridge.signing import SigningKeyError, read_key_file
        try:
            read_key_file(args.signing_key)  # a bad key file is bad input, before anything starts
        except (SigningKeyError, OSError) as exc:
            console.print(f"[red]signing key error:[/] {exc}")
            return EXIT_CODES["bad_input"]
    if args.gains is not None:
        from offboard.control.gains import load_gains
        try:
            load_gains(args.gains)  # a bad gains file is bad input, before anything starts
        except (ValueError, OSError) as exc:
            console.print(f"[red]gains error:[/] {exc}")
            return EXIT_CODES["bad_input"]
    log_dir = Path(args.log) if args.log else _default_log_dir(mission.name, controller)
    pose_spec = args.pose or ("mocap" if builtin else "vehicle")

    with contextlib.ExitStack() as stack:
        mocap_url = None
        label = args.connect or "built-in simulator"
        if builtin:
            from simulator.launch import FaultConfig, SimConfig, SimulatorError, free_udp_port, start_simulator

            cfg = SimConfig(speed=speed, wind=args.wind, uncertainty=args.uncertainty, seed=args.seed,
                            offboard_port=free_udp_port(), vehicle_port=free_udp_port(), gcs_port=0,
                            pose_port=free_udp_port(),
                            own_position=pose_spec == "vehicle",  # like SITL's GPS: no mocap needed
                            faults=FaultConfig(param_overrides=dict(BUILTIN_PARAMS)),
                            signing_key=args.signing_key)
            try:
                sim = stack.enter_context(start_simulator(cfg))
            except (SimulatorError, ValueError) as exc:
                console.print(f"[red]simulator did not start:[/] {exc}")
                return EXIT_CODES["link_lost"]
            url, mocap_url = sim.offboard_url, sim.pose_url
            label = f"built-in simulator x{speed:g} (wind {args.wind}, uncertainty {args.uncertainty:g})"
        else:
            url = args.connect
        try:
            link = stack.enter_context(connect(url, wait_heartbeat_s=15.0,
                                               heartbeat_rate_hz=max(1.0, 2.0 * speed),
                                               timesync_rate_hz=max(1.0, speed),
                                               signing_key=args.signing_key))
        except SigningKeyError as exc:
            console.print(f"[red]signing key error:[/] {exc}")
            return EXIT_CODES["bad_input"]
        except (LinkError, ValueError) as exc:
            console.print(f"[red]link error:[/] {exc}")
            return EXIT_CODES["link_lost"]
        try:
            mocap_signed = args.mocap_signed or (builtin and args.signing_key is not None
                                                 and pose_spec.startswith("mocap"))
            from offboard.commands._mocap_options import mocap_config
            pose = open_pose_source(pose_spec, link, mocap_url, sysid=args.mocap_sysid, compid=args.mocap_compid,
                                    signed=mocap_signed, mocap=mocap_config(args))
        except (ValueError, OSError) as exc:
            console.print(f"[red]pose source error:[/] {exc}")
            return EXIT_CODES["bad_input"]
        stack.callback(pose.close)
        acfg = AgentConfig(controller=controller, setpoint=setpoint, clock_rate=speed,
                           forward_pose=getattr(pose, "forwards_to_vehicle", True),
                           mass_kg=vehicle.mass_kg, g_m_s2=vehicle.g_m_s2,
                           hover_thrust_norm=args.hover_thrust, seed=args.seed,
                           drag_per_s=_drag(args.drag_per_s, builtin),
                           command_retry_s=args.command_retry, ready_timeout_s=args.ready_timeout,
                           accel_bias=_accel_bias_config(args, pose_spec),
                           gains_path=args.gains,
                           offboard_loss="set_land" if args.offboard_loss_land else
                           "allow" if args.allow_unsafe_offboard_loss else "check",
                           own_position=pose_spec == "vehicle")
        agent = Agent(link, pose, mission, acfg, log_dir, vehicle_label=label)
        agent.notify = lambda text: console.print(f"  {text}")
        console.print(f"flying [bold]{mission.name}[/] ({mission.duration_s:.0f} s) with "
                      f"[bold]{controller}[/], {setpoint} setpoints, pose {pose_spec}, {label}")
        console.print(f"log: {log_dir}")

        def on_sigint(signum, frame):
            agent.interrupt()
            if agent.interrupts == 1:
                console.print("[yellow]Ctrl-C: landing and disarming (again: hand over to AUTO.LAND)[/]")

        old = signal.signal(signal.SIGINT, on_sigint)
        old_term = signal.signal(signal.SIGTERM, on_sigint)  # SIGTERM: land and disarm, as Ctrl-C
        live = LiveView(agent, console, enabled=not args.no_live and console.is_terminal)
        try:
            with live:
                summary = agent.run()
        except Exception as exc:  # the agent logged it, asked for AUTO.LAND, wrote the summary
            console.print(f"[red]agent crashed:[/] {type(exc).__name__}: {exc}")
            summary = json.loads(agent.log.summary_path.read_text())
        finally:
            signal.signal(signal.SIGINT, old)
            signal.signal(signal.SIGTERM, old_term)
        plots = []
        if not args.no_plots and agent.log.rows > 0:
            try:
                from offboard.flight_plots import plot_flight

                plots = plot_flight(agent.log.csv_path, log_dir, f"{mission.name} / {controller} / {setpoint}")
            except Exception as exc:  # plots never cost the flight's result
                console.print(f"[yellow]plots failed: {exc}[/]")
    if summary.get("metrics"):
        console.print(metrics_table(summary))
    c = summary["counts"]
    tm = summary.get("timing") or {}  # a live summary (read back after a crash) has none
    verdict = summary.get("verdict") or {}
    console.print(f"status [bold]{summary['status']}[/]"
                  f"{' [' + verdict['cause'] + ']' if verdict.get('cause') else ''}"
                  f"{' (' + summary['error'] + ')' if summary['error'] else ''}; "
                  f"{c['periods']} periods, {c['late_poses']} late poses, {c['overruns']} overruns, "
                  f"compute p50 {tm.get('compute_p50_ms', math.nan):.2f} ms p99 {tm.get('compute_p99_ms', math.nan):.2f} ms; "
                  f"hover thrust {_num(summary['hover_thrust_norm']['initial'])} -> "
                  f"{_num(summary['hover_thrust_norm']['final'])}")
    for p in [summary["files"]["csv"], summary["files"]["summary"], summary["files"]["events"], *plots]:
        console.print(f"  wrote {p}")
    lg = summary.get("log") or {}
    if lg.get("error"):
        console.print(f"[yellow]log write failed: {lg['error']}; flight.csv has {lg.get('rows_on_disk')} of "
                      f"{c.get('rows')} rows ({lg.get('rows_lost')} lost), {lg.get('events_dropped')} events and "
                      f"{lg.get('summary_failures')} summary.json writes failed[/]")
    rej = {k: v for k, v in (summary.get("rejections") or {}).items() if v}
    if rej:
        console.print(f"  rejected input: {rej}")
    code = summary.get("exit_code")
    return EXIT_CODES["crashed"] if code is None else int(code)



def _drag_arg(text: str) -> float | str:
    """argparse type of --drag-per-s: a number in [0, 10] (1/s) or 'auto'."""
    import argparse
    if text == "auto":
        return text
    try:
        drag = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number (1/s) or auto, got {text!r}") from None
    if not 0.0 <= drag <= 10.0:
        raise argparse.ArgumentTypeError(f"{drag} is outside [0, 10] 1/s")
    return drag


def _drag(value: float | str | None, builtin: bool) -> float | None:
    """The agent's drag_per_s: the given number; None (read from the vehicle) for auto, and by
    default with --connect; 0 for the built-in simulator, whose model has no drag."""
    if value is None:
        return 0.0 if builtin else None
    return None if value == "auto" else value


VEHICLE_POSE_BIAS_TAU_S = 1.0


def _accel_bias_config(args, pose_spec: str):
    """The bias estimate's configuration from --no-accel-bias / --accel-bias-tau-s / --pose.

    Default time constant: ``VEHICLE_POSE_BIAS_TAU_S`` when the poses are the vehicle's own
    estimate (EKF2-filtered: PX4 SIH `square` y RMSE 0.056 / 0.063 m at 2 s, 0.048 / 0.045 m at
    1 s, sni / fql-sni), else AccelBiasConfig's 2 s (raw motion-capture poses, differentiated
    twice: at 1 s a clean built-in flight's x RMSE doubled, 0.009 -> 0.019 m)."""
    import math

    from offboard.agent.accel_bias import AccelBiasConfig

    tau = args.accel_bias_tau_s
    if tau is None:
        tau = VEHICLE_POSE_BIAS_TAU_S if pose_spec == "vehicle" else AccelBiasConfig.tau_s
    if not (math.isfinite(tau) and tau > 0):
        raise SystemExit(f"fqlsni fly: --accel-bias-tau-s must be a number > 0, got {tau!r}")
    return AccelBiasConfig(enabled=not args.no_accel_bias, tau_s=tau)
