"""MAVLink 2 message signing with PX4 v1.17+ semantics: key files, per-stream replay
protection that survives a restart, SETUP_SIGNING handling, and signing of frames.

API ready

Frame (mavlink.io/en/guide/message_signing.html): a signed MAVLink 2 frame has incompat flag
0x01 and 13 bytes after the CRC: link id (1), timestamp (6, little-endian, units of 10 us
since 2015-01-01 00:00 UTC) and the first 6 bytes of
SHA-256(secret_key + header + payload + crc + link_id + timestamp). pymavlink 2.4 signs
outgoing frames with exactly this (``MAVLink_message.sign_packet``); we verify incoming ones
ourselves because pymavlink's ``check_signature`` records a stream's timestamp *before*
checking the signature (one forged frame with a far-future timestamp would lock the real
stream out) and keeps its replay table per parser, in memory only.

PX4 semantics (PX4-Autopilot src/modules/mavlink/mavlink_sign_control.cpp and
docs/en/mavlink/message_signing.md, the "align signing with MAVLink spec" rework shipped
with v1.17; MAV_SIGN_CFG is gone):

* No key (no key file, or an all-zero key with a zero timestamp): signing off. Outgoing
  frames unsigned, every incoming frame accepted.
* A key: signing on for every link. Outgoing frames signed; incoming frames must carry a
  valid signature, except the ids in ``PX4_UNSIGNED_MSG_IDS`` (accepted unsigned *or* with a
  bad signature: PX4's ``accept_unsigned`` callback is asked for both).
* SETUP_SIGNING (``SigningState.handle_setup_signing``): accepted on any link, only when
  addressed to us or broadcast, never while armed. With no key active, an unsigned one with
  a key enables signing. With a key active it must be signed with the current key (to
  rotate, or to disable with an all-zero key and zero timestamp); an unsigned blank key is
  rejected. A blank key while signing is off writes an explicit "disabled" record.
* Replay: per (sysid, compid, link id) stream the timestamp must increase; a stream not
  seen before is accepted when it is at most one minute (6,000,000 units) behind our own
  timestamp (the MAVLink spec rule, as in the C library and pymavlink). PX4 shares the
  stream table between all its links, so a frame captured on one link cannot be replayed
  on another: share one ``SigningState`` between every port of a process likewise.

Key files (ours): the 32-byte secret as 64 hexadecimal characters on one line, mode 0600
(``load_key`` refuses a file that group or others can read or write). PX4 keeps a 40-byte
binary file (key + uint64 timestamp) on its SD card; the hex file plays that role here.

Timestamp file: JSON beside the key, ``<key file>.<role>.timestamps.json`` (role "agent",
"sim", ...; one per process role so two processes sharing a key never clobber each other):
``{"version": 1, "tx_timestamp_10us": N, "streams": {"sysid/compid/link": N, ...}}``. It is
written atomically (temporary file + rename, mode 0600) by ``SigningState.save()`` -- the
``Link`` calls ``save_if_due()`` once a second and ``save()`` on close. At start our own
timestamp is max(saved, every saved stream, wall clock), and the saved streams keep
rejecting replays of frames recorded before the restart.

Typical use::

    cfg = SigningConfig.from_key_file("vehicle.key", link_id=1, role="agent")
    state = SigningState(cfg)
    mav.signing = state.mavlink_signing()      # pymavlink encoder now signs (tx only)
    reason = state.verify(frame, sysid, compid)  # None: valid, else a reject reason
"""

from __future__ import annotations

import hashlib
import hmac
import json
import os
import secrets
import stat
import struct
import threading
import time
from dataclasses import dataclass
from enum import Enum
from pathlib import Path
from typing import Callable

from pymavlink.dialects.v20 import common as mavlink

KEY_LEN = 32
SIGNATURE_LEN = 13  # link id (1) + timestamp (6) + signature (6)
IFLAG_SIGNED = 0x01  # MAVLink 2 incompat flag of a signed frame
MAVLINK_EPOCH_UNIX_S = 1_420_070_400  # 2015-01-01T00:00:00Z: timestamp zero
TIMESTAMP_UNITS_PER_S = 100_000  # 10 us units
NEW_STREAM_WINDOW_10US = 6_000_000  # a new stream may be one minute behind our timestamp
TIMESTAMP_FILE_VERSION = 1

# Message ids PX4 accepts unsigned (or wrongly signed) while signing is on. PX4-Autopilot
# docs/en/mavlink/message_signing.md "Unsigned Message Allowlist" (v1.17+): HEARTBEAT (0,
# discovery), RADIO_STATUS (109, SiK radios), ADSB_VEHICLE (246) and COLLISION (247,
# traffic receivers that cannot sign); mavlink_sign_control.cpp ``unsigned_messages[]``.
# (PX4 main later narrowed ADSB_VEHICLE/COLLISION to links configured for a traffic
# receiver, ``unsigned_traffic_messages[]``: use ``PX4_UNSIGNED_MSG_IDS_STRICT`` for that.)
PX4_UNSIGNED_MSG_IDS: frozenset[int] = frozenset({
    mavlink.MAVLINK_MSG_ID_HEARTBEAT, mavlink.MAVLINK_MSG_ID_RADIO_STATUS,
    mavlink.MAVLINK_MSG_ID_ADSB_VEHICLE, mavlink.MAVLINK_MSG_ID_COLLISION})
PX4_UNSIGNED_MSG_IDS_STRICT: frozenset[int] = frozenset({
    mavlink.MAVLINK_MSG_ID_HEARTBEAT, mavlink.MAVLINK_MSG_ID_RADIO_STATUS})

# Reject reasons of ``SigningState.verify`` (rx_policy adds the others).
BAD_SIGNATURE = "bad_signature"
REPLAY = "replay"  # timestamp not newer than the stream's last one
STALE_TIMESTAMP = "stale_timestamp"  # a new stream more than a minute behind us
UNSIGNED = "unsigned"

_LINK_TS = struct.Struct("<BQ")  # link id + timestamp; the frame carries the first 7 bytes
try:  # CPython's built-in SHA-256: half the cost of OpenSSL's per call at 100 Hz (cold caches)
    from _sha2 import sha256 as _sha256  # Python >= 3.12
except ImportError:
    try:
        from _sha256 import sha256 as _sha256  # Python <= 3.11
    except ImportError:
        _sha256 = hashlib.sha256


MAX_TIMESTAMP_10US = (1 << 48) - 1  # a signature carries 48 bits of 10 us since 2015-01-01

class SigningKeyError(ValueError):
    """A key file is missing, malformed, or readable by others; the message says which."""


# --- keys and key files -------------------------------------------------------------
def generate_key() -> bytes:
    """A fresh 32-byte secret from the OS's CSPRNG."""
    return secrets.token_bytes(KEY_LEN)


def is_blank(key: bytes | None, timestamp_10us: int = 0) -> bool:
    """PX4's "no key": an all-zero key with a zero timestamp (or no key at all)."""
    return key is None or (timestamp_10us == 0 and not any(key))


def parse_key_hex(text: str, source: str = "key") -> bytes:
    """32 bytes from 64 hexadecimal characters (surrounding whitespace allowed)."""
    s = text.strip()
    if len(s) != 2 * KEY_LEN or "\n" in s:
        raise SigningKeyError(f"{source}: expected the 32-byte key as 64 hexadecimal characters "
                              f"on one line, got {len(s)} characters")
    try:
        return bytes.fromhex(s)
    except ValueError:
        raise SigningKeyError(f"{source}: not hexadecimal (expected 64 characters 0-9a-f)") from None


def read_key_file(path: str | os.PathLike) -> bytes:
    """The 32 bytes of a key file, all-zero ("signing disabled") included; checks the mode."""
    p = Path(path)
    try:
        st = os.stat(p)
    except FileNotFoundError:
        raise SigningKeyError(f"signing key file {p} does not exist (create one: fqlsni keygen {p})") from None
    except OSError as exc:
        raise SigningKeyError(f"signing key file {p}: {exc.strerror}") from None
    if not stat.S_ISREG(st.st_mode):
        raise SigningKeyError(f"signing key file {p} is not a regular file")
    if st.st_mode & 0o077:
        raise SigningKeyError(f"signing key file {p} has mode {stat.S_IMODE(st.st_mode):04o}: group or "
                              f"others can access the secret; run: chmod 600 {p}")
    try:
        with open(p, "rb") as f:
            raw = f.read(4 * KEY_LEN + 1)
        text = raw.decode("ascii")
    except UnicodeDecodeError:
        raise SigningKeyError(f"signing key file {p}: not text (expected 64 hexadecimal characters)") from None
    except OSError as exc:
        raise SigningKeyError(f"signing key file {p}: {exc.strerror}") from None
    return parse_key_hex(text, f"signing key file {p}")


def load_key(path: str | os.PathLike) -> bytes:
    """The secret of a key file for a link that signs: 32 bytes, never all-zero.

    SigningKeyError (a ValueError) says what is wrong: missing, mode not 0600-like,
    malformed, or the all-zero key (which means "signing disabled")."""
    key = read_key_file(path)
    if not any(key):
        raise SigningKeyError(f"signing key file {path} holds the all-zero key, which means "
                              "'signing disabled'; create a real key with fqlsni keygen")
    return key


def _atomic_write(path: Path, data: bytes) -> None:
    """Write data to path through a 0600 temporary file and a rename."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    try:
        os.fchmod(fd, 0o600)
        os.write(fd, data)
        os.fsync(fd)
    finally:
        os.close(fd)
    try:
        os.replace(tmp, path)
    except OSError:
        tmp.unlink(missing_ok=True)
        raise


def write_key(path: str | os.PathLike, key: bytes, *, overwrite: bool = False) -> None:
    """Store a key as 64 hex characters + newline, mode 0600.

    Refuses an existing file unless ``overwrite`` (SigningKeyError)."""
    if len(key) != KEY_LEN:
        raise SigningKeyError(f"a signing key is {KEY_LEN} bytes, got {len(key)}")
    p = Path(path)
    data = (key.hex() + "\n").encode("ascii")
    try:
        if overwrite:
            _atomic_write(p, data)
            return
        fd = os.open(p, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except FileExistsError:
        raise SigningKeyError(f"{p} exists; not overwriting a key (use --force to replace it)") from None
    except OSError as exc:
        raise SigningKeyError(f"cannot write signing key file {p}: {exc.strerror}") from None
    try:
        os.fchmod(fd, 0o600)
        os.write(fd, data)
    finally:
        os.close(fd)


def timestamp_path_for(key_path: str | os.PathLike, role: str) -> Path:
    """Where a process of this role keeps its timestamps: ``<key>.<role>.timestamps.json``."""
    if not role or not role.replace("-", "").replace("_", "").isalnum():
        raise ValueError(f"signing role must be a short name like 'agent', got {role!r}")
    p = Path(key_path)
    return p.with_name(f"{p.name}.{role}.timestamps.json")


def timestamp_10us(unix_s: float | None = None) -> int:
    """The MAVLink signing timestamp of a wall-clock time (now by default)."""
    t = time.time() if unix_s is None else unix_s
    return max(0, int((t - MAVLINK_EPOCH_UNIX_S) * TIMESTAMP_UNITS_PER_S))


# --- configuration ------------------------------------------------------------------
@dataclass(frozen=True)
class SigningConfig:
    """What a signing endpoint needs.

    key: 32 bytes; None (or all-zero) = signing off, e.g. a vehicle not provisioned yet.
    link_id: our MAVLink signing link id (0..255) on outgoing frames.
    timestamp_path: JSON file keeping our timestamp and the stream table across restarts
      (None: memory only).
    key_path: where a key received by SETUP_SIGNING is stored (vehicle side; None: not kept).
    accept_unsigned_ids: ids accepted unsigned while signing is on (PX4's allow-list).
    """

    key: bytes | None
    link_id: int = 0
    timestamp_path: Path | None = None
    key_path: Path | None = None
    accept_unsigned_ids: frozenset[int] = PX4_UNSIGNED_MSG_IDS

    def __post_init__(self) -> None:
        if self.key is not None and (not isinstance(self.key, (bytes, bytearray)) or len(self.key) != KEY_LEN):
            raise SigningKeyError(f"a signing key is {KEY_LEN} bytes")
        if not 0 <= int(self.link_id) <= 255:
            raise ValueError(f"signing link id must be 0..255, got {self.link_id}")

    @classmethod
    def from_key_file(cls, path: str | os.PathLike, *, link_id: int = 0, role: str = "agent",
                      missing_ok: bool = False, keep_timestamps: bool = True,
                      accept_unsigned_ids: frozenset[int] = PX4_UNSIGNED_MSG_IDS) -> "SigningConfig":
        """A config from a key file; its timestamps beside it (``timestamp_path_for``).

        ``missing_ok`` (vehicle side): a missing or all-zero file means signing off, and a
        SETUP_SIGNING key will be stored at ``path``. Otherwise ``load_key``'s rules apply."""
        p = Path(path)
        ts_path = timestamp_path_for(p, role) if keep_timestamps else None
        if missing_ok:
            key = read_key_file(p) if p.exists() else None
            return cls(key, link_id, ts_path, p, accept_unsigned_ids)
        return cls(load_key(p), link_id, ts_path, None, accept_unsigned_ids)


class SetupSigningResult(str, Enum):
    """What ``SigningState.handle_setup_signing`` did (PX4's SetupSigningResult)."""

    KEY_ACCEPTED = "key_accepted"
    SIGNING_DISABLED = "signing_disabled"
    BLANK_KEY_REJECTED = "blank_key_rejected"  # an unsigned blank key while signing is on
    UNSIGNED_REJECTED = "unsigned_rejected"  # an unsigned key change while signing is on
    REJECTED_ARMED = "rejected_armed"
    NOT_FOR_US = "not_for_us"  # addressed to another system/component
    STORAGE_ERROR = "storage_error"
    BAD_TIMESTAMP = "bad_timestamp"  # initial_timestamp beyond the 48 bits a signature carries


# --- the signing state ---------------------------------------------------------------
class SigningState:
    """Key, outgoing timestamp and per-stream replay table of one process (share it between
    all the ports that use the same key, as PX4 shares its stream table between links).

    Thread-safe enough for its users: ``verify`` and ``next_timestamp_10us`` take a lock;
    each ``Link`` serialises its own sends. ``active`` is False without a key."""

    def __init__(self, config: SigningConfig, clock: Callable[[], float] = time.time):
        self.config = config
        self.link_id = int(config.link_id)
        self.accept_unsigned_ids = config.accept_unsigned_ids
        self._clock = clock
        self._lock = threading.Lock()
        self._streams: dict[tuple[int, int, int], int] = {}
        self._tx = 0  # timestamp of the next frame we sign
        self._dirty = False
        self._next_save_mono = 0.0
        self.load_error = ""  # why the timestamp file could not be read ("" = fine or absent)
        self.save_error = ""
        self.key: bytes | None = None
        self.active = False
        self._set_key(config.key, 0)
        self._load_timestamps()
        self._tx = max(self._tx, self.now_10us())

    # -- time -------------------------------------------------------------------------
    def now_10us(self) -> int:
        return timestamp_10us(self._clock())

    @property
    def tx_timestamp_10us(self) -> int:
        """The timestamp the next signed frame gets (never behind the wall clock)."""
        now = self.now_10us()
        return now if now > self._tx else self._tx

    @tx_timestamp_10us.setter
    def tx_timestamp_10us(self, value: int) -> None:
        if self._tx < value <= MAX_TIMESTAMP_10US:
            self._tx = int(value)
            self._dirty = True

    def next_timestamp_10us(self) -> int:
        """Take the timestamp for one outgoing frame (strictly increasing)."""
        with self._lock:
            ts = min(self.tx_timestamp_10us, MAX_TIMESTAMP_10US)
            self._tx = ts + 1
            self._dirty = True
            return ts

    # -- signing ----------------------------------------------------------------------
    def sign(self, frame: bytes | bytearray, link_id: int | None = None) -> bytes:
        """Append the 13-byte signature to a packed MAVLink 2 frame whose header already has
        incompat flag 0x01 (the flag is covered by the CRC, so it is set before packing)."""
        if self.key is None:
            raise SigningKeyError("signing is off: no key")
        if frame[0] != mavlink.PROTOCOL_MARKER_V2 or not frame[2] & IFLAG_SIGNED:
            raise ValueError("sign() needs a MAVLink 2 frame packed with incompat flag 0x01")
        lid = self.link_id if link_id is None else link_id
        buf = bytes(frame) + _LINK_TS.pack(lid, self.next_timestamp_10us())[:7]
        return buf + _sha256(self.key + buf).digest()[:6]

    def mavlink_signing(self, link_id: int | None = None) -> "BoundSigning":
        """An object to put in ``pymavlink MAVLink.signing`` of an *encoder*: it signs with
        this state's key, link id and timestamps (frames are byte-identical to pymavlink's
        own signing). Do not parse with that MAVLink object unless you keep its
        ``allow_unsigned_callback`` (set to accept all: the receive policy decides)."""
        return BoundSigning(self, self.link_id if link_id is None else link_id)

    # -- verification -----------------------------------------------------------------
    def verify(self, frame: bytes | bytearray, sysid: int, compid: int) -> str | None:
        """None when ``frame`` (one whole MAVLink frame) carries a valid signature with a
        newer timestamp for its stream; else UNSIGNED, BAD_SIGNATURE, REPLAY or
        STALE_TIMESTAMP. The stream table only moves on a valid signature."""
        key = self.key
        n = len(frame)
        if key is None or n < 12 + SIGNATURE_LEN or frame[0] != 0xFD or not frame[2] & IFLAG_SIGNED:
            return UNSIGNED
        mac = _sha256(key + bytes(frame[:-6])).digest()[:6]
        if not hmac.compare_digest(mac, bytes(frame[-6:])):
            return BAD_SIGNATURE
        link_id = frame[-13]
        ts = int.from_bytes(frame[-12:-6], "little")
        k = (sysid, compid, link_id)
        with self._lock:
            last = self._streams.get(k)
            if last is None:
                if ts + NEW_STREAM_WINDOW_10US < self.tx_timestamp_10us:
                    return STALE_TIMESTAMP
            elif ts <= last:
                return REPLAY
            self._streams[k] = ts
            if ts > self._tx:
                self._tx = ts  # the spec: our timestamp is the max of ours and those received
            self._dirty = True
        return None

    def accepts_unsigned(self, msg_id: int) -> bool:
        """PX4's ``accept_unsigned``: everything while signing is off, else the allow-list."""
        return not self.active or msg_id in self.accept_unsigned_ids

    def streams(self) -> dict[tuple[int, int, int], int]:
        """A copy of the stream table: (sysid, compid, link id) -> last timestamp."""
        with self._lock:
            return dict(self._streams)

    # -- SETUP_SIGNING (vehicle side) --------------------------------------------------
    def handle_setup_signing(self, msg, *, signed: bool, armed: bool, own_sysid: int,
                             own_compid: int) -> SetupSigningResult:
        """Apply a received SETUP_SIGNING as PX4 v1.17+ does (module docstring).

        ``signed``: the frame carried a valid signature with the current key (the receive
        policy's verdict: ``rx_policy.is_authenticated(msg)``). The new key goes to
        ``config.key_path`` (hex file, 0600) and its timestamp to the timestamp file."""
        if msg.target_system not in (0, own_sysid) or msg.target_component not in (0, own_compid):
            return SetupSigningResult.NOT_FOR_US
        if armed:
            return SetupSigningResult.REJECTED_ARMED
        key = bytes(msg.secret_key)
        ts = int(msg.initial_timestamp)
        if not 0 <= ts <= MAX_TIMESTAMP_10US:  # the field is 64-bit, a signature's timestamp 48-bit
            return SetupSigningResult.BAD_TIMESTAMP
        if len(key) != KEY_LEN:
            key = key.ljust(KEY_LEN, b"\x00")[:KEY_LEN]  # pymavlink strips trailing zero bytes
        if is_blank(key, ts):
            if self.active and not signed:
                return SetupSigningResult.BLANK_KEY_REJECTED
            if not self._store(bytes(KEY_LEN), 0):
                return SetupSigningResult.STORAGE_ERROR
            self._set_key(None, 0)
            return SetupSigningResult.SIGNING_DISABLED
        if self.active and not signed:
            return SetupSigningResult.UNSIGNED_REJECTED
        if not self._store(key, ts):
            return SetupSigningResult.STORAGE_ERROR
        self._set_key(key, ts)
        return SetupSigningResult.KEY_ACCEPTED

    def set_key(self, key: bytes | None, initial_timestamp_10us: int = 0) -> None:
        """Replace the key in memory (None: signing off); the stream table starts empty."""
        if key is not None and len(key) != KEY_LEN:
            raise SigningKeyError(f"a signing key is {KEY_LEN} bytes")
        if not 0 <= initial_timestamp_10us <= MAX_TIMESTAMP_10US:
            raise SigningKeyError(f"a signing timestamp is 48 bits (0..{MAX_TIMESTAMP_10US})")
        self._set_key(key, initial_timestamp_10us)

    def _set_key(self, key: bytes | None, ts: int) -> None:
        with self._lock:
            self.active = not is_blank(key, ts)
            self.key = bytes(key) if self.active else None
            self._streams = {}
            if ts > self._tx:
                self._tx = ts
            self._dirty = True

    def _store(self, key: bytes, ts: int) -> bool:
        path = self.config.key_path
        try:
            if path is not None:
                _atomic_write(Path(path), (key.hex() + "\n").encode("ascii"))
            with self._lock:
                self._streams = {}
                self._tx = max(self._tx, ts)
                self._dirty = True
            self.save()
        except OSError as exc:
            self.save_error = f"cannot store the signing key: {exc}"
            return False
        return True

    # -- persistence ------------------------------------------------------------------
    def _load_timestamps(self) -> None:
        path = self.config.timestamp_path
        if path is None or not Path(path).exists():
            return
        try:
            data = json.loads(Path(path).read_text())
            if not isinstance(data, dict) or data.get("version") != TIMESTAMP_FILE_VERSION:
                raise ValueError("unknown format")
            tx = int(data.get("tx_timestamp_10us", 0))
            if not 0 <= tx <= MAX_TIMESTAMP_10US + 1:
                raise ValueError(f"tx_timestamp_10us {tx} is beyond 48 bits")
            streams = {}
            for name, ts in dict(data.get("streams", {})).items():
                s, c, lnk = (int(v) for v in str(name).split("/"))
                streams[(s, c, lnk)] = int(ts)
        except (OSError, ValueError, TypeError, AttributeError) as exc:
            # The one-minute rule still bounds replays; say why the table was not restored.
            self.load_error = f"timestamp file {path} ignored: {exc}"
            return
        self._streams = streams
        self._tx = max([tx, *streams.values()])

    def save(self) -> None:
        """Write the timestamp file now (atomic); a failure is kept in ``save_error``."""
        path = self.config.timestamp_path
        if path is None:
            self._dirty = False
            return
        with self._lock:
            data = {"version": TIMESTAMP_FILE_VERSION, "tx_timestamp_10us": self._tx,
                    "streams": {f"{s}/{c}/{lnk}": ts for (s, c, lnk), ts in sorted(self._streams.items())}}
            self._dirty = False
        try:
            _atomic_write(Path(path), (json.dumps(data, indent=1) + "\n").encode())
            self.save_error = ""
        except OSError as exc:
            self.save_error = f"cannot write {path}: {exc.strerror or exc}"

    def save_if_due(self, interval_s: float = 1.0) -> None:
        """``save()`` when something changed and ``interval_s`` has passed since the last."""
        now = time.monotonic()
        if self._dirty and now >= self._next_save_mono:
            self._next_save_mono = now + interval_s
            self.save()


class BoundSigning(mavlink.MAVLinkSigning):
    """pymavlink's ``MAVLinkSigning`` bound to a ``SigningState``: ``timestamp`` reads and
    advances the state's outgoing timestamp, ``secret_key``/``sign_outgoing`` follow the
    state's key (a SETUP_SIGNING that changes or disables it takes effect at once)."""

    def __init__(self, state: SigningState, link_id: int):  # no super().__init__: properties
        self._state = state
        self.link_id = link_id
        self.allow_unsigned_callback = lambda _mav, _msg_id: True  # verdicts: rx_policy
        self.stream_timestamps = {}
        self.sig_count = self.badsig_count = self.goodsig_count = 0
        self.unsigned_count = self.reject_count = 0

    @property
    def secret_key(self) -> bytes | None:  # type: ignore[override]
        return self._state.key

    @secret_key.setter
    def secret_key(self, value) -> None:
        raise AttributeError("set the key on the SigningState (set_key)")

    @property
    def sign_outgoing(self) -> bool:  # type: ignore[override]
        return self._state.active

    @sign_outgoing.setter
    def sign_outgoing(self, value) -> None:
        raise AttributeError("signing follows the SigningState's key")

    def sign_bytes(self, frame: bytes) -> bytes:
        """``frame`` (packed with incompat flag 0x01) + its 13-byte signature: the hand-packed
        hot path's one call (same bytes as pymavlink's ``sign_packet``; the caller holds the
        link's send lock, so no lock here)."""
        st = self._state
        ts = st._tx
        now = int((st._clock() - MAVLINK_EPOCH_UNIX_S) * TIMESTAMP_UNITS_PER_S)
        if now > ts:
            ts = now
        if ts > MAX_TIMESTAMP_10US:  # never wraps: 48 bits of 10 us last until the year 2104
            ts = MAX_TIMESTAMP_10US
        st._tx = ts + 1
        st._dirty = True
        buf = frame + _LINK_TS.pack(self.link_id, ts)[:7]
        return buf + _sha256(st.key + buf).digest()[:6]

    @property
    def timestamp(self) -> int:  # type: ignore[override]
        return self._state.tx_timestamp_10us

    @timestamp.setter
    def timestamp(self, value: int) -> None:
        self._state.tx_timestamp_10us = value
