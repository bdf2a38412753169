"""The parameter service: PARAM_REQUEST_LIST / PARAM_REQUEST_READ / PARAM_SET -> PARAM_VALUE.

As PX4's ``MavlinkParametersManager``: the table is ``simulator.px4_params``; INT32 values
travel bytewise in the float field. A refused value (unknown name, out of range, not
finite, not an integer) gets a STATUSTEXT and PARAM_VALUE echoes the value still in force.
A change is logged with its sender (``simulator.event_log``) and its PARAM_VALUE goes out
on every link (as PX4's per-link ``send_untransmitted``), so a client on another link sees a
parameter change under it; an unchanged value is echoed to the requester only.

``_HASH_CHECK`` as PX4's ``MavlinkParametersManager`` (mavlink_parameters.cpp, v1.15.4): the
first answer to PARAM_REQUEST_LIST, and the answer to PARAM_REQUEST_READ of that name, is
PARAM_VALUE "_HASH_CHECK", type MAV_PARAM_TYPE_UINT32, param_index -1 (65535 on the wire),
param_count the real count (it is not one of them), value the CRC-32 of every name and value
(``simulator.px4_params.param_hash``) so a ground station can use its cached list. PARAM_SET
of "_HASH_CHECK" (a GCS saying its cache matches) is taken silently.
"""

from __future__ import annotations

import os
import struct
from typing import TYPE_CHECKING

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as M  # noqa: E402

from simulator.event_log import sender_of  # noqa: E402
from simulator.firmware import SEV_INFO, SEV_WARNING  # noqa: E402
from simulator.mavlink_link import Address, Link, for_vehicle  # noqa: E402
from simulator.px4_params import ParamError, decode_value, encode_value, param_hash  # noqa: E402

HASH_PARAM = "_HASH_CHECK"
HASH_INDEX = -1  # int16 on the wire: 65535 as pymavlink decodes it

if TYPE_CHECKING:
    from simulator.vehicle import SimVehicle


def param_name(raw) -> str:
    """The parameter id of a PARAM_* message as text (NUL-padded, possibly not ASCII)."""
    if isinstance(raw, (bytes, bytearray)):
        raw = raw.decode("ascii", errors="replace")
    return str(raw).split("\x00", 1)[0].strip()


class ParamService:
    """Answers the PARAM_* protocol on the link a request came from."""

    def __init__(self, vehicle: "SimVehicle") -> None:
        self.v = vehicle

    def _for_us(self, m) -> bool:
        return for_vehicle(self.v, m)

    def handle_param_request_list(self, m, addr: Address, link: Link) -> None:
        if not self._for_us(m):
            return
        self.send_hash(link)
        for i in range(len(self.v.params)):
            self.send_param(link, i)

    def handle_param_request_read(self, m, addr: Address, link: Link) -> None:
        if not self._for_us(m):
            return
        params = self.v.params
        if m.param_index >= 0:
            if m.param_index < len(params):
                self.send_param(link, m.param_index)
            return
        name = param_name(m.param_id)
        if name == HASH_PARAM:
            self.send_hash(link)
        elif name in params.index_of:
            self.send_param(link, params.index_of[name])

    def handle_param_set(self, m, addr: Address, link: Link) -> None:
        if not self._for_us(m):
            return
        v = self.v
        params = v.params
        name = param_name(m.param_id)
        if name == HASH_PARAM:
            return  # "whatever the value is, we're being told to stop sending" (PX4)
        spec = params.by_name.get(name)
        if spec is None:
            v.statustext(SEV_WARNING, f"param set: unknown {name[:30]}")
            return
        old = params[name]
        try:
            params.set(name, decode_value(spec, m.param_value, m.param_type))
            self._apply(name)
        except (ParamError, ValueError) as exc:
            v.statustext(SEV_WARNING, str(exc)[:50])
        new = params[name]
        index = params.index_of[name]
        if new != old:
            v.events.param(name, old, new, sender_of(m, addr))
            for lk in v.links:  # every link hears of the change
                self.send_param(lk, index)
        else:
            self.send_param(link, index)  # the value still in force

    def _apply(self, name: str) -> None:
        if name == "MAV_SYS_ID":
            self.v.statustext(SEV_INFO, "MAV_SYS_ID takes effect after reboot")

    def send_param(self, link: Link, index: int) -> None:
        params = self.v.params
        spec = params.specs[index]
        wire = encode_value(spec, params[spec.name])
        self.v.linkset.send(link, M.MAVLink_param_value_message(spec.name.encode(), wire, spec.kind,
                                                                len(params), index))

    def send_hash(self, link: Link) -> None:
        """PARAM_VALUE _HASH_CHECK (outside param_count, index -1)."""
        params = self.v.params
        wire = struct.unpack("<f", struct.pack("<I", param_hash(params)))[0]
        self.v.linkset.send(link, M.MAVLink_param_value_message(HASH_PARAM.encode(), wire, M.MAV_PARAM_TYPE_UINT32,
                                                                len(params), HASH_INDEX & 0xFFFF))
