"""The PX4-named parameter set of the simulated firmware: types, defaults, ranges.

Every parameter here is read by the firmware (``simulator.firmware``), the controllers
(``simulator.attitude_control``) or the estimator (``simulator.estimator``); none is
decorative. Defaults are PX4 v1.15's, except MPC_THR_HOVER (the simulated vehicle's own
hover thrust, see ``VehicleParams.hover_thrust_norm``) and EKF2_HGT_REF (vision, as for a
vehicle configured for motion capture).

Over MAVLink, PX4 encodes INT32 parameters "bytewise": the float field of PARAM_VALUE /
PARAM_SET carries the int32's four bytes. ``encode_value``/``decode_value`` do the same.
"""

from __future__ import annotations

import math
import struct
import zlib
from dataclasses import dataclass

MAV_PARAM_TYPE_INT32 = 6
MAV_PARAM_TYPE_REAL32 = 9


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: PX4 name, MAVLink type, default and inclusive range."""

    name: str
    kind: int  # MAV_PARAM_TYPE_INT32 or MAV_PARAM_TYPE_REAL32
    default: float
    min_value: float
    max_value: float
    description: str


def _f(name, default, lo, hi, desc):
    return ParamSpec(name, MAV_PARAM_TYPE_REAL32, float(default), float(lo), float(hi), desc)


def _i(name, default, lo, hi, desc):
    return ParamSpec(name, MAV_PARAM_TYPE_INT32, int(default), int(lo), int(hi), desc)


def build_specs(hover_thrust_norm: float = 0.5) -> tuple[ParamSpec, ...]:
    """The parameter table; MPC_THR_HOVER defaults to the vehicle's hover thrust."""
    return (
        # commander: offboard loss, failsafes, arming
        _f("COM_OF_LOSS_T", 1.0, 0.0, 60.0, "offboard setpoint timeout before the failsafe, s"),
        _i("COM_OBL_RC_ACT", 0, 0, 7, "offboard loss action: 0 pos,1 alt,2 stab,3 RTL,4 land,5 hold,6 term,7 disarm"),
        _i("COM_RC_IN_MODE", 3, 0, 4, "manual control source (the simulator has no RC; read back only)"),
        _f("COM_DISARM_LAND", 2.0, -1.0, 20.0, "auto-disarm this long after landing, s (<=0 off)"),
        _f("COM_DISARM_PRFLT", 10.0, -1.0, 20.0, "auto-disarm if no takeoff this long after arming, s (<=0 off)"),
        _i("COM_ARM_WO_GPS", 1, 0, 2, "allow arming without GPS (vision only lab)"),
        _f("COM_OBC_LOSS_T", 5.0, 0.0, 60.0, "onboard computer link loss timeout, s (read back only)"),
        _i("NAV_DLL_ACT", 0, 0, 6, "GCS link loss action (0 disabled)"),
        _f("COM_SPOOLUP_TIME", 1.0, 0.0, 30.0, "after arming, position modes keep idle thrust this long, s"),
        # land detector (MulticopterLandDetector)
        _f("LNDMC_TRIG_TIME", 1.0, 0.1, 10.0, "land detector trigger time (three stages of a third each), s"),
        _f("LNDMC_Z_VEL_MAX", 0.25, 0.0, 10.0, "vertical speed below which the vehicle may be landed, m/s"),
        _f("LNDMC_XY_VEL_MAX", 1.5, 0.0, 10.0, "horizontal speed below which the vehicle may be landed, m/s"),
        _f("LNDMC_ROT_MAX", 20.0, 0.1, 360.0, "roll/pitch rate below which the vehicle may be landed, deg/s"),
        # mission / takeoff / land
        _f("MIS_TAKEOFF_ALT", 2.5, 0.0, 100.0, "takeoff altitude above home, m"),
        _f("MPC_TKO_SPEED", 1.5, 0.5, 5.0, "takeoff climb speed, m/s"),
        _f("MPC_LAND_SPEED", 0.7, 0.2, 2.0, "landing descent speed, m/s"),
        _f("MPC_LAND_ALT1", 10.0, 0.0, 122.0, "altitude below which landing slows, m"),
        _f("MPC_TKO_RAMP_T", 3.0, 0.0, 10.0, "takeoff thrust ramp time in position modes, s"),
        # multicopter position control
        _f("MPC_THR_HOVER", hover_thrust_norm, 0.1, 0.8, "normalised hover thrust"),
        _f("MPC_THR_MIN", 0.12, 0.05, 0.5, "minimum collective thrust in position modes"),
        _f("MPC_THR_MAX", 1.0, 0.0, 1.0, "maximum collective thrust in position modes"),
        _f("MPC_MANTHR_MIN", 0.08, 0.0, 1.0, "minimum thrust in manual-thrust modes (land detector threshold)"),
        _f("MPC_XY_P", 0.95, 0.0, 2.0, "horizontal position gain, 1/s"),
        _f("MPC_Z_P", 1.0, 0.0, 1.5, "vertical position gain, 1/s"),
        _f("MPC_XY_VEL_P_ACC", 1.8, 1.2, 5.0, "horizontal velocity P, m/s^2 per m/s"),
        _f("MPC_XY_VEL_I_ACC", 0.4, 0.0, 60.0, "horizontal velocity I"),
        _f("MPC_XY_VEL_D_ACC", 0.2, 0.1, 2.0, "horizontal velocity D"),
        _f("MPC_Z_VEL_P_ACC", 4.0, 2.0, 15.0, "vertical velocity P"),
        _f("MPC_Z_VEL_I_ACC", 2.0, 0.2, 3.0, "vertical velocity I"),
        _f("MPC_Z_VEL_D_ACC", 0.0, 0.0, 2.0, "vertical velocity D"),
        _f("MPC_XY_VEL_MAX", 12.0, 0.0, 20.0, "horizontal speed limit, m/s"),
        _f("MPC_Z_VEL_MAX_UP", 3.0, 0.5, 8.0, "climb speed limit, m/s"),
        _f("MPC_Z_VEL_MAX_DN", 1.5, 0.5, 4.0, "descent speed limit, m/s"),
        _f("MPC_TILTMAX_AIR", 45.0, 20.0, 89.0, "maximum tilt in position modes, deg"),
        # multicopter attitude / rate control
        _f("MC_ROLL_P", 6.5, 0.0, 12.0, "roll attitude gain, 1/s"),
        _f("MC_PITCH_P", 6.5, 0.0, 12.0, "pitch attitude gain, 1/s"),
        _f("MC_YAW_P", 2.8, 0.0, 5.0, "yaw attitude gain, 1/s"),
        _f("MC_YAW_WEIGHT", 0.4, 0.0, 1.0, "yaw priority against roll/pitch"),
        _f("MC_ROLLRATE_MAX", 220.0, 0.0, 1800.0, "roll rate limit, deg/s"),
        _f("MC_PITCHRATE_MAX", 220.0, 0.0, 1800.0, "pitch rate limit, deg/s"),
        _f("MC_YAWRATE_MAX", 200.0, 0.0, 1800.0, "yaw rate limit, deg/s"),
        _f("MC_ROLLRATE_P", 0.15, 0.01, 0.5, "roll rate P"),
        _f("MC_ROLLRATE_I", 0.2, 0.0, 10.0, "roll rate I"),
        _f("MC_ROLLRATE_D", 0.003, 0.0, 0.01, "roll rate D"),
        _f("MC_ROLLRATE_K", 1.0, 0.01, 5.0, "roll rate controller gain scale"),
        _f("MC_RR_INT_LIM", 0.30, 0.0, 1.0, "roll rate integrator limit"),
        _f("MC_PITCHRATE_P", 0.15, 0.01, 0.6, "pitch rate P"),
        _f("MC_PITCHRATE_I", 0.2, 0.0, 10.0, "pitch rate I"),
        _f("MC_PITCHRATE_D", 0.003, 0.0, 0.01, "pitch rate D"),
        _f("MC_PITCHRATE_K", 1.0, 0.01, 5.0, "pitch rate controller gain scale"),
        _f("MC_PR_INT_LIM", 0.30, 0.0, 1.0, "pitch rate integrator limit"),
        _f("MC_YAWRATE_P", 0.2, 0.0, 0.6, "yaw rate P"),
        _f("MC_YAWRATE_I", 0.1, 0.0, 10.0, "yaw rate I"),
        _f("MC_YAWRATE_D", 0.0, 0.0, 0.01, "yaw rate D"),
        _f("MC_YAWRATE_K", 1.0, 0.01, 5.0, "yaw rate controller gain scale"),
        _f("MC_YR_INT_LIM", 0.30, 0.0, 1.0, "yaw rate integrator limit"),
        # EKF2: external vision
        _i("EKF2_EV_CTRL", 15, 0, 15, "vision fusion bits: 1 hpos, 2 vpos, 4 vel, 8 yaw"),
        _i("EKF2_HGT_REF", 3, 0, 3, "height reference: 0 baro, 1 GPS, 2 range, 3 vision"),
        _f("EKF2_EV_DELAY", 0.0, 0.0, 300.0, "vision measurement delay relative to IMU, ms"),
        _f("EKF2_EVP_NOISE", 0.1, 0.01, 10.0, "vision position noise floor, m"),
        _f("EKF2_EVA_NOISE", 0.1, 0.05, 1.0, "vision angle noise floor, rad"),
        _i("EKF2_NOAID_TOUT", 5000000, 500000, 10000000, "dead reckoning limit without aiding, us"),
        _i("EKF2_EV_QMIN", 0, 0, 100, "minimum vision quality to fuse (ODOMETRY.quality)"),
        # identity
        _i("MAV_SYS_ID", 1, 1, 250, "MAVLink system id (takes effect at the next boot)"),
        _i("MAV_TYPE", 2, 0, 22, "MAV_TYPE reported in HEARTBEAT (2 quadrotor; read back only)"),
        _i("SYS_HITL", 0, -1, 2, "hardware in the loop (MAVSDK reads it; read back only)"),
    )


def param_hash(store: ParamStore) -> int:
    """PX4's ``param_hash_check``: CRC-32 (NuttX ``crc32part``: no pre/post inversion) over
    every parameter's name and its 4 value bytes (int32 or float32), in table order."""
    crc = 0
    for spec in store.specs:
        value = store[spec.name]
        raw = struct.pack("<i", int(value)) if spec.kind == MAV_PARAM_TYPE_INT32 else struct.pack("<f", value)
        for chunk in (spec.name.encode(), raw):
            crc = zlib.crc32(chunk, crc ^ 0xFFFFFFFF) ^ 0xFFFFFFFF  # crc32part == ~zlib.crc32(~crc)
    return crc


def encode_value(spec: ParamSpec, value: float) -> float:
    """The float carried on the wire for ``value`` (PX4's bytewise int32 encoding)."""
    if spec.kind == MAV_PARAM_TYPE_INT32:
        return struct.unpack("<f", struct.pack("<i", int(value)))[0]
    return float(value)


def decode_value(spec: ParamSpec, wire: float, wire_type: int) -> float:
    """The value a PARAM_SET carries; accepts bytewise int32 or a plain float for ints."""
    if spec.kind == MAV_PARAM_TYPE_INT32:
        if wire_type in (MAV_PARAM_TYPE_INT32, 5, 4, 3, 2, 1):  # int types: bytewise
            return float(struct.unpack("<i", struct.pack("<f", wire))[0])
        if not math.isfinite(wire) or wire != round(wire):
            raise ValueError(f"{spec.name} is an integer parameter, got {wire!r}")
        return float(int(wire))
    return float(wire)


class ParamError(ValueError):
    """A parameter name is unknown or a value is out of range / not finite."""


class ParamStore:
    """Current parameter values by name, with validation; iteration in table order."""

    def __init__(self, specs: tuple[ParamSpec, ...]) -> None:
        self.specs = specs
        self.by_name = {s.name: s for s in specs}
        self.index_of = {s.name: i for i, s in enumerate(specs)}
        self.values: dict[str, float] = {s.name: s.default for s in specs}
        self.version = 0  # bumped on every successful set, so readers can cache

    def __getitem__(self, name: str) -> float:
        return self.values[name]

    def __len__(self) -> int:
        return len(self.specs)

    def set(self, name: str, value: float) -> float:
        """Set a parameter; raise ParamError for an unknown name or a bad value."""
        spec = self.by_name.get(name)
        if spec is None:
            raise ParamError(f"unknown parameter {name!r}")
        try:
            v = float(value)
        except (TypeError, ValueError) as exc:
            raise ParamError(f"{name}: not a number: {value!r}") from exc
        if not math.isfinite(v):
            raise ParamError(f"{name}: value must be finite, got {v!r}")
        if spec.kind == MAV_PARAM_TYPE_INT32:
            if v != round(v):
                raise ParamError(f"{name} is an integer parameter, got {v!r}")
            v = float(int(round(v)))
        if not (spec.min_value <= v <= spec.max_value):
            raise ParamError(f"{name}={v:g} outside [{spec.min_value:g}, {spec.max_value:g}]")
        self.values[name] = v
        self.version += 1
        return v

    def apply(self, overrides: dict[str, float]) -> None:
        """Set several parameters (e.g. FaultConfig.param_overrides); first error raises."""
        for name, value in overrides.items():
            self.set(name, value)
