"""sitl_bridge.rx_policy: one verdict and one set of counters for every port."""

from __future__ import annotations

from pymavlink.dialects.v20 import common as M

from sitl_bridge.rx_policy import AddressPin, ReceivePolicy, is_authenticated
from sitl_bridge.signing import SigningConfig, SigningState, generate_key, timestamp_10us


def frames(mav, n=1):
    return [mav.att_pos_mocap_encode(1000 + k, [1, 0, 0, 0], 0.1 * k, 0, -1).pack(mav) for k in range(n)]


def parse_all(data):
    p = M.MAVLink(None)
    p.robust_parsing = True
    return p.parse_buffer(data) or []


def signer(key, sysid=200):
    mav = M.MAVLink(None, sysid, 1)
    mav.signing.secret_key, mav.signing.sign_outgoing = key, True
    mav.signing.timestamp = timestamp_10us()
    return mav


def test_without_signing_only_the_allow_list_and_bad_data_reject():
    pol = ReceivePolicy(allow_sysids={200}, name="mocap")
    good = parse_all(frames(M.MAVLink(None, 200, 1))[0])[0]
    forged = parse_all(frames(M.MAVLink(None, 99, 1))[0])[0]
    junk = parse_all(b"\xfd\x09" + b"x" * 30)[0]
    assert pol.accept(good) is None and not is_authenticated(good)
    assert pol.accept(forged) == "sysid_not_allowed"
    assert pol.accept(junk) == "bad_data"
    assert pol.counts == {"sysid_not_allowed": 1, "bad_data": 1}
    assert pol.by_port == {"mocap": {"sysid_not_allowed": 1, "bad_data": 1}}
    assert pol.accepted == 1 and pol.rejected == 2


def test_with_signing_unsigned_and_wrong_key_are_rejected_and_signed_accepted():
    key = generate_key()
    pol = ReceivePolicy(SigningState(SigningConfig(key)))
    ok = parse_all(frames(signer(key))[0])[0]
    assert pol.accept(ok, link_name="mocap") is None and is_authenticated(ok) and ok._link_id == 0
    assert pol.accept(parse_all(frames(M.MAVLink(None, 200, 1))[0])[0], link_name="mocap") == "unsigned"
    assert pol.accept(parse_all(frames(signer(generate_key()))[0])[0], link_name="mocap") == "bad_signature"
    assert pol.snapshot() == {"accepted": 1, "accepted_unauthenticated": 0,
                              "rejected": {"unsigned": 1, "bad_signature": 1},
                              "by_port": {"mocap": {"unsigned": 1, "bad_signature": 1}}}


def test_accept_frame_judges_raw_frames_like_parsed_ones():
    key = generate_key()
    pol = ReceivePolicy(SigningState(SigningConfig(key)), allow_sysids={200})
    signed = frames(signer(key), 2)
    assert pol.accept_frame(signed[0]) is None
    assert pol.accept_frame(signed[0]) == "replay"
    assert pol.accept_frame(frames(signer(key, sysid=9))[0]) == "sysid_not_allowed"
    assert pol.accept_frame(b"\x01\x02") == "bad_data"
    assert pol.accept_frame(bytes([0xFE, 0, 0, 200, 1, 76, 0, 0])) == "unsigned"  # MAVLink 1 cannot sign


def test_address_pin_keeps_the_first_peer():
    pin = AddressPin()
    pol = ReceivePolicy(pin=pin, name="offboard")
    m = parse_all(frames(M.MAVLink(None, 245, 191))[0])[0]
    assert pol.accept(m, ("127.0.0.1", 5000)) is None  # not pinned: anyone may deliver
    assert pin.pin(("127.0.0.1", 5000)) and not pin.pin(("127.0.0.1", 6000))
    assert pol.accept(m, ("127.0.0.1", 6000)) == "foreign_address"
    assert pol.check_address(("127.0.0.1", 5000)) is None
    assert pol.check_address(("10.0.0.1", 5000)) == "foreign_address"
    assert pol.counts == {"foreign_address": 2} and pin.peer == ("127.0.0.1", 5000)
    assert AddressPin(("127.0.0.1", 1)).configured


def test_signing_off_state_accepts_everything_as_px4_without_key():
    pol = ReceivePolicy(SigningState(SigningConfig(None)))
    assert pol.accept(parse_all(frames(M.MAVLink(None, 1, 1))[0])[0]) is None
    assert pol.counts == {}
