"""The agent's offboard protocol and failsafes against a PX4-like peer over real UDP.

The peer answers like PX4 v1.15 does where it matters here: OFFBOARD is refused without a
recent setpoint stream (TEMPORARILY_REJECTED), arming needs OFFBOARD with the stream,
AUTO.LAND disarms a short while later; until ``ready_at_s`` it boots as PX4 does (HEARTBEAT
UNINIT, no SYS_STATUS pre-arm bit, no ATTITUDE, arming TEMPORARILY_REJECTED with PX4's
STATUSTEXT). It streams ATT_POS_MOCAP (vehicle on the ground) to the agent's pose port, and
records everything it receives.
"""

from __future__ import annotations

import socket
import struct
import textwrap
import threading
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink

from offboard.agent import Agent, AgentConfig
from offboard.agent.pose_sources import MocapLinkSource
from offboard.mission import load_mission
from sitl_bridge import connect, px4_modes

pytestmark = pytest.mark.timeout(60)

OFFBOARD = px4_modes.custom_mode_of("OFFBOARD")
LAND = px4_modes.custom_mode_of("AUTO.LAND")
LOITER = px4_modes.custom_mode_of("AUTO.LOITER")
ARMED = px4_modes.MAV_MODE_FLAG_SAFETY_ARMED


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class PX4Peer:
    def __init__(self, link_port: int, pose_port: int, mode: str = "POSCTL", ready_at_s: float = 0.0):
        self.ready_at_s = ready_at_s
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.002)
        self.dest = ("127.0.0.1", link_port)
        self.pose_dest = ("127.0.0.1", pose_port)
        self.mav = mavlink.MAVLink(self, 1, 1)
        self.mocap = mavlink.MAVLink(None, 200, 1)
        self.parser = mavlink.MAVLink(None, 1, 1)
        self.custom_mode = px4_modes.custom_mode_of(mode)
        self.armed = False
        self.t0 = time.monotonic()
        self.last_sp = -1.0
        self.land_since = None
        self.pose_on = True
        self.log: list[tuple[float, object]] = []
        self.arm_requests: list[float] = []
        self.pos_ned_m = (0.0, 0.0, 0.0)
        self.stamp_shift_us = 0
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self.run, daemon=True)
        self.thread.start()

    def now(self) -> float:
        return time.monotonic() - self.t0

    def write(self, data):
        self.sock.sendto(data, self.dest)

    def set_mode(self, name: str):
        self.custom_mode = px4_modes.custom_mode_of(name)

    def run(self):
        next_hb = next_pose = 0.0
        while not self.stop.is_set():
            t = self.now()
            if t >= next_hb:
                base = px4_modes.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (ARMED if self.armed else 0)
                ready = self.ready
                state = (mavlink.MAV_STATE_ACTIVE if self.armed else mavlink.MAV_STATE_STANDBY) if ready \
                    else mavlink.MAV_STATE_UNINIT
                self.mav.heartbeat_send(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, base,
                                        self.custom_mode, state)
                health = mavlink.MAV_SYS_STATUS_PREARM_CHECK if ready else 0  # PX4: health only
                self.mav.sys_status_send(0, 0, health, 0, 12000, -1, -1, 0, 0, 0, 0, 0, 0)
                if ready:
                    self.mav.attitude_send(1000 + int(t * 1000), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
                next_hb = t + 0.1
            if t >= next_pose:
                if self.pose_on:  # stamped on the 10 ms capture grid, as a mocap system does
                    usec = 1_000_000 + 10_000 * int(round(next_pose * 100)) + self.stamp_shift_us
                    msg = self.mocap.att_pos_mocap_encode(usec, [1, 0, 0, 0], *self.pos_ned_m)
                    self.sock.sendto(msg.pack(self.mocap), self.pose_dest)
                next_pose += 0.01
            if self.custom_mode == OFFBOARD and self.armed and t - self.last_sp > 0.5:
                self.set_mode("POSCTL")  # PX4's offboard-loss failsafe
            if self.custom_mode == LAND and self.armed:
                self.land_since = self.land_since or t
                if t - self.land_since > 0.3:
                    self.armed = False
            try:
                data, _ = self.sock.recvfrom(65535)
            except (socket.timeout, ConnectionRefusedError):
                continue
            for m in self.parser.parse_buffer(data) or []:
                self.log.append((self.now(), m))
                self.handle(m)

    def handle(self, m):
        t = m.get_type()
        if t == "SET_ATTITUDE_TARGET" and not (m.type_mask & 64):
            self.last_sp = self.now()
        elif t == "COMMAND_LONG":
            r = mavlink.MAV_RESULT_ACCEPTED
            if m.command == mavlink.MAV_CMD_DO_SET_MODE:
                want = px4_modes.encode(int(m.param2), int(m.param3))
                if want == OFFBOARD and self.now() - self.last_sp > 0.5:
                    r = mavlink.MAV_RESULT_TEMPORARILY_REJECTED
                else:
                    self.custom_mode = want
            elif m.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
                if m.param1 == 1:
                    self.arm_requests.append(self.now())
                    if not self.ready:
                        r = mavlink.MAV_RESULT_TEMPORARILY_REJECTED
                        self.mav.statustext_send(mavlink.MAV_SEVERITY_CRITICAL,
                                                 b"Arming denied: Resolve system health failures first\t")
                    elif self.custom_mode == OFFBOARD and self.now() - self.last_sp > 0.5:
                        r = mavlink.MAV_RESULT_DENIED
                    elif self.custom_mode == OFFBOARD and not self.armed and self.refuse_arm_in_offboard:
                        r = mavlink.MAV_RESULT_TEMPORARILY_REJECTED
                    else:
                        self.armed = True
                else:
                    self.armed = False
            self.mav.command_ack_send(m.command, r)
        elif t == "PARAM_REQUEST_READ":
            name = m.param_id.split("\x00")[0] if isinstance(m.param_id, str) else m.param_id.decode()
            if name == "COM_OBL_RC_ACT":  # Land, as the agent requires before arming; INT32 bytewise
                wire = struct.unpack("<f", struct.pack("<i", self.obl_rc_act))[0]
                self.mav.param_value_send(b"COM_OBL_RC_ACT", wire, mavlink.MAV_PARAM_TYPE_INT32, 2, 1)
            else:
                self.mav.param_value_send(b"MPC_THR_HOVER", 0.45, mavlink.MAV_PARAM_TYPE_REAL32, 2, 0)

    refuse_arm_in_offboard = False

    @property
    def ready(self) -> bool:
        """Booted, and not disarmed in OFFBOARD without a setpoint stream (PX4 v1.15.4: the
        mode's requirement fails there, HEARTBEAT UNINIT, no pre-arm bit)."""
        no_stream = self.custom_mode == OFFBOARD and not self.armed and self.now() - self.last_sp > 0.5
        return self.now() >= self.ready_at_s and not no_stream
    obl_rc_act = 4

    def received(self, mtype, pred=lambda m: True):
        return [(t, m) for t, m in list(self.log) if m.get_type() == mtype and pred(m)]

    def close(self):
        self.stop.set()
        self.thread.join(1)
        self.sock.close()


MISSION = """
[mission]
name = "proto"
[limits]
pose_timeout_s = 0.1
hold_s = 0.3
[[phase]]
kind = "takeoff"
height_m = 0.2
duration_s = 0.5
[[phase]]
kind = "hold"
duration_s = {hold}
[[phase]]
kind = "land"
speed_m_s = 1.0
duration_s = 1.0
"""


@pytest.fixture
def rig(tmp_path):
    made = []

    def make(hold_s=0.2, mode="POSCTL", ready_at_s=0.0, **agent_kw):
        link_port, pose_port = free_port(), free_port()
        peer = PX4Peer(link_port, pose_port, mode, ready_at_s)
        link = connect(f"udpin://127.0.0.1:{link_port}", wait_heartbeat_s=5, heartbeat_rate_hz=5)
        pose = MocapLinkSource(f"udpin://127.0.0.1:{pose_port}")
        (tmp_path / "m.toml").write_text(textwrap.dedent(MISSION.format(hold=hold_s)))
        mission = load_mission(tmp_path / "m.toml")
        agent = Agent(link, pose, mission, AgentConfig(**{"startup_timeout_s": 8.0, **agent_kw}),
                      tmp_path / "log")
        made.append((peer, link, pose))
        return peer, agent

    yield make
    for peer, link, pose in made:
        pose.close()
        link.close()
        peer.close()


def run_agent(agent, timeout_s=20.0):
    out = {}
    th = threading.Thread(target=lambda: out.update(summary=agent.run()), daemon=True)
    th.start()
    return th, out


def events(summary):
    return [e["event"] for e in summary["events"]]


def test_offboard_entry_order_stream_then_offboard_then_arm(rig):
    peer, agent = rig()
    th, out = run_agent(agent)
    th.join(20)
    s = out["summary"]
    assert s["status"] == "completed", s["events"]
    sps = peer.received("SET_ATTITUDE_TARGET")
    modes = peer.received("COMMAND_LONG", lambda m: m.command == mavlink.MAV_CMD_DO_SET_MODE)
    arms = peer.received("COMMAND_LONG", lambda m: m.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM
                         and m.param1 == 1)
    odo = peer.received("ODOMETRY")
    t_offboard = next(t for t, m in modes if px4_modes.encode(int(m.param2), int(m.param3)) == OFFBOARD)
    assert sps[0][0] < t_offboard < arms[0][0]
    before = [t for t, _ in sps if t < t_offboard]
    assert len(before) >= 30  # ~0.5 s of a 100 Hz stream before asking
    assert all(not (m.type_mask & 64) for _, m in sps)  # thrust never ignored
    assert odo and odo[0][0] < arms[0][0]
    assert odo[0][1].estimator_type == mavlink.MAV_ESTIMATOR_TYPE_VISION
    assert not peer.received("ATT_POS_MOCAP")
    disarms = peer.received("COMMAND_LONG", lambda m: m.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM
                            and m.param1 == 0)
    assert disarms and disarms[-1][0] > arms[-1][0]
    assert events(s).index("armed") < events(s).index("touchdown") < events(s).index("disarmed")


def test_quirk_disarmed_in_offboard_goes_to_loiter_first(rig):
    """PX4 left in OFFBOARD after a landing is not ready to arm there: the agent must leave the
    mode before readiness can come (waiting for it alone timed out: exit 6 on PX4 SITL)."""
    peer, agent = rig(mode="OFFBOARD")
    peer.refuse_arm_in_offboard = False
    th, out = run_agent(agent)
    th.join(20)
    modes = [px4_modes.encode(int(m.param2), int(m.param3)) for _, m in
             peer.received("COMMAND_LONG", lambda m: m.command == mavlink.MAV_CMD_DO_SET_MODE)]
    assert modes[0] == LOITER and OFFBOARD in modes[1:]
    assert "quirk_offboard_disarmed" in events(out["summary"])


def _wait_event(agent, name, timeout_s=10.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if any(e["event"] == name for e in list(agent.log.events)):
            return True
        time.sleep(0.01)
    return False


def test_pose_loss_holds_then_hands_over_to_auto_land(rig):
    peer, agent = rig(hold_s=5.0)
    th, out = run_agent(agent)
    assert _wait_event(agent, "armed")
    time.sleep(0.7)
    t_cut = peer.now()
    peer.pose_on = False
    th.join(20)
    s = out["summary"]
    ev = events(s)
    assert ev.index("pose_hold") < ev.index("pose_lost") < ev.index("release")
    hold = next(e for e in s["events"] if e["event"] == "pose_hold")
    lost = next(e for e in s["events"] if e["event"] == "pose_lost")
    assert 0.09 <= lost["t_s"] - hold["t_s"] <= 0.6  # hold lasted about hold_s
    lands = peer.received("COMMAND_LONG", lambda m: m.command == mavlink.MAV_CMD_DO_SET_MODE
                          and px4_modes.encode(int(m.param2), int(m.param3)) == LAND)
    assert lands and lands[0][0] > t_cut
    # during the hold: level attitude with the hover thrust, still streaming
    held = [m for t, m in peer.received("SET_ATTITUDE_TARGET") if t_cut + 0.25 < t < lands[0][0]]
    assert held and all(abs(m.q[1]) < 1e-6 and abs(m.q[2]) < 1e-6 for m in held)
    assert all(m.thrust == pytest.approx(0.45, abs=0.05) for m in held)
    assert s["status"] == "failsafe" and s["verdict"]["cause"] == "pose_lost" and s["counts"]["late_poses"] > 10


def test_vehicle_leaving_offboard_is_noticed_and_landed(rig):
    peer, agent = rig(hold_s=5.0)
    th, out = run_agent(agent)
    assert _wait_event(agent, "armed")
    time.sleep(0.5)
    t_switch = peer.now()
    peer.set_mode("POSCTL")  # e.g. the pilot's switch, or a failsafe
    th.join(20)
    s = out["summary"]
    lost = next(e for e in s["events"] if e["event"] == "offboard_lost")
    assert "POSCTL" in lost["detail"]
    lands = peer.received("COMMAND_LONG", lambda m: m.command == mavlink.MAV_CMD_DO_SET_MODE
                          and px4_modes.encode(int(m.param2), int(m.param3)) == LAND)
    assert lands and lands[0][0] - t_switch < 1.5
    # no more setpoints once handed back
    late = [t for t, _ in peer.received("SET_ATTITUDE_TARGET") if t > lands[0][0] + 0.1]
    assert not late
    assert s["status"] == "failsafe" and s["verdict"]["cause"] == "offboard_lost" and s["exit_code"] == 4


def test_refused_offboard_aborts_before_takeoff_with_reason(rig):
    peer, agent = rig()
    peer.refuse_arm_in_offboard = True
    agent.cfg = AgentConfig(startup_timeout_s=8.0, command_retry_s=0.8)
    th, out = run_agent(agent)
    th.join(20)
    s = out["summary"]
    assert s["status"] == "refused" and s["exit_code"] == 6
    assert "MAV_RESULT_TEMPORARILY_REJECTED" in s["error"] and "after the vehicle reported ready" in s["error"]
    assert "command_retry" in events(s)
    assert not peer.armed


def test_link_loss_is_logged_and_the_agent_lands_by_itself(rig):
    peer, agent = rig(hold_s=8.0)
    agent.cfg = AgentConfig(startup_timeout_s=8.0, link_timeout_s=0.5, release_timeout_s=0.5)
    peer_hb = peer.mav.heartbeat_send
    th, out = run_agent(agent)
    assert _wait_event(agent, "armed")
    time.sleep(0.6)
    t_cut = peer.now()
    peer.mav.heartbeat_send = lambda *a, **k: None  # the vehicle goes silent
    assert _wait_event(agent, "link_lost", 5.0)
    lost = next(e for e in agent.log.events if e["event"] == "link_lost")
    # the peer's pose clock is 1 s + peer.now(): the loss is noticed link_timeout_s after the cut
    assert 0.4 <= lost["t_s"] - (1.0 + t_cut) < 1.5
    assert agent._land_override is not None  # descending where it is
    assert _wait_event(agent, "touchdown", 5.0)
    peer.mav.heartbeat_send = peer_hb
    th.join(20)
    assert not th.is_alive()


def test_reference_prepared_ahead_equals_the_reference_at_the_pose_time(rig):
    peer, agent = rig(hold_s=1.0)
    seen = []
    prepared = agent._reference_ahead

    def checked(t, s, rel):
        ref = prepared(t, s, rel)
        seen.append(ref == agent._reference(t, s, rel))
        return ref

    agent._reference_ahead = checked
    th, out = run_agent(agent)
    th.join(20)
    assert out["summary"]["status"] == "completed"
    # the peer stamps poses on an exact 10 ms grid: most periods reuse the prepared
    # reference, and every one of them equals the reference evaluated on the spot
    assert len(seen) > 100 and all(seen)
    assert agent.counts["refs_ahead"] > 0.5 * len(seen)


def test_waits_for_a_booting_vehicle_then_flies(rig):
    """PX4 refuses arming until its checks pass: the agent sends no arm request before the
    vehicle is ready, says what it waits for, and then flies."""
    peer, agent = rig(ready_at_s=2.0)
    lines = []
    agent.notify = lines.append
    th, out = run_agent(agent)
    th.join(25)
    s = out["summary"]
    assert s["status"] == "completed", s["events"]
    assert peer.arm_requests and min(peer.arm_requests) >= 2.0
    assert any("pre-flight checks (HEARTBEAT system_status UNINIT)" in x and "pre-arm checks" in x
               and "no ATTITUDE" in x for x in lines), lines
    assert any(x.startswith("vehicle ready to arm after") for x in lines), lines


def test_vehicle_never_ready_is_refused_with_what_was_missing(rig):
    peer, agent = rig(ready_at_s=1e9, ready_timeout_s=1.5)
    th, out = run_agent(agent)
    th.join(15)
    s = out["summary"]
    assert s["status"] == "refused" and s["exit_code"] == 6, s["verdict"]
    assert "not ready to arm after 1.5 s" in s["error"] and "pre-arm checks" in s["error"]
    assert not peer.arm_requests and not peer.received("SET_ATTITUDE_TARGET")


def test_on_the_ground_a_reset_estimate_is_locked_again_and_flown_from(rig):
    """PX4's EKF2 moves its local position by metres when it starts fusing GPS (15 m on SIH,
    ~31 s after boot): before arming the agent locks onto the new stream instead of rejecting it
    for ever, and takes the arming origin from it."""
    peer, agent = rig(ready_at_s=2.5)
    th, out = run_agent(agent)
    time.sleep(1.0)
    peer.pos_ned_m = (3.0, -15.0, 0.0)
    th.join(25)
    s = out["summary"]
    assert s["status"] == "completed", s["verdict"]
    re = [e for e in s["events"] if e["event"] == "pose_reacquire"]
    assert len(re) == 1 and "jumped by 15.30 m" in re[0]["detail"], re
    armed = next(e for e in s["events"] if e["event"] == "armed")
    assert "(3.0, -15.0, 0.0)" in armed["detail"]


def test_never_arms_without_a_fresh_pose(rig):
    """Poses stop while the agent waits for the vehicle: it does not ask for OFFBOARD or arm on
    predictions; once poses are back it flies."""
    peer, agent = rig(ready_at_s=2.0)
    th, out = run_agent(agent)
    time.sleep(1.0)
    peer.pose_on = False
    time.sleep(2.5)
    off_until = peer.now()
    peer.pose_on = True
    th.join(25)
    s = out["summary"]
    assert s["status"] == "completed", s["verdict"]
    assert "pose_stale" in events(s)
    assert peer.arm_requests and min(peer.arm_requests) > off_until


def test_a_stream_rejected_after_the_first_lock_ends_the_wait(rig):
    """Poses accepted once, then only rejected ones (stamped 5 s in the future) while the
    vehicle is still booting: the agent does not wait for ever, it ends link_lost / no_pose."""
    peer, agent = rig(ready_at_s=1e9, startup_timeout_s=1.5)
    th, out = run_agent(agent)
    time.sleep(1.0)
    peer.stamp_shift_us = 5_000_000
    th.join(15)
    s = out["summary"]
    assert s["status"] == "link_lost" and s["verdict"]["cause"] == "no_pose", s["verdict"]
    assert "time_future" in s["error"] and not peer.arm_requests
