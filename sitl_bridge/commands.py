"""Command/ack, modes, arming, message intervals and parameters over a `Link`.

Every request is sent, then acknowledged (COMMAND_ACK / PARAM_VALUE) within a timeout,
retried a few times (COMMAND_LONG ``confirmation`` counts the retries), and a failure is a
`CommandError` naming the command and the vehicle's result (and its last STATUSTEXT).
"""

from __future__ import annotations

import struct
import time

from pymavlink.dialects.v20 import common as mavlink

from . import px4_modes

ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
IN_PROGRESS = mavlink.MAV_RESULT_IN_PROGRESS
FORCE_DISARM_MAGIC = 21196.0  # PX4/ArduPilot: param2 of ARM_DISARM forces it


def command_name(command: int) -> str:
    e = mavlink.enums["MAV_CMD"].get(command)
    return e.name if e else f"MAV_CMD {command}"


def result_name(result: int) -> str:
    e = mavlink.enums["MAV_RESULT"].get(result)
    return e.name if e else f"MAV_RESULT {result}"


class CommandError(RuntimeError):
    """A command was refused or never acknowledged. ``result`` is None on timeout."""

    def __init__(self, command: str, result: int | None, detail: str = ""):
        self.command = command
        self.result = result
        what = "no COMMAND_ACK (timeout)" if result is None else result_name(result)
        super().__init__(f"{command}: {what}" + (f" ({detail})" if detail else ""))


class ParamError(RuntimeError):
    """A parameter could not be read or set."""


def _decode_param(value: float, param_type: int) -> float:
    """PX4 sends integer parameters bytewise inside the float field."""
    if param_type in (mavlink.MAV_PARAM_TYPE_INT32, mavlink.MAV_PARAM_TYPE_UINT32,
                      mavlink.MAV_PARAM_TYPE_INT16, mavlink.MAV_PARAM_TYPE_UINT16,
                      mavlink.MAV_PARAM_TYPE_INT8, mavlink.MAV_PARAM_TYPE_UINT8):
        return float(struct.unpack("<i", struct.pack("<f", value))[0])
    return float(value)


decode_param = _decode_param  # public: PARAM_VALUE.param_value -> the parameter's value


def _encode_param(value: float, param_type: int) -> float:
    if param_type == mavlink.MAV_PARAM_TYPE_REAL32:
        return float(value)
    return struct.unpack("<f", struct.pack("<i", int(round(value))))[0]


class CommandsMixin:
    """Mixed into `Link`: needs ``send_msg``, ``subscribe``, ``target_system``,
    ``target_component``, ``status`` and ``last_statustext``."""

    def command_long(self, command: int, *params: float, timeout_s: float = 1.0,
                     retries: int = 3, target_component: int | None = None) -> int:
        """Send COMMAND_LONG and wait for its COMMAND_ACK; return the result (ACCEPTED).

        Raises CommandError for any other result or when no ack came after ``retries``.
        """
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        if len(p) != 7:
            raise ValueError("COMMAND_LONG takes at most 7 parameters")
        name = command_name(command)
        comp = self.target_component if target_component is None else target_component
        n_texts = self.statustext_count
        with self.subscribe("COMMAND_ACK") as acks:
            for attempt in range(retries + 1):
                self.send_msg("command_long", self.target_system, comp, command, attempt, *p)
                deadline = time.monotonic() + timeout_s
                while True:
                    ack = acks.get(deadline - time.monotonic())
                    if ack is None:
                        break
                    if ack.command != command:
                        continue
                    if ack.result == IN_PROGRESS:
                        deadline = time.monotonic() + timeout_s
                        continue
                    if ack.result != ACCEPTED:
                        raise CommandError(name, ack.result, self._why(n_texts))
                    return ack.result
        raise CommandError(name, None, f"{retries + 1} attempts, {timeout_s:g} s each")

    def _why(self, n_before: int, wait_s: float = 0.05) -> str:
        """The vehicle's STATUSTEXT sent since the command went out (it may trail the ack)."""
        deadline = time.monotonic() + wait_s
        while self.statustext_count == n_before and time.monotonic() < deadline:
            time.sleep(0.005)
        if self.statustext_count == n_before:
            return ""
        return self.last_statustext()

    # --- arming and modes -------------------------------------------------------------
    def arm(self, **kw) -> None:
        self.command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, **kw)

    def disarm(self, force: bool = False, **kw) -> None:
        self.command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0.0,
                          FORCE_DISARM_MAGIC if force else 0.0, **kw)

    def set_mode(self, name: str, wait_s: float = 0.0, **kw) -> None:
        """Ask for a PX4 mode by name (MAV_CMD_DO_SET_MODE); optionally wait until the
        HEARTBEAT reports it (CommandError on timeout)."""
        custom = px4_modes.custom_mode_of(name)
        main, sub = px4_modes.decode(custom)
        self.command_long(mavlink.MAV_CMD_DO_SET_MODE,
                          float(px4_modes.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(main),
                          float(sub), **kw)
        if wait_s > 0 and not self.wait_mode(name, wait_s):
            raise CommandError(f"MAV_CMD_DO_SET_MODE {name}", None,
                               f"accepted but HEARTBEAT still says {self.status.mode} after {wait_s:g} s")

    def wait_mode(self, name: str, timeout_s: float) -> bool:
        want = px4_modes.custom_mode_of(name)
        return self.wait_status(lambda s: px4_modes.name_of(s.custom_mode) == px4_modes.name_of(want),
                                timeout_s)

    def wait_armed(self, armed: bool, timeout_s: float) -> bool:
        return self.wait_status(lambda s: s.armed == armed, timeout_s)

    # --- streams --------------------------------------------------------------------
    def set_message_interval(self, message: int | str, rate_hz: float, **kw) -> None:
        """MAV_CMD_SET_MESSAGE_INTERVAL; rate_hz <= 0 stops the stream."""
        msg_id = _message_id(message)
        interval_us = -1.0 if rate_hz <= 0 else 1e6 / rate_hz
        self.command_long(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, float(msg_id), interval_us, **kw)

    def request_message(self, message: int | str, **kw) -> None:
        self.command_long(mavlink.MAV_CMD_REQUEST_MESSAGE, float(_message_id(message)), **kw)

    # --- parameters -----------------------------------------------------------------
    def get_param(self, name: str, timeout_s: float = 1.0, retries: int = 3) -> float:
        """Read one parameter (PARAM_REQUEST_READ -> PARAM_VALUE)."""
        pid = name.encode()[:16]
        with self.subscribe("PARAM_VALUE") as values:
            for _ in range(retries + 1):
                self.send_msg("param_request_read", self.target_system, self.target_component, pid, -1)
                deadline = time.monotonic() + timeout_s
                while (m := values.get(deadline - time.monotonic())) is not None:
                    if _param_id(m) == name:
                        self.param_types[name] = m.param_type
                        return _decode_param(m.param_value, m.param_type)
        raise ParamError(f"parameter {name}: no PARAM_VALUE after {retries + 1} requests")

    def set_param(self, name: str, value: float, param_type: int | None = None,
                  timeout_s: float = 1.0, retries: int = 3) -> float:
        """Set one parameter and return the value the vehicle echoes."""
        if param_type is None:
            param_type = self.param_types.get(name) or mavlink.MAV_PARAM_TYPE_REAL32
        pid = name.encode()[:16]
        with self.subscribe("PARAM_VALUE") as values:
            for _ in range(retries + 1):
                self.send_msg("param_set", self.target_system, self.target_component, pid,
                              _encode_param(value, param_type), param_type)
                deadline = time.monotonic() + timeout_s
                while (m := values.get(deadline - time.monotonic())) is not None:
                    if _param_id(m) == name:
                        got = _decode_param(m.param_value, m.param_type)
                        if abs(got - value) > 1e-6 * max(1.0, abs(value)):
                            raise ParamError(f"parameter {name}: set {value}, vehicle kept {got}")
                        return got
        raise ParamError(f"parameter {name}: no PARAM_VALUE echo after {retries + 1} PARAM_SET")


def _param_id(m) -> str:
    pid = m.param_id
    if isinstance(pid, bytes):
        pid = pid.decode(errors="replace")
    return pid.rstrip("\x00")


def _message_id(message: int | str) -> int:
    if isinstance(message, int):
        return message
    mid = getattr(mavlink, f"MAVLINK_MSG_ID_{message.upper()}", None)
    if mid is None:
        raise ValueError(f"unknown MAVLink message '{message}'")
    return mid
