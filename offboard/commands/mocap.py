"""``fqlsni mocap``: the motion-capture bridge alone (docs/mocap.md). Forwards a lab's
motion capture to the vehicle as ODOMETRY (estimator VISION) at the mocap rate, with a live
line of rate, age and rejected frames. Exit 0 after Ctrl-C or --duration, 2 on bad input or
when nothing can be reached."""

from __future__ import annotations

import sys
import time

from offboard.commands._mocap_options import POSE_HELP, add_mocap_arguments, mocap_config


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "mocap", help="the motion-capture bridge alone: forward a Vicon/OptiTrack/... pose as ODOMETRY",
        description="Forward one rigid body of a motion-capture system to the vehicle as ODOMETRY "
                    "(estimator VISION) for PX4's own position control, with a live line of rate, "
                    "age and rejected frames.")
    p.add_argument("--pose", required=True, metavar="SOURCE", help="the motion-capture system: " + POSE_HELP)
    p.add_argument("--connect", required=True, metavar="URL", help="vehicle link, e.g. udpin://0.0.0.0:14540")
    p.add_argument("--duration", metavar="S", type=float, default=None, help="stop after S seconds (default: Ctrl-C)")
    p.add_argument("--rate", metavar="HZ", type=float, default=100.0,
                   help="the system's frame rate, for the gate's minimum spacing (default 100)")
    p.add_argument("--signing-key", metavar="FILE", default=None, help="MAVLink 2 signing key of the vehicle link")
    add_mocap_arguments(p)
    p.set_defaults(func=run)


def _fail(msg: str) -> int:
    print(f"fqlsni mocap: {msg}", file=sys.stderr)
    return 2


def run(args) -> int:
    from offboard.agent.pose_sources import open_pose_source
    from offboard.mocap.bridge import MocapBridge
    from offboard.mocap.client import BACKENDS, import_library
    from sitl_bridge.connection import LinkError, connect

    if args.pose.partition(":")[0] not in BACKENDS:
        return _fail(f"--pose {args.pose}: not a motion-capture system ({', '.join(BACKENDS)})")
    if args.duration is not None and not args.duration > 0:
        return _fail("--duration must be > 0")
    if not 1 <= args.rate <= 2000:
        return _fail("--rate must be in [1, 2000] Hz")
    try:
        cfg = mocap_config(args)
        import_library()  # the missing extra is said before anything connects
    except ValueError as exc:
        return _fail(str(exc))
    try:
        link = connect(args.connect, wait_heartbeat_s=15.0, heartbeat_rate_hz=1.0, timesync_rate_hz=2.0,
                       signing_key=args.signing_key)
    except (LinkError, ValueError, OSError) as exc:
        return _fail(f"link error: {exc}")
    try:
        try:
            source = open_pose_source(args.pose, link, None, mocap=cfg)
        except (ValueError, OSError) as exc:
            return _fail(str(exc))
        try:
            return _forward(MocapBridge(source, link, args.rate), args)
        finally:
            source.close()
    finally:
        link.close()


def _forward(bridge, args) -> int:
    tty = sys.stdout.isatty()
    end = time.monotonic() + args.duration if args.duration is not None else float("inf")
    next_line = time.monotonic() + 1.0
    print(f"fqlsni mocap: {args.pose} -> {args.connect} as ODOMETRY (VISION, LOCAL_NED); Ctrl-C stops",
          flush=True)
    try:
        while (now := time.monotonic()) < end:
            bridge.step(min(0.1, max(0.0, end - now)))
            if time.monotonic() >= next_line:
                next_line += 1.0
                print(("\r" if tty else "") + bridge.status().line(), end="" if tty else "\n", flush=True)
    except KeyboardInterrupt:
        pass
    s = bridge.status()
    print(("\n" if tty else "") + f"fqlsni mocap: stopped; {s.forwarded} poses forwarded; rejected: "
          f"{s.rejected or 'none'}", flush=True)
    return 0
