"""``fqlsni sim``: run the built-in PX4-compatible MAVLink quadrotor until Ctrl-C."""

from __future__ import annotations


def add_parser(subparsers) -> None:
    from simulator.__main__ import add_arguments
    p = subparsers.add_parser(
        "sim", help="run the built-in MAVLink quadrotor simulator (PX4 SITL ports)",
        description="A simulated PX4 quadrotor over MAVLink with a VICON-style ATT_POS_MOCAP stream. "
                    "Default ports as PX4 SITL: offboard API to 127.0.0.1:14540 from 14580, GCS to "
                    "14550, mocap pose to 14560. Each link keeps its first client (pinned); "
                    "--allow-sysid restricts who may send, --signing-key turns on MAVLink 2 signing "
                    "(PX4 v1.17+ semantics), --truth-log writes the plant's true state and an events file; "
                    "every command, mode, arming and parameter change is logged with its sender. "
                    "See docs/simulator.md.")
    add_arguments(p)
    p.set_defaults(func=run)


def run(args) -> int:
    from simulator.__main__ import run as run_sim
    return run_sim(args)
