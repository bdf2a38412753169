"""The agent's directly packed messages are byte-identical to pymavlink's encoder."""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")
from mavlink_sink import Sink  # noqa: E402  (tests/mavlink_sink.py)
from pymavlink.dialects.v20 import common as M  # noqa: E402

from offboard.agent.fast_mavlink import AttitudeTargetPacker, OdometryForwarder  # noqa: E402
from sitl_bridge.mocap import ForwardConfig, Pose, PoseForwarder  # noqa: E402
from sitl_bridge.timesync import TimeSyncEstimator  # noqa: E402


class _Link:
    """The part of sitl_bridge.Link the packers use: send(msg) through a pymavlink MAVLink."""

    def __init__(self) -> None:
        self.sink = Sink()
        self.mav = M.MAVLink(self.sink, 245, 191)
        self.timesync = TimeSyncEstimator()  # the vehicle's clock 5 s behind ours: stamps map to ours
        self.timesync.add_exchange(10_000_000_000, 5_000_500_000, 10_001_000_000)

    def send(self, msg) -> None:
        self.mav.send(msg)

    def send_msg(self, name: str, *args) -> None:
        self.mav.send(getattr(self.mav, f"{name}_encode")(*args))


def test_odometry_forward_matches_pose_forwarder_bytes():
    for frame in ("LOCAL_NED", "LOCAL_FRD"):
        ref, fast = _Link(), _Link()
        cfg = ForwardConfig(frame=frame, quality=87)
        slow_fwd, fast_fwd = PoseForwarder(ref, cfg), OdometryForwarder(fast, cfg)
        for k in range(300):  # several sequence-number wraps
            pose = Pose(1_000_000 + 10_000 * k, (0.01 * k, -0.2, -1.0 - 1e-3 * k), (0.99, 0.01, -0.02, 0.1))
            slow_fwd.forward(pose)
            fast_fwd.forward(pose)
        assert ref.sink.out == fast.sink.out
        assert fast_fwd.sent == 300
        m = M.MAVLink(None, 1, 1).parse_char(fast.sink.out[-1])
        assert m.get_type() == "ODOMETRY" and m.estimator_type == M.MAV_ESTIMATOR_TYPE_VISION
        assert m.time_usec == 1_000_000 + 10_000 * 299 + 5_000_000  # the capture time in our clock


def test_attitude_and_rates_targets_match_pymavlink_bytes():
    ref, fast = _Link(), _Link()
    p = AttitudeTargetPacker(1, 1)
    for k in range(20):
        q = [1.0 - 1e-3 * k, 0.01 * k, -0.02, 0.0]
        ref.send_msg("set_attitude_target", 1000 + k, 1, 1, 0b111, q, 0.0, 0.0, 0.0, 0.4 + 0.01 * k)
        fast.send(p.set_attitude(q, 0.4 + 0.01 * k, 1000 + k))
        ref.send_msg("set_attitude_target", 2000 + k, 1, 1, 0b10000000, [1.0, 0.0, 0.0, 0.0], 0.1 * k, -0.2,
                     0.3, 0.0)
        fast.send(p.set_rates((0.1 * k, -0.2, 0.3), 0.0, 2000 + k))  # zero thrust: trailing-zero truncation
    assert ref.sink.out == fast.sink.out


def test_signed_links_sign_the_hand_packed_frames_too():
    link = _Link()
    link.mav.signing.secret_key = bytes(32)
    link.mav.signing.sign_outgoing = True
    link.mav.signing.link_id = 1
    link.send(AttitudeTargetPacker(1, 1).set_attitude((1.0, 0.0, 0.0, 0.0), 0.5, 7))
    assert link.sink.out[-1][2] & M.MAVLINK_IFLAG_SIGNED  # signed on the fast path (pymavlink signing object)
