"""Receive poses from the agent's own pose source and forward each to the vehicle through
`sitl_bridge.mocap.PoseForwarder`, recording both sides for the pose and estimator checks.

The source is opened exactly as ``fqlsni fly --pose SOURCE`` opens it
(`offboard.agent.pose_sources.open_pose_source`): 'mocap' (the built-in simulator's
VICON-style stream), 'mocap:URL', 'mocap-local:URL', 'vehicle' or 'plugin:module:factory'.
What is sent to the vehicle is read back from the encoded messages, so the forward-form
check judges the bytes, not a setting.
"""

from __future__ import annotations

import threading
import time

from pymavlink.dialects.v20 import common as mavlink

from sitl_bridge.mocap import ForwardConfig, Pose, PoseForwarder

from .observations import ForwardObservation, PoseObservation, PoseSample
from .promised_rate import Promise

# Capture stamps further than this from the vehicle clock are from another clock.
SAME_CLOCK_S = 10.0


class _RecordingSender:
    """Looks like a Link to PoseForwarder: encodes, records what it sends, sends it."""

    def __init__(self, link):
        self.link = link
        self._mav = mavlink.MAVLink(None, link.source_system, link.source_component)
        self.message = ""
        self.estimator_type: int | None = None
        self.frame_id: int | None = None
        self.sent = 0

    def send_msg(self, name: str, *args) -> None:
        msg = getattr(self._mav, f"{name}_encode")(*args)
        self.message = msg.get_type()
        self.estimator_type = getattr(msg, "estimator_type", None)
        self.frame_id = getattr(msg, "frame_id", None)
        self.link.send(msg)
        self.sent += 1


class PoseMonitor:
    """Pull poses from ``source`` in a thread; forward them when the source is a mocap."""

    def __init__(self, spec: str, source, vehicle_link, recorder,
                 forward: ForwardConfig = ForwardConfig()):
        self.spec = spec
        self.source = source
        self.recorder = recorder
        self.forwards = bool(getattr(source, "forwards_to_vehicle", True))
        self.sender = _RecordingSender(vehicle_link)
        self.forwarder = PoseForwarder(self.sender, forward)
        self._lock = threading.Lock()
        self._arrivals_ns: list[int] = []
        self._poses: list[Pose] = []
        self.first_pose = threading.Event()
        self._stop = threading.Event()
        self.error = ""
        self._thread = threading.Thread(target=self._loop, name="readiness-pose", daemon=True)
        self._thread.start()

    @property
    def message_in(self) -> str:
        name = type(self.source).__name__
        return {"MocapLinkSource": "ATT_POS_MOCAP",
                "VehiclePoseSource": "vehicle estimate"}.get(name, name)

    def vehicle_stream(self) -> str | None:
        """The vehicle message the poses come from ('--pose vehicle'), None for other sources:
        ODOMETRY once the vehicle sends it (the source then uses it alone), else
        LOCAL_POSITION_NED (offboard.agent.pose_sources.VehiclePoseSource)."""
        if type(self.source).__name__ != "VehiclePoseSource":
            return None
        return "ODOMETRY" if self.sender.link.rx_counts.get("ODOMETRY") else "LOCAL_POSITION_NED"

    def _loop(self) -> None:
        while not self._stop.is_set():
            try:
                pose = self.source.receive(0.1)
            except Exception as exc:  # a plug-in's failure is reported, never raised here
                self.error = f"pose source failed: {exc}"
                return
            if pose is None:
                continue
            now_ns = time.monotonic_ns()
            if self.forwards:
                self.forwarder.forward(pose)
            with self._lock:
                self._arrivals_ns.append(now_ns)
                self._poses.append(pose)
            self.first_pose.set()

    @property
    def rejected(self) -> int:
        return int(getattr(self.source, "bad", 0))

    @property
    def dropped_other(self) -> int:
        """Frames from another address or system, dropped by a pinned source (issue 10)."""
        r = getattr(self.source, "rejections", None)
        if not isinstance(r, dict):
            return 0
        return int(r.get("foreign_address", 0)) + int(r.get("foreign_system", 0))

    def observation(self, start_local_s: float, end_local_s: float,
                    promise: Promise | None = None) -> PoseObservation:
        """The poses that arrived in the window, with ages from the recorder's clock map;
        ``promise``: the rate the stream is promised at (None: the configured rate)."""
        with self._lock:
            items = list(zip(self._arrivals_ns, self._poses))
        samples = []
        for arr_ns, pose in items:
            arr_s = arr_ns / 1e9
            if start_local_s <= arr_s <= end_local_s:
                capture_s = pose.time_usec / 1e6
                age_ms = (self.recorder.to_vehicle_s(arr_ns) - capture_s) * 1e3
                samples.append(PoseSample(arr_s, capture_s, pose.pos_ned_m, age_ms))
        ages = [s.age_ms for s in samples if s.age_ms == s.age_ms]
        same_clock = not ages or abs(sorted(ages)[len(ages) // 2]) < SAME_CLOCK_S * 1e3
        rate = self.recorder.timesync_observation().clock_rate
        return PoseObservation(
            source=self.spec, message_in=self.message_in,
            window_start_local_s=start_local_s, window_end_local_s=end_local_s,
            clock_rate=rate if rate == rate else 1.0, samples=samples, rejected=self.rejected,
            age_uncertainty_ms=self.recorder.best_rtt_ms() / 2, stamps_in_vehicle_clock=same_clock,
            dropped_other=self.dropped_other,
            promised_rate_hz=promise.rate_hz if promise else float("nan"),
            promise=promise.source if promise else "")

    def recent_quats(self, end_local_s: float, span_s: float = 1.0) -> list:
        """The attitudes (w, x, y, z, FRD->NED) of the poses that arrived in the last
        ``span_s`` before ``end_local_s`` (the frame sanity check)."""
        with self._lock:
            items = list(zip(self._arrivals_ns, self._poses))
        return [p.quat_wxyz for a, p in items if end_local_s - span_s <= a / 1e9 <= end_local_s]

    def forwarded_samples(self) -> list[PoseSample]:
        """Every forwarded pose (capture time in the vehicle's clock)."""
        if not self.forwards:
            return []
        with self._lock:
            return [PoseSample(a / 1e9, p.time_usec / 1e6, p.pos_ned_m, float("nan"))
                    for a, p in zip(self._arrivals_ns, self._poses)]

    def forward_observation(self) -> ForwardObservation:
        s = self.sender
        return ForwardObservation(s.message, s.estimator_type, s.frame_id, s.sent)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=1.0)
        self.source.close()
