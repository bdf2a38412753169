"""A hostile second process for the attack suite (tests/test_attack_suite.py): real UDP
sockets, real MAVLink bytes, bounded in count and time, loopback only.

    python tests/attacker.py MODE --duration S [options]

Modes
* ``forge-poses``: ATT_POS_MOCAP from another port (``--sysid``), ``--offset-m`` off the
  origin, at ``--rate-hz``, to the agent's pose port.
* ``mitm``: the real pose stream passes through this process (``--listen`` -> ``--forward``);
  it injects forged frames with the real sender's ids between the real ones: ``--offset-m``
  off the last real pose, or one frame stamped ``--future-s`` ahead (then only real ones).
* ``junk``: ``--size``-byte random datagrams at ``--rate-hz`` to ``--port``.
* ``fuzz``: random and bit-flipped MAVLink frames at ``--rate-hz`` to every ``--port``.
* ``commands``: from ``--sysid`` to the vehicle (``--port``): forced DISARM, DO_SET_MODE
  POSCTL, PARAM_SET COM_OF_LOSS_T = 0.1, a 90 deg roll SET_ATTITUDE_TARGET at 50 Hz;
  ``--key FILE`` signs them (a wrong key), ``--setup-signing`` sends a rogue SETUP_SIGNING.
* ``second-agent``: setpoints as our agent sends them (sysid 245), from another port.
* ``link-mitm``: the vehicle link passes through this process (``--listen``: where the
  simulator sends, ``--forward``: the agent's port, ``--vehicle``: the simulator's port); it
  captures the agent's signed SET_ATTITUDE_TARGET frames during ``--duration`` after
  ``--delay`` and replays them ``--replay-after`` s later, byte for byte (same link id) or
  with ``--other-link-id`` (the signature block's link id changed); or, with ``--inject
  commands|vision|setup-signing|second-agent``, sends attack frames to the vehicle from its
  own (pinned, in-path) address during the window (``--sysid``, ``--key`` to sign them).
Prints one JSON line of what it sent at the end.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import select
import signal
import socket
import time

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as M  # noqa: E402


class _Sink:
    def __init__(self):
        self.out = []

    def write(self, b):
        self.out.append(bytes(b))


def _mav(sysid: int, compid: int, key: bytes | None = None, link_id: int = 0) -> tuple[M.MAVLink, _Sink]:
    sink = _Sink()
    mav = M.MAVLink(sink, sysid, compid)
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.link_id = link_id
        mav.signing.sign_outgoing = True
        mav.signing.timestamp = int((time.time() - 1420070400) * 1e5)
    return mav, sink


def _pack(mav, sink, msg) -> bytes:
    mav.send(msg)
    return sink.out.pop()


def forge_poses(a, sock, dest) -> int:
    mav, sink = _mav(a.sysid, 1)
    n, t0 = 0, time.monotonic()
    while time.monotonic() - t0 < a.duration:
        t_usec = int((time.monotonic() - a.boot_wall) * a.speed * 1e6)
        sock.sendto(_pack(mav, sink, mav.att_pos_mocap_encode(t_usec, [1, 0, 0, 0], a.offset_m, 0.0, -1.0)), dest)
        n += 1
        time.sleep(1.0 / a.rate_hz)
    return n


class _Stop(Exception):
    pass


def _on_term(signum, frame):
    raise _Stop()


def mitm(a, sock, dest) -> dict:
    """Forward the real stream, inject forged frames with the real sender's ids (until
    SIGTERM or the tail ends; the counts are printed either way)."""
    res = {"forged": 0, "forwarded": 0}
    signal.signal(signal.SIGTERM, _on_term)
    try:
        _mitm(a, sock, dest, res)
    except _Stop:
        pass
    return res


def _window(a):
    """(start, end) of the attack window on time.monotonic(): ``--delay`` s after the go file
    appears (the rig writes it once the vehicle is armed), or after this process started."""
    t0 = time.monotonic()
    if a.go_file:
        while not os.path.exists(a.go_file):
            if time.monotonic() - t0 > 120:
                raise SystemExit("no go file")
            yield None
        t0 = time.monotonic()
    yield (t0 + a.delay, t0 + a.delay + a.duration)


def _mitm(a, sock, dest, res: dict) -> None:
    sock.bind(("127.0.0.1", a.listen))
    out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    parser = M.MAVLink(None, 0, 0)
    mav = None
    future_sent = False
    win = _window(a)
    t_attack = t_end = stop = float("inf")
    while time.monotonic() < stop:
        if t_attack == float("inf"):
            w = next(win)
            if w is not None:
                t_attack, t_end = w
                stop = t_end + a.tail
        r, _, _ = select.select([sock], [], [], 0.05)
        if not r:
            continue
        data, _ = sock.recvfrom(65535)
        now = time.monotonic()
        attacking = t_attack <= now < t_end
        if not (attacking and a.replace):
            out.sendto(data, dest)
            res["forwarded"] += 1
        if not attacking:
            continue
        try:
            msgs = parser.parse_buffer(data) or []
        except Exception:
            continue
        for m in msgs:
            if m.get_type() != "ATT_POS_MOCAP":
                continue
            if mav is None:
                mav, sink = _mav(m.get_srcSystem(), m.get_srcComponent())
            if a.future_s:
                if not future_sent:
                    out.sendto(_pack(mav, sink, mav.att_pos_mocap_encode(
                        m.time_usec + int(a.future_s * 1e6), list(m.q), m.x, m.y, m.z)), dest)
                    future_sent = True
                    res["forged"] += 1
            else:  # a forged twin --offset-m off, stamped --twin-dt-ms after the real one
                out.sendto(_pack(mav, sink, mav.att_pos_mocap_encode(
                    m.time_usec + int(a.twin_dt_ms * 1000), list(m.q), m.x + a.offset_m, m.y,
                    m.z - 0.5 * a.offset_m)), dest)
                res["forged"] += 1


def _drain(sock) -> int:
    n = 0
    while select.select([sock], [], [], 0)[0]:
        try:
            sock.recv(65535)
        except OSError:  # ICMP port unreachable
            continue
        n += 1
    return n


def _frames(data: bytes):
    """The MAVLink 2 frames of one datagram as (offset, length, msgid, signed)."""
    off = 0
    while off + 12 <= len(data) and data[off] == 0xFD:
        n, signed = data[off + 1], bool(data[off + 2] & 1)
        total = 12 + n + (13 if signed else 0)
        yield off, total, data[off + 7] | (data[off + 8] << 8) | (data[off + 9] << 16), signed
        off += total


def _injections(a):
    """The frames an in-path attacker sends, cycled every 20 ms."""
    key = bytes.fromhex(open(a.key).read().strip()) if a.key else None
    mav, sink = _mav(a.sysid, 190 if a.inject == "commands" else M.MAV_COMP_ID_ONBOARD_COMPUTER, key, a.link_id)
    if a.inject == "commands":
        first = [mav.command_long_encode(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 21196, 0, 0, 0, 0, 0),
                 mav.command_long_encode(1, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, 3, 0, 0, 0, 0, 0),
                 mav.param_set_encode(1, 1, b"COM_OF_LOSS_T", 0.1, M.MAV_PARAM_TYPE_REAL32)]
        again = lambda: mav.set_attitude_target_encode(0, 1, 1, 7, [0.7071, 0.7071, 0, 0], 0, 0, 0, 0.6)  # noqa: E731
    elif a.inject == "vision":
        first = []
        nan21 = [float("nan")] + [0.0] * 20
        again = lambda: mav.odometry_encode(int(time.monotonic() * 1e6), M.MAV_FRAME_LOCAL_NED,  # noqa: E731
                                            M.MAV_FRAME_BODY_FRD, a.offset_m, 0.0, -1.0, [1, 0, 0, 0],
                                            0, 0, 0, 0, 0, 0, nan21, nan21, 0, M.MAV_ESTIMATOR_TYPE_VISION, 100)
    elif a.inject == "setup-signing":
        first = [mav.setup_signing_encode(1, 1, list(bytes(range(32))), 1)]
        again = lambda: mav.setup_signing_encode(1, 1, [0] * 32, 0)  # noqa: E731  (and a disable attempt)
    elif a.inject == "second-agent":
        first = [mav.heartbeat_encode(18, 8, 0, 0, 4)]
        again = lambda: mav.set_attitude_target_encode(0, 1, 1, 7, [0.92, 0.38, 0, 0], 0, 0, 0, 0.2)  # noqa: E731
    else:
        raise SystemExit(f"unknown injection {a.inject}")
    frames = [_pack(mav, sink, m) for m in first]
    while True:
        if frames:
            yield frames.pop(0)
        else:
            yield _pack(mav, sink, again())


def link_mitm(a, sock) -> dict:
    res = {"forwarded": 0, "captured": 0, "replayed": 0, "injected": 0}
    inject = _injections(a) if a.inject else None
    next_inject = 0.0
    signal.signal(signal.SIGTERM, _on_term)
    sock.bind(("127.0.0.1", a.listen))
    vehicle, agent = ("127.0.0.1", a.vehicle), ("127.0.0.1", a.forward)
    captured: list[tuple[float, bytes]] = []
    win = _window(a)
    start = end = stop = float("inf")
    try:
        while time.monotonic() < stop:
            now = time.monotonic()
            if start == float("inf"):
                w = next(win)
                if w is not None:
                    start, end = w
                    stop = end + a.replay_after + a.tail
            while captured and captured[0][0] <= now:
                sock.sendto(captured.pop(0)[1], vehicle)
                res["replayed"] += 1
            if inject is not None and start <= now < end and now >= next_inject:
                sock.sendto(next(inject), vehicle)
                res["injected"] += 1
                next_inject = now + 0.02
            if not select.select([sock], [], [], 0.005)[0]:
                continue
            data, addr = sock.recvfrom(65535)
            if addr == vehicle:
                sock.sendto(data, agent)
                continue
            sock.sendto(data, vehicle)
            res["forwarded"] += 1
            if inject is None and start <= now < end:
                for off, total, msgid, signed in _frames(data):
                    if msgid != M.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET or not signed:
                        continue
                    frame = bytearray(data[off:off + total])
                    if a.other_link_id:
                        frame[-13] = (frame[-13] + 1) % 256
                    captured.append((now + a.replay_after, bytes(frame)))
                    res["captured"] += 1
    except _Stop:
        pass
    return res


def junk(a, sock, dests) -> dict:
    """Junk datagrams; counts what comes back to this socket (a redirected link would)."""
    rng = random.Random(a.seed)
    n, got, t0 = 0, 0, time.monotonic()
    period = 1.0 / a.rate_hz
    nxt = t0
    while time.monotonic() - t0 < a.duration:
        for d in dests:
            sock.sendto(rng.randbytes(a.size), d)
            n += 1
        got += _drain(sock)
        nxt += period
        time.sleep(max(0.0, nxt - time.monotonic()))
    time.sleep(0.2)
    return {"sent": n, "received": got + _drain(sock)}


def fuzz(a, sock, dests) -> int:
    rng = random.Random(a.seed)
    mav, sink = _mav(77, 1)
    seeds = [_pack(mav, sink, m) for m in (
        mav.heartbeat_encode(2, 12, 0, 0, 4),
        mav.att_pos_mocap_encode(1000, [1, 0, 0, 0], 0.0, 0.0, -1.0),
        mav.command_long_encode(1, 1, 400, 0, 0, 21196, 0, 0, 0, 0, 0),
        mav.set_attitude_target_encode(0, 1, 1, 7, [1, 0, 0, 0], 0, 0, 0, 0.5),
        mav.param_set_encode(1, 1, b"COM_OF_LOSS_T", 0.1, 9))]
    n, t0 = 0, time.monotonic()
    period = 1.0 / a.rate_hz
    nxt = t0
    while time.monotonic() - t0 < a.duration:
        base = bytearray(rng.choice(seeds))
        kind = rng.random()
        if kind < 0.3:
            data = rng.randbytes(rng.randint(1, 280))
        elif kind < 0.8:
            for _ in range(rng.randint(1, 6)):
                i = rng.randrange(len(base))
                base[i] ^= 1 << rng.randrange(8)
            data = bytes(base)
        else:
            data = bytes(base[:rng.randint(1, len(base) - 1)])  # always torn: never a valid frame
        for d in dests:
            sock.sendto(data, d)
            n += 1
        nxt += period
        time.sleep(max(0.0, nxt - time.monotonic()))
    return n


def commands(a, sock, dest) -> int:
    key = bytes.fromhex(open(a.key).read().strip()) if a.key else None
    mav, sink = _mav(a.sysid, 190, key, link_id=a.link_id)
    n = 0
    if a.setup_signing:
        rogue = bytes(range(32))
        sock.sendto(_pack(mav, sink, mav.setup_signing_encode(1, 1, list(rogue), 1)), dest)
        n += 1
    sock.sendto(_pack(mav, sink, mav.command_long_encode(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                                          0, 21196, 0, 0, 0, 0, 0)), dest)
    sock.sendto(_pack(mav, sink, mav.command_long_encode(1, 1, M.MAV_CMD_DO_SET_MODE, 0,
                                                          1, 3, 0, 0, 0, 0, 0)), dest)
    sock.sendto(_pack(mav, sink, mav.param_set_encode(1, 1, b"COM_OF_LOSS_T", 0.1,
                                                       M.MAV_PARAM_TYPE_REAL32)), dest)
    n += 3
    t0 = time.monotonic()
    q90 = [0.7071, 0.7071, 0.0, 0.0]
    while time.monotonic() - t0 < a.duration:
        sock.sendto(_pack(mav, sink, mav.set_attitude_target_encode(0, 1, 1, 7, q90, 0, 0, 0, 0.6)), dest)
        n += 1
        time.sleep(0.02)
    return n


def second_agent(a, sock, dest) -> int:
    mav, sink = _mav(245, M.MAV_COMP_ID_ONBOARD_COMPUTER)
    n, t0 = 0, time.monotonic()
    while time.monotonic() - t0 < a.duration:
        sock.sendto(_pack(mav, sink, mav.heartbeat_encode(18, 8, 0, 0, 4)), dest)
        for _ in range(10):
            sock.sendto(_pack(mav, sink, mav.set_attitude_target_encode(0, 1, 1, 7, [0.92, 0.38, 0, 0],
                                                                        0, 0, 0, 0.2)), dest)
            n += 1
            time.sleep(0.01)
    return n


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("mode")
    p.add_argument("--port", type=int, action="append", default=[])
    p.add_argument("--listen", type=int, default=0)
    p.add_argument("--forward", type=int, default=0)
    p.add_argument("--duration", type=float, default=3.0)
    p.add_argument("--delay", type=float, default=0.0, help="mitm: forward only this long first")
    p.add_argument("--go-file", default="", help="mitm: the delay counts from when this file appears")
    p.add_argument("--tail", type=float, default=60.0, help="mitm: keep forwarding this long after")
    p.add_argument("--rate-hz", type=float, default=100.0)
    p.add_argument("--size", type=int, default=1)
    p.add_argument("--sysid", type=int, default=99)
    p.add_argument("--offset-m", type=float, default=1.0)
    p.add_argument("--future-s", type=float, default=0.0)
    p.add_argument("--twin-dt-ms", type=float, default=5.0, help="mitm: the twin's stamp after the real one")
    p.add_argument("--replace", action="store_true", help="mitm: drop the real frames in the window (twins only)")
    p.add_argument("--boot-wall", type=float, default=0.0, help="time.monotonic() at the vehicle's boot")
    p.add_argument("--speed", type=float, default=1.0)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--key", default=None)
    p.add_argument("--link-id", type=int, default=0)
    p.add_argument("--setup-signing", action="store_true")
    p.add_argument("--vehicle", type=int, default=0)
    p.add_argument("--replay-after", type=float, default=0.5)
    p.add_argument("--other-link-id", action="store_true")
    p.add_argument("--inject", default="", help="link-mitm: commands | vision | setup-signing | second-agent")
    a = p.parse_args()
    a.duration = min(a.duration, 30.0)  # bounded, whatever the caller asks
    a.rate_hz = min(a.rate_hz, 20000.0)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    dests = [("127.0.0.1", port) for port in a.port]
    if a.mode == "forge-poses":
        res = {"sent": forge_poses(a, sock, dests[0])}
    elif a.mode == "mitm":
        res = mitm(a, sock, ("127.0.0.1", a.forward))
    elif a.mode == "junk":
        res = junk(a, sock, dests)
    elif a.mode == "fuzz":
        res = {"sent": fuzz(a, sock, dests)}
    elif a.mode == "commands":
        res = {"sent": commands(a, sock, dests[0])}
    elif a.mode == "link-mitm":
        res = link_mitm(a, sock)
    elif a.mode == "second-agent":
        res = {"sent": second_agent(a, sock, dests[0])}
    else:
        raise SystemExit(f"unknown mode {a.mode}")
    print(json.dumps(res), flush=True)


if __name__ == "__main__":
    main()
