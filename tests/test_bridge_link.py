"""sitl_bridge against a small real-UDP MAVLink autopilot peer (real sockets, real bytes)."""

from __future__ import annotations

import math
import socket
import struct
import threading
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink

from sitl_bridge import CommandError, ParamError, connect, parse_url, px4_modes
from sitl_bridge.mocap import COV_DIAGONAL_INDEX, Pose, PoseForwarder, ForwardConfig
from sitl_bridge.timesync import TimeSyncEstimator

pytestmark = pytest.mark.timeout(30)


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Peer:
    """A minimal PX4-like autopilot: heartbeats, acks, params, TIMESYNC, on loopback UDP."""

    def __init__(self, link_port: int, clock_rate: float = 1.0):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.port = self.sock.getsockname()[1]
        self.dest = ("127.0.0.1", link_port)
        self.mav = mavlink.MAVLink(self, 1, 1)
        self.parser = mavlink.MAVLink(None, 1, 1)
        self.custom_mode = px4_modes.custom_mode_of("POSCTL")
        self.base_mode = px4_modes.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        self.results: dict[int, list[int]] = {}  # command -> results to answer in turn
        self.silent_commands: set[int] = set()
        self.params = {"MPC_THR_HOVER": (0.42, mavlink.MAV_PARAM_TYPE_REAL32),
                       "COM_OF_LOSS_T": (1.0, mavlink.MAV_PARAM_TYPE_REAL32),
                       "EKF2_EV_CTRL": (15.0, mavlink.MAV_PARAM_TYPE_INT32)}
        self.received: list = []
        self.clock_rate = clock_rate
        self.t0 = time.monotonic_ns()
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self.run, daemon=True)
        self.thread.start()

    def write(self, data):
        self.sock.sendto(data, self.dest)

    def vehicle_ns(self) -> int:
        return int((time.monotonic_ns() - self.t0) * self.clock_rate) + 5_000_000_000

    def run(self):
        next_hb = 0.0
        while not self.stop.is_set():
            if time.monotonic() >= next_hb:
                self.mav.heartbeat_send(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4,
                                        self.base_mode, self.custom_mode, mavlink.MAV_STATE_STANDBY)
                next_hb = time.monotonic() + 0.05
            try:
                data, _ = self.sock.recvfrom(65535)
            except (socket.timeout, ConnectionRefusedError):
                continue
            for m in self.parser.parse_buffer(data) or []:
                self.received.append(m)
                self.handle(m)

    def handle(self, m):
        t = m.get_type()
        if t == "COMMAND_LONG":
            if m.command in self.silent_commands:
                return
            queue = self.results.get(m.command)
            result = queue.pop(0) if queue else mavlink.MAV_RESULT_ACCEPTED
            if result == mavlink.MAV_RESULT_ACCEPTED:
                if m.command == mavlink.MAV_CMD_DO_SET_MODE:
                    self.custom_mode = px4_modes.encode(int(m.param2), int(m.param3))
                if m.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
                    armed = px4_modes.MAV_MODE_FLAG_SAFETY_ARMED
                    self.base_mode = (self.base_mode | armed) if m.param1 == 1 else (self.base_mode & ~armed)
            self.mav.command_ack_send(m.command, result)
        elif t == "PARAM_REQUEST_READ":
            name = m.param_id.rstrip("\x00") if isinstance(m.param_id, str) else m.param_id.decode()
            if name in self.params:
                self.send_param(name)
        elif t == "PARAM_SET":
            name = m.param_id.rstrip("\x00") if isinstance(m.param_id, str) else m.param_id.decode()
            value = m.param_value
            if m.param_type == mavlink.MAV_PARAM_TYPE_INT32:
                value = struct.unpack("<i", struct.pack("<f", value))[0]
            self.params[name] = (float(value), m.param_type)
            self.send_param(name)
        elif t == "TIMESYNC" and m.tc1 == 0:
            self.mav.timesync_send(self.vehicle_ns(), m.ts1)

    def send_param(self, name):
        value, ptype = self.params[name]
        wire = value if ptype == mavlink.MAV_PARAM_TYPE_REAL32 else \
            struct.unpack("<f", struct.pack("<i", int(value)))[0]
        self.mav.param_value_send(name.encode(), wire, ptype, len(self.params), 0)

    def of_type(self, t):
        return [m for m in list(self.received) if m.get_type() == t]

    def close(self):
        self.stop.set()
        self.thread.join(1)
        self.sock.close()


@pytest.fixture
def peer_link():
    port = free_udp_port()
    peer = Peer(port)
    link = connect(f"udpin://127.0.0.1:{port}", wait_heartbeat_s=5, heartbeat_rate_hz=20)
    yield peer, link
    link.close()
    peer.close()


@pytest.mark.parametrize("url,kind,host,port", [
    ("udpin://0.0.0.0:14540", "udpin", "0.0.0.0", 14540),
    ("udp://:14540", "udpin", "0.0.0.0", 14540),
    ("udpout://10.0.0.2:14580", "udpout", "10.0.0.2", 14580),
    ("tcpout://127.0.0.1:5760", "tcpout", "127.0.0.1", 5760),
    ("udpin:0.0.0.0:14550", "udpin", "0.0.0.0", 14550),
    ("udpout:localhost:14556", "udpout", "localhost", 14556),
    ("tcp:127.0.0.1:5760", "tcpout", "127.0.0.1", 5760),
])
def test_url_forms_parse(url, kind, host, port):
    ep = parse_url(url)
    assert (ep.kind, ep.host, ep.port) == (kind, host, port)


def test_serial_urls_parse_device_and_baud():
    assert parse_url("serial:///dev/ttyUSB0:921600").device == "/dev/ttyUSB0"
    assert parse_url("serial:///dev/ttyUSB0:921600").baud == 921600
    assert parse_url("/dev/ttyACM0", baud=115200).baud == 115200


@pytest.mark.parametrize("bad,needle", [("", "empty"), ("carrier-pigeon://x:1", "unknown scheme"),
                                         ("udpin://0.0.0.0:abc", "not a number"),
                                         ("udpin://0.0.0.0:70000", "out of range"),
                                         ("udpin://nohostport", "host:port")])
def test_bad_urls_say_what_is_wrong(bad, needle):
    with pytest.raises(ValueError, match=needle):
        parse_url(bad)


def test_discovers_target_and_sends_onboard_heartbeat(peer_link):
    peer, link = peer_link
    assert (link.target_system, link.target_component) == (1, 1)
    assert link.status.mode == "POSCTL" and not link.status.armed
    deadline = time.monotonic() + 2
    while not peer.of_type("HEARTBEAT") and time.monotonic() < deadline:
        time.sleep(0.01)
    hb = peer.of_type("HEARTBEAT")[0]
    assert hb.type == mavlink.MAV_TYPE_ONBOARD_CONTROLLER
    assert hb.autopilot == mavlink.MAV_AUTOPILOT_INVALID
    assert hb.get_srcComponent() == mavlink.MAV_COMP_ID_ONBOARD_COMPUTER


def test_no_vehicle_times_out_with_clear_error():
    port = free_udp_port()
    with pytest.raises(Exception, match="no vehicle HEARTBEAT"):
        connect(f"udpin://127.0.0.1:{port}", wait_heartbeat_s=0.3)


def test_set_mode_and_arm_are_acknowledged_and_seen_in_heartbeat(peer_link):
    peer, link = peer_link
    link.set_mode("HOLD", wait_s=2)
    assert link.status.mode == "AUTO.LOITER"
    link.arm()
    assert link.wait_armed(True, 2)
    link.disarm()
    assert link.wait_armed(False, 2)


def test_rejected_command_names_command_and_result(peer_link):
    peer, link = peer_link
    peer.results[mavlink.MAV_CMD_COMPONENT_ARM_DISARM] = [mavlink.MAV_RESULT_TEMPORARILY_REJECTED]
    with pytest.raises(CommandError, match="MAV_CMD_COMPONENT_ARM_DISARM: MAV_RESULT_TEMPORARILY_REJECTED"):
        link.arm()


def test_unacknowledged_command_is_retried_then_fails(peer_link):
    peer, link = peer_link
    peer.silent_commands.add(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL)
    with pytest.raises(CommandError, match="MAV_CMD_SET_MESSAGE_INTERVAL: no COMMAND_ACK") as ei:
        link.set_message_interval("ATTITUDE_QUATERNION", 50.0, timeout_s=0.1, retries=2)
    assert ei.value.result is None
    sent = [m for m in peer.of_type("COMMAND_LONG") if m.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL]
    assert [m.confirmation for m in sent] == [0, 1, 2]
    assert sent[0].param1 == mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION
    assert sent[0].param2 == pytest.approx(20000.0)


def test_params_read_and_set_including_px4_int_encoding(peer_link):
    peer, link = peer_link
    assert link.get_param("MPC_THR_HOVER") == pytest.approx(0.42)
    assert link.get_param("EKF2_EV_CTRL") == 15.0
    assert link.set_param("EKF2_EV_CTRL", 11) == 11.0
    assert peer.params["EKF2_EV_CTRL"][0] == 11.0
    with pytest.raises(ParamError, match="NO_SUCH_PARAM"):
        link.get_param("NO_SUCH_PARAM", timeout_s=0.1, retries=1)


def test_timesync_measures_offset_rate_and_rtt():
    port = free_udp_port()
    peer = Peer(port, clock_rate=4.0)  # a simulator at --speed 4
    link = connect(f"udpin://127.0.0.1:{port}", wait_heartbeat_s=5, timesync_rate_hz=40)
    try:
        deadline = time.monotonic() + 5
        while len(link.timesync.samples) < 10 and time.monotonic() < deadline:
            time.sleep(0.02)
        ts = link.timesync
        assert len(ts.samples) >= 10
        assert 0 < ts.rtt_ms < 200
        assert ts.rate == pytest.approx(4.0, rel=0.1)
        err_ms = (ts.to_vehicle_ns(time.monotonic_ns()) - peer.vehicle_ns()) / 1e6
        assert abs(err_ms) < 30
    finally:
        link.close()
        peer.close()


def test_timesync_estimator_rejects_slow_exchanges():
    est = TimeSyncEstimator()
    for k in range(5):
        assert est.add_exchange(k * 10**9, 7 * 10**9 + k * 10**9 + 500_000, k * 10**9 + 1_000_000)
    assert est.offset_ns == pytest.approx(7 * 10**9, abs=10_000)
    assert not est.add_exchange(10 * 10**9, 1, 10 * 10**9 + 400_000_000)  # 400 ms RTT
    assert est.rejected == 1


def test_pose_forwarded_as_vision_odometry_with_covariance(peer_link):
    """Stamped in OUR clock, the one our TIMESYNC answers carry: PX4's Timesync::sync_stamp adds
    its offset to it (sent in the vehicle's clock the offset was added twice: EKF2 dropped vision
    ~50 s in wherever the clocks differ). The peer's clock here is 7 s ahead of ours."""
    peer, link = peer_link
    link.timesync.samples.clear()
    now = time.monotonic_ns()
    for k in range(3):
        t = now - (3 - k) * 10**9
        link.timesync.add_exchange(t, t + 7 * 10**9 + 500_000, t + 1_000_000)
    fwd = PoseForwarder(link)
    capture_vehicle_usec = (now + 7 * 10**9) // 1000 - 20_000  # captured 20 ms ago, vehicle clock
    pose = Pose(capture_vehicle_usec, (1.0, -2.0, -1.5), (math.cos(0.2), 0.0, 0.0, math.sin(0.2)))
    fwd.forward(pose)
    deadline = time.monotonic() + 2
    while not peer.of_type("ODOMETRY") and time.monotonic() < deadline:
        time.sleep(0.01)
    m = peer.of_type("ODOMETRY")[0]
    assert abs(m.time_usec - (now // 1000 - 20_000)) < 100  # the capture time in our clock
    assert m.estimator_type == mavlink.MAV_ESTIMATOR_TYPE_VISION
    assert m.frame_id == mavlink.MAV_FRAME_LOCAL_NED
    assert (m.x, m.y, m.z) == pytest.approx((1.0, -2.0, -1.5))
    assert all(m.pose_covariance[i] > 0 for i in COV_DIAGONAL_INDEX)
    assert math.isnan(m.velocity_covariance[0])
    assert not peer.of_type("ATT_POS_MOCAP")
    PoseForwarder(link, ForwardConfig(message="vision_position_estimate")).forward(pose)
    deadline = time.monotonic() + 2
    while not peer.of_type("VISION_POSITION_ESTIMATE") and time.monotonic() < deadline:
        time.sleep(0.01)
    v = peer.of_type("VISION_POSITION_ESTIMATE")[0]
    assert v.yaw == pytest.approx(0.4, abs=1e-5) and v.usec == m.time_usec  # the same clock


def test_attitude_and_rate_targets_carry_thrust_and_mask(peer_link):
    peer, link = peer_link
    link.send_attitude_target((1, 0, 0, 0), 0.45, 10)
    link.send_rates_target((0.1, -0.2, 0.3), 0.5, 20)
    deadline = time.monotonic() + 2
    while len(peer.of_type("SET_ATTITUDE_TARGET")) < 2 and time.monotonic() < deadline:
        time.sleep(0.01)
    att, rates = peer.of_type("SET_ATTITUDE_TARGET")[:2]
    assert att.type_mask == 7 and att.thrust == pytest.approx(0.45) and att.target_system == 1
    assert rates.type_mask == 128 and rates.body_pitch_rate == pytest.approx(-0.2)


def test_garbage_bytes_do_not_kill_the_link(peer_link):
    peer, link = peer_link
    peer.sock.sendto(b"\xfd\x09garbage-not-mavlink" * 5, peer.dest)
    time.sleep(0.2)
    link.set_mode("POSCTL", wait_s=2)
    assert link.rx_error is None
    assert link.bad_packets > 0


def test_batch_sends_several_messages_in_one_datagram(peer_link):
    peer, link = peer_link
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(2.0)
    link._transport.peer = sock.getsockname()  # redirect our sends to a raw listener
    with link.batch():
        link.send_attitude_target((1, 0, 0, 0), 0.3)
        PoseForwarder(link).forward(Pose(1000, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0)))
    while True:  # skip heartbeats sent meanwhile
        data, _ = sock.recvfrom(65535)
        msgs = mavlink.MAVLink(None).parse_buffer(data) or []
        if any(m.get_type() != "HEARTBEAT" for m in msgs):
            break
    sock.close()
    assert [m.get_type() for m in msgs] == ["SET_ATTITUDE_TARGET", "ODOMETRY"]


def test_messages_pymavlink_does_not_know_keep_their_sender_and_sequence(peer_link):
    """PX4 sends ESC_INFO (290) and ESC_STATUS (291) at 10 Hz, ids pymavlink 2.4's common dialect
    lacks: they share its sequence numbers, so dropped from the count they were 6 % "packet loss"
    on a link that lost nothing (found against PX4 on our HIL backend)."""
    peer, link = peer_link
    time.sleep(0.3)
    lost0 = link.seq_lost
    with link.subscribe("*") as sub:
        for _ in range(20):  # an unknown message between two known ones, from the same sender
            seq = peer.mav.seq
            peer.mav.seq = (seq + 1) % 256
            payload = bytes(range(10))
            frame = bytes([0xFD, len(payload), 0, 0, seq, 1, 1]) + (290).to_bytes(3, "little") + payload
            peer.write(frame + b"\x00\x00")  # no CRC can be checked for an unknown id
            peer.mav.heartbeat_send(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 0, 0)
        deadline = time.monotonic() + 2
        unknown = []
        while len(unknown) < 20 and time.monotonic() < deadline:
            m = sub.get(0.1)
            if m is not None and m.get_type() == "UNKNOWN_290":
                unknown.append(m)
    assert len(unknown) == 20
    assert all(m.get_srcSystem() == 1 and m.get_srcComponent() == 1 for m in unknown)
    assert link.seq_lost == lost0, (link.seq_lost, lost0)


def test_sequence_gaps_count_as_loss(peer_link):
    peer, link = peer_link
    time.sleep(0.3)
    assert link.seq_received > 3 and link.seq_lost == 0 and link.mavlink_version == 2
    peer.mav.seq = (peer.mav.seq + 5) % 256  # five messages "lost" on the way
    time.sleep(0.3)
    assert link.seq_lost == 5
    assert 0 < link.loss_fraction < 0.5
