"""Where the agent's poses come from. Every source is a `PoseSource`:
``receive(timeout_s) -> Pose | None`` (None: nothing within the timeout), ``close()``,
and counters. Poses carry time_usec in the vehicle's clock and NED/FRD frames.

* ``MocapLinkSource``: ATT_POS_MOCAP over MAVLink (the built-in simulator's VICON-style
  stream, or any bridge that speaks it), on its own link URL. ``clock="vehicle"``: the
  time stamps are already in the vehicle's clock (the simulator); ``clock="local"``: they
  are ours and are mapped through the vehicle link's TIMESYNC.
* ``VehiclePoseSource``: the vehicle's own estimate (PX4 SITL has no motion capture):
  ODOMETRY, or else LOCAL_POSITION_NED (its time stamp) with the latest ATTITUDE_QUATERNION.
* a plug-in: ``--pose plugin:package.module:factory``; ``factory(**options)`` returns an
  object with ``receive(timeout_s)`` and ``close()`` (a real VICON/OptiTrack client).

Optional attributes the agent reads: ``read_wall_s`` (``time.monotonic()`` when the last
returned pose was read; the agent's compute time starts there), ``via_link`` (the vehicle
``Link`` whose receive thread delivers the poses, which must then never be held by the
agent's quiet window, sitl_bridge.quiet), ``forwards_to_vehicle``.
"""

from __future__ import annotations

import importlib
import math
import time
from collections import deque
from typing import Protocol, runtime_checkable

from pymavlink.dialects.v20 import common as mavlink

from offboard.agent.fast_mavlink import decode_att_pos_mocap
from sitl_bridge.connection import Link, LinkError
from sitl_bridge.mocap import Pose, pose_from_att_pos_mocap, pose_from_odometry
from sitl_bridge.transport import open_transport
from sitl_bridge.urls import parse_url


@runtime_checkable
class PoseSource(Protocol):
    def receive(self, timeout_s: float) -> Pose | None: ...

    def close(self) -> None: ...


MAX_EXTRA_READS = 32  # non-pose datagrams read past a receive's deadline at most


class MocapLinkSource:
    """ATT_POS_MOCAP from a MAVLink endpoint (default: the simulator's pose_url), read in the
    calling thread: no receive thread and no queue, so a pose goes from the socket to the
    control law without a thread hand-off, and nothing else parses while the period runs.

    Authenticated: poses only from the configured motion-capture system (``sysid``/``compid``;
    None: the first sender's) and, on UDP, only from the address of the first accepted frame
    (pinned); everything else is counted in ``rejections`` by reason and dropped:
    ``foreign_address``, ``foreign_system``, ``bad_frame`` (CRC, torn, undecodable),
    ``bad_sample`` (NaN, degenerate quaternion), ``no_timesync`` (mocap-local before TIMESYNC),
    ``other_message`` (not ATT_POS_MOCAP). Plausibility is the agent's pose gate's job.
    ``signing``: a ``sitl_bridge.signing.SigningState`` with the key the motion-capture sender
    signs with (``fqlsni fly --mocap-signed``; the built-in simulator signs its stream when it
    has a key): then only validly signed frames count (``unsigned``, ``bad_signature``,
    ``replay``, ... otherwise, from ``sitl_bridge.rx_policy``), and the first authenticated one
    pins the sender. Without it, signatures on the stream are not checked (VICON bridges do
    not sign).

    ``read_wall_s``: ``time.monotonic()`` when the datagram of the last returned pose was read
    (the agent times its compute from there). A failing transport (a closed TCP stream, a
    vanished serial device) reads as no pose (``error`` says why), so the agent's pose-loss
    failsafe handles it.
    """

    forwards_to_vehicle = True  # the vehicle's EKF needs these poses (lab set-up)
    via_link = None  # not carried by the vehicle link

    def __init__(self, url: str, clock: str = "vehicle", vehicle_link: Link | None = None,
                 sysid: int | None = None, compid: int | None = None, signing=None):
        if clock not in ("vehicle", "local"):
            raise ValueError("mocap clock must be 'vehicle' or 'local'")
        if clock == "local" and vehicle_link is None:
            raise ValueError("mocap clock 'local' needs the vehicle link's TIMESYNC")
        self.clock, self.vehicle_link = clock, vehicle_link
        self.url = url
        try:
            ep = parse_url(url)
            self.transport = open_transport(ep)
        except OSError as exc:
            raise LinkError(f"cannot open pose stream {url}: {exc}") from exc
        self._datagrams = ep.kind in ("udpin", "udpout")  # whole frames per read: the fast decoder
        self.policy = None
        if signing is not None:
            from sitl_bridge.rx_policy import ReceivePolicy

            if not signing.active:
                raise ValueError("mocap signing needs a signing key")
            self.policy = ReceivePolicy(signing=signing, name="mocap")
        self._mav = self._new_parser()
        self._pending: deque[tuple[Pose, float]] = deque()
        for name, v in (("sysid", sysid), ("compid", compid)):
            if v is not None and not 1 <= v <= 255:
                raise ValueError(f"mocap {name} must be in 1..255, got {v}")
        self.sysid, self.compid = sysid, compid  # None: learnt from the first frame, then fixed
        self.peer: tuple | None = None  # the pinned sender address (UDP)
        self._rejections: dict[str, int] = {}
        self.received = 0
        self.error = ""
        self.read_wall_s = math.nan

    def receive(self, timeout_s: float) -> Pose | None:
        if self._pending:
            return self._take()
        deadline = time.monotonic() + timeout_s
        extra = 0  # datagrams read past the deadline (a backlog of other messages)
        while True:
            try:
                data, addr = self.transport.read_from(max(0.0, deadline - time.monotonic()))
            except (OSError, ValueError) as exc:  # the stream is gone (closed: ValueError): no pose
                self.error = f"{type(exc).__name__}: {exc}"
                time.sleep(max(0.0, deadline - time.monotonic()))
                return None
            if data:
                self._parse(data, time.monotonic(), addr)
                if self._pending:
                    return self._take()
                # a datagram without a pose: keep reading what is waiting (bounded, so a flood
                # of foreign messages cannot hold the loop past its deadline for long)
                if time.monotonic() < deadline or (extra := extra + 1) <= MAX_EXTRA_READS:
                    continue
            if time.monotonic() >= deadline:
                return None

    @staticmethod
    def _new_parser():
        mav = mavlink.MAVLink(None, 246, mavlink.MAV_COMP_ID_ONBOARD_COMPUTER)
        mav.robust_parsing = True
        return mav

    def _take(self) -> Pose:
        pose, self.read_wall_s = self._pending.popleft()
        return pose

    @property
    def rejections(self) -> dict[str, int]:
        """Rejected input by reason (datagrams from another address are dropped, unparsed, by
        the pinned transport; signature failures come from the receive policy)."""
        out = dict(self._rejections)
        if self.policy is not None:
            for k, v in self.policy.counts.items():
                out[k] = out.get(k, 0) + v
        foreign = getattr(self.transport, "foreign_datagrams", 0)
        if foreign:
            out["foreign_address"] = foreign
        return out

    @property
    def bad(self) -> int:
        r = self.rejections
        return r.get("bad_frame", 0) + r.get("bad_sample", 0) + r.get("no_timesync", 0)

    @property
    def foreign(self) -> int:
        r = self.rejections
        return r.get("other_message", 0) + r.get("foreign_system", 0) + r.get("foreign_address", 0)

    def _reject(self, reason: str, n: int = 1) -> None:
        if n:
            self._rejections[reason] = self._rejections.get(reason, 0) + n

    def _parse(self, data: bytes, read_wall_s: float, addr=None) -> None:
        fast = decode_att_pos_mocap(data) if self._datagrams and self.policy is None else None
        if fast is not None:
            samples, foreign, bad = fast
            self._reject("other_message", foreign)
            self._reject("bad_frame", bad)
            for t_usec, q, pos, sysid, compid in samples:
                if not self._sender_ok(sysid, compid, addr):
                    continue
                try:
                    self._accept(Pose(t_usec, pos, q).normalised(), read_wall_s)
                except ValueError:
                    self._reject("bad_sample")
            return
        if self._datagrams:  # a datagram holds whole frames: a torn one must not eat the next
            self._mav = self._new_parser()
        try:
            msgs = self._mav.parse_buffer(data) or []
        except Exception:  # malformed bytes never stop the stream
            self._reject("bad_frame")
            return
        if self._datagrams and self._mav.buf_len() > 0:
            self._reject("bad_frame")  # a torn frame at the end of the datagram
        for m in msgs:
            t = m.get_type()
            if t == "BAD_DATA":
                self._reject("bad_frame")
                continue
            if t != "ATT_POS_MOCAP":
                self._reject("other_message")
                continue
            if self.policy is not None and self.policy.accept(m, addr) is not None:
                continue  # not validly signed with the key (counted by the policy)
            if not self._sender_ok(m.get_srcSystem(), m.get_srcComponent(), addr):
                continue
            try:
                self._accept(pose_from_att_pos_mocap(m), read_wall_s)
            except ValueError:
                self._reject("bad_sample")

    def _sender_ok(self, sysid: int, compid: int, addr) -> bool:
        """The configured (or first) motion-capture system; the first accepted frame pins
        the ids and, on UDP, the address."""
        if (self.sysid is not None and sysid != self.sysid) or (self.compid is not None and compid != self.compid):
            self._reject("foreign_system")
            return False
        if self.sysid is None:
            self.sysid = sysid
        if self.compid is None:
            self.compid = compid
        if addr is not None and self.peer is None:
            self.peer = addr
            self.transport.pin(addr)  # from now on the transport drops other senders unparsed
        return True

    def _accept(self, pose: Pose, read_wall_s: float) -> None:
        if self.clock == "local":
            ts = self.vehicle_link.timesync
            if not ts.valid:
                self._reject("no_timesync")
                return
            pose = Pose(ts.to_vehicle_usec(pose.time_usec * 1000), pose.pos_ned_m, pose.quat_wxyz)
        self.received += 1
        self._pending.append((pose, read_wall_s))

    def close(self) -> None:
        self.transport.close()


class VehiclePoseSource:
    """The vehicle's own estimate over the vehicle link (nothing to forward back)."""

    forwards_to_vehicle = False

    def __init__(self, link: Link, rate_hz: float = 100.0, request: bool = True):
        self.link = link
        self.via_link = link  # poses arrive through the link's receive thread: never hold it
        self.sub = link.subscribe(("ODOMETRY", "LOCAL_POSITION_NED", "ATTITUDE_QUATERNION"), maxsize=64)
        self.bad = 0
        self._att = None
        self._odometry = False
        self._last_usec = -1
        if request:  # ODOMETRY too: once seen it is the one used, so it must come at the rate
            for msg in ("ODOMETRY", "LOCAL_POSITION_NED", "ATTITUDE_QUATERNION"):
                try:
                    link.set_message_interval(msg, rate_hz, timeout_s=0.5, retries=2)
                except RuntimeError:
                    self.bad += 1  # the vehicle keeps its default rate; the agent counts late poses

    def receive(self, timeout_s: float) -> Pose | None:
        deadline = time.monotonic() + timeout_s
        while True:
            m = self.sub.get(max(0.0, deadline - time.monotonic()))
            if m is None:
                return None
            t = m.get_type()
            try:
                if t == "ODOMETRY":
                    pose = pose_from_odometry(m)
                    self._odometry = True  # a valid complete message wins over the pair below
                elif self._odometry:
                    continue
                elif t == "ATTITUDE_QUATERNION":
                    self._att = m
                    continue
                else:  # LOCAL_POSITION_NED, stamped with its own time, latest attitude
                    if self._att is None:
                        continue
                    a = self._att
                    pose = Pose(int(m.time_boot_ms) * 1000, (m.x, m.y, m.z),
                                (a.q1, a.q2, a.q3, a.q4)).normalised()
            except ValueError:
                self.bad += 1
                continue
            if pose.time_usec <= self._last_usec:
                continue
            self._last_usec = pose.time_usec
            return pose

    def close(self) -> None:
        self.sub.close()


def load_plugin(spec: str, **options) -> PoseSource:
    """'package.module:factory' -> factory(**options), checked against PoseSource."""
    mod_name, sep, attr = spec.partition(":")
    if not sep or not mod_name or not attr:
        raise ValueError(f"pose plug-in '{spec}': expected 'package.module:factory'")
    try:
        factory = getattr(importlib.import_module(mod_name), attr)
    except (ImportError, AttributeError) as exc:
        raise ValueError(f"pose plug-in '{spec}': {exc}") from exc
    src = factory(**options)
    if not isinstance(src, PoseSource):
        raise ValueError(f"pose plug-in '{spec}': {type(src).__name__} lacks receive()/close()")
    return src


def open_pose_source(spec: str, vehicle_link: Link, default_mocap_url: str | None,
                     sysid: int | None = None, compid: int | None = None, signed: bool = False,
                     mocap=None) -> PoseSource:
    """From the --pose option: 'mocap' (the simulator's stream), 'mocap:URL',
    'mocap-local:URL' (our clock), 'vehicle', 'plugin:module:factory', or a libmotioncapture
    backend 'vicon:HOST[:BODY]', 'optitrack:...', 'qualisys:...', 'vrpn:...', 'mock[:BODY]'
    (``mocap``: its ``offboard.agent.mocap_sources.MocapSourceConfig``; docs/mocap.md).
    ``sysid``/``compid``: the motion-capture sender's MAVLink ids (None: the first sender's,
    then pinned); ``signed``: the mocap frames must be signed with the vehicle link's key."""
    from offboard.mocap.client import BACKENDS

    if spec.partition(":")[0] in BACKENDS:
        from offboard.agent.mocap_sources import MocapSourceConfig, open_mocap_source

        return open_mocap_source(spec, vehicle_link, mocap or MocapSourceConfig())
    ids = dict(sysid=sysid, compid=compid)
    if signed:
        st = getattr(vehicle_link, "signing", None)
        if st is None or not st.active:
            raise ValueError("--mocap-signed needs --signing-key (the key the mocap sender signs with)")
        ids["signing"] = st
    if spec == "mocap":
        if default_mocap_url is None:
            raise ValueError("--pose mocap needs a URL when not flying the built-in simulator "
                             "(--pose mocap:udpin://0.0.0.0:PORT)")
        return MocapLinkSource(default_mocap_url, **ids)
    if spec.startswith("mocap:"):
        return MocapLinkSource(spec[len("mocap:"):], **ids)
    if spec.startswith("mocap-local:"):
        return MocapLinkSource(spec[len("mocap-local:"):], clock="local", vehicle_link=vehicle_link, **ids)
    if spec == "vehicle":
        return VehiclePoseSource(vehicle_link)
    if spec.startswith("plugin:"):
        return load_plugin(spec[len("plugin:"):])
    raise ValueError(f"--pose '{spec}': use mocap, mocap:URL, mocap-local:URL, vehicle, "
                     "plugin:module:factory or a motion-capture system (vicon:HOST[:BODY], "
                     "optitrack:..., qualisys:..., vrpn:..., mock[:BODY]; docs/mocap.md)")


