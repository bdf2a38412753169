"""Is the vehicle ready to arm, and if not, what is it still waiting for?

Read from what PX4 (v1.15) tells any MAVLink client, measured on v1.15.4 SITL SIH
(docs/px4_sitl.md, "Boot"):

- HEARTBEAT ``system_status``: MAV_STATE_UNINIT / BOOT / CALIBRATING while booting,
  STANDBY once the commander's health checks pass (about 36 s after boot on SIH).
- SYS_STATUS ``onboard_control_sensors_health`` bit MAV_SYS_STATUS_PREARM_CHECK: set when the
  current mode can arm (PX4's SYS_STATUS.hpp: ``health_report.can_arm_mode_flags`` for the
  current ``nav_state``); PX4 sets it in the health field only, ArduPilot in all three.
- ATTITUDE / ATTITUDE_QUATERNION: sent only once the attitude estimate is valid.
- EXTENDED_SYS_STATE ``landed_state``: ON_GROUND before take-off (and what the land detector
  says later; :func:`landed_state_name`).
- STATUSTEXT: the reason, e.g. "Preflight Fail: vertical velocity unstable" or "Arming denied:
  Resolve system health failures first" (joined from chunks, :class:`StatusTextAssembler`).

:func:`assess` is pure: it looks at the newest messages and says ready or what is missing,
so the agent can ask every period and ``fqlsni check`` can wait with a progress line.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

PREARM_BIT = mavlink.MAV_SYS_STATUS_PREARM_CHECK
_BOOTING = {
    # PX4 (HEARTBEAT.hpp): UNINIT while its pre-flight checks fail, booting or not
    mavlink.MAV_STATE_UNINIT: "pre-flight checks (HEARTBEAT system_status UNINIT)",
    mavlink.MAV_STATE_BOOT: "booting (HEARTBEAT system_status BOOT)",
    mavlink.MAV_STATE_CALIBRATING: "calibrating (HEARTBEAT system_status CALIBRATING)",
}
_LANDED = {
    mavlink.MAV_LANDED_STATE_UNDEFINED: "undefined",
    mavlink.MAV_LANDED_STATE_ON_GROUND: "on_ground",
    mavlink.MAV_LANDED_STATE_IN_AIR: "in_air",
    mavlink.MAV_LANDED_STATE_TAKEOFF: "takeoff",
    mavlink.MAV_LANDED_STATE_LANDING: "landing",
}
ATTITUDE_MESSAGES = ("ATTITUDE", "ATTITUDE_QUATERNION")
# a pre-arm reason worth showing: PX4's commander prefixes (HealthAndArmingChecks, Commander.cpp)
REASON_PREFIXES = ("Preflight Fail", "Arming denied", "Preflight", "PreArm", "Prearm")


# PX4 stays in OFFBOARD after a disarm, and a vehicle disarmed in OFFBOARD with no setpoint
# stream is not ready to arm (HEARTBEAT UNINIT, no pre-arm bit: the mode's own requirement
# fails), so readiness never comes there. A client leaves the mode first, asking again this often.
LEAVE_OFFBOARD_MODE = "AUTO.LOITER"
LEAVE_OFFBOARD_EVERY_S = 2.0


def stuck_in_offboard(status) -> bool:
    """The vehicle is disarmed in OFFBOARD (``status``: the link's HEARTBEAT status): it must
    be moved to LEAVE_OFFBOARD_MODE before waiting for readiness can end."""
    return status.offboard and not status.armed


def landed_state_name(state: int | None) -> str:
    """EXTENDED_SYS_STATE.landed_state as a word (``unknown`` when never received)."""
    if state is None:
        return "unknown"
    return _LANDED.get(state, f"landed_state {state}")


@dataclass(frozen=True)
class Readiness:
    """What :func:`assess` concluded. ``waiting_for`` is empty when ready."""

    ready: bool
    waiting_for: tuple[str, ...]
    reason: str = ""  # the vehicle's last pre-arm STATUSTEXT, if any
    landed_state: str = "unknown"

    def line(self) -> str:
        """One progress line: what is missing and the vehicle's own reason."""
        if self.ready:
            return "ready to arm"
        text = "waiting for: " + "; ".join(self.waiting_for)
        return f"{text} (vehicle says: {self.reason})" if self.reason else text


def assess(latest: dict, system_status: int | None, reason: str = "",
           need_attitude: bool = True) -> Readiness:
    """Ready to arm? ``latest``: message type -> newest message (``Link.latest``);
    ``system_status``: the newest HEARTBEAT's (None before one arrived)."""
    waiting: list[str] = []
    if system_status is None:
        waiting.append("a HEARTBEAT")
    elif system_status in _BOOTING:
        waiting.append(_BOOTING[system_status])
    sys_status = latest.get("SYS_STATUS")
    if sys_status is None:
        waiting.append("SYS_STATUS")
    elif not sys_status.onboard_control_sensors_health & PREARM_BIT:
        waiting.append("pre-arm checks (SYS_STATUS PREARM_CHECK bit clear)")
    if need_attitude and not any(name in latest for name in ATTITUDE_MESSAGES):
        waiting.append("an attitude estimate (no ATTITUDE yet)")
    ext = latest.get("EXTENDED_SYS_STATE")
    landed = landed_state_name(None if ext is None else ext.landed_state)
    return Readiness(not waiting, tuple(waiting), reason, landed)


# ESTIMATOR_STATUS flags a ready estimate has (PX4's EKF2; horizontal position relative,
# so a motion-capture lab without GPS qualifies) and the error flags worth naming.
_ESTIMATE_NEEDS = ((mavlink.ESTIMATOR_ATTITUDE, "attitude"),
                   (mavlink.ESTIMATOR_VELOCITY_HORIZ, "horizontal velocity"),
                   (mavlink.ESTIMATOR_VELOCITY_VERT, "vertical velocity"),
                   (mavlink.ESTIMATOR_POS_HORIZ_REL, "horizontal position"),
                   (mavlink.ESTIMATOR_POS_VERT_ABS, "height"))
_ESTIMATE_ERRORS = ((mavlink.ESTIMATOR_GPS_GLITCH, "GPS glitch"),
                    (mavlink.ESTIMATOR_ACCEL_ERROR, "accelerometer error"))


def estimator_reason(estimator_status) -> str:
    """What ESTIMATOR_STATUS says the estimate still lacks, '' if nothing (or no message).
    PX4 streams it at 1 Hz on its offboard link (mavlink_main.cpp, onboard mode); measured on
    v1.15.4 SIH: flags 0x00e4 (no attitude, no horizontal velocity or position) until about
    33 s after boot, then 0x037f."""
    if estimator_status is None:
        return ""
    flags = int(estimator_status.flags)
    missing = [name for bit, name in _ESTIMATE_NEEDS if not flags & bit]
    errors = [name for bit, name in _ESTIMATE_ERRORS if flags & bit]
    parts = (["no " + ", ".join(missing)] if missing else []) + errors
    return f"estimator: {'; '.join(parts)} (ESTIMATOR_STATUS flags {flags:#06x})" if parts else ""


def vehicle_reason(latest: dict, statustexts) -> str:
    """The vehicle's own reason for not being ready: its last pre-arm STATUSTEXT, else what
    its ESTIMATOR_STATUS lacks. PX4 sends STATUSTEXT only on a link where a GCS HEARTBEAT
    (MAV_TYPE_GCS) arrives (STATUSTEXT.hpp: ``is_gcs_connected()``), so on the offboard link
    of an onboard controller the estimator's flags are often all there is."""
    return prearm_reason(statustexts) or estimator_reason(latest.get("ESTIMATOR_STATUS"))


def prearm_reason(statustexts) -> str:
    """The newest STATUSTEXT that reads as a pre-arm or arming refusal, '' if none.
    ``statustexts``: (wall_s, severity, text) tuples, oldest first (``Link.statustexts``)."""
    for _, _, text in reversed(statustexts):
        if text.startswith(REASON_PREFIXES):
            return text
    return ""


class StatusTextAssembler:
    """Joins the chunks of one STATUSTEXT (MAVLink 2 ``id`` / ``chunk_seq``): PX4 splits a text
    longer than 50 characters into chunks of 50 with one id; the last is shorter (zero padded),
    or exactly 50 with no chunk after it. Texts end with PX4's event marker '\\t', stripped.

    PX4 v1.15.4 (STATUSTEXT.hpp) numbers its texts ``_id++`` from 0 per link, so its first
    text has id 0 although MAVLink reserves 0 for "a single chunk": id 0 is joined like any
    other (a following chunk_seq 1 with id 0 continues it). A 50-character chunk waits for its
    continuation until the next text or :meth:`flush`; a shorter one completes at once."""

    CHUNK = 50

    def __init__(self, flush_after_s: float = 0.5):
        self.flush_after_s = flush_after_s
        self._id: int | None = None
        self._parts: list[str] = []
        self._severity = 0
        self._t0 = 0.0

    def add(self, severity: int, text: str, msg_id: int = 0, chunk_seq: int = 0,
            now_s: float | None = None) -> list[tuple[int, str]]:
        """Feed one STATUSTEXT; returns the (severity, text) completed by it (0, 1 or 2)."""
        now_s = time.monotonic() if now_s is None else now_s
        done: list[tuple[int, str]] = []
        raw = text.split("\x00", 1)[0]
        continues = (self._id is not None and msg_id == self._id
                     and chunk_seq == len(self._parts))
        if self._id is not None and not continues:
            done.append(self._take())
        if not continues:
            self._id, self._severity, self._t0, self._parts = msg_id, severity, now_s, []
        self._parts.append(raw)
        if len(raw) < self.CHUNK:  # a full chunk may continue (PX4 uses id 0 too)
            done.append(self._take())
        return done

    @property
    def pending(self) -> bool:
        return self._id is not None

    def flush(self, now_s: float | None = None) -> list[tuple[int, str]]:
        """A text whose last chunk was exactly 50 characters: complete after a short wait."""
        now_s = time.monotonic() if now_s is None else now_s
        if self._id is not None and now_s - self._t0 >= self.flush_after_s:
            return [self._take()]
        return []

    def _take(self) -> tuple[int, str]:
        out = (self._severity, "".join(self._parts).rstrip())
        self._id, self._parts = None, []
        return out
