"""`Link`: one MAVLink 2 connection to an autopilot (PX4 SITL, a real vehicle, the
built-in simulator), organised like pymavlink's mavutil but thread-safe and typed.

A receive thread parses the bytes (pymavlink's common dialect), keeps the latest message
of each type, feeds subscribers, answers TIMESYNC requests and tracks the vehicle's
HEARTBEAT (mode, armed). A heartbeat thread sends our own HEARTBEAT as
MAV_TYPE_ONBOARD_CONTROLLER. Commands, modes and params come from `CommandsMixin`.

    with connect("udpin://0.0.0.0:14540") as link:   # waits for the vehicle's HEARTBEAT
        link.set_mode("AUTO.LOITER"); link.arm()

Trust (docs/security.md): every parsed frame goes through one ``ReceivePolicy``
(sitl_bridge.rx_policy): with a signing key (``connect(url, signing_key=FILE)``) unsigned,
wrongly signed and replayed frames are rejected except PX4's unsigned allow-list, and
everything we send is signed; ``allow_sysids`` restricts the senders. Rejected frames are
counted by reason and never dispatched. A UDP link pins its peer: the configured one, or
the sender of the first autopilot HEARTBEAT (signed, when we sign); later senders are
dropped and counted (``foreign_address``). ``rx_stats()`` returns all the counters.
"""

from __future__ import annotations

import math
import queue
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Callable, Iterable

from pymavlink.dialects.v20 import common as mavlink

from . import px4_modes
from .commands import CommandsMixin
from .quiet import QuietWindow
from .rx_policy import BAD_DATA, FOREIGN_ADDRESS, ReceivePolicy, is_authenticated
from .signing import SigningConfig, SigningState
from .timesync import TimeSyncEstimator
from .transport import TransportError, open_transport
from .urls import Endpoint, parse_url
from .vehicle_readiness import StatusTextAssembler

# Systems that are not autopilots: never picked as the target.
_NOT_VEHICLE_TYPES = {mavlink.MAV_TYPE_GCS, mavlink.MAV_TYPE_ONBOARD_CONTROLLER}

ATTITUDE_MASK = (mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
                 | mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
                 | mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE)  # quaternion + thrust
RATES_MASK = mavlink.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE  # body rates + thrust


_TIMESYNC_ID = mavlink.MAVLINK_MSG_ID_TIMESYNC


def _carries_timesync(data: bytes) -> bool:
    """Whether a datagram holds a TIMESYNC frame, from the MAVLink 1/2 headers alone."""
    i, n = 0, len(data)
    while i + 8 <= n:
        stx = data[i]
        if stx == mavlink.PROTOCOL_MARKER_V2 and i + 12 <= n:
            if (data[i + 7] | (data[i + 8] << 8) | (data[i + 9] << 16)) == _TIMESYNC_ID:
                return True
            i += 12 + data[i + 1] + (13 if data[i + 2] & 1 else 0)
        elif stx == mavlink.PROTOCOL_MARKER_V1:
            if data[i + 5] == _TIMESYNC_ID:
                return True
            i += 8 + data[i + 1]
        else:
            return False
    return False


class LinkError(RuntimeError):
    """The link could not be opened or the vehicle did not show up."""


@dataclass(frozen=True)
class VehicleStatus:
    """What the vehicle's latest HEARTBEAT says."""

    custom_mode: int = 0
    base_mode: int = 0
    system_status: int = 0
    wall_s: float = 0.0  # our time.monotonic() when it arrived

    @property
    def armed(self) -> bool:
        return bool(self.base_mode & px4_modes.MAV_MODE_FLAG_SAFETY_ARMED)

    @property
    def mode(self) -> str:
        return px4_modes.name_of(self.custom_mode)

    @property
    def offboard(self) -> bool:
        return px4_modes.is_offboard(self.custom_mode)


class Subscription:
    """A queue of received messages of some types; use as a context manager."""

    def __init__(self, link: "Link", types: frozenset[str], maxsize: int):
        self.link, self.types = link, types
        self.q: queue.Queue = queue.Queue(maxsize=maxsize)
        self.dropped = 0

    def put(self, msg) -> None:
        try:
            self.q.put_nowait(msg)
        except queue.Full:
            try:
                self.q.get_nowait()  # keep the newest
            except queue.Empty:
                pass
            self.dropped += 1
            self.q.put_nowait(msg)

    def get(self, timeout_s: float | None):
        """Next message, or None after timeout_s (None: wait forever)."""
        try:
            if timeout_s is not None and timeout_s <= 0:
                return self.q.get_nowait()
            return self.q.get(timeout=timeout_s)
        except queue.Empty:
            return None

    def close(self) -> None:
        self.link._unsubscribe(self)

    def __enter__(self) -> "Subscription":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class _Writer:
    """Where pymavlink's encoder writes: straight to the transport, or into the batch."""

    def __init__(self, link: "Link"):
        self.link = link
        self.batch: list[bytes] | None = None

    def write(self, data: bytes) -> None:
        if self.batch is not None:
            self.batch.append(data)
        else:
            self.link._transport.write(data)


class _Batch:
    def __init__(self, link: "Link"):
        self.link = link

    def __enter__(self):
        self.link._send_lock.acquire()
        self.link._writer.batch = []
        return self

    def __exit__(self, *exc):
        w = self.link._writer
        data, w.batch = b"".join(w.batch or ()), None
        try:
            if data:
                self.link._transport.write(data)
        finally:
            self.link._send_lock.release()


class Link(CommandsMixin):
    """A MAVLink connection with a receive thread; see the module docstring."""

    def __init__(self, endpoint: Endpoint, source_system: int = 245,
                 source_component: int = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER,
                 heartbeat_rate_hz: float = 1.0, timesync_rate_hz: float = 0.0,
                 target_system: int | None = None, target_component: int | None = None,
                 signing: SigningConfig | SigningState | None = None,
                 allow_sysids: Iterable[int] | None = None, peer: tuple[str, int] | None = None):
        self.endpoint = endpoint
        self._transport = open_transport(endpoint, peer)
        self._datagrams = endpoint.kind in ("udpin", "udpout")  # whole frames per read
        self._writer = _Writer(self)
        self._tx = mavlink.MAVLink(self._writer, source_system, source_component)
        self._unsigned_tx = mavlink.MAVLink(self._writer, source_system, source_component)
        self._rx = mavlink.MAVLink(None, source_system, source_component)
        self._rx.robust_parsing = True
        self.signing: SigningState | None = None
        self.policy = ReceivePolicy(None, allow_sysids, name=str(endpoint))
        self._rx_addr = None  # sender of the datagram being dispatched
        self.rx_signed_frames = 0  # frames with the signed flag (any key), accepted or not
        self.rx_valid_signed_frames = 0  # frames whose signature verified with our key
        self.recent_rejects: deque[tuple[int, object]] = deque(maxlen=64)  # (rx ns, message)
        self.source_system, self.source_component = source_system, source_component
        self.target_system = target_system or 0
        self.target_component = target_component or 0
        self._fixed_target = target_system is not None
        self._send_lock = threading.RLock()
        self.set_signing(signing)
        self._subs_lock = threading.Lock()
        self._subs: dict[str, list[Subscription]] = {}
        self._callbacks: dict[str, list[Callable]] = {}
        self._status_cv = threading.Condition()
        self.status = VehicleStatus()
        self.latest: dict[str, object] = {}
        self.rx_counts: dict[str, int] = {}
        self.bad_packets = 0
        self.seq_received = 0  # messages from the target system
        self.seq_lost = 0  # gaps in the target's MAVLink sequence numbers
        self.mavlink_version = 0  # 1 or 2: framing of the target's last message
        self.signed = False  # the target's last message carried a MAVLink 2 signature
        self._last_seq: dict[int, int] = {}
        self.sent_count = 0
        self.param_types: dict[str, int] = {}
        self.statustexts: deque[tuple[float, int, str]] = deque(maxlen=50)
        self.statustext_count = 0
        self._statustext_asm = StatusTextAssembler()
        self.timesync = TimeSyncEstimator()
        self._ts_pending: dict[int, int] = {}
        self.rx_error: BaseException | None = None
        # a control loop's QuietWindow: the receive and heartbeat threads wait in its windows
        # (sitl_bridge.quiet); arrival times are stamped before waiting
        self.quiet: QuietWindow | None = None
        self._rx_ns = 0  # monotonic ns when the datagram being dispatched was read
        self._stop = threading.Event()
        self._threads = [threading.Thread(target=self._rx_loop, name="mavlink-rx", daemon=True)]
        self.heartbeat_rate_hz = heartbeat_rate_hz
        self.timesync_rate_hz = timesync_rate_hz
        self._threads.append(threading.Thread(target=self._periodic_loop, name="mavlink-hb", daemon=True))
        for t in self._threads:
            t.start()

    # --- signing and counters ---------------------------------------------------------
    def set_signing(self, signing: SigningConfig | SigningState | None) -> None:
        """Sign everything we send and demand signed frames (PX4 semantics), or stop (None)."""
        state = SigningState(signing) if isinstance(signing, SigningConfig) else signing
        with self._send_lock:
            self.signing = state
            self.policy.signing = state
            self._tx.signing = state.mavlink_signing() if state is not None else mavlink.MAVLinkSigning()

    @property
    def rx_rejects(self) -> dict[str, int]:
        """Frames and datagrams rejected, by reason (foreign_address, bad_data, unsigned,
        bad_signature, replay, stale_timestamp, sysid_not_allowed, ...)."""
        out = dict(self.policy.counts)
        foreign = getattr(self._transport, "foreign_datagrams", 0)
        if foreign:
            out[FOREIGN_ADDRESS] = out.get(FOREIGN_ADDRESS, 0) + foreign
        return out

    def rx_stats(self) -> dict:
        """JSON-ready receive counters of this port: ``{"port", "peer", "accepted",
        "accepted_unauthenticated", "rejected": {reason: n}, "unsent", "signing"}``."""
        peer = getattr(self._transport, "peer", None)
        return {"port": str(self.endpoint), "peer": f"{peer[0]}:{peer[1]}" if peer else None,
                "accepted": self.policy.accepted,
                "accepted_unauthenticated": self.policy.accepted_unauthenticated,
                "rejected": self.rx_rejects, "unsent": getattr(self._transport, "unsent", 0),
                "signing": bool(self.signing is not None and self.signing.active)}

    # --- sending --------------------------------------------------------------------
    def send_unsigned(self, name: str, *args) -> None:
        """Encode and send one message *unsigned* even when the link signs (the readiness
        probe uses it to learn whether the vehicle enforces signing). Not for normal use."""
        with self._send_lock:
            self._unsigned_tx.srcSystem, self._unsigned_tx.srcComponent = self._tx.srcSystem, self._tx.srcComponent
            self._unsigned_tx.seq = self._tx.seq
            msg = getattr(self._unsigned_tx, f"{name}_encode")(*args)
            self._unsigned_tx.send(msg)
            self._tx.seq = self._unsigned_tx.seq
            self.sent_count += 1

    def send(self, msg) -> None:
        """Send an encoded pymavlink message (thread-safe)."""
        with self._send_lock:
            self._tx.send(msg)
            self.sent_count += 1

    def send_msg(self, name: str, *args) -> None:
        """Encode and send by pymavlink name, e.g. send_msg('heartbeat', ...)."""
        with self._send_lock:
            msg = getattr(self._tx, f"{name}_encode")(*args)
            self._tx.send(msg)
            self.sent_count += 1

    def batch(self) -> _Batch:
        """``with link.batch(): ...`` sends everything inside as one datagram (MAVLink
        allows several messages per UDP packet): one system call per control period."""
        return _Batch(self)

    def send_heartbeat(self) -> None:
        self.send_msg("heartbeat", mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID,
                      0, 0, mavlink.MAV_STATE_ACTIVE)

    def send_attitude_target(self, q_wxyz: Iterable[float], thrust_norm: float,
                             time_boot_ms: int = 0) -> None:
        """SET_ATTITUDE_TARGET with attitude (FRD body -> NED) and normalised thrust 0..1."""
        self.send_msg("set_attitude_target", int(time_boot_ms) & 0xFFFFFFFF, self.target_system,
                      self.target_component, ATTITUDE_MASK, [float(v) for v in q_wxyz],
                      0.0, 0.0, 0.0, float(thrust_norm))

    def send_rates_target(self, rates_frd_rad_s: Iterable[float], thrust_norm: float,
                          time_boot_ms: int = 0) -> None:
        """SET_ATTITUDE_TARGET with body rates (FRD, rad/s) and normalised thrust 0..1."""
        p, q, r = (float(v) for v in rates_frd_rad_s)
        self.send_msg("set_attitude_target", int(time_boot_ms) & 0xFFFFFFFF, self.target_system,
                      self.target_component, RATES_MASK, [1.0, 0.0, 0.0, 0.0], p, q, r,
                      float(thrust_norm))

    def request_timesync(self) -> None:
        now = time.monotonic_ns()
        self._ts_pending[now] = now
        if len(self._ts_pending) > 16:
            self._ts_pending.pop(next(iter(self._ts_pending)))
        self.send_msg("timesync", 0, now)

    # --- receiving ------------------------------------------------------------------
    def subscribe(self, types: str | Iterable[str], maxsize: int = 1000) -> Subscription:
        """A queue of future messages of these types ('*' for all)."""
        names = frozenset([types] if isinstance(types, str) else types)
        sub = Subscription(self, names, maxsize)
        with self._subs_lock:
            for n in names:
                self._subs.setdefault(n, []).append(sub)
        return sub

    def _unsubscribe(self, sub: Subscription) -> None:
        with self._subs_lock:
            for n in sub.types:
                if sub in self._subs.get(n, []):
                    self._subs[n].remove(sub)

    def on(self, msg_type: str, callback: Callable) -> None:
        """Call ``callback(msg)`` in the receive thread for each message of this type."""
        with self._subs_lock:
            self._callbacks.setdefault(msg_type, []).append(callback)

    def recv(self, msg_type: str | Iterable[str], timeout_s: float, predicate=None):
        """The next message of a type (optionally matching predicate), or None on timeout."""
        deadline = time.monotonic() + timeout_s
        with self.subscribe(msg_type) as sub:
            while (m := sub.get(deadline - time.monotonic())) is not None:
                if predicate is None or predicate(m):
                    return m
        return None

    def wait_status(self, predicate: Callable[[VehicleStatus], bool], timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        with self._status_cv:
            while not predicate(self.status):
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._status_cv.wait(left)
        return True

    def wait_heartbeat(self, timeout_s: float) -> VehicleStatus:
        """Block until a vehicle HEARTBEAT has set the target; LinkError otherwise."""
        if not self.wait_status(lambda s: s.wall_s > 0, timeout_s):
            raise LinkError(f"no vehicle HEARTBEAT on {self.endpoint} within {timeout_s:g} s")
        return self.status

    def heartbeat_age_s(self) -> float:
        """Seconds (our clock) since the vehicle's last HEARTBEAT; inf if never."""
        return math.inf if self.status.wall_s == 0 else time.monotonic() - self.status.wall_s

    def last_statustext(self) -> str:
        return self.statustexts[-1][2] if self.statustexts else ""

    def _rx_loop(self) -> None:
        try:
            while not self._stop.is_set():
                transport = self._transport  # read each time: tests and tools swap it
                foreign = getattr(transport, "foreign_datagrams", 0)
                data, addr = transport.read_from(0.1)
                if not data:
                    quiet = self.quiet
                    if quiet is not None and getattr(transport, "foreign_datagrams", 0) != foreign:
                        quiet.hold()  # a flood from other senders must not take the period's CPU either
                    continue
                self._rx_ns = time.monotonic_ns()
                self._rx_addr = addr
                quiet = self.quiet
                if quiet is not None and not _carries_timesync(data):
                    quiet.hold()  # a TIMESYNC request is answered at once: its RTT stays true
                rx = self._rx
                try:
                    msgs = rx.parse_buffer(data) or []
                except Exception:  # malformed bytes never kill the link
                    msgs = None
                if self._datagrams and (msgs is None or rx.buf_len() > 0):
                    # a datagram holds whole frames: a torn one must not eat the next datagram
                    rx.buf, rx.buf_index, rx.expected_length = bytearray(), 0, mavlink.HEADER_LEN_V1 + 2
                    rx.have_prefix_error = False
                    if msgs is not None:
                        self._bad(1)  # the torn frame at the end
                if msgs is None:
                    self._bad(1)
                    continue
                for m in msgs:
                    self._dispatch(m)
        except (TransportError, OSError, ValueError) as exc:
            if not self._stop.is_set():
                self.rx_error = exc

    def _bad(self, n: int) -> None:
        self.bad_packets += n
        self.policy.reject(BAD_DATA, n=n)

    def _dispatch(self, m) -> None:
        t = m._type
        if t == "BAD_DATA":
            self._bad(1)
            return
        buf = m._msgbuf
        if t.startswith("UNKNOWN_"):
            _header_from_frame(m, buf)
        if buf[0] == 0xFD and buf[2] & 1:
            self.rx_signed_frames += 1
        if self.policy.accept(m) is not None:
            self.recent_rejects.append((self._rx_ns, m))
            return  # rejected (counted by reason): never dispatched
        if m._signed:
            self.rx_valid_signed_frames += 1
        self.rx_counts[t] = self.rx_counts.get(t, 0) + 1
        if self.target_system and m.get_srcSystem() == self.target_system:
            self._count_seq(m)
        self.latest[t] = m
        if self._statustext_asm.pending and t != "STATUSTEXT":
            self._add_statustexts(self._statustext_asm.flush(self._rx_ns * 1e-9))
        if t == "HEARTBEAT":
            self._on_heartbeat(m)
        elif t == "TIMESYNC":
            self._on_timesync(m)
        elif t == "STATUSTEXT":
            text = m.text.decode(errors="replace") if isinstance(m.text, bytes) else m.text
            done = self._statustext_asm.add(m.severity, text, getattr(m, "id", 0) or 0,
                                            getattr(m, "chunk_seq", 0) or 0, self._rx_ns * 1e-9)
            self._add_statustexts(done)
        with self._subs_lock:
            subs = list(self._subs.get(t, ())) + list(self._subs.get("*", ()))
            cbs = list(self._callbacks.get(t, ()))
        for s in subs:
            s.put(m)
        for cb in cbs:
            try:
                cb(m)
            except Exception as exc:  # a faulty callback must not stop reception
                self.rx_error = exc

    def _add_statustexts(self, done) -> None:
        """Completed texts (chunks joined, sitl_bridge.vehicle_readiness.StatusTextAssembler)."""
        for sev, text in done:
            self.statustexts.append((self._rx_ns * 1e-9, sev, text))
            self.statustext_count += 1

    def _count_seq(self, m) -> None:
        comp, seq = m.get_srcComponent(), m.get_seq()
        last = self._last_seq.get(comp)
        if last is not None:
            gap = (seq - last - 1) % 256
            if gap < 128:  # larger gaps are reordering or a restart, not loss
                self.seq_lost += gap
        self._last_seq[comp] = seq
        self.seq_received += 1
        buf = m.get_msgbuf()
        self.mavlink_version = 2 if buf[:1] == bytes([mavlink.PROTOCOL_MARKER_V2]) else 1
        self.signed = bool(getattr(m, "_signed", False))

    @property
    def loss_fraction(self) -> float:
        """Lost / (received + lost) of the target's messages, from sequence numbers."""
        n = self.seq_received + self.seq_lost
        return self.seq_lost / n if n else 0.0

    def _on_heartbeat(self, m) -> None:
        if m.type in _NOT_VEHICLE_TYPES or m.autopilot == mavlink.MAV_AUTOPILOT_INVALID:
            return
        st = self.signing
        if st is not None and st.active and not is_authenticated(m):
            return  # allow-listed unsigned: discovery only, never our target or its state
        sysid, compid = m.get_srcSystem(), m.get_srcComponent()
        if self.target_system and sysid != self.target_system:
            return
        pin = getattr(self._transport, "pin", None)
        if pin is not None and self._rx_addr is not None and not pin(self._rx_addr):
            return  # pinned to another address (the transport drops those anyway)
        if not self.target_system:
            self.target_system, self.target_component = sysid, compid
        if not self.target_component:
            self.target_component = compid
        with self._status_cv:
            self.status = VehicleStatus(m.custom_mode, m.base_mode, m.system_status, self._rx_ns * 1e-9)
            self._status_cv.notify_all()

    def _on_timesync(self, m) -> None:
        now = self._rx_ns  # arrival, not handling: a held receive thread must not bias the RTT
        if m.tc1 == 0:  # a request: answer with our clock
            self.send_msg("timesync", now, m.ts1)
        elif m.ts1 in self._ts_pending:
            sent = self._ts_pending.pop(m.ts1)
            self.timesync.add_exchange(sent, m.tc1, now)

    def _periodic_loop(self) -> None:
        next_hb = next_ts = time.monotonic()
        while not self._stop.is_set():
            quiet = self.quiet
            if quiet is not None:
                quiet.hold()
            now = time.monotonic()
            try:
                if self.heartbeat_rate_hz > 0 and now >= next_hb:
                    self.send_heartbeat()
                    next_hb = now + 1.0 / self.heartbeat_rate_hz
                if self.timesync_rate_hz > 0 and now >= next_ts and self.target_system:
                    self.request_timesync()
                    next_ts = now + 1.0 / self.timesync_rate_hz
                if self.signing is not None:
                    self.signing.save_if_due()
            except OSError as exc:
                self.rx_error = exc
            self._stop.wait(0.02)

    # --- lifetime -------------------------------------------------------------------
    def close(self) -> None:
        self._stop.set()
        for t in self._threads:
            if t is not threading.current_thread():
                t.join(timeout=1.0)
        self._transport.close()
        if self.signing is not None:
            self.signing.save()

    def __enter__(self) -> "Link":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def signing_config(signing_key, *, link_id: int = 1, role: str = "agent") -> SigningConfig | SigningState | None:
    """What ``connect(signing_key=...)`` accepts, as a config: a key file path (loaded with
    ``signing.load_key``; timestamps in ``<file>.<role>.timestamps.json``), 32 raw bytes,
    a ``SigningConfig``/``SigningState`` (passed through) or None (no signing).
    SigningKeyError (a ValueError) on a bad key file."""
    if signing_key is None or isinstance(signing_key, (SigningConfig, SigningState)):
        return signing_key
    if isinstance(signing_key, (bytes, bytearray)):
        return SigningConfig(bytes(signing_key), link_id)
    return SigningConfig.from_key_file(signing_key, link_id=link_id, role=role)


def connect(url: str, *, wait_heartbeat_s: float | None = 10.0, baud: int | None = None,
            source_system: int = 245, source_component: int = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER,
            heartbeat_rate_hz: float = 1.0, timesync_rate_hz: float = 0.0,
            target_system: int | None = None, signing_key=None, signing_role: str = "agent",
            signing_link_id: int = 1, allow_sysids: Iterable[int] | None = None,
            peer: tuple[str, int] | None = None) -> Link:
    """Open a link from a MAVSDK- or pymavlink-style URL and (unless wait_heartbeat_s is
    None) wait for the vehicle's HEARTBEAT, which sets target_system/component.

    For a udpout link our heartbeat goes out at once, so the vehicle learns our address;
    a udpin link sends nothing until the first autopilot HEARTBEAT pins its sender (or to
    ``peer`` when given). ``signing_key``: see ``signing_config`` (a key file path usually);
    SigningKeyError (ValueError) for a bad key file, before anything is opened.
    """
    ep = parse_url(url, baud)
    signing = signing_config(signing_key, link_id=signing_link_id, role=signing_role)
    try:
        link = Link(ep, source_system, source_component, heartbeat_rate_hz, timesync_rate_hz,
                    target_system, signing=signing, allow_sysids=allow_sysids, peer=peer)
    except OSError as exc:
        raise LinkError(f"cannot open {url}: {exc}") from exc
    if wait_heartbeat_s is not None:
        try:
            link.wait_heartbeat(wait_heartbeat_s)
        except LinkError:
            link.close()
            raise
    return link


def _header_from_frame(m, buf) -> None:
    """A message pymavlink does not know (PX4's ESC_INFO 290, ESC_STATUS 291, ... at 10 Hz) keeps
    a zero header: its sender and sequence number taken from its own frame, so it counts in its
    sender's sequence instead of leaving a gap there (6 % "packet loss" against PX4, none real)."""
    if len(buf) >= 10 and buf[0] == 0xFD:
        hdr = mavlink.MAVLink_header(m._header.msgId, buf[2], buf[3], buf[1], buf[4], buf[5], buf[6])
    elif len(buf) >= 6 and buf[0] == 0xFE:
        hdr = mavlink.MAVLink_header(m._header.msgId, 0, 0, buf[1], buf[2], buf[3], buf[4])
    else:
        return
    m._header = hdr
