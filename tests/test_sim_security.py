"""Who may command the simulated vehicle, and what it says about it: the sysid allow-list,
link pinning, the command log with senders, MAVLink 2 signing (PX4 v1.17+ semantics),
SETUP_SIGNING and replay protection across a restart.

Real simulator processes, real UDP sockets, real MAVLink bytes (``tests/sim_wire.py``).
Each attack is followed by the same request from a legitimate sender, which must work: a
vehicle that ignored everything would fail these tests.
"""

from __future__ import annotations

import math
import os
import stat

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as M  # noqa: E402

from sim_rig import TEST_PREFLIGHT_S  # noqa: E402
from sim_wire import WireClient  # noqa: E402  (tests/sim_wire.py)
from simulator.launch import FaultConfig, SimConfig, free_udp_port, start_simulator  # noqa: E402
from simulator.truth_log import read_events, read_truth  # noqa: E402
from sitl_bridge.px4_modes import name_of  # noqa: E402
from sitl_bridge.signing import SigningConfig, SigningState, generate_key, read_key_file, write_key  # noqa: E402

pytestmark = pytest.mark.timeout(120)
SPEED = 4.0
ARM, DISARM_FORCE = M.MAV_CMD_COMPONENT_ARM_DISARM, 21196.0


def _cfg(**kw) -> SimConfig:
    base = dict(speed=SPEED, offboard_port=free_udp_port(), vehicle_port=free_udp_port(), gcs_port=0,
                pose_port=0, own_position=True, preflight_s=TEST_PREFLIGHT_S,
                faults=FaultConfig(param_overrides={"COM_DISARM_PRFLT": 0.0}))  # stay armed on the ground
    base.update(kw)
    return SimConfig(**base)


def _ready(c: WireClient) -> None:
    """Speak first as a ground station (the link pins us; a GCS hears STATUSTEXT), wait until
    the vehicle is ready to arm (HEARTBEAT STANDBY: preflight over, valid position)."""
    c.keepalive_type = M.MAV_TYPE_GCS
    c.send(c.heartbeat_msg(M.MAV_TYPE_GCS))
    assert c.wait_vehicle_time(0.5), "no telemetry from the vehicle"
    assert c.wait("HEARTBEAT", lambda h: h.system_status == M.MAV_STATE_STANDBY, wall_s=10.0) is not None


def _texts(c: WireClient, since: int = 0) -> list[str]:
    return [m.text for m in c.messages("STATUSTEXT", since)]


def _wait_mode(c: WireClient, name: str) -> bool:
    return c.wait("HEARTBEAT", lambda h: name_of(h.custom_mode) == name) is not None


def _after_text(c: WireClient, text: str) -> list[bytes]:
    """The raw frames received after the STATUSTEXT text."""
    i = next(i for i, (_, m) in enumerate(c.received) if m.get_type() == "STATUSTEXT" and m.text == text)
    return [bytes(m.get_msgbuf()) for _, m in c.received[i:]]


def _signed_ok(frame: bytes, key: bytes) -> bool:
    st = SigningState(SigningConfig(key))
    return frame[2] & 0x01 == 1 and st.verify(frame, frame[5], frame[6]) is None


def _key_file(path) -> bytes:
    key = generate_key()
    write_key(path, key)
    return key


# ---------------------------------------------------------------- allow-list
def test_commands_from_a_sysid_not_allowed_are_ignored_counted_and_logged(tmp_path):
    truth = tmp_path / "truth.csv"
    cfg = _cfg(allow_sysids=(245,), truth_log=str(truth))
    with start_simulator(cfg) as sim:
        c = WireClient(sim.vehicle_address, cfg.offboard_port)  # sysid 245: allowed
        _ready(c)
        assert c.set_mode("ALTCTL") == M.MAV_RESULT_ACCEPTED
        assert c.command(ARM, 1.0) == M.MAV_RESULT_ACCEPTED
        # the attack, from the pinned address itself (a process on the client's host): sysid 250
        evil = WireClient(sim.vehicle_address, sysid=250, compid=1)
        frames = [evil.frame(evil.command_msg(ARM, 0.0, DISARM_FORCE)),
                  evil.frame(evil.set_mode_msg("POSCTL")),
                  evil.frame(M.MAVLink_param_set_message(1, 1, b"COM_OF_LOSS_T", 0.1, M.MAV_PARAM_TYPE_REAL32))]
        roll90 = [math.cos(math.pi / 4), math.sin(math.pi / 4), 0.0, 0.0]
        frames += [evil.frame(M.MAVLink_set_attitude_target_message(0, 1, 1, 0, roll90, 0, 0, 0, 0.9))
                   for _ in range(50)]
        evil.close()
        n0 = len(c.received)
        for f in frames:
            c.send_raw(f)
        c.pump(1.0)
        assert not [a for a in c.messages("COMMAND_ACK", n0) if a.target_system == 250]
        assert c.wait("HEARTBEAT") is not None
        assert c.armed() and c.mode() == "ALTCTL"  # not disarmed, mode kept
        assert c.read_param("COM_OF_LOSS_T") == pytest.approx(1.0)
        assert any(t.startswith("sysid_not_allowed 250/1 127.0.0.1:") for t in _texts(c, n0))
        # the same requests from the allowed system are obeyed, and logged with their sender
        n1 = len(c.received)
        c.send(M.MAVLink_param_set_message(1, 1, b"COM_OF_LOSS_T", 0.5, M.MAV_PARAM_TYPE_REAL32))
        assert c.wait("PARAM_VALUE", lambda m: m.param_id == "COM_OF_LOSS_T").param_value == pytest.approx(0.5)
        assert c.set_mode("POSCTL") == M.MAV_RESULT_ACCEPTED
        assert c.command(ARM, 0.0, DISARM_FORCE) == M.MAV_RESULT_ACCEPTED
        c.pump(0.3)
        me = f"245/190 127.0.0.1:{cfg.offboard_port}"
        texts = _texts(c, n1)
        assert f"param COM_OF_LOSS_T=0.5 {me}" in texts
        assert f"mode POSCTL by {me}" in texts and f"disarmed by {me}" in texts
        c.close()
    log = sim.log_tail(2000)
    assert "rejected: COMMAND_LONG: sysid_not_allowed [from 250/1 127.0.0.1:" in log
    assert "rejected: PARAM_SET: sysid_not_allowed [from 250/1" in log
    rej = sim.stats["rx"]["rejected_by_link"]["offboard"]
    assert rej["sysid_not_allowed"] >= len(frames)
    # the 90 deg roll targets never reached the firmware: no setpoint was ever accepted
    rows = read_truth(str(truth))
    assert rows and all(math.isnan(r["last_setpoint_t_s"]) for r in rows)
    assert max(abs(r["qx"]) for r in rows) < 0.05
    ev = read_events(str(truth))
    assert [e["detail"] for e in ev if e["event"] == "param"] == ["COM_OF_LOSS_T 1 -> 0.5"]
    assert all(e["sender"][0] == 245 for e in ev if e["event"] in ("param", "command", "disarming"))


# ---------------------------------------------------------------- pinning + command log
def test_junk_from_a_second_address_does_not_redirect_telemetry_and_commands_are_logged(tmp_path):
    truth = tmp_path / "truth.csv"
    cfg = _cfg(truth_log=str(truth))  # default policy: anyone may command (PX4)
    with start_simulator(cfg) as sim:
        c = WireClient(sim.vehicle_address, cfg.offboard_port, sysid=77, compid=42)
        _ready(c)
        rogue = WireClient(sim.vehicle_address)  # another port: another address
        for junk in (b"\x00", b"\xfd\x09garbage", bytes(range(256))):
            rogue.send_raw(junk)
        rogue.send(rogue.heartbeat_msg())  # a valid frame: still not the pinned client
        rogue.send(rogue.set_mode_msg("ALTCTL"))
        rogue.pump(1.0)
        assert rogue.received == []  # nothing was redirected to the rogue address
        n0 = len(c.received)
        c.pump(0.5)
        assert len(c.messages("ATTITUDE", n0)) > 20  # the client still gets its telemetry
        assert c.mode() == "POSCTL"  # the rogue DO_SET_MODE was dropped unread
        # a command from any sysid is obeyed (as PX4) and logged with its sender
        n1 = len(c.received)
        assert c.command(ARM, 1.0) == M.MAV_RESULT_ACCEPTED
        c.pump(0.5)
        me = f"77/42 127.0.0.1:{cfg.offboard_port}"
        assert f"cmd 400 ok {me}" in _texts(c, n1) and f"armed by {me}" in _texts(c, n1)
        rogue.close()
        c.close()
    rx = sim.stats["rx"]
    assert rx["rejected_by_link"]["offboard"]["foreign_address"] == 5
    assert rx["pinned"]["offboard"] == f"127.0.0.1:{cfg.offboard_port}"
    assert f"command: 400 (1, 0, 0, 0, 0, 0, 0) -> ok [from {me}]" in sim.log_tail(2000)
    ev = read_events(str(truth))
    arm = [e for e in ev if e["event"] == "arming"]
    assert arm and arm[0]["sender"] == [77, 42, f"127.0.0.1:{cfg.offboard_port}"]
    assert any(e["event"] == "command" and e["detail"].startswith("400 ") and e["sender"][:2] == [77, 42]
               for e in ev)


# ---------------------------------------------------------------- signing
def test_with_a_key_unsigned_and_wrongly_signed_commands_are_rejected_signed_ones_obeyed(tmp_path):
    key_file = tmp_path / "vehicle.key"
    key = _key_file(key_file)
    cfg = _cfg(signing_key=str(key_file), pose_port=free_udp_port())
    pose = WireClient(("127.0.0.1", 9), cfg.pose_port)  # the mocap stream's receiver
    with start_simulator(cfg) as sim:
        assert sim.info["signing"] is True
        signer = SigningState(SigningConfig(key, link_id=7))
        c = WireClient(sim.vehicle_address, cfg.offboard_port, signing=signer)
        _ready(c)
        # the vehicle signs everything it sends with the key, the mocap stream too
        frames = [m.get_msgbuf() for _, m in c.received[-50:]]
        assert frames and all(_signed_ok(bytes(f), key) for f in frames)
        pose.pump(0.3)
        mocap = [m for _, m in pose.received if m.get_type() == "ATT_POS_MOCAP"]
        assert mocap and all(_signed_ok(bytes(m.get_msgbuf()), key) for m in mocap)
        # unsigned, and signed with another key: rejected
        plain = WireClient(sim.vehicle_address)
        unsigned = plain.frame(plain.set_mode_msg("ALTCTL"))
        plain.close()
        wrong = WireClient(sim.vehicle_address, signing=SigningState(SigningConfig(generate_key(), link_id=7)))
        forged = wrong.frame(wrong.set_mode_msg("ALTCTL"))
        wrong.close()
        n0 = len(c.received)
        c.send_raw(unsigned)
        c.send_raw(forged)
        c.pump(0.8)
        assert not c.messages("COMMAND_ACK", n0) and c.mode() == "POSCTL"
        # signed with the key: obeyed; the very same frame again: a replay, rejected
        signed = c.frame(c.set_mode_msg("ALTCTL"))
        c.send_raw(signed)
        assert c.wait("COMMAND_ACK", lambda a: a.command == M.MAV_CMD_DO_SET_MODE) is not None
        assert _wait_mode(c, "ALTCTL")
        assert c.set_mode("POSCTL") == M.MAV_RESULT_ACCEPTED
        n1 = len(c.received)
        c.send_raw(signed)  # replay of the ALTCTL request
        c.pump(0.8)
        assert not c.messages("COMMAND_ACK", n1) and c.mode() == "POSCTL"
        c.close()
    pose.close()
    rej = sim.stats["rx"]["rejected_by_link"]["offboard"]
    assert rej.get("unsigned", 0) >= 1 and rej.get("bad_signature", 0) == 1 and rej.get("replay", 0) == 1
    assert sim.stats["signing"]["active"] is True


def test_replay_protection_survives_a_restart(tmp_path):
    key_file = tmp_path / "vehicle.key"
    key = _key_file(key_file)
    cfg = _cfg(signing_key=str(key_file))
    signer = SigningState(SigningConfig(key, link_id=3))
    with start_simulator(cfg) as sim:
        c = WireClient(sim.vehicle_address, cfg.offboard_port, signing=signer)
        _ready(c)
        recorded = c.frame(c.set_mode_msg("ALTCTL"))  # the last frame of stream 245/190/3
        c.send_raw(recorded)
        assert _wait_mode(c, "ALTCTL")
        c.close()
    assert sim.returncode == 0
    ts_file = tmp_path / "vehicle.key.sim.timestamps.json"
    assert ts_file.exists() and "245/190/3" in ts_file.read_text()
    assert stat.S_IMODE(os.stat(ts_file).st_mode) == 0o600
    cfg2 = _cfg(signing_key=str(key_file))
    with start_simulator(cfg2) as sim2:  # a new boot: POSCTL again
        c = WireClient(sim2.vehicle_address, cfg2.offboard_port, signing=signer)
        assert c.wait_vehicle_time(1.5)  # listening only: the replay is the stream's first frame
        c.send_raw(recorded)  # replayed from before the restart (seconds old: a new stream would pass)
        c.pump(0.8)
        assert not c.messages("COMMAND_ACK") and c.mode() == "POSCTL"
        assert c.set_mode("ALTCTL") == M.MAV_RESULT_ACCEPTED  # a fresh signed frame works
        c.close()
    assert sim2.stats["rx"]["rejected_by_link"]["offboard"].get("replay") == 1


def test_setup_signing_provisions_rotates_and_disables_the_key_as_px4(tmp_path):
    key_file = tmp_path / "vehicle.key"  # not there yet: an unprovisioned vehicle
    cfg = _cfg(signing_key=str(key_file))
    key1, key2 = generate_key(), generate_key()
    with start_simulator(cfg) as sim:
        assert sim.info["signing"] is False
        plain = WireClient(sim.vehicle_address, cfg.offboard_port)
        _ready(plain)
        assert plain.set_mode("ALTCTL") == M.MAV_RESULT_ACCEPTED  # no key: unsigned is fine
        # provisioning: an unsigned SETUP_SIGNING while signing is off (over a trusted link)
        n0 = len(plain.received)
        plain.send(M.MAVLink_setup_signing_message(1, 1, list(key1), 0))
        plain.pump(0.5)
        assert "signing: key accepted" in _texts(plain, n0)
        assert read_key_file(key_file) == key1 and stat.S_IMODE(os.stat(key_file).st_mode) == 0o600
        frames = _after_text(plain, "signing: key accepted")
        assert len(frames) > 10 and all(_signed_ok(f, key1) for f in frames)  # it signs from now on
        assert plain.set_mode("POSCTL") is None  # unsigned commands: rejected now
        # a rogue unsigned SETUP_SIGNING cannot replace the key, nor disable signing
        plain.send(M.MAVLink_setup_signing_message(1, 1, list(key2), 0))
        plain.send(M.MAVLink_setup_signing_message(1, 1, [0] * 32, 0))
        plain.pump(0.5)
        assert read_key_file(key_file) == key1
        plain.close()
        c = WireClient(sim.vehicle_address, cfg.offboard_port, signing=SigningState(SigningConfig(key1, link_id=4)))
        assert c.set_mode("POSCTL") == M.MAV_RESULT_ACCEPTED
        # rotate with a frame signed by the current key
        c.send(M.MAVLink_setup_signing_message(1, 1, list(key2), 0))
        c.pump(0.5)
        assert read_key_file(key_file) == key2
        assert c.set_mode("ALTCTL") is None  # key1 is no longer the key
        c.close()
        c2 = WireClient(sim.vehicle_address, cfg.offboard_port, signing=SigningState(SigningConfig(key2, link_id=4)))
        c2.keepalive_type = M.MAV_TYPE_GCS  # hears STATUSTEXT
        assert c2.set_mode("ALTCTL") == M.MAV_RESULT_ACCEPTED
        # disable: a signed all-zero key
        n1 = len(c2.received)
        c2.send(M.MAVLink_setup_signing_message(1, 1, [0] * 32, 0))
        c2.pump(0.5)
        assert "signing: disabled" in _texts(c2, n1)
        assert read_key_file(key_file) == bytes(32)
        frames = _after_text(c2, "signing: disabled")
        assert len(frames) > 10 and all(f[2] & 0x01 == 0 for f in frames)  # unsigned again
        c2.close()
        plain = WireClient(sim.vehicle_address, cfg.offboard_port)
        assert plain.set_mode("POSCTL") == M.MAV_RESULT_ACCEPTED  # unsigned commands work again
        plain.close()
    st = sim.stats
    assert st["rx"]["rejected_by_link"]["offboard"].get("unsigned", 0) >= 3
    assert st["signing"]["setup_signing"] == {"key_accepted": 2, "signing_disabled": 1}
    assert "signing: SETUP_SIGNING: key_accepted [from 245/190" in sim.log_tail(2000)


# ---------------------------------------------------------------- in-process, real frames
def test_a_command_flood_is_obeyed_but_the_log_does_not_amplify_it():
    """2000 commands in one burst: each answered, STATUSTEXT / stderr held to the bucket."""
    import socket

    from sim_rig import steps, vehicle
    import time

    from simulator.event_log import TEXT_BURST, TEXT_PER_S
    port = free_udp_port()
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", port))
    rx.setblocking(False)
    v = vehicle(offboard_port=port)
    steps(v, 0.1)
    mav = M.MAVLink(None, 99, 1)
    gcs = mav.heartbeat_encode(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0).pack(mav)
    v.receive_datagram(gcs, ("127.0.0.1", port), v.links[0])  # a ground station hears STATUSTEXT
    parser = M.MAVLink(None)
    got = {"COMMAND_ACK": 0, "STATUSTEXT": 0}

    def drain():
        while True:
            try:
                data = rx.recv(65535)
            except BlockingIOError:
                return
            for m in parser.parse_buffer(data) or []:
                if m.get_type() in got:
                    got[m.get_type()] += 1
    t0 = time.monotonic()
    for i in range(2000):
        frame = mav.command_long_encode(1, 1, M.MAV_CMD_GET_MESSAGE_INTERVAL, 0, 30, 0, 0, 0, 0, 0, 0).pack(mav)
        v.receive_datagram(frame, ("127.0.0.1", port), v.links[0])
        if i % 20 == 0:
            drain()
    allowed = TEXT_BURST + TEXT_PER_S * (time.monotonic() - t0) + 1
    drain()
    rx.close()
    acks, texts = got["COMMAND_ACK"], got["STATUSTEXT"]
    assert acks == 2000
    assert texts <= allowed
    assert v.events.counts["command"] == 2000 and v.events.suppressed["text"] >= 2000 - allowed
    v.close()


def test_setup_signing_is_refused_while_armed(tmp_path):
    from sim_rig import hover_in_offboard, vehicle
    v = vehicle(signing_key=str(tmp_path / "k.key"))
    hover_in_offboard(v)
    mav = M.MAVLink(None, 245, 190)
    frame = mav.setup_signing_encode(1, 1, list(generate_key()), 0).pack(mav)
    v.receive_datagram(frame, ("127.0.0.1", 5), v.links[0])
    assert not v.signing.active and not (tmp_path / "k.key").exists()
    assert v.signing.setup_results == {"rejected_armed": 1}
    v.close()


def test_a_parameter_changed_on_one_link_is_announced_on_every_link():
    """PX4 sends a changed parameter's PARAM_VALUE on all its links: an agent on the offboard
    link hears of a PARAM_SET made through the GCS link (issue 10: it never noticed)."""
    import socket

    from simulator.__main__ import vehicle_config
    from simulator.vehicle import SimVehicle
    off, gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM), socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    for s in (off, gcs):
        s.bind(("127.0.0.1", 0))
        s.settimeout(1.0)
    v = SimVehicle(vehicle_config(SimConfig(offboard_port=off.getsockname()[1], vehicle_port=0,
                                            gcs_port=gcs.getsockname()[1], pose_port=0)))
    mav = M.MAVLink(None, 255, 190)
    for value in (0.3, 0.3):  # the second PARAM_SET changes nothing: echoed to the GCS link only
        frame = mav.param_set_encode(1, 1, b"COM_OF_LOSS_T", value, M.MAV_PARAM_TYPE_REAL32).pack(mav)
        v.receive_datagram(frame, ("127.0.0.1", gcs.getsockname()[1]), v.links[1])

    def values(sock):
        p, out = M.MAVLink(None), []
        sock.settimeout(0.3)
        while True:
            try:
                data = sock.recv(65535)
            except socket.timeout:
                return out
            out += [round(m.param_value, 3) for m in p.parse_buffer(data) or [] if m.get_type() == "PARAM_VALUE"]
    assert values(off) == [0.3] and values(gcs) == [0.3, 0.3]
    v.close()
    off.close()
    gcs.close()
