"""Everything about talking to an autopilot over MAVLink (PX4 SITL, a real vehicle, or the
built-in simulator): connection URLs, heartbeats, PX4 modes, command/ack, intervals,
time sync and motion-capture pose forwarding. One code path for all three.

    from sitl_bridge import connect
    link = connect("udpin://0.0.0.0:14540")
"""

from .commands import CommandError, ParamError
from .connection import Link, LinkError, VehicleStatus, connect
from .mocap import ForwardConfig, Pose, PoseForwarder
from .rx_policy import AddressPin, ReceivePolicy, is_authenticated
from .signing import SigningConfig, SigningKeyError, SigningState, generate_key, load_key, write_key
from .urls import Endpoint, parse_url

__all__ = ["CommandError", "ParamError", "Link", "LinkError", "VehicleStatus", "connect",
           "ForwardConfig", "Pose", "PoseForwarder", "Endpoint", "parse_url",
           "AddressPin", "ReceivePolicy", "is_authenticated", "SigningConfig", "SigningKeyError",
           "SigningState", "generate_key", "load_key", "write_key"]
