"""The pose plausibility gate (offboard.agent.pose_gate) on its own: pure logic, pose by pose."""

from __future__ import annotations

import math

import pytest

from offboard.agent.estimator import StateEstimator
from offboard.agent.pose_gate import PoseGate, PoseGateConfig
from sitl_bridge.mocap import Pose

Q0 = (1.0, 0.0, 0.0, 0.0)


def _stream(gate: PoseGate, est: StateEstimator, n: int, t0_usec: int = 1_000_000, wall0: float = 100.0,
            vx: float = 0.0):
    """Feed n real poses at 100 Hz (x moving at vx); returns (last t_usec, last wall)."""
    t, w = t0_usec, wall0
    for k in range(n):
        t, w = t0_usec + 10_000 * k, wall0 + 0.01 * k
        p = Pose(t, (vx * (t - t0_usec) * 1e-6, 0.0, -1.0), Q0)
        if gate.check(p, w, est.state) is None:
            est.update(p)
    return t, w


def test_first_lock_needs_consistent_samples_and_a_forged_one_restarts_it():
    g = PoseGate()
    est = StateEstimator()
    for k in range(4):
        assert g.check(Pose(1_000_000 + 10_000 * k, (0.0, 0.0, -1.0), Q0), 100 + 0.01 * k) == "acquiring"
    # a pose 1 m off breaks the run: acquisition starts again from it
    assert g.check(Pose(1_040_000, (1.0, 0.0, -1.0), Q0), 100.04) == "acquiring"
    assert not g.locked
    _stream(g, est, 6, 1_050_000, 100.05)
    assert g.locked and g.counts["acquiring"] >= 5


def test_future_stamp_is_rejected_and_does_not_move_the_newest_mark():
    g = PoseGate()
    est = StateEstimator()
    t, w = _stream(g, est, 20)
    assert g.check(Pose(t + 5_000_000, (0.0, 0.0, -1.0), Q0), w + 0.01, est.state) == "time_future"
    assert g.check(Pose(t + 1_000_000_000, (0.0, 0.0, -1.0), Q0), w + 0.01, est.state) == "time_future"
    # the next real pose is accepted: no lock-out
    assert g.check(Pose(t + 10_000, (0.0, 0.0, -1.0), Q0), w + 0.01, est.state) is None
    assert g.counts["time_future"] == 2


def test_a_real_gap_is_not_the_future():
    """After 2 s without poses (wall), a pose 2 s newer is expected, not rejected."""
    g = PoseGate()
    est = StateEstimator()
    t, w = _stream(g, est, 20)
    assert g.check(Pose(t + 2_000_000, (0.0, 0.0, -1.0), Q0), w + 2.0, est.state) is None


def test_future_bound_scales_with_the_vehicle_clock_rate():
    g = PoseGate(rate=3.0)  # simulator at 3x: 10 ms of wall = 30 ms of vehicle time
    est = StateEstimator()
    t, w = _stream(g, est, 20)
    assert g.check(Pose(t + 300_000, (0.0, 0.0, -1.0), Q0), w + 0.1, est.state) is None  # 0.3 s in 0.1 s wall


def test_a_vehicle_clock_that_ran_ahead_does_not_lock_the_stream_out():
    """A simulator at x3 that catches up 20 ms of wall lag runs 60 ms of its clock at once: from
    then on every real pose is 60 ms ahead of the wall estimate. Judged by the wall estimate
    alone they were all rejected for good (CI saw `--pose vehicle` end link_lost on 3045 of
    them); the vehicle's own clock (its newest ATTITUDE stamp) lets them in."""
    for vehicle_clock in (False, True):
        g = PoseGate(rate=3.0)
        est = StateEstimator()
        t, w = _stream(g, est, 20)  # ends at stamp t, wall w, on the x3 pace... then the burst:
        rejected = 0
        for k in range(1, 50):  # every pose 60 ms ahead of the pace, the clock with it
            tk, wk = t + 60_000 + 10_000 * k, w + 0.01 * k / 3.0
            vnow = tk * 1e-6 if vehicle_clock else math.nan
            p = Pose(tk, (0.0, 0.0, -1.0), Q0)
            if g.check(p, wk, est.state, vehicle_now_s=vnow) is None:
                est.update(p)
            else:
                rejected += 1
        assert rejected == (0 if vehicle_clock else 49), (vehicle_clock, g.counts)
    # a forged pose stays rejected: the vehicle's clock does not move with it
    assert g.check(Pose(tk + 1_000_000_000, (0.0, 0.0, -1.0), Q0), wk + 0.003, est.state,
                   vehicle_now_s=tk * 1e-6) == "time_future"


def test_a_touchdown_that_stops_the_vehicle_dead_is_not_a_jump_near_the_ground():
    """Descending at 1.7 m/s pitched 6 deg, the floor stops the vehicle in one step and levels it
    (the built-in simulator's Z-N PID, rates setpoints). The track's extrapolation runs on below
    the floor: far from the ground every later pose is rejected (the lock-out CI never saw);
    near it the pose held still where the vehicle last was gets in."""
    for near_ground in (False, True):
        g = PoseGate()
        est = StateEstimator()
        t, w, z = 1_000_000, 100.0, -0.5
        for k in range(30):  # the descent, pitching up at 5 rad/s over its last 0.1 s
            pitch = max(0.0, 0.05 * (k - 20))
            p = Pose(t, (0.0, 0.0, z), (math.cos(pitch / 2), 0.0, math.sin(pitch / 2), 0.0))
            if g.check(p, w, est.state, near_ground=near_ground) is None:
                est.update(p)
            t, w, z = t + 10_000, w + 0.01, min(0.0, z + 0.017)
        rejected = 0
        for _ in range(60):  # on the floor, level, still
            p = Pose(t, (0.0, 0.0, 0.0), Q0)
            if g.check(p, w, est.state, near_ground=near_ground) is None:
                est.update(p)
            else:
                rejected += 1
            t, w = t + 10_000, w + 0.01
        if near_ground:
            assert rejected < 10 and g.consecutive_rejects == 0, g.counts
        else:
            assert g.consecutive_rejects > 50, g.counts  # the lock-out the rule is for
    # a pose away from where the vehicle stopped is still a jump near the ground
    assert g.check(Pose(t, (0.5, 0.0, 0.0), Q0), w, est.state, near_ground=True) == "position_jump"


def test_backwards_and_duplicate_stamps():
    g = PoseGate()
    est = StateEstimator()
    t, w = _stream(g, est, 20)
    assert g.check(Pose(t, (0.0, 0.0, -1.0), Q0), w + 0.01, est.state) == "not_newer"
    assert g.check(Pose(t - 5_000_000, (0.0, 0.0, -1.0), Q0), w + 0.01, est.state) == "time_backwards"
    assert g.check(Pose(t + 10_000, (0.0, 0.0, -1.0), Q0), w + 0.01, est.state) is None


@pytest.mark.parametrize("offset_m, expected", [(1.0, "position_jump"), (0.2, "position_jump"), (0.02, None)])
def test_position_innovation_gate(offset_m, expected):
    g = PoseGate()
    est = StateEstimator()
    t, w = _stream(g, est, 30, vx=0.5)
    x_next = 0.5 * (t + 10_000 - 1_000_000) * 1e-6
    assert g.check(Pose(t + 10_000, (x_next + offset_m, 0.0, -1.0), Q0), w + 0.01, est.state) == expected


def test_moving_fast_is_not_a_jump():
    """2 m/s along x with a 1 g acceleration at the end: inside the physical bounds."""
    g = PoseGate()
    est = StateEstimator()
    t, w = _stream(g, est, 50, vx=2.0)
    x = 2.0 * (t - 1_000_000) * 1e-6
    dt = 0.01
    assert g.check(Pose(t + 10_000, (x + 2.0 * dt + 0.5 * 9.81 * dt * dt, 0.0, -1.0), Q0), w + dt, est.state) is None


def test_attitude_jump_is_rejected():
    g = PoseGate()
    est = StateEstimator()
    t, w = _stream(g, est, 30)
    roll90 = (math.cos(math.pi / 4), math.sin(math.pi / 4), 0.0, 0.0)
    assert g.check(Pose(t + 10_000, (0.0, 0.0, -1.0), roll90), w + 0.01, est.state) == "attitude_jump"
    roll5 = (math.cos(math.radians(2.5)), math.sin(math.radians(2.5)), 0.0, 0.0)
    assert g.check(Pose(t + 10_000, (0.0, 0.0, -1.0), roll5), w + 0.01, est.state) is None


def test_before_lock_the_vehicle_clock_bounds_the_future():
    g = PoseGate()
    assert g.check(Pose(1_000_000_000, (0.0, 0.0, -1.0), Q0), 100.0, None, vehicle_now_s=1.0) == "time_future"
    assert g.check(Pose(1_000_000, (0.0, 0.0, -1.0), Q0), 100.0, None, vehicle_now_s=1.0) == "acquiring"


def test_nonfinite_rejected_and_counted():
    g = PoseGate(PoseGateConfig(acquire_n=1))
    assert g.check(Pose(1, (math.nan, 0.0, 0.0), Q0), 0.0) == "nonfinite"
    assert g.counts["nonfinite"] == 1 and g.consecutive_rejects == 1 and g.last_reason == "nonfinite"


def test_a_twin_a_millisecond_after_a_real_pose_is_too_soon():
    """Within the position bound, but 1 ms after the real pose: it would turn into a
    velocity spike of 20 m/s in the differentiated estimate."""
    g = PoseGate()
    est = StateEstimator()
    t, w = _stream(g, est, 20)
    assert g.check(Pose(t + 1_000, (0.02, 0.0, -1.0), Q0), w + 0.001, est.state) == "too_soon"
    assert g.check(Pose(t + 10_000, (0.0, 0.0, -1.0), Q0), w + 0.01, est.state) is None


def test_a_replaced_stream_cannot_get_in_by_waiting():
    """Real poses replaced by a consistent stream 1 m off: after 0.3 s of 2 g the bound of a
    silent gap would admit it; a gap full of rejected jumps keeps the first rejection's bound."""
    g = PoseGate()
    est = StateEstimator()
    t, w = _stream(g, est, 30)
    for k in range(1, 100):  # 1 s of forged poses at 100 Hz
        assert g.check(Pose(t + 10_000 * k, (1.0, 0.0, -1.0), Q0), w + 0.01 * k, est.state) == "position_jump"
    # a real pose after it is accepted (the track is where the real vehicle is)
    assert g.check(Pose(t + 1_000_000, (0.0, 0.0, -1.0), Q0), w + 1.0, est.state) is None


def test_after_a_silent_gap_the_bound_grows():
    g = PoseGate()
    est = StateEstimator()
    t, w = _stream(g, est, 30)
    assert g.check(Pose(t + 300_000, (0.5, 0.0, -1.0), Q0), w + 0.3, est.state) is None  # 0.5 m in 0.3 s: < 2 g
