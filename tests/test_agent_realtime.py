"""The agent's real-time plumbing: the quiet window that keeps background threads off the
interpreter while a period runs, the direct ATT_POS_MOCAP decoder, and the pose source that
reads its socket in the calling thread (real UDP sockets on loopback, real MAVLink bytes)."""

from __future__ import annotations

import os
import socket
import threading
import time

os.environ.setdefault("MAVLINK20", "1")
from mavlink_sink import Sink  # noqa: E402  (tests/mavlink_sink.py)
from pymavlink.dialects.v20 import common as M  # noqa: E402

from offboard.agent.fast_mavlink import decode_att_pos_mocap  # noqa: E402
from offboard.agent.pose_sources import MocapLinkSource  # noqa: E402
from offboard.flightlog import FlightLog  # noqa: E402
from simulator.launch import free_udp_port  # noqa: E402
from sitl_bridge.connection import connect  # noqa: E402
from sitl_bridge.quiet import QuietWindow  # noqa: E402


def _mocap_frames(n: int, mavlink1: bool = False, start_usec: int = 1_000_000) -> list[bytes]:
    sink = Sink()
    mav = M.MAVLink(sink, 200, 1, use_native=False)
    if mavlink1:
        mav.WIRE_PROTOCOL_VERSION = "1.0"
    for k in range(n):
        q = [0.99, 0.01 * k, -0.02, 0.1]
        # zero x (and often z): MAVLink 2 truncates trailing zero bytes of the payload
        mav.send(mav.att_pos_mocap_encode(start_usec + 10_000 * k, q, 0.0, 0.5 - 0.1 * k, 0.0 if k % 2 else -1.0),
                 force_mavlink1=mavlink1)
    return sink.out


def test_fast_mocap_decoder_equals_pymavlink_parser_incl_truncated_payloads():
    frames = _mocap_frames(40)
    datagram = b"".join(frames[:3])  # several frames in one datagram
    ref = M.MAVLink(None, 1, 1)
    for data in frames + [datagram]:
        fast = decode_att_pos_mocap(data)
        assert fast is not None and fast[1:] == (0, 0)
        slow = ref.parse_buffer(data)
        assert [(m.time_usec, tuple(m.q), (m.x, m.y, m.z), m.get_srcSystem(), m.get_srcComponent())
                for m in slow] == fast[0]


def test_fast_mocap_decoder_counts_bad_crc_and_skips_foreign_and_defers_the_rest():
    frame = bytearray(_mocap_frames(1)[0])
    frame[-1] ^= 0xFF  # broken CRC
    sink = Sink()
    M.MAVLink(sink, 200, 1).send(M.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))
    hb = sink.out[0]
    assert decode_att_pos_mocap(bytes(frame)) == ([], 0, 1)
    samples, foreign, bad = decode_att_pos_mocap(hb + _mocap_frames(1)[0])
    assert (len(samples), foreign, bad) == (1, 1, 0)
    assert decode_att_pos_mocap(_mocap_frames(1, mavlink1=True)[0]) is None  # MAVLink 1: pymavlink's job
    assert decode_att_pos_mocap(b"\x00junk" + _mocap_frames(1)[0]) is None
    assert decode_att_pos_mocap(_mocap_frames(1)[0][:-3]) is None  # truncated frame


def test_mocap_source_reads_in_the_calling_thread_with_read_times_and_counts():
    threads_before = set(threading.enumerate())
    port = free_udp_port()
    src = MocapLinkSource(f"udpin://127.0.0.1:{port}")
    assert not set(threading.enumerate()) - threads_before  # no receive thread of its own
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        frames = _mocap_frames(5)
        assert src.receive(0.05) is None  # nothing sent yet: times out
        before = time.monotonic()
        tx.sendto(b"".join(frames[:2]), ("127.0.0.1", port))  # two poses in one datagram
        tx.sendto(b"\xfd\x05garbage", ("127.0.0.1", port))
        tx.sendto(_mocap_frames(1, mavlink1=True, start_usec=9_000_000)[0], ("127.0.0.1", port))
        p1 = src.receive(1.0)
        assert p1 is not None and p1.time_usec == 1_000_000
        assert before <= src.read_wall_s <= time.monotonic()
        assert src.receive(0.0).time_usec == 1_010_000  # second of the same datagram, no wait
        p3 = src.receive(1.0)  # the garbage is counted, the MAVLink 1 pose still arrives
        assert p3 is not None and p3.time_usec == 9_000_000
        assert src.bad >= 1 and src.received == 3
    finally:
        tx.close()
        src.close()


def test_closed_pose_transport_reads_as_no_pose_not_a_crash():
    src = MocapLinkSource(f"udpin://127.0.0.1:{free_udp_port()}")
    src.transport.sock.close()
    t0 = time.monotonic()
    assert src.receive(0.05) is None
    assert src.error and time.monotonic() - t0 >= 0.04


def test_quiet_window_holds_background_threads_until_release_or_expiry():
    q = QuietWindow(lead_s=0.002, max_late_s=0.2)
    q.hold()  # no window announced: returns at once
    assert q.holds == 0
    due = time.monotonic() + 0.001  # inside the lead already
    q.release(due)
    done = threading.Event()

    def worker():
        q.hold()
        done.set()

    th = threading.Thread(target=worker)
    th.start()
    assert not done.wait(0.05)  # held: the control thread has not sent yet
    q.release(time.monotonic() + 10.0)  # period done: the next window is far away
    assert done.wait(1.0)
    th.join()
    assert q.holds == 1 and q.expired == 0
    # a late pose: the window ends by itself after max_late_s
    q2 = QuietWindow(lead_s=0.001, max_late_s=0.03)
    q2.release(time.monotonic())
    t0 = time.monotonic()
    q2.hold()
    assert 0.02 <= time.monotonic() - t0 < 0.5 and q2.expired == 1
    q2.hold()  # past the window: no second wait
    assert q2.holds == 1


def test_quiet_window_is_bounded_by_the_period_and_can_be_disabled():
    q = QuietWindow(lead_s=0.0015, max_late_s=0.003)
    now = time.monotonic()
    q.release(now + 0.001, period_s=0.002)  # a fast-forwarded loop: window 0.3 ms / 0.6 ms
    assert not q.active(now) and q.active(now + 0.0008) and not q.active(now + 0.0017)
    q.disable()
    assert not q.active(now + 0.001)


def test_link_receive_thread_waits_in_the_window_and_stamps_arrival_first():
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    link = connect(f"udpout://127.0.0.1:{rx.getsockname()[1]}", wait_heartbeat_s=None, heartbeat_rate_hz=0.0)
    tx = rx  # the vehicle's own socket: a udpout link hears only its configured peer (pinned)
    try:
        link.quiet = q = QuietWindow(lead_s=0.5, max_late_s=0.5)
        q.release(time.monotonic() + 0.1)  # window open now for ~0.6 s
        sink = Sink()
        M.MAVLink(sink, 1, 1).send(M.MAVLink_heartbeat_message(2, 12, 0x81, 6 << 16, 4, 3))
        sent = time.monotonic()
        tx.sendto(sink.out[0], ("127.0.0.1", link._transport.local_port))
        time.sleep(0.15)
        assert "HEARTBEAT" not in link.latest  # held: not parsed while the period "runs"
        q.release(time.monotonic() + 60.0)
        deadline = time.monotonic() + 2.0
        while "HEARTBEAT" not in link.latest and time.monotonic() < deadline:
            time.sleep(0.01)
        assert link.status.offboard and link.status.armed
        assert link.status.wall_s - sent < 0.1  # stamped at arrival, not after the hold
    finally:
        link.close()
        rx.close()


def test_flight_log_writer_formats_rows_outside_the_window(tmp_path):
    q = QuietWindow(lead_s=0.5, max_late_s=0.5)
    q.release(time.monotonic() + 0.1)
    log = FlightLog(tmp_path, ["t_s", "x"], flush_interval_s=0.01, quiet=q)
    log.row((1.0, 2.0))
    time.sleep(0.15)
    assert log.counters.rows_written == 0  # held in the window
    q.release(None)
    deadline = time.monotonic() + 2.0
    while log.counters.rows_written == 0 and time.monotonic() < deadline:
        time.sleep(0.01)
    log.close()
    assert log.counters.rows_written == 1 and (tmp_path / "flight.csv").read_text().splitlines()[1] == "1,2"


def test_mocap_source_reads_past_a_non_pose_datagram_to_the_waiting_pose():
    port = free_udp_port()
    src = MocapLinkSource(f"udpin://127.0.0.1:{port}")
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sink = Sink()
        M.MAVLink(sink, 200, 1).send(M.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3))
        tx.sendto(sink.out[0], ("127.0.0.1", port))  # a bridge's HEARTBEAT first
        tx.sendto(_mocap_frames(1)[0], ("127.0.0.1", port))
        time.sleep(0.05)  # both are waiting in the socket
        pose = src.receive(0.0)  # the agent's backlog drain: must not stop at the HEARTBEAT
        assert pose is not None and pose.time_usec == 1_000_000 and src.foreign == 1
    finally:
        tx.close()
        src.close()


def test_timesync_request_is_answered_inside_a_window_with_its_arrival_time():
    from sitl_bridge.connection import _carries_timesync

    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(2.0)
    link = connect(f"udpout://127.0.0.1:{rx.getsockname()[1]}", wait_heartbeat_s=None, heartbeat_rate_hz=0.0)
    tx = rx  # the vehicle's own socket: a udpout link hears only its configured peer (pinned)
    try:
        link.quiet = q = QuietWindow(lead_s=1.0, max_late_s=1.0)
        q.release(time.monotonic() + 0.5)  # a window open for the next ~1.5 s
        sink = Sink()
        vehicle = M.MAVLink(sink, 1, 1)
        vehicle.send(M.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3))
        vehicle.send(M.MAVLink_timesync_message(0, 123456789))  # the vehicle asks for our clock
        assert _carries_timesync(b"".join(sink.out)) and not _carries_timesync(sink.out[0])
        t0 = time.monotonic()
        tx.sendto(b"".join(sink.out), ("127.0.0.1", link._transport.local_port))
        parser = M.MAVLink(None, 2, 2)
        while True:
            reply = [m for m in parser.parse_buffer(rx.recv(2048)) or [] if m.get_type() == "TIMESYNC"]
            if reply:
                break
        assert time.monotonic() - t0 < 0.5  # not held until the window ends
        assert reply[0].ts1 == 123456789 and abs(reply[0].tc1 * 1e-9 - t0) < 0.2
    finally:
        q.disable()
        tx.close()
        link.close()
        rx.close()


def test_vehicle_source_keeps_the_pair_when_odometry_is_in_a_frame_it_cannot_use():
    from offboard.agent.pose_sources import VehiclePoseSource

    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    link = connect(f"udpout://127.0.0.1:{rx.getsockname()[1]}", wait_heartbeat_s=None, heartbeat_rate_hz=0.0)
    src = VehiclePoseSource(link, request=False)
    tx = rx  # the vehicle's own socket: a udpout link hears only its configured peer (pinned)
    try:
        sink = Sink()
        v = M.MAVLink(sink, 1, 1)
        nan21 = [float("nan")] + [0.0] * 20
        v.send(M.MAVLink_odometry_message(5_000_000, M.MAV_FRAME_BODY_FRD, M.MAV_FRAME_BODY_FRD, 1, 2, -3,
                                          [1, 0, 0, 0], 0, 0, 0, 0, 0, 0, nan21, nan21, 0, 1, 100))
        v.send(M.MAVLink_attitude_quaternion_message(5000, 1, 0, 0, 0, 0, 0, 0))
        v.send(M.MAVLink_local_position_ned_message(5010, 0.5, 0.25, -1.0, 0, 0, 0))
        for frame in sink.out:
            tx.sendto(frame, ("127.0.0.1", link._transport.local_port))
        pose = src.receive(2.0)
        assert pose is not None and pose.pos_ned_m == (0.5, 0.25, -1.0) and src.bad == 1
    finally:
        src.close()
        link.close()
        rx.close()
