"""Signing on a real ``Link`` over loopback UDP: the hand-packed 100 Hz frames signed
byte-identically to pymavlink, every frame we send signed, incoming frames judged by the
receive policy and counted, provisioning against a real peer."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time

import pytest
from pymavlink.dialects.v20 import common as M

from offboard.agent.fast_mavlink import AttitudeTargetPacker, OdometryForwarder
from signing_peer import SigningPeer, free_udp_port
from sitl_bridge import connect
from sitl_bridge.mocap import ForwardConfig, Pose
from sitl_bridge.provisioning import provision
from sitl_bridge.signing import (SetupSigningResult, SigningConfig, SigningState, generate_key, load_key,
                                 timestamp_10us, write_key)
from sitl_bridge.timesync import TimeSyncEstimator

pytestmark = pytest.mark.timeout(60)


class _Sink:
    def __init__(self):
        self.out = []

    def write(self, data):
        self.out.append(bytes(data))


def _pymav(key, link_id, ts):
    mav = M.MAVLink(_Sink(), 245, 191)
    mav.signing.secret_key, mav.signing.link_id, mav.signing.sign_outgoing = key, link_id, True
    mav.signing.timestamp = ts
    return mav


@pytest.mark.parametrize("bound", [False, True])
def test_hand_packed_frames_are_signed_byte_identically_to_pymavlink(bound):
    key = generate_key()
    ts0 = timestamp_10us(1.6e9)  # ahead of the bound state's wall clock
    ref = _pymav(key, 5, ts0)
    if bound:  # the Link's way: pymavlink's signing object bound to a SigningState
        st = SigningState(SigningConfig(key, 5), clock=lambda: 1.5e9)  # wall clock behind ts0
        st.tx_timestamp_10us = ts0
        fast = M.MAVLink(_Sink(), 245, 191)
        fast.signing = st.mavlink_signing()
    else:
        fast = _pymav(key, 5, ts0)
    p = AttitudeTargetPacker(1, 1)

    class L:
        def __init__(self, mav):
            self.mav = mav
            self.timesync = TimeSyncEstimator()  # the vehicle's clock = ours: stamps go out as given
            self.timesync.add_exchange(1_000_000, 2_000_000, 3_000_000)

        def send(self, msg):
            self.mav.send(msg)

    fwd = OdometryForwarder(L(fast), ForwardConfig(quality=90))
    ref_cov = list(fwd._cov)
    for k in range(300):  # sequence wraps, zero-thrust truncation, both frames interleaved
        q = [1.0 - 1e-3 * k, 0.01 * k, -0.02, 0.0]
        ref.send(ref.set_attitude_target_encode(1000 + k, 1, 1, 0b111, q, 0, 0, 0, 0.4 if k % 7 else 0.0))
        fast.send(p.set_attitude(q, 0.4 if k % 7 else 0.0, 1000 + k))
        pose = Pose(10_000 * k, (0.01 * k, -0.2, -1.0), (0.99, 0.01, -0.02, 0.1))
        ref.send(ref.odometry_encode(pose.time_usec, M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_BODY_FRD, *pose.pos_ned_m,
                                     list(pose.quat_wxyz), *(float("nan"),) * 6, ref_cov,
                                     [float("nan")] + [0.0] * 20, 0, M.MAV_ESTIMATOR_TYPE_VISION, 90))
        fwd.forward(pose)
    assert len(fast.file.out) == 600 and fast.file.out == ref.file.out
    assert all(f[2] & 1 and len(f) > 25 for f in fast.file.out)
    assert fast.signing.timestamp == ts0 + 600


def test_unsigned_link_still_packs_unsigned_frames():
    fast = M.MAVLink(_Sink(), 245, 191)
    fast.send(AttitudeTargetPacker(1, 1).set_attitude((1, 0, 0, 0), 0.5, 7))
    assert not fast.file.out[0][2] & 1


@pytest.fixture
def keyfile(tmp_path):
    f = tmp_path / "fleet.key"
    write_key(f, generate_key())
    return f


def test_a_signing_link_signs_everything_and_a_keyed_vehicle_accepts_it(keyfile):
    key = load_key(keyfile)
    port = free_udp_port()
    peer = SigningPeer(port, key)
    try:
        with connect(f"udpin://127.0.0.1:{port}", wait_heartbeat_s=5, heartbeat_rate_hz=20,
                     signing_key=keyfile) as link:
            assert link.target_system == 1
            link.send(AttitudeTargetPacker(1, 1).set_attitude((1, 0, 0, 0), 0.3, 5))
            OdometryForwarder(link).forward(Pose(1, (0.0, 0.0, -1.0), (1.0, 0.0, 0.0, 0.0)))
            link.send_msg("command_long", 1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0)
            deadline = time.monotonic() + 3
            while time.monotonic() < deadline and not (peer.of_type("ODOMETRY") and peer.of_type("COMMAND_LONG")):
                time.sleep(0.02)
            assert peer.of_type("SET_ATTITUDE_TARGET") and peer.of_type("ODOMETRY")
            while time.monotonic() < deadline and "COMMAND_ACK" not in link.latest:
                time.sleep(0.02)
            ack = link.latest.get("COMMAND_ACK")
            assert ack is not None and ack._signed and link.signed
            assert peer.policy.counts == {}  # nothing we sent was rejected
            assert all(m._signed for m in peer.accepted)  # every frame we sent was signed
            stats = link.rx_stats()
            assert stats["signing"] and stats["rejected"] == {}
        assert (keyfile.parent / "fleet.key.agent.timestamps.json").exists()  # saved on close
    finally:
        peer.close()


def test_unsigned_and_wrongly_signed_frames_are_rejected_counted_and_never_dispatched(keyfile):
    key = load_key(keyfile)
    port = free_udp_port()
    peer = SigningPeer(port, key)
    try:
        with connect(f"udpin://127.0.0.1:{port}", wait_heartbeat_s=5, signing_key=keyfile) as link:
            seen = []
            link.on("COMMAND_ACK", seen.append)
            with peer.lock:  # the vehicle's own address, unsigned then with another key
                plain = M.MAVLink(peer, 1, 1)
                plain.command_ack_send(400, 0)
                other = M.MAVLink(peer, 1, 1)
                other.signing = SigningState(SigningConfig(generate_key())).mavlink_signing()
                other.command_ack_send(400, 0)
                replay = M.MAVLink(_Sink(), 1, 1)
                replay.signing = peer.state.mavlink_signing()
                replay.command_ack_send(400, 0)
                peer.sock.sendto(replay.file.out[0], peer.dest)
                peer.sock.sendto(replay.file.out[0], peer.dest)  # the same signed frame again
            deadline = time.monotonic() + 3
            while time.monotonic() < deadline and sum(link.rx_rejects.values()) < 3:
                time.sleep(0.02)
            assert link.rx_rejects == {"unsigned": 1, "bad_signature": 1, "replay": 1}
            assert len(seen) == 1  # only the first copy of the validly signed one
            assert link.rx_stats()["rejected"] == link.rx_rejects
    finally:
        peer.close()


def test_an_unsigned_vehicle_cannot_become_a_signing_links_target(keyfile):
    port = free_udp_port()
    peer = SigningPeer(port, None)  # no key: sends unsigned heartbeats (allow-listed)
    try:
        with connect(f"udpin://127.0.0.1:{port}", wait_heartbeat_s=None, signing_key=keyfile) as link:
            time.sleep(0.5)
            assert link.target_system == 0 and link.policy.accepted_unauthenticated > 3
            assert link._transport.peer is None and link._transport.unsent > 0  # we told it nothing
    finally:
        peer.close()


def test_provision_a_real_peer_then_the_vehicle_signs_with_the_new_key(tmp_path):
    port = free_udp_port()
    peer = SigningPeer(port, None, key_path=tmp_path / "sd.key")
    new = generate_key()
    try:
        r = provision(f"udpin://127.0.0.1:{port}", new, timeout_s=3)
        assert r.ok, r.message
        assert peer.setup_results[0] is SetupSigningResult.KEY_ACCEPTED
        assert peer.state.active and load_key(tmp_path / "sd.key") == new
        # rotating needs the current key; without it the vehicle keeps the old one
        newer = generate_key()
        bad = provision(f"udpin://127.0.0.1:{free_port_of(peer)}", newer, timeout_s=1, attempts=1)
        assert not bad.ok and "--current-key" in bad.message and peer.state.key == new
        good = provision(f"udpin://127.0.0.1:{free_port_of(peer)}", newer, current_key=new, timeout_s=3)
        assert good.ok and peer.state.key == newer
    finally:
        peer.close()


def free_port_of(peer):
    """Point the peer at a fresh port for the next client (one client per udpin port)."""
    port = free_udp_port()
    peer.dest = ("127.0.0.1", port)
    return port


def test_provision_refuses_an_armed_vehicle(tmp_path):
    port = free_udp_port()
    peer = SigningPeer(port, None, armed=True)
    try:
        r = provision(f"udpin://127.0.0.1:{port}", generate_key(), timeout_s=3)
        assert not r.ok and "armed" in r.message and not peer.state.active
    finally:
        peer.close()


def _fqlsni(*args, timeout=60):
    return subprocess.run([sys.executable, "-m", "offboard.cli", *args], capture_output=True, text=True,
                          timeout=timeout)


def test_keygen_cli_creates_a_0600_key_and_refuses_to_overwrite(tmp_path):
    f = tmp_path / "k.key"
    r = _fqlsni("keygen", str(f))
    assert r.returncode == 0, r.stderr
    assert oct(os.stat(f).st_mode & 0o777) == "0o600" and len(load_key(f)) == 32
    before = f.read_text()
    r = _fqlsni("keygen", str(f))
    assert r.returncode == 2 and "--force" in r.stderr and f.read_text() == before
    assert _fqlsni("keygen", str(f), "--force").returncode == 0 and f.read_text() != before


def test_provision_cli_against_a_real_udp_peer(tmp_path, keyfile):
    port = free_udp_port()
    peer = SigningPeer(port, None, key_path=tmp_path / "sd.key")
    try:
        r = _fqlsni("provision", "--connect", f"udpin://127.0.0.1:{port}", "--signing-key", str(keyfile),
                    "--timeout", "3")
        assert r.returncode == 0, r.stdout + r.stderr
        assert "key accepted" in r.stdout and peer.state.key == load_key(keyfile)
    finally:
        peer.close()
    os.chmod(keyfile, 0o644)
    r = _fqlsni("provision", "--connect", "udpin://127.0.0.1:1", "--signing-key", str(keyfile))
    assert r.returncode == 2 and "chmod 600" in r.stderr and "Traceback" not in r.stderr


def test_connect_rejects_a_bad_key_file_before_opening_anything(tmp_path):
    f = tmp_path / "k.key"
    f.write_text("nope")
    os.chmod(f, 0o600)
    port = free_udp_port()
    with pytest.raises(ValueError, match="64 hexadecimal"):
        connect(f"udpin://127.0.0.1:{port}", signing_key=f)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", port))  # nothing was left bound
