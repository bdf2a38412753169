"""Signing checks: does the vehicle sign, and does it accept the frames we send?

The probe sends the same harmless request twice, once signed (only when we have a key)
and once unsigned, and waits for the answer to each: COMMAND_LONG
MAV_CMD_REQUEST_MESSAGE(AUTOPILOT_VERSION), which any MAVLink autopilot ACKs (even
with "unsupported"). An answer counts whether our receive policy accepted the ACK or
rejected it (an unsigned ACK while we sign): the question is what the *vehicle* took.
``evaluate_signing`` is pure: probe in, `Check`s out.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

from .result import Check, Status

PROBE_COMMAND = mavlink.MAV_CMD_REQUEST_MESSAGE
PROBE_PARAM1 = float(mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)


@dataclass(frozen=True)
class SigningProbe:
    """What the signing probe saw. ``signed_answered`` is None without a key (not sent)."""

    have_key: bool
    signed_answered: bool | None
    unsigned_answered: bool
    vehicle_signed_frames: int  # frames from the vehicle with the signed flag (any key)
    valid_signed_frames: int  # ... whose signature verified with our key
    rejects: dict  # our receive policy's rejections by reason


def _answered(link, sub, sent_ns: int, timeout_s: float) -> bool:
    """Whether a COMMAND_ACK for the probe arrived after sent_ns (accepted or rejected)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for t_ns, m in list(link.recent_rejects):
            if t_ns >= sent_ns and m._type == "COMMAND_ACK" and m.command == PROBE_COMMAND:
                return True
        m = sub.get(0.02)
        if m is not None and m.command == PROBE_COMMAND:
            return True
    return False


def _probe_once(link, signed: bool, timeout_s: float, retries: int) -> bool:
    args = (link.target_system, link.target_component or 0, PROBE_COMMAND, 0, PROBE_PARAM1,
            0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    with link.subscribe("COMMAND_ACK") as sub:
        for _ in range(retries + 1):
            sent_ns = time.monotonic_ns()
            if signed:
                link.send_msg("command_long", *args)
            else:
                link.send_unsigned("command_long", *args)
            if _answered(link, sub, sent_ns, timeout_s):
                return True
    return False


def probe_signing(link, timeout_s: float = 1.0, retries: int = 2) -> SigningProbe:
    """Ask the vehicle the same question signed (with a key) and unsigned; see the module doc."""
    have_key = link.signing is not None and link.signing.active
    signed = _probe_once(link, True, timeout_s, retries) if have_key else None
    time.sleep(0.1)  # a late answer to the first probe must not count for the second
    unsigned = _probe_once(link, False, timeout_s, retries)
    return SigningProbe(have_key, signed, unsigned, link.rx_signed_frames,
                        link.rx_valid_signed_frames, dict(link.rx_rejects))


def evaluate_signing(p: SigningProbe) -> Check:
    """``link.signing_accepted``: FAIL when the vehicle rejects our frames (or we must reject
    all of its), WARN when it takes unsigned commands, PASS when it enforces our key."""
    name = "link.signing_accepted"
    bad = p.rejects.get("bad_signature", 0)
    if p.have_key:
        threshold = "our signed frames answered, unsigned ignored"
        if p.signed_answered and p.valid_signed_frames and not p.unsigned_answered:
            return Check(name, Status.PASS, "enforced", threshold,
                         "the vehicle answers our signed request, ignores the unsigned one and "
                         f"signs with our key ({p.valid_signed_frames} frames verified)")
        if not p.vehicle_signed_frames:
            return Check(name, Status.FAIL, "vehicle unsigned", threshold,
                         "the vehicle does not sign: with --signing-key every frame from it but "
                         "HEARTBEAT is dropped. Provision it (fqlsni provision, over a trusted "
                         "link) or run without --signing-key")
        stale = p.rejects.get("stale_timestamp", 0)
        if stale and not p.valid_signed_frames:
            return Check(name, Status.FAIL, "stale timestamps", threshold,
                         f"{stale} frames signed with our key carry timestamps more than a minute "
                         "behind our clock (a vehicle without a clock restarts from the timestamp "
                         "of its last provisioning): provision it again or give it the time")
        if not p.valid_signed_frames:
            failed = f", {bad} other frames rejected" if bad else ""
            return Check(name, Status.FAIL, "other key", threshold,
                         f"the vehicle signs with another key: none of its {p.vehicle_signed_frames} "
                         f"signed frames verify with ours{failed}; it "
                         + ("answers" if p.signed_answered else "ignores") + " our signed request")
        if not p.signed_answered:
            return Check(name, Status.FAIL, "signed rejected", threshold,
                         "the vehicle does not answer our signed request"
                         + (" but answers the unsigned one" if p.unsigned_answered else ""))
        return Check(name, Status.WARN, "not enforced", threshold,
                     "the vehicle signs with our key but also answers unsigned requests: "
                     "anyone on the link can command it")
    threshold = "unsigned frames answered (no --signing-key)"
    if p.vehicle_signed_frames and not p.unsigned_answered:
        return Check(name, Status.FAIL, "unsigned rejected", threshold,
                     "the vehicle signs and ignores our unsigned request: it enforces signing; "
                     "give its key with --signing-key FILE")
    if not p.unsigned_answered:
        return Check(name, Status.FAIL, "no answer", threshold,
                     "the vehicle did not answer our request (COMMAND_LONG REQUEST_MESSAGE)")
    if p.vehicle_signed_frames:
        return Check(name, Status.WARN, "not enforced", threshold,
                     "the vehicle signs but answers unsigned requests")
    return Check(name, Status.WARN, "signing off", threshold,
                 "the vehicle does not sign and takes unsigned commands: anyone who can reach "
                 "the link can command it (enable signing: fqlsni keygen + fqlsni provision)")
