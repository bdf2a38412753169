"""Fuzz harness shared by ``benchmarks/fuzz_mavlink.py``, ``benchmarks/fuzz_toml.py`` and
``tests/test_fuzz_smoke.py``: the targets (thin adapters over the receive paths and loaders),
the seed corpora, the structure-aware mutators, the hang watchdog, the finding recorder and a
plain seeded mutation loop (the engine of the test-suite smoke; the long run drives the same
targets and mutators from atheris, see fuzz_mavlink.py).

A *target* is fed one input at a time (``feed(data)``). Whatever escapes ``feed`` is a finding:
an uncaught exception of the code under test (``crash``), an input that took longer than
``HANG_S`` (``hang``), a broken contract that raised nothing (``violation``, e.g. a decoder
that accepts a NaN pose or returns the wrong shape), or an exception the code under test
caught and logged although it is a bug (``swallowed``, the simulator's "dropped X: exc"
lines). The documented refusals are not findings: ``MissionError`` from the mission loader,
``ValueError`` from the scenario loader, a counter going up in a receive path.

Frame inputs are single datagrams (one or more MAVLink frames, or junk); TOML inputs are the
bytes of one file. See docs/fuzzing.md.
"""

from __future__ import annotations

import _thread
import hashlib
import math
import os
import random
import signal
import socket
import struct
import tempfile
import threading
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")

ROOT = Path(__file__).resolve().parents[1]
HANG_S = 1.0  # an input (plus the vehicle step that follows it) slower than this is a hang
FUZZ_KEY = bytes(range(1, 33))  # the secret of the signed seed frames (re-signed after mutation)
FUZZ_LINK_ID = 7
PROJECT_DIRS = ("offboard", "simulator", "sitl_bridge")


# ============================================================================ findings
class Hang(BaseException):
    """Raised in the fuzzing thread by the watchdog (BaseException: code under test that
    catches ``Exception`` must not swallow it)."""


class ContractViolation(AssertionError):
    """A target's contract broken without an exception (wrong result, NaN accepted...)."""


@dataclass
class Finding:
    kind: str  # crash | hang | violation | swallowed | divergence
    target: str
    key: str  # dedup key: exception type and innermost project frame
    message: str
    reproducer: str  # file holding the first input that triggered it ('' if not saved)
    count: int = 1
    trace: str = ""


def _where(exc: BaseException) -> str:
    """file:line of the innermost frame in the project (else the innermost frame)."""
    tb = traceback.extract_tb(exc.__traceback__)
    for fr in reversed(tb):
        rel = os.path.relpath(fr.filename, ROOT)
        if rel.split(os.sep)[0] in PROJECT_DIRS:
            return f"{rel}:{fr.lineno}"
    return f"{os.path.basename(tb[-1].filename)}:{tb[-1].lineno}" if tb else "?"


class Recorder:
    """Deduplicated findings of one target; the first input of each is written to out_dir."""

    def __init__(self, target: str, out_dir: Path | None = None):
        self.target = target
        self.out_dir = out_dir
        self.findings: dict[str, Finding] = {}

    def record(self, kind: str, data: bytes, exc: BaseException | None = None, key: str = "",
               message: str = "") -> Finding:
        if exc is not None:
            key = key or f"{type(exc).__name__} at {_where(exc)}"
            message = message or f"{type(exc).__name__}: {exc}"[:300]
        full = f"{kind}: {key}"
        f = self.findings.get(full)
        if f is not None:
            f.count += 1
            return f
        path = ""
        if self.out_dir is not None:
            self.out_dir.mkdir(parents=True, exist_ok=True)
            p = self.out_dir / f"{self.target}-{kind}-{hashlib.sha1(data).hexdigest()[:12]}.bin"
            p.write_bytes(data)
            path = str(p)
        trace = "".join(traceback.format_exception(exc))[-3000:] if exc is not None else ""
        f = self.findings[full] = Finding(kind, self.target, key, message, path, 1, trace)
        return f

    def count(self, kind: str) -> int:
        return sum(f.count for f in self.findings.values() if f.kind == kind)


class Watchdog:
    """Per-input time limit in the calling (main) thread: a helper thread raises ``Hang`` there
    (``_thread.interrupt_main`` with SIGUSR1: no OS signal, nothing for libFuzzer to see) when
    an input runs longer than ``limit_s``. Pure-Python loops are interrupted; a slow C call is
    caught when it returns (``elapsed`` is checked as well)."""

    def __init__(self, limit_s: float = HANG_S):
        self.limit_s = limit_s
        self._t0 = 0.0  # 0: no input running
        self._fired = False
        self._stop = threading.Event()
        self._enabled = threading.current_thread() is threading.main_thread()
        if self._enabled:
            self._old = signal.signal(signal.SIGUSR1, self._on_signal)
            self._thread = threading.Thread(target=self._watch, name="fuzz-watchdog", daemon=True)
            self._thread.start()

    def _on_signal(self, signum, frame):
        if self._t0 and self._fired:
            raise Hang(f"input running for more than {self.limit_s:g} s")

    def _watch(self):
        while not self._stop.wait(self.limit_s / 4):
            t0 = self._t0
            if t0 and not self._fired and time.monotonic() - t0 > self.limit_s:
                self._fired = True
                _thread.interrupt_main(signal.SIGUSR1)

    def arm(self) -> None:
        self._fired = False
        self._t0 = time.monotonic()

    def disarm(self) -> float:
        t0, self._t0 = self._t0, 0.0
        return time.monotonic() - t0

    def close(self) -> None:
        self._stop.set()
        if self._enabled:
            self._thread.join(timeout=1.0)
            signal.signal(signal.SIGUSR1, self._old)


def run_one(target, data: bytes, rec: Recorder, wd: Watchdog | None) -> float:
    """Feed one input, record what escapes; returns the input's wall time (s)."""
    if wd is not None:
        wd.arm()
    t0 = time.monotonic()
    try:
        target.feed(data)
    except Hang as exc:
        rec.record("hang", data, exc)
    except ContractViolation as exc:
        rec.record("violation", data, exc, key=str(exc).split(":")[0])
    except Exception as exc:  # noqa: BLE001 - every escape is a finding
        rec.record("crash", data, exc)
    finally:
        dt = (wd.disarm() if wd is not None else time.monotonic() - t0)
    if dt > HANG_S:
        rec.record("hang", data, key=f"input took {dt:.2f} s", message=f"{dt:.2f} s (limit {HANG_S:g} s)")
    for kind, key, msg in target.pop_notes():
        rec.record(kind, data, key=key, message=msg)
    return dt


# ============================================================================ MAVLink frames
def _mav():
    from pymavlink.dialects.v20 import common as M
    return M


_CRC_EXTRA: dict[int, int] = {}


def crc_extra(msg_id: int) -> int | None:
    if not _CRC_EXTRA:
        M = _mav()
        _CRC_EXTRA.update({k: v.crc_extra for k, v in M.mavlink_map.items()})
    return _CRC_EXTRA.get(msg_id)


def _x25(buf) -> int:
    from pymavlink.generator.mavcrc import x25crc
    return x25crc(buf).crc


def fix_frames(data: bytes, key: bytes | None = FUZZ_KEY) -> bytes:
    """Every MAVLink 1/2 frame found by walking the headers gets a correct CRC (for its msg id's
    CRC_EXTRA, over whatever length the header claims) and, if signed and ``key`` is given, a
    correct signature: the mutated payloads then reach the message decoders and handlers."""
    b = bytearray(data)
    i, n = 0, len(b)
    while i < n:
        stx = b[i]
        if stx == 0xFD and i + 10 <= n:
            ln, incompat = b[i + 1], b[i + 2]
            mid = b[i + 7] | (b[i + 8] << 8) | (b[i + 9] << 16)
            crc_at = i + 10 + ln
            end = crc_at + 2 + (13 if incompat & 1 else 0)
            extra = crc_extra(mid)
            if end > n or extra is None:
                i += 1
                continue
            b[crc_at:crc_at + 2] = struct.pack("<H", _x25(bytes(b[i + 1:crc_at]) + bytes((extra,))))
            if incompat & 1 and key is not None:
                sig = hashlib.sha256(key + bytes(b[i:end - 6])).digest()[:6]
                b[end - 6:end] = sig
            i = end
        elif stx == 0xFE and i + 6 <= n:
            ln, mid = b[i + 1], b[i + 5]
            crc_at = i + 6 + ln
            extra = crc_extra(mid)
            if crc_at + 2 > n or extra is None:
                i += 1
                continue
            b[crc_at:crc_at + 2] = struct.pack("<H", _x25(bytes(b[i + 1:crc_at]) + bytes((extra,))))
            i = crc_at + 2
        else:
            i += 1
    return bytes(b)


def frames_in(data: bytes) -> list[tuple[int, int, int]]:
    """(offset, end, msg_id) of the frames found by walking the headers (no CRC check)."""
    out, i, n = [], 0, len(data)
    while i < n:
        if data[i] == 0xFD and i + 10 <= n:
            end = i + 12 + data[i + 1] + (13 if data[i + 2] & 1 else 0)
            if end <= n:
                out.append((i, end, data[i + 7] | (data[i + 8] << 8) | (data[i + 9] << 16)))
                i = end
                continue
        elif data[i] == 0xFE and i + 8 <= n:
            end = i + 8 + data[i + 1]
            if end <= n:
                out.append((i, end, data[i + 5]))
                i = end
                continue
        i += 1
    return out


class Encoder:
    """pymavlink encoders for seeds: plain MAVLink 2, signed MAVLink 2 (FUZZ_KEY), MAVLink 1."""

    def __init__(self, sysid: int = 245, compid: int = 191):
        M = _mav()
        self.M = M
        self.plain = M.MAVLink(None, sysid, compid)
        self.signed = M.MAVLink(None, sysid, compid)
        self.signed.signing.secret_key = FUZZ_KEY
        self.signed.signing.link_id = FUZZ_LINK_ID
        self.signed.signing.sign_outgoing = True
        self.signed.signing.timestamp = 1_000_000

    def pack(self, msg, how: str = "plain") -> bytes:
        mav = self.signed if how == "signed" else self.plain
        buf = bytes(msg.pack(mav, force_mavlink1=how == "v1"))
        mav.seq = (mav.seq + 1) % 256
        return buf


def _common_seed_msgs(M, nan=float("nan")):
    return [
        M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, 157, 6 << 16, 4, 3),
        M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3),
        M.MAVLink_heartbeat_message(M.MAV_TYPE_ONBOARD_CONTROLLER, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3),
        M.MAVLink_timesync_message(0, 123456789),
        M.MAVLink_timesync_message(987654321, 123456789),
    ]


def sim_seed_msgs():
    """Messages the simulator handles, with good and hostile values."""
    M = _mav()
    nan, inf = float("nan"), float("inf")
    cl = M.MAVLink_command_long_message
    ci = M.MAVLink_command_int_message
    msgs = _common_seed_msgs(M) + [
        cl(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0),
        cl(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 21196, 0, 0, 0, 0, 0),
        cl(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, nan, inf, 0, 0, 0, 0, 0),
        cl(1, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, 6, 0, 0, 0, 0, 0),
        cl(1, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, 4, 0, 0, 0, 0, 0),
        cl(0, 0, M.MAV_CMD_DO_SET_MODE, 0, 1e30, -1e30, nan, 0, 0, 0, 0),
        cl(1, 1, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 0, 2.0),
        cl(1, 1, M.MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0, 0, 0, 0),
        cl(1, 1, M.MAV_CMD_NAV_RETURN_TO_LAUNCH, 0, 0, 0, 0, 0, 0, 0, 0),
        cl(1, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 30, 1000, 0, 0, 0, 0, 0),
        cl(1, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 331, -1, 0, 0, 0, 0, 0),
        cl(1, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 1e20, -1e20, 0, 0, 0, 0, 0),
        cl(1, 1, M.MAV_CMD_GET_MESSAGE_INTERVAL, 0, 31, 0, 0, 0, 0, 0, 0),
        cl(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0),
        cl(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, 0, 0, 0, 0, 0, 0, 0),
        cl(1, 1, M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 0, 1, 0, 0, 0, 0, 0, 0),
        cl(1, 1, M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 0, 1, 0, 0, 0, 0, 0, 0),
        cl(1, 1, M.MAV_CMD_PREFLIGHT_CALIBRATION, 0, 0, 0, 0, 0, 0, 0, 0),
        cl(2, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0),
        ci(1, 1, 1, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 2147483647, -2147483648, 10.0),
        ci(1, 1, 1, M.MAV_CMD_DO_SET_MODE, 0, 0, 1, 6, 0, 0, 0, 0, 0),
        M.MAVLink_set_attitude_target_message(0, 1, 1, 7, [1, 0, 0, 0], 0, 0, 0, 0.5),
        M.MAVLink_set_attitude_target_message(0, 1, 1, 0x80, [1, 0, 0, 0], 0.1, -0.1, 0.2, 0.6),
        M.MAVLink_set_attitude_target_message(0, 1, 1, 7, [nan, 0, 0, 0], 0, 0, 0, inf),
        M.MAVLink_set_attitude_target_message(0, 1, 1, 0x40, [0, 0, 0, 0], 0, 0, 0, 0.5),
        M.MAVLink_set_position_target_local_ned_message(0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0b110111111000,
                                                        0, 0, -1, 0, 0, 0, 0, 0, 0, 0, 0),
        M.MAVLink_set_position_target_local_ned_message(0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0b110111000111,
                                                        0, 0, 0, nan, 1e30, 0, 0, 0, 0, 0, 0),
        M.MAVLink_vision_position_estimate_message(1000, 0.1, 0.2, -1.0, 0.0, 0.0, 0.3),
        M.MAVLink_vision_position_estimate_message(1000, nan, 1e38, -1e38, inf, 0, 0),
        M.MAVLink_odometry_message(1000, M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_BODY_FRD, 0, 0, -1, [1, 0, 0, 0],
                                   0.1, 0, 0, 0, 0, 0, [0.0] * 21, [0.0] * 21, 0, M.MAV_ESTIMATOR_TYPE_VISION, 100),
        M.MAVLink_odometry_message(1000, M.MAV_FRAME_LOCAL_FRD, M.MAV_FRAME_LOCAL_NED, nan, 0, 0, [0, 0, 0, 0],
                                   inf, 0, 0, 0, 0, 0, [nan] * 21, [nan] * 21, 3, M.MAV_ESTIMATOR_TYPE_VIO, -1),
        M.MAVLink_odometry_message(1000, 18, M.MAV_FRAME_BODY_FRD, 0, 0, 0, [1, 0, 0, 0], 0, 0, 0, 0, 0, 0,
                                   [0.0] * 21, [0.0] * 21, 0, M.MAV_ESTIMATOR_TYPE_MOCAP, 0),
        M.MAVLink_att_pos_mocap_message(1000, [1, 0, 0, 0], 0.0, 0.0, -1.0, [0.0] * 21),
        M.MAVLink_param_request_list_message(1, 1),
        M.MAVLink_param_request_read_message(1, 1, b"MPC_THR_HOVER", -1),
        M.MAVLink_param_request_read_message(1, 1, b"", 3),
        M.MAVLink_param_request_read_message(1, 1, b"\xff\xfe", 30000),
        M.MAVLink_param_set_message(1, 1, b"COM_OF_LOSS_T", 1.0, M.MAV_PARAM_TYPE_REAL32),
        M.MAVLink_param_set_message(1, 1, b"COM_OBL_RC_ACT", struct.unpack("<f", struct.pack("<i", 4))[0],
                                    M.MAV_PARAM_TYPE_INT32),
        M.MAVLink_param_set_message(1, 1, b"MC_ROLL_P", nan, M.MAV_PARAM_TYPE_REAL32),
        M.MAVLink_param_set_message(1, 1, b"MAV_SYS_ID", 1e30, M.MAV_PARAM_TYPE_UINT8),
        M.MAVLink_param_set_message(1, 1, b"NO_SUCH_PARAM_X", 0.0, 99),
        M.MAVLink_setup_signing_message(1, 1, bytes(32), 0),
        M.MAVLink_setup_signing_message(1, 1, FUZZ_KEY, 2**47),
        M.MAVLink_statustext_message(6, b"hello", 0, 0),
    ]
    return msgs


def mocap_seed_msgs():
    M = _mav()
    nan = float("nan")
    return _common_seed_msgs(M)[:2] + [
        M.MAVLink_att_pos_mocap_message(1_000_000, [1, 0, 0, 0], 0.1, -0.2, -1.0, [0.0] * 21),
        M.MAVLink_att_pos_mocap_message(2_000_000, [0.7071, 0, 0, 0.7071], 0.0, 0.0, 0.0, [nan] + [0.0] * 20),
        M.MAVLink_att_pos_mocap_message(3_000_000, [0.5, 0.5, 0.5, 0.5], 1.5, 2.5, -3.5, [0.01] * 21),
        M.MAVLink_att_pos_mocap_message(0, [0, 0, 0, 0], 0, 0, 0, [0.0] * 21),
        M.MAVLink_att_pos_mocap_message(2**64 - 1, [nan, 0, 0, 0], float("inf"), 0, 0, [0.0] * 21),
        M.MAVLink_odometry_message(1000, M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_BODY_FRD, 0, 0, -1, [1, 0, 0, 0],
                                   0, 0, 0, 0, 0, 0, [0.0] * 21, [0.0] * 21, 0, M.MAV_ESTIMATOR_TYPE_VISION, 100),
    ]


def link_seed_msgs():
    """What a vehicle sends to the agent's Link."""
    M = _mav()
    nan = float("nan")
    return _common_seed_msgs(M) + [
        M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, 29, 6 << 16 | 0, 4, 3),
        M.MAVLink_statustext_message(4, b"Armed by external command", 0, 0),
        M.MAVLink_statustext_message(6, b"\xff\xfe\x00\x80" * 12 + b"ab", 7, 1),
        M.MAVLink_command_ack_message(M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 245, 191),
        M.MAVLink_command_ack_message(M.MAV_CMD_DO_SET_MODE, 4, 255, -1, 245, 191),
        M.MAVLink_param_value_message(b"COM_OBL_RC_ACT", 4.0, M.MAV_PARAM_TYPE_INT32, 100, 3),
        M.MAVLink_param_value_message(b"MPC_THR_HOVER", nan, M.MAV_PARAM_TYPE_REAL32, 65535, 65535),
        M.MAVLink_attitude_message(1000, 0.1, -0.1, 3.0, 0, 0, 0),
        M.MAVLink_attitude_quaternion_message(1000, 1, 0, 0, 0, 0, 0, 0, [0.0] * 4),
        M.MAVLink_local_position_ned_message(1000, 0, 0, -1, 0, 0, 0),
        M.MAVLink_odometry_message(1000, M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_BODY_FRD, 0, 0, -1, [1, 0, 0, 0],
                                   0, 0, 0, 0, 0, 0, [0.0] * 21, [0.0] * 21, 0, M.MAV_ESTIMATOR_TYPE_VISION, 100),
        M.MAVLink_extended_sys_state_message(0, 2),
        M.MAVLink_sys_status_message(0, 0, 0, 500, 12000, -1, -1, 0, 0, 0, 0, 0, 0),
        M.MAVLink_message_interval_message(31, 20000),
        M.MAVLink_autopilot_version_message(0, 0, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 0),
        M.MAVLink_setup_signing_message(245, 191, FUZZ_KEY, 2**47),
    ]


def seed_datagrams(msgs, sender: tuple[int, int] = (245, 191)) -> list[bytes]:
    """Each message plain, signed and as MAVLink 1 (where it fits) from ``sender``, plain from
    another system, plus a few multi-frame datagrams: the fuzzers' seed corpus."""
    enc = Encoder(*sender)
    other = Encoder(99, 1)
    out = []
    for m in msgs:
        try:
            out.append(other.pack(m))
        except Exception:  # noqa: BLE001
            pass
        for how in ("plain", "signed", "v1"):
            if how == "v1" and m.id > 255:
                continue
            try:
                out.append(enc.pack(m, how))
            except Exception:  # noqa: BLE001 - e.g. a value the encoder cannot pack
                pass
    rng = random.Random(1)
    for _ in range(8):
        out.append(b"".join(rng.sample(out, 3)))
    return out


INTERESTING_F32 = [0.0, -0.0, 1.0, -1.0, 0.5, 1e-45, 1e38, -1e38, 3.4028235e38, float("nan"), float("inf"),
                   float("-inf"), 1e10, 2147483648.0, 21196.0, 6.0, 4.0]
INTERESTING_INT = [0, 1, 2, 0x7F, 0x80, 0xFF, 0x7FFF, 0x8000, 0xFFFF, 0x7FFFFFFF, 0x80000000, 0xFFFFFFFF,
                   2**63 - 1, 2**64 - 1, 245, 250, 1, 148, 0xFD, 0xFE]
_INT_RANGES = {"int8_t": (-128, 127), "uint8_t": (0, 255), "int16_t": (-2**15, 2**15 - 1),
               "uint16_t": (0, 2**16 - 1), "int32_t": (-2**31, 2**31 - 1), "uint32_t": (0, 2**32 - 1),
               "int64_t": (-2**63, 2**63 - 1), "uint64_t": (0, 2**64 - 1)}


def random_message(rng: random.Random, classes: list, enc: Encoder) -> bytes:
    """A fresh message of a known type with extreme/random field values, correctly framed."""
    cls = rng.choice(classes)
    vals = []
    # pymavlink: fieldtypes follow fieldnames, array_lengths follow ordered_fieldnames
    for name, typ in zip(cls.fieldnames, cls.fieldtypes):
        alen = cls.array_lengths[cls.ordered_fieldnames.index(name)]
        def one():
            if typ in ("float", "double"):
                return rng.choice(INTERESTING_F32) if rng.random() < 0.6 else rng.uniform(-1e6, 1e6)
            lo, hi = _INT_RANGES.get(typ, (0, 255))
            v = rng.choice(INTERESTING_INT) if rng.random() < 0.5 else rng.randint(lo, hi)
            return min(max(v, lo), hi)
        if typ == "char":
            vals.append(bytes(rng.randrange(256) for _ in range(rng.randint(0, max(alen, 1)))))
        elif alen:
            vals.append([one() for _ in range(alen)])
        else:
            vals.append(one())
    try:
        return enc.pack(cls(*vals), rng.choice(("plain", "plain", "signed", "v1")) if cls.id < 256 else
                        rng.choice(("plain", "signed")))
    except Exception:  # noqa: BLE001 - e.g. a char field the encoder rejects
        return enc.pack(cls(*[0 if not isinstance(v, (list, bytes)) else v for v in vals]))


def mutate_frame(rng: random.Random, data: bytes, pool: list[bytes], classes: list, enc: Encoder,
                 max_len: int = 2048) -> bytes:
    """One structure-aware mutation of a datagram (the plain engine's and atheris' custom
    mutator's frame operator). About half the results have their CRCs (and signatures)
    recomputed, so the payload decoders and message handlers behind the CRC check are reached."""
    b = bytearray(data or rng.choice(pool))
    op = rng.randrange(14)
    fix = rng.random() < 0.5
    if op == 0:  # bit flips
        for _ in range(rng.randint(1, 8)):
            i = rng.randrange(len(b))
            b[i] ^= 1 << rng.randrange(8)
    elif op == 1:  # random bytes
        for _ in range(rng.randint(1, 4)):
            b[rng.randrange(len(b))] = rng.randrange(256)
    elif op == 2:  # truncate
        b = b[:rng.randrange(0, len(b))]
        fix = False
    elif op == 3:  # length-field lie (then usually CRC-fixed: the decoder sees a short/long payload)
        fr = frames_in(bytes(b))
        at = rng.choice(fr)[0] if fr else 0
        if at + 1 < len(b):
            b[at + 1] = rng.choice((0, 1, rng.randrange(256), 255, max(0, b[at + 1] - 1), min(255, b[at + 1] + 1)))
        fix = rng.random() < 0.8
    elif op == 4:  # message id swap: one decoder's payload into another
        fr = frames_in(bytes(b))
        if fr:
            at, _, _ = rng.choice(fr)
            mid = rng.choice(classes).id if rng.random() < 0.8 else rng.randrange(1 << 24)
            if b[at] == 0xFD:
                b[at + 7:at + 10] = bytes((mid & 0xFF, (mid >> 8) & 0xFF, mid >> 16))
            else:
                b[at + 5] = mid & 0xFF
        fix = rng.random() < 0.9
    elif op == 5:  # concatenation (the last piece maybe torn)
        parts = [bytes(b)] + [rng.choice(pool) for _ in range(rng.randint(1, 4))]
        rng.shuffle(parts)
        if rng.random() < 0.3:
            parts[-1] = parts[-1][:rng.randrange(len(parts[-1]) + 1)]
        b = bytearray(b"".join(parts))
    elif op == 6:  # junk between/before frames
        i = rng.randrange(len(b) + 1)
        junk = rng.choice((b"\xfd", b"\xfe", b"\x00", bytes(rng.randrange(256) for _ in range(rng.randint(1, 16)))))
        b[i:i] = junk
    elif op == 7:  # interesting values into payload slots
        fr = frames_in(bytes(b))
        if fr:
            at, end, _ = rng.choice(fr)
            head = 10 if b[at] == 0xFD else 6
            lo, hi = at + head, end - 2 - (13 if b[at] == 0xFD and b[at + 2] & 1 else 0)
            for _ in range(rng.randint(1, 3)):
                if hi - lo >= 4:
                    j = rng.randrange(lo, hi - 3)
                    if rng.random() < 0.5:
                        b[j:j + 4] = struct.pack("<f", rng.choice(INTERESTING_F32))
                    else:
                        b[j:j + 4] = struct.pack("<I", rng.choice(INTERESTING_INT) & 0xFFFFFFFF)
        fix = rng.random() < 0.9
    elif op == 8:  # MAVLink 1 <-> 2 marker
        fr = frames_in(bytes(b))
        at = rng.choice(fr)[0] if fr else 0
        if at < len(b):
            b[at] = 0xFE if b[at] == 0xFD else 0xFD
    elif op == 9:  # incompat flags: signed bit set/cleared, unknown flags
        fr = frames_in(bytes(b))
        if fr:
            at = rng.choice(fr)[0]
            if b[at] == 0xFD:
                b[at + 2] = rng.choice((0, 1, 2, 0xFF, b[at + 2] ^ 1))
        fix = rng.random() < 0.7
    elif op == 10:  # a fresh message with extreme field values
        b = bytearray(random_message(rng, classes, enc))
        fix = False
    elif op == 11:  # pure random datagram
        b = bytearray(rng.randbytes(rng.choice((0, 1, 2, 11, 12, rng.randint(0, 300)))))
        fix = rng.random() < 0.3
    elif op == 12:  # many copies of one frame (a burst in one datagram)
        src = rng.choice(pool)
        b = bytearray(src * rng.randint(2, 8))
    else:  # crossover: head of this one, tail of another
        other = rng.choice(pool)
        b = b[:rng.randrange(len(b) + 1)] + other[rng.randrange(len(other) + 1):]
    if fix:
        b = bytearray(fix_frames(bytes(b)))
    return bytes(b[:max_len])


class FrameTarget:
    """Base of the datagram targets: seeds, message classes for the mutator, notes."""

    name = "frames"
    seed_msgs = staticmethod(sim_seed_msgs)
    modules: tuple[str, ...] = ()
    sender = (245, 191)  # who sends this target its traffic: the agent (to the simulator)

    def __init__(self):
        self._notes: list[tuple[str, str, str]] = []
        self.fed = 0
        self.enc = Encoder(*self.sender)

    def seeds(self) -> list[bytes]:
        return seed_datagrams(self.seed_msgs(), self.sender)

    def classes(self) -> list:
        seen = {}
        for m in self.seed_msgs():
            seen[m.id] = type(m)
        return list(seen.values())

    def pop_notes(self):
        notes, self._notes = self._notes, []
        return notes

    def note(self, kind: str, key: str, message: str = "") -> None:
        self._notes.append((kind, key, message or key))

    def after(self) -> dict:
        return {}

    def close(self) -> None:
        pass


# ---------------------------------------------------------------------------- simulator
def _finite_state(v) -> bool:
    s = v.quad.state if not callable(getattr(v.quad, "state", None)) else v.quad.state()
    arrs = (s.pos_ned_m, s.vel_ned_m_s, s.quat_wxyz, s.omega_frd_rad_s)
    return all(math.isfinite(float(x)) for a in arrs for x in a)


class Resigner:
    """Re-stamps and re-signs the frames that carry the signed flag with a key (a peer that
    holds the key): with a signing target the fuzzed payloads then get past the signature
    check and reach the handlers. Timestamps: 10 us units since 2015 (the spec), increasing."""

    EPOCH_2015 = 1420070400

    def __init__(self):
        self.last = 0

    def __call__(self, data: bytes, key: bytes | None, floor: int = 0) -> bytes:
        """floor: the receiver's own timestamp (a new stream must not be older than it by
        more than a minute; a fuzzed SETUP_SIGNING may have moved it far ahead)."""
        if key is None:
            return data
        b = bytearray(data)
        for at, end, _ in frames_in(data):
            if b[at] != 0xFD or not b[at + 2] & 1 or end - at < 25:
                continue
            ts = min(max(self.last + 1, int((time.time() - self.EPOCH_2015) * 1e5), floor), 2**48 - 1)
            self.last = ts
            b[end - 12:end - 6] = ts.to_bytes(6, "little")
            b[end - 6:end] = hashlib.sha256(key + bytes(b[at:end - 6])).digest()[:6]
        return bytes(b)


class SimTarget(FrameTarget):
    """``simulator.vehicle.SimVehicle.receive_datagram`` in-process: a real vehicle (plant,
    firmware, estimator, parameter store, links, receive policy, signing) with its offboard
    socket open, fed datagrams from one client address; stepped every ``step_every`` inputs
    so that accepted commands and setpoints act on the firmware and the plant. Its replies go
    to a sink socket that is drained.

    ``signed=False``: no key (PX4's default). A fuzzed SETUP_SIGNING can provision one; the
    harness then clears it again (counted in ``keys_provisioned``), else every later input
    would only exercise the "unsigned" rejection. ``signed=True``: FUZZ_KEY active; frames
    with the signed flag are re-signed (fresh timestamp) with the vehicle's current key, so
    the authenticated paths are fuzzed; unsigned frames test the allow-list."""

    name = "sim"
    modules = ("simulator/vehicle.py", "simulator/mavlink_link.py", "simulator/mavlink_receiver.py",
               "simulator/mavlink_commands.py", "simulator/mavlink_params.py", "simulator/mavlink_signing.py",
               "simulator/mavlink_streams.py", "simulator/event_log.py", "simulator/firmware.py",
               "simulator/px4_params.py", "simulator/estimator.py", "simulator/telemetry_guard.py",
               "sitl_bridge/rx_policy.py", "sitl_bridge/signing.py")

    def __init__(self, step_every: int = 32, signed: bool = False):
        super().__init__()
        from simulator.__main__ import vehicle_config
        from simulator.launch import SimConfig, free_udp_port
        from simulator.vehicle import SimVehicle

        cfg = SimConfig(speed=1000.0, offboard_port=free_udp_port(), vehicle_port=0, gcs_port=0, pose_port=0)
        self.v = SimVehicle(vehicle_config(cfg))
        self.logs: list[str] = []
        self.v._log = self.logs.append  # "dropped X: exc" lines: swallowed exceptions, recorded
        ev = getattr(self.v, "events", None)
        if ev is not None and hasattr(ev, "stderr"):
            ev.stderr = self.logs.append  # the event log's console lines (commands with sender...)
        self.sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sink.bind(("127.0.0.1", 0))
        self.sink.setblocking(False)
        self.addr = self.sink.getsockname()
        self.link = self.v.links[0]
        self.step_every = step_every
        self.steps = 0
        self.replies = 0
        self.keys_provisioned = 0
        self.signed = signed
        self.resign = Resigner()
        self.sstate = getattr(getattr(self.v, "signing", None), "state", None)
        if signed:
            self.name = "sim_signed"
            self.sstate.set_key(FUZZ_KEY)
        # the stable entry (helper B's split); before it, the private one with the same signature
        self.receive = getattr(self.v, "receive_datagram", None) or self.v._datagram

    def _key(self):
        return self.sstate.key if self.sstate is not None else None

    def _floor(self) -> int:
        return int(getattr(self.sstate, "tx_timestamp_10us", 0) or 0)

    def _drain(self) -> None:
        while True:
            try:
                self.sink.recv(65535)
                self.replies += 1
            except (BlockingIOError, InterruptedError):
                return

    def feed(self, data: bytes) -> None:
        if self.signed:
            data = self.resign(data, self._key(), self._floor())
        self.receive(data, self.addr, self.link)
        self.fed += 1
        for text in self.logs:
            if text.startswith("dropped"):
                self.note("swallowed", text.split(":")[0] + ": " + text.split(":", 1)[1].split("(")[0].strip(),
                          text[:300])
        self.logs.clear()
        st = self.sstate
        if st is not None and (st.key != (FUZZ_KEY if self.signed else None)):
            self.keys_provisioned += 1
            st.set_key(FUZZ_KEY if self.signed else None)
        if st is not None and getattr(st, "_tx", 0) >= 2**48:
            # MAVLink signing timestamps are 48-bit: beyond that every new stream is "stale"
            # for good and our own frames carry a wrapped timestamp (reported as a bug); the
            # harness puts the clock back so that the fuzzing goes on
            self.note("violation", "signing timestamp moved beyond 48 bits (SETUP_SIGNING.initial_timestamp)",
                      f"SigningState._tx = {st._tx} >= 2**48 after this input: every new signed stream is "
                      "rejected as stale_timestamp, outgoing timestamps wrap")
            st._tx = st.now_10us()
        if self.fed % self.step_every == 0:
            self.v.step()
            self.steps += 1
            if not _finite_state(self.v):
                self.note("violation", "non-finite plant state after a step")
                self.v.quad.reset()
            self._drain()

    def after(self) -> dict:
        """The same vehicle still steps (2 s), its state is finite, and it still answers a clean
        PARAM_REQUEST_READ on the fuzzed link (signed with its key when it has one)."""
        from simulator.vehicle import CONTROL_DT_S
        for _ in range(int(round(2.0 / CONTROL_DT_S))):
            self.v.step()
        if not _finite_state(self.v):
            raise ContractViolation("sim: non-finite plant state after the fuzz run")
        self._drain()
        M = _mav()
        enc = Encoder(sysid=77, compid=1)
        got = False
        clock_reset = False
        for attempt in range(2):
            how = "signed" if self._key() is not None else "plain"
            req = self.resign(enc.pack(M.MAVLink_param_request_read_message(1, 1, b"", 0), how), self._key(),
                              self._floor())
            self.receive(req, self.addr, self.link)
            deadline = time.monotonic() + 1.0
            p = M.MAVLink(None, 77, 1)
            p.robust_parsing = True
            while time.monotonic() < deadline and not got:
                try:
                    data = self.sink.recv(65535)
                except BlockingIOError:
                    time.sleep(0.01)
                    self.v.step()
                    continue
                for m in p.parse_buffer(data) or []:
                    got = got or m.get_type() == "PARAM_VALUE"
            if got or self.sstate is None:
                break
            # a fuzzed (authenticated) SETUP_SIGNING may have set the vehicle's signing clock
            # far ahead, so that a new stream is "stale" (the protocol's rule, not a crash):
            # put the clock back once and ask again
            clock_reset = True
            self.sstate._tx = self.sstate.now_10us()
            self.sstate._streams = {}
        if not got:
            raise ContractViolation("sim: no PARAM_VALUE answer after the fuzz run")
        fw = self.v.firmware
        return {"steps": self.steps, "replies": self.replies, "rx": dict(vars(self.v.rx)),
                "keys_provisioned_by_fuzz": self.keys_provisioned, "signing_clock_reset": clock_reset,
                "mode": str(getattr(fw, "mode_name", "?")), "armed": bool(fw.armed),
                "policy": dict(getattr(getattr(self.link, "policy", None), "counts", {}) or {})}

    def close(self) -> None:
        self.v.close()
        self.sink.close()


# ---------------------------------------------------------------------------- agent: mocap
def _check_samples(samples) -> None:
    if not isinstance(samples, list):
        raise ContractViolation("decode_att_pos_mocap: samples is not a list")
    for s in samples:  # (t, q, pos) or, with the sender check, (t, q, pos, sysid, compid)
        if not (isinstance(s, tuple) and len(s) in (3, 5) and isinstance(s[0], int) and len(s[1]) == 4
                and len(s[2]) == 3 and all(isinstance(i, int) and 0 <= i <= 255 for i in s[3:])):
            raise ContractViolation(f"decode_att_pos_mocap: malformed sample {s!r}"[:200])


class MocapDecodeTarget(FrameTarget):
    """``offboard.agent.fast_mavlink.decode_att_pos_mocap``: must return None or
    ``(samples, foreign, bad)`` and never raise; differential check: every sample it returns
    is one pymavlink's parser also decodes from the same datagram (divergences recorded)."""

    name = "mocap_decode"
    seed_msgs = staticmethod(mocap_seed_msgs)
    sender = (200, 1)  # the simulator's motion-capture stream (simulator.pose_stream)
    modules = ("offboard/agent/fast_mavlink.py",)

    def __init__(self, decoder=None):
        super().__init__()
        from offboard.agent import fast_mavlink
        self.decode = decoder or fast_mavlink.decode_att_pos_mocap
        self.accepted = self.fallback = 0

    def feed(self, data: bytes) -> None:
        r = self.decode(data)
        self.fed += 1
        if r is None:
            self.fallback += 1
            return
        if not (isinstance(r, tuple) and len(r) == 3 and isinstance(r[1], int) and isinstance(r[2], int)
                and r[1] >= 0 and r[2] >= 0):
            raise ContractViolation(f"decode_att_pos_mocap: bad result shape {type(r).__name__}")
        samples = r[0]
        _check_samples(samples)
        if not samples:
            return
        self.accepted += len(samples)
        M = _mav()
        p = M.MAVLink(None, 1, 1)
        p.robust_parsing = True
        try:
            ref = [m for m in (p.parse_buffer(data) or []) if m.get_type() == "ATT_POS_MOCAP"]
        except Exception:  # noqa: BLE001 - pymavlink's own trouble is not ours
            return
        want = [(int(m.time_usec), tuple(m.q), (m.x, m.y, m.z), m.get_srcSystem(), m.get_srcComponent())
                for m in ref]

        def same(a, b):
            return a[0] == b[0] and a[3:] == b[3:len(a)] and all(
                (x == y) or (x != x and y != y) for x, y in zip(a[1] + a[2], b[1] + b[2]))
        if len(want) != len(samples) or not all(same(a, b) for a, b in zip(samples, want)):
            self.note("divergence", "fast decoder and pymavlink disagree on the ATT_POS_MOCAP samples",
                      f"fast {len(samples)} sample(s), pymavlink {len(want)}")

    def after(self) -> dict:
        return {"samples": self.accepted, "fallback_to_pymavlink": self.fallback}


class FeedTransport:
    """Stands in for a link's transport on the read side only: ``read_from`` hands out the
    queued fuzz inputs (from one fixed sender address); everything else (pinning, peer,
    write, counters) is the real transport's."""

    def __init__(self, real, addr=("127.0.0.1", 50000)):
        import queue
        self._real = real
        self.addr = addr
        self.q: "queue.Queue[bytes]" = queue.Queue()
        self.done = threading.Event()
        self.waiting = False

    def __getattr__(self, name):
        return getattr(self._real, name)

    def read_from(self, timeout_s: float):
        import queue
        if self.waiting:  # the reader is back for more: the previous input is fully handled
            self.waiting = False
            self.done.set()
        try:
            data = self.q.get(timeout=max(0.0, timeout_s))
        except queue.Empty:
            return b"", None
        self.waiting = True
        return data, self.addr

    def read(self, timeout_s: float) -> bytes:
        return self.read_from(timeout_s)[0]

    def close(self) -> None:
        self._real.close()


class MocapSourceTarget(FrameTarget):
    """``offboard.agent.pose_sources.MocapLinkSource.receive`` as the agent calls it, its
    transport's reads replaced by the fuzz input (``FeedTransport``): fast decoder, pymavlink
    fallback, sender check and pinning as deployed. Every pose it returns must be finite with
    a unit quaternion. ``stream=True``: the TCP/serial mode (one parser across reads)."""

    name = "mocap_source"
    seed_msgs = staticmethod(mocap_seed_msgs)
    sender = (200, 1)
    modules = ("offboard/agent/pose_sources.py", "offboard/agent/fast_mavlink.py", "sitl_bridge/mocap.py")

    def __init__(self, stream: bool = False):
        super().__init__()
        from offboard.agent.pose_sources import MocapLinkSource
        from simulator.launch import free_udp_port

        url = f"udpin://127.0.0.1:{free_udp_port()}"
        try:
            self.src = MocapLinkSource(url, sysid=self.sender[0], compid=self.sender[1])
        except TypeError:  # before the sender check
            self.src = MocapLinkSource(url)
        self.src.transport = FeedTransport(self.src.transport)
        if stream:
            self.src._datagrams = False
            self.name = "mocap_stream"
        self.poses = 0

    def feed(self, data: bytes) -> None:
        tr = self.src.transport
        tr.q.put(data)
        pose = self.src.receive(0.0)  # reads the input, then finds nothing more waiting
        while tr.q.qsize():  # (receive returned early with a pending pose)
            tr.q.get_nowait()
        self.fed += 1
        while pose is not None:
            self.poses += 1
            q = pose.quat_wxyz
            if not pose.is_finite() or abs(math.sqrt(sum(c * c for c in q)) - 1.0) > 1e-6:
                raise ContractViolation(f"MocapLinkSource: returned a bad pose {pose!r}"[:200])
            pose = self.src.receive(0.0) if self.src._pending else None

    def after(self) -> dict:
        return {"poses": self.poses, "bad": self.src.bad, "foreign": self.src.foreign}

    def close(self) -> None:
        self.src.close()


# ---------------------------------------------------------------------------- agent: link
class LinkTarget(FrameTarget):
    """``sitl_bridge.connection.Link``'s receive thread as deployed (udpin link): its
    transport's reads replaced by the fuzz input (``FeedTransport``), so the real ``_rx_loop``
    parses, applies the receive policy and dispatches. A crash is whatever stops that thread
    (it would leave the agent deaf); the Link is then rebuilt. ``signed=True``: the Link
    demands signing with FUZZ_KEY and signed frames are re-signed, as for ``sim_signed``."""

    name = "link"
    seed_msgs = staticmethod(link_seed_msgs)
    sender = (1, 1)  # the vehicle
    modules = ("sitl_bridge/connection.py", "sitl_bridge/rx_policy.py", "sitl_bridge/signing.py",
               "sitl_bridge/timesync.py", "sitl_bridge/px4_modes.py")

    def __init__(self, signed: bool = False):
        super().__init__()
        self.signed = signed
        if signed:
            self.name = "link_signed"
        self.resign = Resigner()
        self.thread_deaths = 0
        self._errors: list[BaseException] = []
        old = threading.excepthook

        def hook(a):  # an exception that escapes the receive thread
            if a.thread is not None and a.thread.name == "mavlink-rx":
                self._errors.append(a.exc_value)
            else:
                old(a)
        threading.excepthook = hook
        self._old_hook = old
        self._open()

    def _open(self) -> None:
        from simulator.launch import free_udp_port
        from sitl_bridge import connection
        from sitl_bridge.urls import parse_url

        kw = {}
        if self.signed:
            from sitl_bridge.signing import SigningConfig
            kw["signing"] = SigningConfig(FUZZ_KEY, link_id=3)
        self.link = connection.Link(parse_url(f"udpin://127.0.0.1:{free_udp_port()}"), heartbeat_rate_hz=0.0,
                                    **kw)
        self.tr = FeedTransport(self.link._transport)
        self.link._transport = self.tr
        self.sub = self.link.subscribe("*", maxsize=256)
        # the receive thread picks up the new transport within one 0.1 s read
        self.tr.q.put(b"")
        self.tr.done.clear()
        self.tr.done.wait(0.5)

    def _key(self):
        s = getattr(self.link, "signing", None)
        return s.key if s is not None else None

    def feed(self, data: bytes) -> None:
        if self.signed:
            s = self.link.signing
            data = self.resign(data, self._key(), int(getattr(s, "tx_timestamp_10us", 0) or 0))
        tr, th = self.tr, self.link._threads[0]
        tr.done.clear()
        tr.q.put(data)
        t0 = time.monotonic()
        while not tr.done.wait(0.05):
            if not th.is_alive():
                break
            if time.monotonic() - t0 > HANG_S:
                raise Hang(f"the receive thread spent more than {HANG_S:g} s on one datagram")
        self.fed += 1
        if not th.is_alive() or self._errors or self.link.rx_error is not None:
            exc = self._errors[0] if self._errors else self.link.rx_error
            self._errors.clear()
            self.thread_deaths += 1
            self.close()
            self._open()
            if exc is None:
                raise ContractViolation("link: the receive thread ended without an error")
            raise exc
        if self.fed % 64 == 0:
            while self.sub.get(0) is not None:
                pass

    def after(self) -> dict:
        lk = self.link
        if not lk._threads[0].is_alive():
            raise ContractViolation("link: the receive thread died")
        stats = lk.rx_stats() if hasattr(lk, "rx_stats") else {}
        return {"bad_packets": lk.bad_packets, "types_seen": len(lk.rx_counts),
                "target_system": lk.target_system, "thread_deaths": self.thread_deaths,
                "rejected": stats.get("rejected")}

    def close(self) -> None:
        self.sub.close()
        self.link.close()



# ============================================================================ TOML
def toml_dump(d: dict) -> str:
    """A small TOML writer for what the mutators produce (tables, arrays of tables, inline
    tables, scalars, lists); enough to re-serialise a mutated mission or scenario."""

    def key(k: str) -> str:
        return k if k and all(c.isalnum() or c in "_-" for c in k) else _s(k)

    def _s(v: str) -> str:
        out = '"'
        for c in v:
            if c in '"\\':
                out += "\\" + c
            elif ord(c) < 0x20 or ord(c) == 0x7F:
                out += f"\\u{ord(c):04x}"
            else:
                out += c
        return out + '"'

    def val(v) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, int):
            return str(v)
        if isinstance(v, float):
            if v != v:
                return "nan"
            if math.isinf(v):
                return "inf" if v > 0 else "-inf"
            return repr(v)
        if isinstance(v, str):
            return _s(v)
        if isinstance(v, list):
            return "[" + ", ".join(val(x) for x in v) + "]"
        if isinstance(v, dict):
            return "{" + ", ".join(f"{key(k)} = {val(x)}" for k, x in v.items()) + "}"
        return _s(str(v))

    lines: list[str] = []

    def table(prefix: str, t: dict, header: str | None) -> None:
        scal = {k: v for k, v in t.items() if not isinstance(v, dict) and not _aot(v)}
        if header is not None:
            lines.append(header)
        for k, v in scal.items():
            lines.append(f"{key(k)} = {val(v)}")
        for k, v in t.items():
            name = f"{prefix}.{key(k)}" if prefix else key(k)
            if isinstance(v, dict):
                table(name, v, f"[{name}]")
            elif _aot(v):
                for item in v:
                    table(name, item, f"[[{name}]]")

    def _aot(v) -> bool:
        return isinstance(v, list) and bool(v) and all(isinstance(x, dict) for x in v)

    table("", d, None)
    return "\n".join(lines) + "\n"


INTERESTING_TOML_VALUES = [0, -1, 1, 2**63 - 1, -2**63, 10**400, 1e308, -1e308, 5e-324, float("nan"),
                           float("inf"), float("-inf"), 0.0, -0.0, 1e-300, 600.0, 600.0001, 1e9, True, "",
                           "takeoff", "land", "x" * 200, [], [1, 2], [0.0, 1e-300], [1e308, 1e308],
                           {}, {"type": "constant"}, [1, "a"], 3.0, 0.05, 100000.0]


def _walk(d, path=()):
    if isinstance(d, dict):
        for k, v in d.items():
            yield path + (k,), v
            yield from _walk(v, path + (k,))
    elif isinstance(d, list):
        for i, v in enumerate(d):
            yield path + (i,), v
            yield from _walk(v, path + (i,))


def _set(d, path, v):
    for p in path[:-1]:
        d = d[p]
    d[path[-1]] = v


def _del(d, path):
    for p in path[:-1]:
        d = d[p]
    del d[path[-1]]


def mutate_toml_doc(rng: random.Random, doc: dict, vocab: list) -> dict:
    """Structure-aware mutation of a parsed TOML document (deep-copied by the caller)."""
    paths = [p for p, _ in _walk(doc)]
    for _ in range(rng.randint(1, 3)):
        op = rng.randrange(8)
        if not paths:
            doc["x"] = 1
            paths = [("x",)]
        p = rng.choice(paths)
        try:
            if op in (0, 1, 2):  # extreme value
                _set(doc, p, rng.choice(INTERESTING_TOML_VALUES))
            elif op == 3:  # value from another place in a shipped file (right word, wrong place)
                _set(doc, p, rng.choice(vocab))
            elif op == 4:  # delete a key / element
                _del(doc, p)
            elif op == 5:  # add a key (known or unknown)
                tgt = doc
                for q in p[:-1]:
                    tgt = tgt[q]
                if isinstance(tgt, dict):
                    tgt[rng.choice([str(v) for v in vocab if isinstance(v, str)] + ["zz"])] = \
                        rng.choice(INTERESTING_TOML_VALUES)
            elif op == 6:  # duplicate an array element (many phases), or scale a number
                tgt = doc
                for q in p[:-1]:
                    tgt = tgt[q]
                if isinstance(tgt, list) and tgt:
                    tgt.extend([tgt[p[-1]]] * rng.choice((1, 5, 50)))
                elif isinstance(tgt, dict) and isinstance(tgt[p[-1]], (int, float)) \
                        and not isinstance(tgt[p[-1]], bool):
                    tgt[p[-1]] = tgt[p[-1]] * rng.choice((-1, 10, 1e6, 1e-6, 0))
            else:  # type change: scalar -> list/table, table -> scalar
                _set(doc, p, rng.choice(([_get(doc, p)], {"v": _get(doc, p)}, str(_get(doc, p))[:40])))
        except (KeyError, IndexError, TypeError, OverflowError):
            pass
        paths = [p for p, _ in _walk(doc)]
    return doc


def _get(d, path):
    for p in path:
        d = d[p]
    return d


def mutate_toml_text(rng: random.Random, text: bytes, pool: list[bytes], vocab: list) -> bytes:
    """One mutation of TOML bytes: structure-aware (parse, mutate the document, re-serialise)
    when it parses, else text-level (delete/duplicate lines, splice tokens, flip bytes)."""
    import copy
    import tomllib
    op = rng.randrange(10)
    if op < 5:
        try:
            doc = tomllib.loads(text.decode())
            return toml_dump(mutate_toml_doc(rng, copy.deepcopy(doc), vocab)).encode()
        except (tomllib.TOMLDecodeError, UnicodeDecodeError, RecursionError, ValueError, OverflowError):
            pass
    lines = text.split(b"\n")
    if op in (5, 6) and lines:
        i = rng.randrange(len(lines))
        if op == 5:
            del lines[i]
        else:
            lines.insert(rng.randrange(len(lines) + 1), lines[i])
        return b"\n".join(lines)
    if op == 7:  # splice a token
        tok = rng.choice([b"[", b"]", b"[[", b"]]", b"=", b"\"", b"'''", b"{", b"}", b",", b".", b"#", b"\\u00",
                          b"1e400", b"1" * 4400, b"nan", b"inf", b"-", b"0x", b"\xff", b"\x00", b"\r", b"1979-05-27T07:32:00Z",
                          b"[" * 2000, b"a = " + b"[" * 500 + b"]" * 500])
        i = rng.randrange(len(text) + 1)
        return text[:i] + tok + text[i:]
    if op == 8:  # crossover with another file
        other = rng.choice(pool)
        return text[:rng.randrange(len(text) + 1)] + other[rng.randrange(len(other) + 1):]
    b = bytearray(text or b"x")
    for _ in range(rng.randint(1, 4)):
        b[rng.randrange(len(b))] = rng.randrange(256)
    return bytes(b)


class TomlTarget:
    """A loader fed the bytes of one file (written to a scratch file, loaded by path as the
    CLI does). ``expected``: the exception type(s) of the loader's contract."""

    name = "toml"
    modules: tuple[str, ...] = ()
    seed_dir = ""

    def __init__(self):
        self._notes: list = []
        self.fed = 0
        self.loaded = 0
        self.refused = 0
        d = Path(tempfile.gettempdir())
        if Path("/dev/shm").is_dir():
            d = Path("/dev/shm")
        self.dir = Path(tempfile.mkdtemp(prefix="fqlsni-fuzz-", dir=d))
        self.path = self.dir / "input.toml"

    def seeds(self) -> list[bytes]:
        return [p.read_bytes() for p in sorted((ROOT / self.seed_dir).glob("*.toml"))]

    def vocab(self) -> list:
        import tomllib
        out = []
        for s in self.seeds():
            for _, v in _walk(tomllib.loads(s.decode())):
                if not isinstance(v, (dict, list)):
                    out.append(v)
            out += list(_keys(tomllib.loads(s.decode())))
        return out

    def pop_notes(self):
        n, self._notes = self._notes, []
        return n

    def feed(self, data: bytes) -> None:
        self.path.write_bytes(data)
        self.fed += 1
        try:
            obj = self.load(self.path)
        except self.expected:
            self.refused += 1
            return
        self.loaded += 1
        self.use(obj)

    def after(self) -> dict:
        return {"loaded": self.loaded, "refused": self.refused}

    def close(self) -> None:
        import shutil
        shutil.rmtree(self.dir, ignore_errors=True)


def _keys(d):
    if isinstance(d, dict):
        for k, v in d.items():
            yield k
            yield from _keys(v)
    elif isinstance(d, list):
        for v in d:
            yield from _keys(v)


class MissionTarget(TomlTarget):
    """``offboard.mission.load_mission`` (what ``fqlsni missions FILE`` and ``fqlsni fly FILE``
    call): refuses with ``MissionError`` only; a mission it accepts must evaluate (Trajectory
    at a few times, ``shortened``)."""

    name = "mission"
    modules = ("offboard/mission.py",)
    seed_dir = "offboard/missions"

    def __init__(self):
        super().__init__()
        from offboard import mission
        self.m = mission
        self.expected = mission.MissionError
        self.load = mission.load_mission

    def use(self, mission) -> None:
        traj = self.m.Trajectory(mission)
        for t in (0.0, traj.end_s * 0.37, traj.end_s, traj.end_s + 1.0):
            r = traj(t, (0.1, 0.1, 0.1))
            if not all(math.isfinite(v) for v in (r.x, r.y, r.h, r.yaw)):
                raise ContractViolation(f"mission: non-finite reference at t={t:g}")
        mission.shortened(0.3)


class ScenarioTarget(TomlTarget):
    """``offboard.scenario.load_scenario`` (``fqlsni compare``): refuses with ``ValueError``
    only; a scenario it accepts must evaluate its references over its duration."""

    name = "scenario"
    modules = ("offboard/scenario.py", "simulator/wind.py")
    seed_dir = "offboard/scenarios"

    def __init__(self):
        super().__init__()
        from offboard import scenario
        self.expected = ValueError
        self.load = scenario.load_scenario

    def use(self, sc) -> None:
        import numpy as np
        t = np.linspace(0.0, sc.duration_s, 11)
        for ch, ref in sc.references.items():
            with np.errstate(all="ignore"):  # extreme but valid numbers overflow to inf: not an error
                v = ref.values(t)
            if v.shape != t.shape:
                raise ContractViolation(f"scenario: reference {ch} has the wrong shape")
            ref.settle_from_s  # noqa: B018
        sc.dt_s  # noqa: B018


FRAME_TARGETS = {"sim": SimTarget, "sim_signed": lambda: SimTarget(signed=True),
                 "mocap_decode": MocapDecodeTarget, "mocap_source": MocapSourceTarget,
                 "mocap_stream": lambda: MocapSourceTarget(stream=True),
                 "link": LinkTarget, "link_signed": lambda: LinkTarget(signed=True)}
TOML_TARGETS = {"mission": MissionTarget, "scenario": ScenarioTarget}
ALL_TARGETS = {**FRAME_TARGETS, **TOML_TARGETS}


def make_target(name: str):
    return ALL_TARGETS[name]()


class Mutator:
    """The input generator of a target: the seeds first, then mutations of the pool (the
    seeds plus every input that found something new for the plain engine: a finding)."""

    def __init__(self, target, seed: int = 0):
        self.rng = random.Random(seed)
        self.target = target
        self.pool = list(target.seeds())
        self.is_toml = isinstance(target, TomlTarget)
        if self.is_toml:
            self.vocab = target.vocab()
        else:
            self.classes = target.classes()
            self.enc = Encoder(*target.sender)

    def mutate(self, data: bytes, rng: random.Random | None = None, max_len: int = 2048) -> bytes:
        rng = rng or self.rng
        if self.is_toml:
            return mutate_toml_text(rng, data, self.pool, self.vocab)[:max(max_len, 16384)]
        return mutate_frame(rng, data, self.pool, self.classes, self.enc, max_len)

    def inputs(self, n: int):
        for i in range(n):
            if i < len(self.pool):
                yield self.pool[i]
                continue
            d = self.rng.choice(self.pool)
            for _ in range(self.rng.choice((1, 1, 2, 3))):
                d = self.mutate(d)
            yield d


@dataclass
class RunResult:
    target: str
    engine: str
    inputs: int
    wall_s: float
    findings: list[Finding] = field(default_factory=list)
    after: dict = field(default_factory=dict)
    slowest_s: float = 0.0
    extra: dict = field(default_factory=dict)

    @property
    def rate(self) -> float:
        return self.inputs / self.wall_s if self.wall_s > 0 else 0.0

    def count(self, kind: str) -> int:
        return sum(f.count for f in self.findings if f.kind == kind)


def run_plain(target, n: int, seed: int = 0, out_dir: Path | None = None, check_after: bool = True) -> RunResult:
    """The plain engine: ``n`` seeded mutations through ``target`` with the watchdog; then the
    target's post-run check (a failing one is a finding too)."""
    rec = Recorder(target.name, out_dir)
    wd = Watchdog()
    mut = Mutator(target, seed)
    slowest = 0.0
    t0 = time.monotonic()
    count = 0
    try:
        for data in mut.inputs(n):
            before = len(rec.findings)
            slowest = max(slowest, run_one(target, data, rec, wd))
            if len(rec.findings) > before:
                mut.pool.append(data)
            count += 1
    finally:
        wd.close()
    wall = time.monotonic() - t0
    after = {}
    if check_after:
        try:
            after = target.after()
        except Exception as exc:  # noqa: BLE001
            rec.record("violation" if isinstance(exc, ContractViolation) else "crash", b"", exc,
                       key=f"post-run check: {exc}"[:120])
    return RunResult(target.name, "plain", count, wall, list(rec.findings.values()), after, slowest)
