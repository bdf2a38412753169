"""``fqlsni check``: the hardware-in-the-loop readiness test (docs/readiness.md).

Exit codes: 0 nothing FAILed, 1 something FAILed, 2 could not connect (or bad input),
3 the vehicle was not ready to arm within --wait-ready (the table says what it lacked).
"""

from __future__ import annotations

import argparse
import sys

from offboard.commands._mocap_options import POSE_HELP, add_mocap_arguments, mocap_config


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "check", help="readiness test: link, pose stream, timing and failsafes, with numbers",
        description="Check, with measured numbers, whether the link, the motion-capture pose "
                    "stream, the timing and the failsafes are fit to fly. Without --connect it "
                    "starts the built-in simulator and checks that (a clean pass looks like this).")
    p.add_argument("--connect", metavar="URL",
                   help="vehicle link, e.g. udpin://0.0.0.0:14540 or serial:///dev/ttyUSB0:921600 "
                        "(default: start the built-in simulator)")
    p.add_argument("--pose", metavar="SOURCE",
                   help="the pose source, as for `fqlsni fly`: 'mocap' (the built-in simulator's "
                        "stream; default without --connect), 'mocap:URL' (ATT_POS_MOCAP stamped "
                        "in the vehicle's clock), 'mocap-local:URL' (stamped in ours), 'vehicle', "
                        "'plugin:module:factory', or 'none' (default with --connect), " + POSE_HELP)
    p.add_argument("--duration", metavar="S", type=float, default=10.0,
                   help="observation window in seconds (default 10)")
    p.add_argument("--wait-ready", metavar="S", type=float, default=None,
                   help="wait up to S seconds for the vehicle to be ready to arm before measuring "
                        "(a booting PX4 takes ~36 s), saying what it waits for; not ready by then "
                        "is exit 3. 0: do not wait (readiness judged at the end). Default: "
                        "[ready] wait_s of the thresholds, 90 s")
    p.add_argument("--arm-test", action="store_true",
                   help="also arm and disarm at zero thrust (props off!)")
    p.add_argument("--json", metavar="FILE", help="write the checks as JSON to FILE")
    p.add_argument("--thresholds", metavar="FILE",
                   help="TOML laid over offboard/config/readiness.toml")
    p.add_argument("--signing-key", metavar="FILE",
                   help="MAVLink 2 signing key file (fqlsni keygen): sign every frame we send and "
                        "reject unsigned ones; the check then says whether the vehicle enforces "
                        "it. Without --connect the built-in simulator uses the same key")
    p.add_argument("--speed", metavar="K", type=float, default=1.0,
                   help="built-in simulator only: speed factor (default 1, honest latencies)")
    add_mocap_arguments(p)
    p.set_defaults(func=run)


def _fail(msg: str) -> int:
    print(f"fqlsni check: {msg}", file=sys.stderr)
    return 2


def run(args: argparse.Namespace) -> int:
    from offboard.readiness.report import print_report, write_json
    from offboard.readiness.runner import CheckConfig, run_check
    from offboard.readiness.thresholds import ThresholdsError, load_thresholds
    from offboard.readiness.vehicle_wait import ProgressLine

    try:
        th = load_thresholds(args.thresholds)
    except ThresholdsError as exc:
        return _fail(str(exc))
    if not args.duration > 0 or args.duration > 3600:
        return _fail(f"--duration must be in (0, 3600] s, got {args.duration:g}")
    if args.speed <= 0:
        return _fail(f"--speed must be > 0, got {args.speed:g}")
    wait = getattr(args, "wait_ready", None)
    if wait is not None and not 0 <= wait <= 3600:
        return _fail(f"--wait-ready must be in [0, 3600] s, got {wait:g}")
    pose = (args.pose or "").strip()
    try:
        mocap = mocap_config(args)
    except ValueError as exc:
        return _fail(str(exc))
    key = getattr(args, "signing_key", None)
    if key is not None:
        from sitl_bridge.signing import SigningKeyError, load_key
        try:
            load_key(key)
        except SigningKeyError as exc:
            return _fail(str(exc))
    if args.connect:
        if pose == "mocap":
            return _fail("--pose mocap means the built-in simulator's stream; with --connect "
                         "name its address: --pose mocap:udpin://0.0.0.0:PORT")
        return _check(CheckConfig(args.connect, None if pose in ("", "none") else pose, None,
                                  args.duration, args.arm_test, th, key, wait, ProgressLine(), mocap),
                      args, print_report, write_json, run_check, "fqlsni check: " + args.connect)
    from offboard.readiness.simulated import SimulatorUnavailable, simulated_vehicle

    try:
        with simulated_vehicle(speed=args.speed, signing_key=key) as sim:
            cfg = CheckConfig(sim.offboard_url, None if pose == "none" else (pose or "mocap"),
                              sim.pose_url, args.duration, args.arm_test, th, key, wait,
                              ProgressLine(), mocap)
            return _check(cfg, args, print_report, write_json, run_check,
                          "fqlsni check: built-in simulator")
    except SimulatorUnavailable as exc:
        return _fail(str(exc))


def _check(cfg, args, print_report, write_json, run_check, title: str) -> int:
    try:
        result = run_check(cfg)
    except (OSError, RuntimeError) as exc:  # the link died mid-check (device unplugged, ...)
        return _fail(f"the check stopped: {exc}")
    if result.exit_code == 2 and not result.checks:
        return _fail(result.message)
    print_report(result.checks, title=title)
    if result.message:  # e.g. not ready to arm within the wait (exit 3)
        print(f"fqlsni check: {result.message}", file=sys.stderr)
    if args.json:
        try:
            write_json(result.checks, args.json)
        except OSError as exc:
            print(f"fqlsni check: cannot write {args.json}: {exc.strerror}", file=sys.stderr)
            return 2
    return result.exit_code
