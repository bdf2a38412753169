"""Give a vehicle a MAVLink 2 signing key with SETUP_SIGNING, and prove it took it.

Over a trusted link only: SETUP_SIGNING carries the secret in clear. PX4 v1.17+ accepts it
on any link while it has no key; once it has one, a new key (or the all-zero "disable"
key) must be signed with the current key (``current_key``), and never while armed.

``provision(url, key)``: connect, send SETUP_SIGNING (key, initial timestamp = now), switch
our link to the new key and wait until the vehicle both signs with it (a frame that
verifies) and answers a request we signed with it. SETUP_SIGNING has no acknowledgement
in MAVLink, so that answer is the proof; a lost message is sent again (``attempts``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

from .connection import LinkError, connect
from .signing import KEY_LEN, SigningConfig, SigningState, timestamp_10us

PROBE_COMMAND = mavlink.MAV_CMD_REQUEST_MESSAGE


@dataclass(frozen=True)
class ProvisionResult:
    ok: bool
    message: str
    target: tuple[int, int] = (0, 0)
    attempts: int = 0


def _answers_signed(link, timeout_s: float) -> bool:
    """The vehicle answers a request signed with the link's key (our policy only lets a
    COMMAND_ACK through when it is signed with that key too)."""
    with link.subscribe("COMMAND_ACK") as sub:
        link.send_msg("command_long", link.target_system, link.target_component, PROBE_COMMAND, 0,
                      float(mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION), 0, 0, 0, 0, 0, 0)
        deadline = time.monotonic() + timeout_s
        while (m := sub.get(deadline - time.monotonic())) is not None:
            if m.command == PROBE_COMMAND:
                return True
    return False


def _signs_unsigned_now(link, timeout_s: float) -> bool:
    """After disabling: an unsigned HEARTBEAT from the target arrives."""
    m = link.recv("HEARTBEAT", timeout_s, lambda h: h.get_srcSystem() == link.target_system
                  and not h.get_header().incompat_flags & 1)
    return m is not None


def provision(url: str, key: bytes | None, *, current_key: bytes | None = None,
              timeout_s: float = 5.0, attempts: int = 3, source_system: int = 245) -> ProvisionResult:
    """Send ``key`` (None: disable signing) to the vehicle at ``url``; see the module doc."""
    if key is not None and (len(key) != KEY_LEN or not any(key)):
        raise ValueError("the new key must be 32 bytes, not all zero")
    old = SigningConfig(current_key, 1) if current_key is not None else None
    try:
        link = connect(url, wait_heartbeat_s=timeout_s, signing_key=old, source_system=source_system)
    except LinkError as exc:
        hint = (" (the vehicle may sign with a key: give it with --current-key)"
                if current_key is None else " (is --current-key the vehicle's key?)")
        return ProvisionResult(False, f"{exc}{hint}")
    try:
        target = (link.target_system, link.target_component)
        if link.status.armed:
            return ProvisionResult(False, "the vehicle is armed: PX4 rejects SETUP_SIGNING while armed",
                                   target)
        new = SigningState(SigningConfig(key, 1)) if key is not None else None
        for n in range(1, attempts + 1):
            link.set_signing(old)
            secret = list(key) if key is not None else [0] * KEY_LEN
            ts = timestamp_10us() if key is not None else 0
            link.send_msg("setup_signing", link.target_system, link.target_component, secret, ts)
            if key is None:
                link.set_signing(None)
                if _signs_unsigned_now(link, timeout_s):
                    return ProvisionResult(True, "signing disabled: the vehicle sends unsigned frames",
                                           target, n)
                continue
            link.set_signing(new)
            before = link.rx_valid_signed_frames
            deadline = time.monotonic() + timeout_s
            while link.rx_valid_signed_frames == before and time.monotonic() < deadline:
                time.sleep(0.02)
            if link.rx_valid_signed_frames > before and _answers_signed(link, max(0.5, deadline - time.monotonic())):
                return ProvisionResult(True, "key accepted: the vehicle signs with the new key and "
                                       "answers requests signed with it", target, n)
        rejects = link.rx_rejects
        why = ("; its frames fail the new key's signature check" if rejects.get("bad_signature") else "")
        hint = ("" if current_key is not None else
                " If the vehicle already has a key, a change must be signed with it: --current-key FILE.")
        return ProvisionResult(False, f"the vehicle did not take the key after {attempts} "
                               f"SETUP_SIGNING{'s' if attempts > 1 else ''}{why}.{hint}", target, attempts)
    finally:
        link.close()
