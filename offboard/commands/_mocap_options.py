"""The motion-capture options shared by ``fly``, ``check`` and ``mocap`` (docs/mocap.md)."""

from __future__ import annotations

POSE_HELP = ("or a motion-capture system through libmotioncapture (pip install 'fqlsni[mocap]'): "
             "vicon:HOST[:BODY], optitrack:HOST[:BODY], qualisys:HOST[:BODY], vrpn:HOST[:BODY], "
             "nokov:/motionanalysis:/fzmotion:HOST[:BODY], mock[:BODY]")


def add_mocap_arguments(p) -> None:
    g = p.add_argument_group("motion capture (--pose vicon:..., optitrack:..., mock, ...)")
    g.add_argument("--mocap-frame", metavar="SPEC", default=None,
                   help="the system's world/body frames to NED/FRD: a preset (zup: Vicon, Qualisys, "
                        "VRPN; yup: OptiTrack; enu; ned), a TOML file, or 'world=x,-y,-z body=x,-y,-z "
                        "yaw_deg=0 offset_ned_m=0,0,0' (default: the backend's preset)")
    g.add_argument("--mocap-option", metavar="KEY=VALUE", action="append", default=[],
                   help="a connection option of the library (port, interface_ip, port_command, "
                        "rigid_bodies for the mock, ...); repeatable")
    g.add_argument("--mocap-read", choices=("thread", "loop"), default="thread",
                   help="thread (default): a reader thread hands the newest frame over, receive keeps "
                        "its timeout; loop: read in the control thread (less delay, but a silent "
                        "server blocks the loop: no pose-loss failsafe); docs/mocap.md")
    g.add_argument("--mocap-latency-ms", metavar="MS", type=float, default=0.0,
                   help="the system's own latency (from its software), subtracted from the frame's "
                        "arrival to give its capture time (default 0)")


def mocap_config(args):
    """The pose source's MocapSourceConfig from the options (ValueError: bad input)."""
    from offboard.agent.mocap_sources import MocapSourceConfig
    from offboard.mocap.frames import parse_frame

    options = {}
    for item in getattr(args, "mocap_option", None) or []:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ValueError(f"--mocap-option '{item}': expected KEY=VALUE")
        options[key.strip()] = value.strip()
    frame = getattr(args, "mocap_frame", None)
    if frame is not None:
        parse_frame(frame)  # a bad frame is bad input before anything connects
    return MocapSourceConfig(frame=frame, options=options, read=getattr(args, "mocap_read", "thread"),
                             latency_ms=getattr(args, "mocap_latency_ms", 0.0))
