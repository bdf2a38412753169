"""The agent's per-period MAVLink, with ``struct``: the two messages it sends every period,
packed into reused buffers, and the one it receives (ATT_POS_MOCAP), decoded directly.

pymavlink's encoder builds a message object, a field list and a header per call (about 40-60 us
per message here). The agent's hot path sends exactly two messages per period with a fixed
layout, so they are packed directly: MAVLink 2 framing, trailing-zero payload truncation as
the spec requires, CRC-16/MCRF4XX with the message's CRC_EXTRA (pymavlink's ``x25crc``,
C-accelerated when ``fastcrc`` is installed) and, when the link signs, the 13-byte MAVLink 2
signature (incompat flag 0x01, link id, 48-bit timestamp taken from and advanced in the
link's ``mav.signing`` exactly as pymavlink does, first 6 bytes of SHA-256(secret + frame +
link id + timestamp)). The output is byte-identical to pymavlink's, signed or not
(tests/test_agent_fast_mavlink.py, tests/test_signing_fast_path.py).

Each packer is a duck-typed pymavlink message: ``Link.send(packer)`` calls ``packer.pack(mav)``
with the link's own MAVLink object, so the sequence number, the system/component ids, the
signing state and the send lock stay the link's.

``decode_att_pos_mocap`` reads the ATT_POS_MOCAP frames of one datagram (unsigned MAVLink 2,
the form mocap bridges and our simulator send) with one CRC check and one ``unpack`` per
frame, about a tenth of pymavlink's parser; anything else (MAVLink 1, signed frames, bytes
between frames) returns None and the caller uses pymavlink's parser.
"""

from __future__ import annotations

import hashlib
import struct
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink
from pymavlink.generator.mavcrc import x25crc

from sitl_bridge.mocap import ForwardConfig, Pose, pose_covariance
from sitl_bridge.timesync import stamp_for_vehicle_usec

MAVLINK2_STX = 0xFD
_HEADER = struct.Struct("<BBBBBBBHB")  # stx len incompat compat seq sysid compid msgid(lo16) msgid(hi8)
_CRC = struct.Struct("<H")
_LINK_TS = struct.Struct("<BQ")  # signature block: link id + 48-bit timestamp (first 7 bytes)
try:  # CPython's built-in SHA-256: half the cost of OpenSSL's per call at 100 Hz (cold caches)
    from _sha2 import sha256 as _sha256  # Python >= 3.12
except ImportError:
    try:
        from _sha256 import sha256 as _sha256  # Python <= 3.11
    except ImportError:
        _sha256 = hashlib.sha256
_ATT_TARGET = struct.Struct("<I4f4fBBB")  # SET_ATTITUDE_TARGET wire order: time, q, rates, thrust, ids, mask
_MOCAP = struct.Struct("<Q4f3f")  # ATT_POS_MOCAP wire order without the covariance extension
_MOCAP_ID = mavlink.MAVLINK_MSG_ID_ATT_POS_MOCAP
_MOCAP_CRC_EXTRA = bytes((mavlink.MAVLink_att_pos_mocap_message.crc_extra,))
_ODOMETRY = struct.Struct("<Q3f4f3f3f21f21fBBBBb")  # ODOMETRY wire order, MAVLink 2 extensions included
ATTITUDE_MASK = 0b00000111  # ignore body rates: attitude + thrust
RATES_MASK = 0b10000000  # ignore attitude: body rates + thrust
NAN = float("nan")


class _Frame:
    """One message id: header + payload + CRC into a reused bytearray."""

    def __init__(self, msg_id: int, crc_extra: int, payload_len: int) -> None:
        self.msg_id = msg_id
        self.crc_extra = bytes((crc_extra,))
        self.payload = bytearray(payload_len)

    def frame(self, mav) -> bytes:
        body = bytes(self.payload).rstrip(b"\x00") or b"\x00"  # MAVLink 2 truncates trailing zeros
        sig = mav.signing
        signed = sig.sign_outgoing
        header = _HEADER.pack(MAVLINK2_STX, len(body), 1 if signed else 0, 0, mav.seq, mav.srcSystem,
                              mav.srcComponent, self.msg_id & 0xFFFF, self.msg_id >> 16)
        crc = x25crc(header[1:] + body + self.crc_extra).crc
        buf = header + body + _CRC.pack(crc)
        if not signed:
            return buf
        sign_bytes = getattr(sig, "sign_bytes", None)  # sitl_bridge.signing.BoundSigning: one call
        if sign_bytes is not None:
            return sign_bytes(buf)
        ts = sig.timestamp  # pymavlink's sign_packet: use the timestamp, then advance it by one
        buf += _LINK_TS.pack(sig.link_id, ts)[:7]
        sig.timestamp = ts + 1
        return buf + _sha256(sig.secret_key + buf).digest()[:6]


class AttitudeTargetPacker:
    """SET_ATTITUDE_TARGET, attitude + thrust or body rates + thrust (as ``Link`` sends them)."""

    def __init__(self, target_system: int, target_component: int) -> None:
        self._f = _Frame(mavlink.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET, mavlink.MAVLink_set_attitude_target_message.crc_extra,
                         mavlink.MAVLink_set_attitude_target_message.unpacker.size)
        self.target_system, self.target_component = target_system, target_component
        self._fallback = None

    def set_attitude(self, q_wxyz, thrust_norm: float, time_boot_ms: int) -> "AttitudeTargetPacker":
        w, x, y, z = q_wxyz
        _ATT_TARGET.pack_into(self._f.payload, 0, time_boot_ms & 0xFFFFFFFF, w, x, y, z, 0.0, 0.0, 0.0,
                              thrust_norm, self.target_system, self.target_component, ATTITUDE_MASK)
        self._fallback = (time_boot_ms & 0xFFFFFFFF, ATTITUDE_MASK, [w, x, y, z], 0.0, 0.0, 0.0, thrust_norm)
        return self

    def set_rates(self, rates_frd_rad_s, thrust_norm: float, time_boot_ms: int) -> "AttitudeTargetPacker":
        p, q, r = rates_frd_rad_s
        _ATT_TARGET.pack_into(self._f.payload, 0, time_boot_ms & 0xFFFFFFFF, 1.0, 0.0, 0.0, 0.0, p, q, r,
                              thrust_norm, self.target_system, self.target_component, RATES_MASK)
        self._fallback = (time_boot_ms & 0xFFFFFFFF, RATES_MASK, [1.0, 0.0, 0.0, 0.0], p, q, r, thrust_norm)
        return self

    def pack(self, mav, force_mavlink1: bool = False) -> bytes:
        if force_mavlink1:
            ms, mask, q, p, qr, r, thr = self._fallback
            return mav.set_attitude_target_encode(ms, self.target_system, self.target_component, mask, q,
                                                  p, qr, r, thr).pack(mav, force_mavlink1=force_mavlink1)
        return self._f.frame(mav)


@dataclass
class OdometryForwarder:
    """``sitl_bridge.mocap.PoseForwarder`` for ODOMETRY (estimator VISION), packed directly.

    Same message, frame, covariance and counters as PoseForwarder; ``forward(pose)`` sends it."""

    link: object
    cfg: ForwardConfig = ForwardConfig()
    sent: int = 0
    reset_counter: int = 0

    def __post_init__(self) -> None:
        if self.cfg.message != "odometry":
            raise ValueError("OdometryForwarder sends ODOMETRY only")
        m = mavlink.MAVLink_odometry_message
        self._f = _Frame(mavlink.MAVLINK_MSG_ID_ODOMETRY, m.crc_extra, _ODOMETRY.size)
        self._frame_id = getattr(mavlink, f"MAV_FRAME_{self.cfg.frame}")
        self._cov = tuple(pose_covariance(self.cfg.pos_std_m, self.cfg.ang_std_rad))
        self._nan_cov = (NAN,) + (0.0,) * 20
        self._pose: Pose | None = None
        # the fixed part of the payload, written once: covariances and the trailing ids
        _ODOMETRY.pack_into(self._f.payload, 0, 0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, NAN, NAN, NAN, NAN, NAN,
                            NAN, *self._cov, *self._nan_cov, self._frame_id, mavlink.MAV_FRAME_BODY_FRD,
                            self.reset_counter, mavlink.MAV_ESTIMATOR_TYPE_VISION, self.cfg.quality)
        self._head = struct.Struct("<Q3f4f")  # time_usec, x y z, q: the only fields that change

    def forward(self, pose: Pose) -> None:
        """pose.time_usec in the vehicle's clock; sent in ours (sitl_bridge.timesync.stamp_for_vehicle_usec)."""
        x, y, z = pose.pos_ned_m
        w, qx, qy, qz = pose.quat_wxyz
        self._head.pack_into(self._f.payload, 0, stamp_for_vehicle_usec(self.link, pose.time_usec),
                             x, y, z, w, qx, qy, qz)
        self._pose = pose
        self.link.send(self)
        self.sent += 1

    def pack(self, mav, force_mavlink1: bool = False) -> bytes:
        if force_mavlink1:
            p = self._pose
            return mav.odometry_encode(p.time_usec, self._frame_id, mavlink.MAV_FRAME_BODY_FRD, *p.pos_ned_m,
                                       list(p.quat_wxyz), NAN, NAN, NAN, NAN, NAN, NAN, list(self._cov),
                                       list(self._nan_cov), self.reset_counter,
                                       mavlink.MAV_ESTIMATOR_TYPE_VISION,
                                       self.cfg.quality).pack(mav, force_mavlink1=force_mavlink1)
        return self._f.frame(mav)


def decode_att_pos_mocap(data: bytes) -> tuple[list[tuple], int, int] | None:
    """The ATT_POS_MOCAP samples of one datagram of unsigned MAVLink 2 frames.

    Returns ``(samples, foreign, bad)``: samples as ``(time_usec, (w, x, y, z), (x, y, z), sysid,
    compid)`` tuples (q FRD -> NED, position NED m, the sender's MAVLink ids from the header,
    for the caller's sender check), the number of frames of other messages skipped and
    of ATT_POS_MOCAP frames with a wrong CRC; None when the datagram is not a clean sequence
    of unsigned MAVLink 2 frames (use pymavlink's parser then)."""
    n = len(data)
    off = 0
    samples = []
    foreign = bad = 0
    while off < n:
        if data[off] != MAVLINK2_STX or off + 12 > n:
            return None
        length, incompat = data[off + 1], data[off + 2]
        end = off + 12 + length
        if incompat != 0 or end > n:
            return None
        msg_id = data[off + 7] | (data[off + 8] << 8) | (data[off + 9] << 16)
        if msg_id != _MOCAP_ID:
            foreign += 1
        elif x25crc(data[off + 1:off + 10 + length] + _MOCAP_CRC_EXTRA).crc != _CRC.unpack_from(data, end - 2)[0]:
            bad += 1
        else:
            payload = data[off + 10:off + 10 + length]
            if length < _MOCAP.size:  # MAVLink 2 drops trailing zero bytes
                payload += bytes(_MOCAP.size - length)
            t, w, qx, qy, qz, x, y, z = _MOCAP.unpack_from(payload)
            samples.append((t, (w, qx, qy, qz), (x, y, z), data[off + 5], data[off + 6]))
        off = end
    return samples, foreign, bad
