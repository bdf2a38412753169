"""sitl_bridge.signing: key files, signatures vs pymavlink, replay protection, persistence,
SETUP_SIGNING semantics (PX4 v1.17+). Real MAVLink bytes throughout."""

from __future__ import annotations

import json
import os
import stat

import pytest
from pymavlink.dialects.v20 import common as M

from sitl_bridge.rx_policy import ReceivePolicy, is_authenticated
from sitl_bridge.signing import (BAD_SIGNATURE, NEW_STREAM_WINDOW_10US, PX4_UNSIGNED_MSG_IDS, REPLAY,
                                 STALE_TIMESTAMP, UNSIGNED, SetupSigningResult, SigningConfig,
                                 SigningKeyError, SigningState, generate_key, load_key, read_key_file,
                                 timestamp_10us, timestamp_path_for, write_key)

NOW_S = 1.75e9  # a fixed wall clock for the states under test


def state(key, **kw):
    clock = kw.pop("clock", lambda: NOW_S)
    return SigningState(SigningConfig(key, **kw), clock=clock)


def pymav_signer(key, link_id=0, ts=None, sysid=1, compid=1):
    mav = M.MAVLink(None, sysid, compid)
    mav.signing.secret_key, mav.signing.link_id, mav.signing.sign_outgoing = key, link_id, True
    mav.signing.timestamp = timestamp_10us(NOW_S) if ts is None else ts
    return mav


def parse(frame):
    p = M.MAVLink(None)
    p.robust_parsing = True
    return p.parse_buffer(frame)[0]


def command(mav):
    return mav.command_long_encode(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0).pack(mav)


# --- key files ------------------------------------------------------------------------
def test_key_file_round_trip_is_64_hex_chars_mode_0600(tmp_path):
    key = generate_key()
    f = tmp_path / "v.key"
    write_key(f, key)
    assert stat.S_IMODE(os.stat(f).st_mode) == 0o600
    text = f.read_text()
    assert text == key.hex() + "\n" and len(text.strip()) == 64
    assert load_key(f) == key
    assert generate_key() != key and len(key) == 32


def test_write_key_refuses_to_overwrite_unless_asked(tmp_path):
    f = tmp_path / "v.key"
    write_key(f, generate_key())
    with pytest.raises(SigningKeyError, match="exists"):
        write_key(f, generate_key())
    k2 = generate_key()
    write_key(f, k2, overwrite=True)
    assert load_key(f) == k2 and stat.S_IMODE(os.stat(f).st_mode) == 0o600


@pytest.mark.parametrize("mode", [0o640, 0o604, 0o644, 0o620])
def test_a_key_file_others_can_access_is_refused(tmp_path, mode):
    f = tmp_path / "v.key"
    write_key(f, generate_key())
    os.chmod(f, mode)
    with pytest.raises(SigningKeyError, match="chmod 600"):
        load_key(f)


@pytest.mark.parametrize("content, needle", [("abc\n", "64 hexadecimal"), ("zz" * 32, "not hexadecimal"),
                                             ("00" * 16 + "\n" + "00" * 16, "64 hexadecimal"),
                                             ("00" * 32, "all-zero"), (b"\xff\xfe" * 32, "not text")])
def test_malformed_key_files_say_what_is_wrong(tmp_path, content, needle):
    f = tmp_path / "bad.key"
    f.write_bytes(content if isinstance(content, bytes) else content.encode())
    os.chmod(f, 0o600)
    with pytest.raises(SigningKeyError, match=needle):
        load_key(f)
    with pytest.raises(ValueError):  # SigningKeyError is a ValueError: callers map it to bad input
        load_key(tmp_path / "missing.key")


def test_all_zero_key_file_reads_as_disabled_on_the_vehicle_side(tmp_path):
    f = tmp_path / "v.key"
    f.write_text("00" * 32 + "\n")
    os.chmod(f, 0o600)
    assert read_key_file(f) == bytes(32)
    cfg = SigningConfig.from_key_file(f, role="sim", missing_ok=True)
    assert not SigningState(cfg).active
    assert not SigningState(SigningConfig.from_key_file(tmp_path / "none.key", missing_ok=True)).active


# --- signatures --------------------------------------------------------------------------
def test_our_bound_encoder_is_byte_identical_to_pymavlink_signing():
    key = generate_key()
    st = state(key, link_id=7)
    ours = M.MAVLink(None, 1, 1)
    ours.signing = st.mavlink_signing()
    ref = pymav_signer(key, 7, st.tx_timestamp_10us)
    for k in range(5):
        a = ref.heartbeat_encode(2, 12, 0, k, 4).pack(ref)
        b = ours.heartbeat_encode(2, 12, 0, k, 4).pack(ours)
        assert a == b and a[2] & 1 and len(a) == 12 + 9 + 13
        ref.seq = ours.seq = k + 1


def test_sign_appends_the_same_13_bytes_as_pymavlink():
    key = generate_key()
    st = state(key, link_id=3)
    ref = pymav_signer(key, 3, st.tx_timestamp_10us)
    signed = command(ref)
    assert st.sign(signed[:-13]) == signed
    with pytest.raises(ValueError, match="incompat"):
        st.sign(command(M.MAVLink(None, 1, 1)))


def test_pymavlink_signed_frames_verify_and_wrong_key_is_rejected():
    key = generate_key()
    rx = state(key)
    frame = command(pymav_signer(key))
    assert rx.verify(frame, 1, 1) is None
    assert state(generate_key()).verify(command(pymav_signer(key, ts=timestamp_10us(NOW_S) + 5)), 1, 1) \
        == BAD_SIGNATURE
    assert rx.verify(command(M.MAVLink(None, 1, 1)), 1, 1) == UNSIGNED


def test_pymavlink_verifies_what_we_sign():
    key = generate_key()
    st = state(key, link_id=2, clock=lambda: 1.8e9)  # ahead of pymavlink's own timestamp
    mav = M.MAVLink(None, 1, 1)
    mav.signing = st.mavlink_signing()
    frame = command(mav)
    rx = M.MAVLink(None)
    rx.signing.secret_key = key
    m = rx.parse_buffer(frame)[0]
    assert m.get_type() == "COMMAND_LONG" and m._signed and m._link_id == 2


def test_replay_on_the_same_link_and_on_another_port_is_rejected():
    key = generate_key()
    rx = state(key)
    mav = pymav_signer(key, link_id=1)
    f1, f2 = command(mav), command(mav)
    assert rx.verify(f1, 1, 1) is None and rx.verify(f2, 1, 1) is None
    assert rx.verify(f1, 1, 1) == REPLAY and rx.verify(f2, 1, 1) == REPLAY
    # another port of the same process shares the state (PX4 shares its stream table)
    other_port = ReceivePolicy(rx, name="gcs")
    assert other_port.accept(parse(f2)) == REPLAY and other_port.counts == {REPLAY: 1}


def test_a_frame_moved_to_another_link_id_fails_its_signature():
    key = generate_key()
    rx = state(key)
    frame = bytearray(command(pymav_signer(key, link_id=1)))
    frame[-13] = 2  # the link id is inside the signed bytes
    assert rx.verify(bytes(frame), 1, 1) == BAD_SIGNATURE
    # a genuinely other link id is another stream: its own, increasing timestamps
    assert rx.verify(command(pymav_signer(key, link_id=2)), 1, 1) is None


def test_a_new_stream_more_than_a_minute_old_is_stale():
    key = generate_key()
    rx = state(key)
    old = command(pymav_signer(key, ts=timestamp_10us(NOW_S) - NEW_STREAM_WINDOW_10US - 100))
    assert rx.verify(old, 1, 1) == STALE_TIMESTAMP
    ok = command(pymav_signer(key, ts=timestamp_10us(NOW_S) - NEW_STREAM_WINDOW_10US + 100))
    assert rx.verify(ok, 1, 1) is None


def test_a_forged_far_future_frame_does_not_lock_out_the_real_stream():
    """pymavlink records the timestamp before checking the signature; we do not."""
    key = generate_key()
    rx = state(key)
    forged = command(pymav_signer(generate_key(), ts=timestamp_10us(NOW_S) + 10**12))
    assert rx.verify(forged, 1, 1) == BAD_SIGNATURE
    assert rx.verify(command(pymav_signer(key)), 1, 1) is None


def test_outgoing_timestamps_increase_and_follow_the_wall_clock():
    t = [NOW_S]
    st = state(generate_key(), clock=lambda: t[0])
    a, b = st.next_timestamp_10us(), st.next_timestamp_10us()
    assert b == a + 1 and a == timestamp_10us(NOW_S)
    t[0] += 1.0
    assert st.next_timestamp_10us() == timestamp_10us(NOW_S + 1.0)
    t[0] -= 100.0  # the clock steps back: timestamps still increase
    assert st.next_timestamp_10us() == timestamp_10us(NOW_S + 1.0) + 1


# --- persistence -------------------------------------------------------------------------
def test_timestamps_and_streams_survive_a_restart(tmp_path):
    key = generate_key()
    f = tmp_path / "v.key"
    write_key(f, key)
    cfg = SigningConfig.from_key_file(f, role="agent")
    assert cfg.timestamp_path == tmp_path / "v.key.agent.timestamps.json" == timestamp_path_for(f, "agent")
    rx = SigningState(cfg, clock=lambda: NOW_S)
    mav = pymav_signer(key, link_id=4, ts=timestamp_10us(NOW_S) + 500)
    frames = [command(mav) for _ in range(3)]
    for fr in frames:
        assert rx.verify(fr, 1, 1) is None
    sent = rx.next_timestamp_10us()
    rx.save()
    data = json.loads(cfg.timestamp_path.read_text())
    assert data["streams"] == {"1/1/4": timestamp_10us(NOW_S) + 502}
    assert stat.S_IMODE(os.stat(cfg.timestamp_path).st_mode) == 0o600
    # the restarted process: its clock is behind (a board without RTC), yet
    again = SigningState(SigningConfig.from_key_file(f, role="agent"), clock=lambda: NOW_S - 3600)
    assert again.verify(frames[-1], 1, 1) == REPLAY  # a recorded frame does not replay
    assert again.next_timestamp_10us() > sent  # and our own timestamps never repeat
    # a role's file is its own
    assert SigningState(SigningConfig.from_key_file(f, role="sim"), clock=lambda: NOW_S).verify(
        frames[-1], 1, 1) is None


def test_a_corrupt_timestamp_file_is_reported_not_fatal(tmp_path):
    f = tmp_path / "v.key"
    write_key(f, generate_key())
    cfg = SigningConfig.from_key_file(f, role="agent")
    cfg.timestamp_path.write_text("{not json")
    st = SigningState(cfg, clock=lambda: NOW_S)
    assert "ignored" in st.load_error and st.tx_timestamp_10us == timestamp_10us(NOW_S)


# --- SETUP_SIGNING (vehicle side) ---------------------------------------------------------
def setup_msg(key, ts, target=(1, 1)):
    return M.MAVLink_setup_signing_message(target[0], target[1], list(key), ts)


def vehicle(tmp_path, key=None):
    path = tmp_path / "vehicle.key"
    if key is not None:
        write_key(path, key)
    return SigningState(SigningConfig.from_key_file(path, role="sim", missing_ok=True), clock=lambda: NOW_S), path


def handle(v, msg, signed=False, armed=False):
    return v.handle_setup_signing(msg, signed=signed, armed=armed, own_sysid=1, own_compid=1)


def test_setup_signing_provisions_a_vehicle_without_key_and_stores_it(tmp_path):
    v, path = vehicle(tmp_path)
    key = generate_key()
    ts = timestamp_10us(NOW_S) + 1000
    assert handle(v, setup_msg(key, ts)) is SetupSigningResult.KEY_ACCEPTED
    assert v.active and v.key == key and load_key(path) == key
    assert stat.S_IMODE(os.stat(path).st_mode) == 0o600
    assert v.tx_timestamp_10us >= ts
    restarted, _ = vehicle(tmp_path)  # the "SD card" keeps it
    assert restarted.active and restarted.key == key


def test_setup_signing_rules_while_a_key_is_active(tmp_path):
    key = generate_key()
    v, path = vehicle(tmp_path, key)
    new = generate_key()
    assert handle(v, setup_msg(new, 1)) is SetupSigningResult.UNSIGNED_REJECTED
    assert handle(v, setup_msg(bytes(32), 0)) is SetupSigningResult.BLANK_KEY_REJECTED
    assert handle(v, setup_msg(new, 1), signed=True, armed=True) is SetupSigningResult.REJECTED_ARMED
    assert handle(v, setup_msg(new, 1, target=(7, 1)), signed=True) is SetupSigningResult.NOT_FOR_US
    assert v.key == key and load_key(path) == key  # nothing changed so far
    assert handle(v, setup_msg(new, 1, target=(0, 0)), signed=True) is SetupSigningResult.KEY_ACCEPTED
    assert v.key == new and load_key(path) == new
    assert handle(v, setup_msg(bytes(32), 0), signed=True) is SetupSigningResult.SIGNING_DISABLED
    assert not v.active and read_key_file(path) == bytes(32)  # an explicit "disabled" record
    assert handle(v, setup_msg(bytes(32), 0)) is SetupSigningResult.SIGNING_DISABLED  # already off


def test_an_unsigned_setup_signing_never_reaches_the_handler_while_signing_is_on(tmp_path):
    key = generate_key()
    v, _ = vehicle(tmp_path, key)
    policy = ReceivePolicy(v)
    rogue = M.MAVLink(None, 250, 1)
    frame = rogue.setup_signing_encode(1, 1, list(generate_key()), 5).pack(rogue)
    assert policy.accept(parse(frame)) == UNSIGNED
    signed = pymav_signer(key, sysid=250)
    m = parse(signed.setup_signing_encode(1, 1, list(bytes(32)), 0).pack(signed))
    assert policy.accept(m) is None and is_authenticated(m)
    assert handle(v, m, signed=is_authenticated(m)) is SetupSigningResult.SIGNING_DISABLED


def test_the_allow_list_is_pxs_and_covers_bad_signatures_too():
    assert PX4_UNSIGNED_MSG_IDS == {0, 109, 246, 247}
    key = generate_key()
    policy = ReceivePolicy(state(key))
    hb = parse(pymav_signer(generate_key()).heartbeat_encode(2, 12, 0, 0, 4).pack(pymav_signer(generate_key())))
    assert policy.accept(hb) is None and not is_authenticated(hb)
    assert policy.accepted_unauthenticated == 1
