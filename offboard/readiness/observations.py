"""What the check saw on the wire, as plain data: filled by `recorder`, judged by `checks_*`.

Times named ``*_local_s`` are our monotonic clock in seconds; ``*_vehicle_s`` are the
vehicle's clock (time_boot_ms / time_usec, simulated time for the built-in simulator).
"""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass
class HeartbeatSample:
    local_s: float
    sysid: int
    compid: int
    mav_type: int
    autopilot: int
    base_mode: int
    custom_mode: int


@dataclass
class LinkObservation:
    """Every packet from the vehicle's system over the observation window."""

    window_start_local_s: float
    window_end_local_s: float
    target_system: int
    heartbeats: list[HeartbeatSample] = field(default_factory=list)
    # (sysid, compid) -> sequence numbers in arrival order
    seqs: dict[tuple[int, int], list[int]] = field(default_factory=dict)
    mavlink1_packets: int = 0
    mavlink2_packets: int = 0
    signed_packets: int = 0
    bad_packets: int = 0
    clock_rate: float = 1.0  # vehicle seconds per local second (TIMESYNC), for rates and gaps


@dataclass
class TimesyncObservation:
    requests_sent: int
    rtts_ms: list[float] = field(default_factory=list)
    clock_rate: float = float("nan")  # vehicle seconds per local second (speed factor)


@dataclass
class StreamSamples:
    """One telemetry message type: arrival times and, if it carries one, its timestamp."""

    arrivals_local_s: list[float] = field(default_factory=list)
    stamps_vehicle_s: list[float] = field(default_factory=list)


@dataclass
class TelemetryObservation:
    requested_hz: dict[str, float]
    # name -> None if the interval request was accepted, else the error text
    request_errors: dict[str, str | None]
    streams: dict[str, StreamSamples]
    window_start_local_s: float
    window_end_local_s: float
    clock_rate: float = 1.0  # vehicle seconds per local second, for the window edges


@dataclass
class PoseSample:
    arrival_local_s: float
    capture_vehicle_s: float  # the stream's time_usec / 1e6
    pos_ned_m: tuple[float, float, float]
    age_ms: float  # arrival (mapped to the vehicle's clock) minus capture


@dataclass
class PoseObservation:
    source: str  # what was listened to, e.g. 'udpin://127.0.0.1:14560'
    message_in: str  # the message type the source sends (ATT_POS_MOCAP, ...)
    window_start_local_s: float
    window_end_local_s: float
    clock_rate: float  # vehicle seconds per local second
    samples: list[PoseSample] = field(default_factory=list)
    rejected: int = 0  # samples that did not parse (NaN, bad quaternion)
    age_uncertainty_ms: float = float("nan")  # half the best TIMESYNC RTT
    stamps_in_vehicle_clock: bool = True
    dropped_other: int = 0  # frames from other senders/systems dropped by the pinned source
    # The rate the stream is promised at (Hz) and where that comes from: the vehicle's
    # MESSAGE_INTERVAL for `--pose vehicle`, the configured mocap rate otherwise.
    promised_rate_hz: float = float("nan")
    promise: str = ""


@dataclass
class ForwardObservation:
    """What the check sent to the vehicle, read back from the encoded messages."""

    message: str  # 'ODOMETRY', 'VISION_POSITION_ESTIMATE', 'ATT_POS_MOCAP', '' (nothing)
    estimator_type: int | None
    frame_id: int | None
    sent: int


@dataclass
class EstimateSample:
    stamp_vehicle_s: float
    pos_ned_m: tuple[float, float, float]


@dataclass
class EstimatorObservation:
    forwarded: list[PoseSample]  # poses as forwarded (capture time = vehicle clock)
    estimates: list[EstimateSample]  # LOCAL_POSITION_NED
    settle_s: float
    height_ref_vision: bool | None  # EKF2_HGT_REF == vision (None: unknown)
    vision_sensor: tuple[bool, bool, bool] | None  # SYS_STATUS VISION_POSITION present/enabled/healthy


@dataclass
class BatteryObservation:
    reported: bool
    voltage_v: float | None
    remaining_pct: float | None


@dataclass
class ComputeObservation:
    controller: str
    channels: list[str]
    compute_ms: list[float]  # per period, all channels
    loop_periods_ms: list[float]  # actual period of each loop iteration
    loop_rate_hz: float
    loop_lateness_ms: list[float] = field(default_factory=list)  # start minus deadline
    error: str = ""  # why nothing could be measured


@dataclass
class ModeSwitchOutcome:
    """One request of the offboard acceptance test."""

    action: str  # e.g. 'OFFBOARD (disarmed, streaming)'
    ok: bool
    detail: str
    elapsed_s: float = 0.0
