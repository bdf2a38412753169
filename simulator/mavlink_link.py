"""Link set-up and receive policy: the vehicle's UDP sockets, one ``Link`` per MAVLink
channel, fault injection (loss, delay) in both directions, datagram parsing, pinning.

As PX4's ``mavlink_main`` (one instance per link): each link has its own socket, encoder,
parser, stream table, client address and receive policy.

Receive path of one datagram (``LinkSet.receive_datagram``), every drop counted by reason:
1. pinning: once a link has a client, a datagram from any other address is dropped unread
   (``foreign_address``). PX4 latches the first client's address and keeps replying there;
   we also never follow a later sender, so junk cannot redirect the telemetry;
2. parsing: bad prefix / CRC / unknown id (``bad_data``), bytes left over (``truncated``);
3. per message: our own echo (``foreign``); then the ONE receive policy,
   ``sitl_bridge.rx_policy.ReceivePolicy`` (signing, sysid allow-list), counted by reason
   per link (``unsigned``, ``bad_signature``, ``replay``, ``stale_timestamp``,
   ``sysid_not_allowed``);
4. the first accepted message pins the link's client (with signing on: the first
   authenticated one; an unsigned HEARTBEAT let through by PX4's allow-list does not),
   then the message is dispatched (``simulator.mavlink_receiver``).
"""

from __future__ import annotations

import math
import os
import socket
from collections import deque
from dataclasses import dataclass
from typing import Callable

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

from simulator.telemetry_guard import TxGuardCounters, pack_guarded  # noqa: E402
from sitl_bridge.rx_policy import AddressPin, ReceivePolicy, is_authenticated  # noqa: E402

Address = tuple  # (host, port) of a UDP peer


@dataclass
class RxCounters:
    """What arrived and what was thrown away, per reason."""

    datagrams: int = 0
    messages: int = 0
    bad_data: int = 0  # bad prefix, CRC, unknown id, undecodable
    truncated: int = 0  # bytes left over at the end of a datagram
    foreign: int = 0  # addressed to another system / component, or our own echo
    dropped_by_fault: int = 0
    rejected_setpoints: int = 0
    mocap_not_fused: int = 0


def addressed_to_us(sysid: int, compid: int, target_system: int, target_component: int | None = None) -> bool:
    """Target 0 (broadcast) or ours; target_component None: not checked."""
    if target_system not in (0, sysid):
        return False
    return target_component is None or target_component in (0, compid)


def for_vehicle(vehicle, m) -> bool:
    """Whether a targeted message is for this vehicle; one that is not is counted as foreign."""
    cfg = vehicle.cfg
    if addressed_to_us(cfg.sysid, cfg.compid, m.target_system, m.target_component):
        return True
    vehicle.rx.foreign += 1
    return False


class Link:
    """One MAVLink channel: a socket, its encoder and parser, its streams, its client."""

    def __init__(self, name: str, sock: socket.socket, default_remote: Address, sysid: int,
                 compid: int, streams_hz: dict, now_s: float, guard: TxGuardCounters) -> None:
        self.name = name
        self.guard = guard
        self.sock = sock
        self.default_remote = default_remote
        self.remote = default_remote  # where telemetry goes: the default until a client is pinned
        self.pin_state = AddressPin()  # the first client; never changes afterwards
        self.policy = ReceivePolicy(name=name, pin=self.pin_state)  # replaced by LinkSet.set_policy
        self.mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.parser = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.parser.robust_parsing = True
        self.default_streams = {k: 1.0 / v for k, v in streams_hz.items()}
        self.streams: dict[int, list] = {k: [iv, now_s] for k, iv in self.default_streams.items()}
        self.sent = 0
        self.send_errors = 0

    @property
    def pinned(self) -> Address | None:
        return self.pin_state.peer

    def pin(self, addr: Address) -> None:
        """Latch the first client (PX4 does); later senders are not followed."""
        if self.pin_state.peer is None:
            self.pin_state.pin(addr)
            self.remote = self.pin_state.peer

    def pack(self, msg) -> bytes | None:
        """The message on the wire (fields saturated if needed); None if unsendable (counted)."""
        buf = pack_guarded(msg, self.mav, self.guard)
        if buf is not None:
            self.mav.seq = (self.mav.seq + 1) % 256
        return buf

    def parse(self, data: bytes, rx: RxCounters) -> list:
        """The messages in one datagram (a datagram holds whole frames; leftovers are dropped)."""
        p = self.parser
        try:
            msgs = p.parse_buffer(data) or []
        except Exception:  # pymavlink raises assorted errors on hostile input
            msgs = []
            rx.bad_data += 1
        if p.buf_len() > 0:
            rx.truncated += 1
        p.buf = bytearray()
        p.buf_index = 0
        p.expected_length = mavlink2.HEADER_LEN_V1 + 2
        return msgs

    def set_interval(self, msg_id: int, interval_s: float | None, now_s: float) -> None:
        """interval_s: seconds; None: default rate; math.inf: stop."""
        if interval_s is None:
            iv = self.default_streams.get(msg_id)
            if iv is None:
                self.streams.pop(msg_id, None)
            else:
                self.streams[msg_id] = [iv, now_s]
        elif math.isinf(interval_s):
            self.streams.pop(msg_id, None)
        else:
            self.streams[msg_id] = [interval_s, now_s]

    def interval_us(self, msg_id: int) -> int:
        s = self.streams.get(msg_id)
        return -1 if s is None else int(round(s[0] * 1e6))


@dataclass(frozen=True)
class LinkFaults:
    """Impairments applied to every datagram of every link, each direction."""

    loss: float = 0.0  # probability a datagram is lost
    delay_s: float = 0.0  # one-way delay, simulated seconds


def open_link(name: str, bind: Address, remote: Address, sysid: int, compid: int, streams_hz: dict,
              guard: TxGuardCounters, rcvbuf: int = 0) -> Link:
    """A bound, non-blocking UDP socket wrapped in a Link (raises OSError if the port is busy)."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        if rcvbuf:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
        sock.bind(bind)
        sock.setblocking(False)
    except OSError:
        sock.close()
        raise
    return Link(name, sock, remote, sysid, compid, streams_hz, 0.0, guard)


class LinkSet:
    """The vehicle's links with fault injection and the receive path.

    ``now_s()`` is the simulated clock; ``rng`` draws the losses; ``dispatch(msg, addr,
    link)`` handles an accepted message; ``on_reject(msg, reason, addr, link)`` hears of
    every message the policy dropped; ``log(text)`` writes a stderr line.
    """

    def __init__(self, links: list[Link], sysid: int, compid: int, faults: LinkFaults, rng,
                 now_s: Callable[[], float], rx: RxCounters,
                 dispatch: Callable[[object, Address, Link], None],
                 on_reject: Callable[[object, str, Address, Link], None],
                 log: Callable[[str], None]) -> None:
        self.links = links
        self.sysid, self.compid = sysid, compid
        self.faults = faults
        self.rng = rng
        self.now_s = now_s
        self.rx = rx
        self.dispatch = dispatch
        self.on_reject = on_reject
        self.log = log
        self.signing = None  # the shared SigningState (pinning waits for authenticated frames)
        self.delayed_in: deque = deque()  # (due_s, data, addr, link)
        self.delayed_out: deque = deque()  # (due_s, bytes, addr, link)

    def set_policy(self, signing=None, allow_sysids=None) -> None:
        """One ReceivePolicy per link (its own pin and counters), one signing state for all."""
        self.signing = signing
        for link in self.links:
            link.policy = ReceivePolicy(signing=signing, allow_sysids=allow_sysids, pin=link.pin_state,
                                        name=link.name)

    def rejected(self) -> tuple[dict, dict]:
        """(reason -> count over all links, link -> reason -> count)."""
        total: dict[str, int] = {}
        by_link: dict[str, dict[str, int]] = {}
        for link in self.links:
            for reason, n in link.policy.counts.items():
                total[reason] = total.get(reason, 0) + n
            by_link[link.name] = dict(link.policy.counts)
        return total, by_link

    # ------------------------------------------------------------------ transmit
    def send(self, link: Link, msg) -> None:
        buf = link.pack(msg)
        if buf is None:
            return
        f = self.faults
        if f.loss and self.rng.random() < f.loss:
            return
        if f.delay_s > 0.0:
            self.delayed_out.append((self.now_s() + f.delay_s, buf, link.remote, link))
            return
        self.sendto(link, buf, link.remote)

    @staticmethod
    def sendto(link: Link, buf: bytes, addr: Address) -> None:
        try:
            link.sock.sendto(buf, addr)
            link.sent += 1
        except OSError:
            link.send_errors += 1

    def send_all(self, msg_factory) -> None:
        """msg_factory() once per link (each link packs its own copy); None: nothing to send."""
        for link in self.links:
            msg = msg_factory()
            if msg is not None:
                self.send(link, msg)

    # ------------------------------------------------------------------ receive
    def drain(self, link: Link) -> None:
        """Read every datagram waiting on the link's socket."""
        sock = link.sock
        f = self.faults
        while True:
            try:
                data, addr = sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return  # e.g. ICMP port unreachable reported on the socket
            self.rx.datagrams += 1
            if f.loss and self.rng.random() < f.loss:
                self.rx.dropped_by_fault += 1
                continue
            if f.delay_s > 0.0:
                self.delayed_in.append((self.now_s() + f.delay_s, data, addr, link))
                continue
            self.receive_datagram(data, addr, link)

    def receive_datagram(self, data: bytes, addr: Address, link: Link) -> None:
        """One datagram through pinning, parsing, policy and dispatch; never raises."""
        rx = self.rx
        policy = link.policy
        if policy.check_address(addr, link.name) is not None:
            return  # pinned to another client: counted as foreign_address, never parsed
        for m in link.parse(data, rx):
            if m.get_type() == "BAD_DATA":
                rx.bad_data += 1
                continue
            rx.messages += 1
            try:
                if m.get_srcSystem() == self.sysid and m.get_srcComponent() == self.compid:
                    rx.foreign += 1  # our own packets looped back
                    continue
                reason = policy.accept(m, None, link.name)
                if reason is not None:
                    self.on_reject(m, reason, addr, link)
                    continue
                if link.pin_state.peer is None and (self.signing is None or not self.signing.active
                                                    or is_authenticated(m)):
                    link.pin(addr)
                self.dispatch(m, addr, link)
            except Exception as exc:  # a message that decodes but makes no sense: count, go on
                rx.bad_data += 1
                self.log(f"dropped {m.get_type()}: {exc!r}")

    # ------------------------------------------------------------------ delayed packets
    def flush_delayed(self, sim_now: float) -> None:
        while self.delayed_out and self.delayed_out[0][0] <= sim_now + 1e-9:
            _, buf, addr, link = self.delayed_out.popleft()
            self.sendto(link, buf, addr)
        while self.delayed_in and self.delayed_in[0][0] <= sim_now + 1e-9:
            _, data, addr, link = self.delayed_in.popleft()
            self.receive_datagram(data, addr, link)

    def next_delayed_s(self) -> float:
        """Simulated time of the next delayed packet (inf: none)."""
        t = math.inf
        if self.delayed_in:
            t = self.delayed_in[0][0]
        if self.delayed_out:
            t = min(t, self.delayed_out[0][0])
        return t

    def close(self) -> None:
        for link in self.links:
            link.sock.close()
