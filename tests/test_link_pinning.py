"""UDP pinning: a link keeps its configured peer or the first autopilot that sent a valid
HEARTBEAT, never follows later senders, and counts what it drops (issue 10, case 3)."""

from __future__ import annotations

import socket
import threading
import time

import pytest
from pymavlink.dialects.v20 import common as M

from offboard.agent.fast_mavlink import AttitudeTargetPacker
from signing_peer import SigningPeer, free_udp_port
from sitl_bridge import connect

pytestmark = pytest.mark.timeout(60)


def udp_socket():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(0.05)
    return s


def received(sock, dur_s):
    out = []
    deadline = time.monotonic() + dur_s
    while time.monotonic() < deadline:
        try:
            out.append(sock.recvfrom(65535)[0])
        except socket.timeout:
            pass
    return out


def test_junk_from_another_port_does_not_redirect_our_sends_and_is_counted():
    port = free_udp_port()
    peer = SigningPeer(port)
    attacker = udp_socket()
    try:
        with connect(f"udpin://127.0.0.1:{port}", wait_heartbeat_s=5, heartbeat_rate_hz=50) as link:
            assert link._transport.peer == ("127.0.0.1", peer.port)
            stop = threading.Event()

            def flood():
                while not stop.is_set():
                    attacker.sendto(b"\x00", ("127.0.0.1", port))  # 1-byte junk, as in issue 10
                    time.sleep(0.001)

            t = threading.Thread(target=flood, daemon=True)
            t.start()
            p = AttitudeTargetPacker(1, 1)
            for k in range(30):  # setpoints while the junk arrives
                link.send(p.set_attitude((1, 0, 0, 0), 0.5, k))
                time.sleep(0.01)
            got = received(attacker, 0.3)
            stop.set()
            t.join()
            assert got == []  # nothing of ours went to the junk's sender
            assert link._transport.peer == ("127.0.0.1", peer.port)
            assert len(peer.of_type("SET_ATTITUDE_TARGET")) == 30
            assert link.rx_rejects["foreign_address"] > 50
            assert link.rx_stats()["peer"] == f"127.0.0.1:{peer.port}"
            assert link.heartbeat_age_s() < 0.5  # the vehicle's traffic still flows
    finally:
        attacker.close()
        peer.close()


def test_a_forged_heartbeat_from_a_later_sender_cannot_take_the_link():
    port = free_udp_port()
    peer = SigningPeer(port)
    rogue = udp_socket()
    try:
        with connect(f"udpin://127.0.0.1:{port}", wait_heartbeat_s=5, heartbeat_rate_hz=20) as link:
            mav = M.MAVLink(None, 1, 1)  # the vehicle's own sysid, from another address
            hb = mav.heartbeat_encode(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, 0, 0, 4).pack(mav)
            for _ in range(20):
                rogue.sendto(hb, ("127.0.0.1", port))
                time.sleep(0.01)
            assert received(rogue, 0.3) == []
            assert link._transport.peer == ("127.0.0.1", peer.port)
            assert link.rx_rejects["foreign_address"] >= 20
    finally:
        rogue.close()
        peer.close()


def test_before_pinning_nothing_is_sent_and_junk_does_not_pin():
    port = free_udp_port()
    junk = udp_socket()
    with connect(f"udpin://127.0.0.1:{port}", wait_heartbeat_s=None, heartbeat_rate_hz=50) as link:
        for _ in range(10):
            junk.sendto(b"\xfd\x09garbage", ("127.0.0.1", port))
        gcs = M.MAVLink(None, 255, 190)  # a ground station's heartbeat is not an autopilot's
        junk.sendto(gcs.heartbeat_encode(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 4).pack(gcs),
                    ("127.0.0.1", port))
        assert received(junk, 0.3) == []
        assert link._transport.peer is None and link._transport.unsent > 5
        assert link.rx_rejects.get("bad_data", 0) >= 10 and link.target_system == 0
        # then the vehicle shows up and is pinned
        peer = SigningPeer(port)
        try:
            link.wait_heartbeat(3)
            assert link._transport.peer == ("127.0.0.1", peer.port)
        finally:
            peer.close()
    junk.close()


def test_a_torn_frame_does_not_eat_the_next_datagram():
    port = free_udp_port()
    with connect(f"udpin://127.0.0.1:{port}", wait_heartbeat_s=None) as link:
        peer = SigningPeer(port, hb_period_s=10)  # one heartbeat, then quiet
        try:
            link.wait_heartbeat(3)
            mav = M.MAVLink(None, 1, 1)
            n0 = link.rx_counts.get("HEARTBEAT", 0)
            for _ in range(5):  # a lone start byte, then a whole frame
                peer.sock.sendto(b"\xfd", peer.dest)
                peer.sock.sendto(mav.heartbeat_encode(2, 12, 0, 0, 4).pack(mav), peer.dest)
            deadline = time.monotonic() + 2
            while time.monotonic() < deadline and link.rx_counts.get("HEARTBEAT", 0) < n0 + 5:
                time.sleep(0.02)
            assert link.rx_counts["HEARTBEAT"] == n0 + 5
            assert link.rx_rejects["bad_data"] == 5
        finally:
            peer.close()


def test_udpout_talks_only_to_its_configured_peer():
    vehicle = udp_socket()
    other = udp_socket()
    with connect(f"udpout://127.0.0.1:{vehicle.getsockname()[1]}", wait_heartbeat_s=None,
                 heartbeat_rate_hz=20) as link:
        our_port = link._transport.local_port
        data = received(vehicle, 0.3)
        assert data, "our heartbeat goes out at once on udpout"
        mav = M.MAVLink(None, 1, 1)
        hb = mav.heartbeat_encode(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, 0, 0, 4).pack(mav)
        other.sendto(hb, ("127.0.0.1", our_port))
        time.sleep(0.2)
        assert link.target_system == 0 and link.rx_rejects == {"foreign_address": 1}
        vehicle.sendto(hb, ("127.0.0.1", our_port))
        link.wait_heartbeat(2)
        assert link.target_system == 1 and received(other, 0.2) == []
    vehicle.close()
    other.close()


def test_a_configured_udpin_peer_is_kept_from_the_start():
    port = free_udp_port()
    peer = SigningPeer(port)
    try:
        with connect(f"udpin://127.0.0.1:{port}", wait_heartbeat_s=None, peer=("127.0.0.1", 9)) as link:
            time.sleep(0.3)  # the real vehicle's heartbeats come from another address
            assert link.target_system == 0 and link.rx_rejects["foreign_address"] > 3
    finally:
        peer.close()
