"""One receive policy for every MAVLink port: the agent's ``Link``, the mocap pose source and
the simulator's ports decide and count what they accept with the same code.

API ready

Per parsed frame, ``ReceivePolicy.accept(msg, addr, link_name)`` returns None (accept) or the
reason it is rejected, and counts it:

* ``foreign_address``: the datagram came from another address than the pinned peer
  (``AddressPin``; ``UdpTransport`` drops those before parsing and counts them itself).
* ``bad_data``: pymavlink's BAD_DATA (CRC error, garbage between frames, torn frame).
* ``unsigned`` / ``bad_signature`` / ``replay`` / ``stale_timestamp``: signing is on
  (``sitl_bridge.signing.SigningState`` with a key) and the frame is not validly signed
  with a newer timestamp, and its id is not in PX4's unsigned allow-list.
* ``sysid_not_allowed`` / ``compid_not_allowed``: the sender is not on the allow-list
  (``allow_sysids`` None = anyone, as PX4).

Accepted frames get ``msg._signed`` (True only for a valid signature with the current key,
the attribute pymavlink itself uses) and, when signed, ``msg._link_id``;
``is_authenticated(msg)`` reads it. A frame let through by the allow-list alone (e.g. an
unsigned HEARTBEAT while signing is on) is accepted but not authenticated: do not let it
pin a link, pick a target or change state that matters.

Parse with a pymavlink ``MAVLink`` whose ``signing.secret_key`` is None (or whose
``allow_unsigned_callback`` accepts everything, as ``SigningState.mavlink_signing()``'s
does): the policy, not pymavlink, decides.

Cost: an accepted unsigned frame with signing off is two attribute reads and a set lookup;
a signed one adds one SHA-256 of the frame (about 2 us in CPython).

Counters: ``counts`` (reason -> n), ``by_port`` (link name -> reason -> n), ``accepted``,
``accepted_unauthenticated`` (let through by the allow-list while signing is on);
``snapshot()`` returns them as one JSON-ready dict.
"""

from __future__ import annotations

from typing import Iterable

from pymavlink.dialects.v20 import common as mavlink

from .signing import BAD_SIGNATURE, REPLAY, STALE_TIMESTAMP, UNSIGNED, SigningState

FOREIGN_ADDRESS = "foreign_address"
BAD_DATA = "bad_data"
SYSID_NOT_ALLOWED = "sysid_not_allowed"
COMPID_NOT_ALLOWED = "compid_not_allowed"
REASONS = (FOREIGN_ADDRESS, BAD_DATA, UNSIGNED, BAD_SIGNATURE, REPLAY, STALE_TIMESTAMP,
           SYSID_NOT_ALLOWED, COMPID_NOT_ALLOWED)

_STX2 = mavlink.PROTOCOL_MARKER_V2
_STX1 = mavlink.PROTOCOL_MARKER_V1


def is_authenticated(msg) -> bool:
    """Whether an accepted message carried a valid signature with the current key."""
    return bool(getattr(msg, "_signed", False))


class AddressPin:
    """The one UDP peer a port talks to: configured, or the first one pinned; never a later
    sender. Before pinning every address may deliver (so the first valid vehicle can be
    found) but nothing is sent to anyone (``peer`` is None)."""

    def __init__(self, peer: tuple[str, int] | None = None):
        self.peer: tuple[str, int] | None = peer
        self.configured = peer is not None

    @property
    def pinned(self) -> bool:
        return self.peer is not None

    def allows(self, addr) -> bool:
        """Whether a datagram from addr may be parsed."""
        return self.peer is None or addr == self.peer

    def pin(self, addr: tuple[str, int]) -> bool:
        """Pin to addr unless pinned already; True when addr is (now) the peer."""
        if self.peer is None:
            self.peer = (addr[0], int(addr[1]))
            return True
        return addr == self.peer


class ReceivePolicy:
    """Signing check, sender allow-list and counting by reason; see the module docstring.

    signing: the process's ``SigningState`` (None, or one without key: no signing check).
    allow_sysids / allow_compids: who may send (None: anyone).
    pin: an ``AddressPin`` checked when ``accept`` is given an address (the simulator's
      ports; the agent's ``UdpTransport`` pins on its own).
    name: the default link name for ``by_port``.
    """

    def __init__(self, signing: SigningState | None = None, allow_sysids: Iterable[int] | None = None,
                 allow_compids: Iterable[int] | None = None, pin: AddressPin | None = None,
                 name: str = "link"):
        self.signing = signing
        self.allow_sysids = None if allow_sysids is None else frozenset(int(s) for s in allow_sysids)
        self.allow_compids = None if allow_compids is None else frozenset(int(c) for c in allow_compids)
        self.pin = pin
        self.name = name
        self.counts: dict[str, int] = {}
        self.by_port: dict[str, dict[str, int]] = {}
        self.accepted = 0
        self.accepted_unauthenticated = 0

    # -- verdicts ---------------------------------------------------------------------
    def accept(self, msg, addr=None, link_name: str | None = None) -> str | None:
        """None to accept a parsed pymavlink message, else the (counted) reason."""
        if getattr(msg, "_type", "BAD_DATA") == "BAD_DATA":
            return self.reject(BAD_DATA, link_name)
        return self._frame(msg, getattr(msg, "_msgbuf", b""), addr, link_name)

    def accept_frame(self, frame: bytes | bytearray, addr=None, link_name: str | None = None) -> str | None:
        """The same verdict for one raw, CRC-checked MAVLink frame (fast decoders)."""
        return self._frame(None, frame, addr, link_name)

    def _frame(self, msg, frame, addr, link_name) -> str | None:
        # ids from the frame itself: pymavlink leaves them unset on messages it does not know
        if addr is not None and self.pin is not None and not self.pin.allows(addr):
            return self.reject(FOREIGN_ADDRESS, link_name)
        n = len(frame)
        if n >= 12 and frame[0] == _STX2:
            sysid, compid = frame[5], frame[6]
            msg_id = frame[7] | (frame[8] << 8) | (frame[9] << 16)
        elif n >= 8 and frame[0] == _STX1:
            sysid, compid, msg_id = frame[3], frame[4], frame[5]
        else:
            return self.reject(BAD_DATA, link_name)
        return self._judge(msg, frame, sysid, compid, msg_id, link_name)

    def check_address(self, addr, link_name: str | None = None) -> str | None:
        """FOREIGN_ADDRESS (counted) when a datagram from addr must be dropped unparsed."""
        if self.pin is not None and not self.pin.allows(addr):
            return self.reject(FOREIGN_ADDRESS, link_name)
        return None

    def _judge(self, msg, buf, sysid: int, compid: int, msg_id: int, link_name) -> str | None:
        signed = False
        st = self.signing
        if st is not None and st.active:
            reason = st.verify(buf, sysid, compid)
            if reason is None:
                signed = True
            elif msg_id in st.accept_unsigned_ids:
                self.accepted_unauthenticated += 1
            else:
                return self.reject(reason, link_name)
        if self.allow_sysids is not None and sysid not in self.allow_sysids:
            return self.reject(SYSID_NOT_ALLOWED, link_name)
        if self.allow_compids is not None and compid not in self.allow_compids:
            return self.reject(COMPID_NOT_ALLOWED, link_name)
        if msg is not None:
            msg._signed = signed
            if signed:
                msg._link_id = buf[-13]
        self.accepted += 1
        return None

    # -- counting ---------------------------------------------------------------------
    def reject(self, reason: str, link_name: str | None = None, n: int = 1) -> str:
        """Count ``n`` rejections for ``reason`` (also for reasons found elsewhere, e.g. a
        transport's foreign datagrams) and return the reason."""
        self.counts[reason] = self.counts.get(reason, 0) + n
        port = self.by_port.get(link_name or self.name)
        if port is None:
            port = self.by_port[link_name or self.name] = {}
        port[reason] = port.get(reason, 0) + n
        return reason

    @property
    def rejected(self) -> int:
        return sum(self.counts.values())

    def snapshot(self) -> dict:
        """JSON-ready counters: accepted, accepted_unauthenticated, rejected by reason and
        by port."""
        return {"accepted": self.accepted, "accepted_unauthenticated": self.accepted_unauthenticated,
                "rejected": dict(self.counts),
                "by_port": {k: dict(v) for k, v in self.by_port.items()}}
