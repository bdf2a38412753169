"""Each check group judges synthetic observations: what passes, what warns, what fails."""

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from offboard.readiness import (checks_compute, checks_estimator, checks_link, checks_params,
                                checks_pose, checks_telemetry, checks_timesync, offboard_probe)
from offboard.readiness.observations import (BatteryObservation, ComputeObservation,
                                             EstimateSample, EstimatorObservation,
                                             ForwardObservation, HeartbeatSample,
                                             LinkObservation, ModeSwitchOutcome, PoseObservation,
                                             PoseSample, StreamSamples, TelemetryObservation,
                                             TimesyncObservation)
from offboard.readiness.result import Status
from offboard.readiness.thresholds import load_thresholds

TH = load_thresholds()
PX4, QUAD = mavlink.MAV_AUTOPILOT_PX4, mavlink.MAV_TYPE_QUADROTOR


def by_name(checks):
    return {c.name: c.status for c in checks}


# --- link ------------------------------------------------------------------------------
def link_obs(times, autopilot=PX4, mav_type=QUAD, v1=0, v2=500, signed=0, window=None, seqs=None):
    hbs = [HeartbeatSample(t, 1, 1, mav_type, autopilot, 0, 0) for t in times]
    start, end = window or (0.0, max(times, default=0.0) + 0.5)
    return LinkObservation(start, end, 1, hbs, seqs or {(1, 1): list(range(200))}, v1, v2, signed)


def test_heartbeat_rate_and_gap_are_in_the_vehicle_clock():
    # a 5x simulator: 1 Hz of its clock arrives at 5 Hz of ours; 2 s of ours is 10 s of its
    obs = link_obs(np.arange(0.1, 2.0, 0.2))
    obs.clock_rate = 5.0
    c = {x.name: x for x in checks_link.evaluate_link(obs, TH.link)}
    assert c["link.heartbeat_rate"].value == "1.00 Hz"
    slow = link_obs([0.1, 0.3, 1.5, 1.7])  # 1.2 s of ours = 6 s of the vehicle's
    slow.clock_rate = 5.0
    assert by_name(checks_link.evaluate_link(slow, TH.link))["link.heartbeat_gap"] is Status.FAIL


def test_a_1hz_px4_quadrotor_heartbeat_on_mavlink2_passes():
    s = by_name(checks_link.evaluate_link(link_obs(np.arange(0.3, 10, 1.0)), TH.link))
    assert s == {"link.heartbeat_rate": Status.PASS, "link.heartbeat_gap": Status.PASS,
                 "link.autopilot": Status.PASS, "link.mavlink_version": Status.PASS,
                 "link.signing": Status.WARN}  # unsigned: WARN by default (issue 10)


def test_a_slow_or_interrupted_heartbeat_fails():
    slow = by_name(checks_link.evaluate_link(link_obs(np.arange(0.3, 10, 2.0)), TH.link))
    assert slow["link.heartbeat_rate"] is Status.FAIL
    gap = by_name(checks_link.evaluate_link(link_obs([0.5, 1.5, 2.5, 6.5, 7.5]), TH.link))
    assert gap["link.heartbeat_gap"] is Status.FAIL and gap["link.heartbeat_rate"] is Status.FAIL
    stopped = by_name(checks_link.evaluate_link(link_obs([0.5, 1.5, 2.5], window=(0.0, 9.0)),
                                                TH.link))
    assert stopped["link.heartbeat_gap"] is Status.FAIL
    none = by_name(checks_link.evaluate_link(link_obs([], window=(0.0, 5.0)), TH.link))
    assert none["link.heartbeat_rate"] is Status.FAIL and none["link.autopilot"] is Status.FAIL


def test_heartbeats_of_other_components_do_not_count():
    obs = link_obs(np.arange(0.3, 10, 1.0))
    for h in obs.heartbeats:
        h.compid = 191
    assert by_name(checks_link.evaluate_link(obs, TH.link))["link.heartbeat_rate"] is Status.FAIL


def test_not_px4_or_not_a_quadrotor_fails_the_identity_check():
    ardu = checks_link.evaluate_link(link_obs(np.arange(0, 5, 1.0), autopilot=3), TH.link)
    assert by_name(ardu)["link.autopilot"] is Status.FAIL
    hexa = checks_link.evaluate_link(link_obs(np.arange(0, 5, 1.0), mav_type=13), TH.link)
    assert by_name(hexa)["link.autopilot"] is Status.FAIL


def test_mavlink1_fails_and_signing_is_reported():
    c = by_name(checks_link.evaluate_link(link_obs(np.arange(0, 5, 1.0), v1=3, v2=100), TH.link))
    assert c["link.mavlink_version"] is Status.FAIL
    signed = checks_link.evaluate_link(link_obs(np.arange(0, 5, 1.0), signed=500), TH.link)
    sig = [x for x in signed if x.name == "link.signing"][0]
    assert sig.status is Status.PASS and sig.value == "on"
    partial = checks_link.evaluate_link(link_obs(np.arange(0, 5, 1.0), signed=5), TH.link)
    assert by_name(partial)["link.signing"] is Status.WARN


@pytest.mark.parametrize("drop_every, status", [(None, Status.PASS), (33, Status.WARN),
                                                (5, Status.FAIL)])
def test_packet_loss_from_sequence_numbers(drop_every, status):
    seqs = [i % 256 for i in range(1000) if drop_every is None or i % drop_every]
    c = checks_link.evaluate_loss(link_obs([1.0], seqs={(1, 1): seqs}), TH.loss)
    assert c.status is status


def test_loss_ignores_other_systems():
    obs = link_obs([1.0], seqs={(1, 1): list(range(100)), (200, 1): list(range(0, 200, 2))})
    assert checks_link.evaluate_loss(obs, TH.loss).status is Status.PASS


# --- timesync --------------------------------------------------------------------------
def test_timesync_rtt_pass_and_fail():
    rng = np.random.default_rng(0)
    good = TimesyncObservation(100, list(1.0 + rng.exponential(0.3, 100)))
    assert set(by_name(checks_timesync.evaluate_timesync(good, TH.timesync)).values()) == {Status.PASS}
    slow = TimesyncObservation(100, list(300.0 + rng.normal(0, 1.0, 100)))
    s = by_name(checks_timesync.evaluate_timesync(slow, TH.timesync))
    assert s["timesync.rtt_p50"] is Status.FAIL and s["timesync.rtt_p99"] is Status.FAIL
    assert s["timesync.jitter"] is Status.PASS
    spiky = TimesyncObservation(100, [1.0] * 90 + [80.0] * 10)
    assert by_name(checks_timesync.evaluate_timesync(spiky, TH.timesync))["timesync.jitter"] is Status.FAIL


def test_no_timesync_replies_fails():
    s = checks_timesync.evaluate_timesync(TimesyncObservation(50, [1.0] * 10), TH.timesync)
    assert {c.status for c in s} == {Status.FAIL}


# --- telemetry -------------------------------------------------------------------------
def telemetry(rate_hz, stamped=True, n_s=4.0, clock_rate=1.0):
    t = list(np.arange(0.0, n_s, 1.0 / rate_hz)) if rate_hz else []
    samples = StreamSamples(t, [x * clock_rate for x in t] if stamped else [])
    return TelemetryObservation({"ATTITUDE": 50.0}, {"ATTITUDE": None}, {"ATTITUDE": samples},
                                0.0, n_s, clock_rate)


@pytest.mark.parametrize("rate, status", [(50.0, Status.PASS), (40.0, Status.WARN),
                                          (10.0, Status.FAIL), (0.0, Status.FAIL)])
def test_telemetry_rate_against_the_requested_rate(rate, status):
    (c,) = checks_telemetry.evaluate_telemetry(telemetry(rate), TH.telemetry)
    assert c.status is status


def test_telemetry_rates_are_in_the_vehicle_clock_even_when_it_runs_fast():
    # a 10x simulator sends 50 Hz of its own time = 500 Hz of ours, with or without stamps
    for stamped in (True, False):
        obs = telemetry(500.0, stamped=stamped, n_s=1.0, clock_rate=10.0)
        (c,) = checks_telemetry.evaluate_telemetry(obs, TH.telemetry)
        assert c.status is Status.PASS and c.value == "50.0 Hz", c


# --- pose ------------------------------------------------------------------------------
def pose_obs(rate_hz=100.0, n_s=3.0, age_ms=3.0, drop=0.0, seed=0, same_clock=True):
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, n_s, 1.0 / rate_hz)
    keep = rng.random(t.size) >= drop
    keep[0] = True
    samples = [PoseSample(x + age_ms / 1e3, x, (0.0, 0.0, -1.0), age_ms + rng.normal(0, 0.3))
               for x in t[keep]]
    return PoseObservation("udpin://127.0.0.1:1", "ATT_POS_MOCAP", 0.0, n_s + 0.001, 1.0,
                           samples, 0, 0.2, same_clock)


def test_a_clean_100hz_pose_stream_passes_every_pose_check():
    assert set(by_name(checks_pose.evaluate_pose(pose_obs(), TH.pose)).values()) == {Status.PASS}


@pytest.mark.parametrize("kwargs, failing", [
    # 20 Hz where 100 Hz is promised: slow, and four of five promised samples never come
    (dict(rate_hz=20.0), {"pose.rate", "pose.dropouts"}),
    (dict(age_ms=200.0), {"pose.age"}),
    (dict(drop=0.3), {"pose.dropouts"}),
])
def test_each_pose_fault_fails_its_own_check_only(kwargs, failing):
    s = by_name(checks_pose.evaluate_pose(pose_obs(**kwargs), TH.pose))
    assert {n for n, v in s.items() if v is Status.FAIL} == failing


def px4_estimate_obs(drop_every=0):
    """PX4 v1.15.4 SITL's pose: EKF2's 125 Hz estimate sampled at the promised 100 Hz, so the
    stamps are the latest 8 ms tick at each 10 ms send: 8 or 16 ms apart."""
    send = np.arange(0.0, 5.0, 0.01)
    stamps = np.floor(send / 0.008 + 1e-9) * 0.008
    keep = np.ones(send.size, bool)
    if drop_every:
        keep[drop_every::drop_every] = False
    samples = [PoseSample(a + 0.003, c, (0.0, 0.0, -1.0), 3.0 + (a - c) * 1e3)
               for a, c in zip(send[keep], stamps[keep])]
    return PoseObservation("vehicle", "vehicle estimate", 0.0, 5.0, 1.0, samples, 0, 0.2, True,
                           promised_rate_hz=100.0,
                           promise="the vehicle's MESSAGE_INTERVAL for ODOMETRY: 10000 us")


def test_px4s_8_and_16_ms_stamps_at_a_promised_100hz_are_not_dropouts():
    c = {x.name: x for x in checks_pose.evaluate_pose(px4_estimate_obs(), TH.pose)}
    assert c["pose.dropouts"].status is Status.PASS and c["pose.dropouts"].value == "0.0%"
    assert c["pose.rate"].status is Status.PASS and "of the promised 100 Hz" in c["pose.rate"].detail
    assert "MESSAGE_INTERVAL" in c["pose.rate"].detail
    # the stamps' 8 ms grid is reported as what it is, not hidden and not called jitter
    assert c["pose.jitter"].status is Status.PASS and c["pose.jitter"].value == "0.00 ms on a grid of 8 ms"
    assert "quantised" in c["pose.jitter"].detail and "8.0..16.0 ms" in c["pose.jitter"].detail
    assert "8 ms of sampling" in c["pose.age"].detail


def test_lost_samples_of_a_px4_stream_are_counted_against_the_promised_period():
    c = {x.name: x for x in checks_pose.evaluate_pose(px4_estimate_obs(drop_every=5), TH.pose)}
    # one send in five lost: intervals of 16..24 ms; those over 18 ms are counted
    assert c["pose.dropouts"].status is Status.FAIL
    assert c["pose.rate"].status is Status.WARN and c["pose.rate"].value == "80.3 Hz"


def test_an_irregular_stream_is_judged_against_its_promise():
    obs = pose_obs()
    times = np.sort(np.random.default_rng(3).uniform(0.0, 3.0, len(obs.samples)))
    for s, t in zip(obs.samples, times):
        s.capture_vehicle_s = float(t)
    c = {x.name: x for x in checks_pose.evaluate_pose(obs, TH.pose)}
    assert c["pose.dropouts"].status is Status.FAIL  # random arrivals leave long holes
    assert c["pose.jitter"].status is Status.FAIL and "promised 10.00 ms" in c["pose.jitter"].detail


def test_a_slower_promise_makes_a_slow_stream_whole():
    obs = pose_obs(rate_hz=50.0)
    obs.promised_rate_hz, obs.promise = 50.0, "configured"
    c = by_name(checks_pose.evaluate_pose(obs, TH.pose))
    assert c["pose.dropouts"] is Status.PASS and c["pose.rate"] is Status.WARN  # < 95 Hz


def test_a_stream_that_stops_fails_the_gap_check():
    obs = pose_obs(n_s=1.0)
    obs.window_end_local_s = 3.0
    assert by_name(checks_pose.evaluate_pose(obs, TH.pose))["pose.gaps"] is Status.FAIL


def test_timestamps_going_back_fail_the_monotonic_check():
    obs = pose_obs()
    for i in range(10, 60, 5):
        obs.samples[i].capture_vehicle_s = obs.samples[i - 3].capture_vehicle_s
    assert by_name(checks_pose.evaluate_pose(obs, TH.pose))["pose.monotonic"] is Status.FAIL


def test_no_pose_fails_every_pose_check_and_another_clock_cannot_measure_age():
    empty = pose_obs()
    empty.samples = []
    assert set(by_name(checks_pose.evaluate_pose(empty, TH.pose)).values()) == {Status.FAIL}
    other = by_name(checks_pose.evaluate_pose(pose_obs(same_clock=False), TH.pose))
    assert other["pose.age"] is Status.WARN


@pytest.mark.parametrize("msg, est, frame, status", [
    ("ODOMETRY", mavlink.MAV_ESTIMATOR_TYPE_VISION, mavlink.MAV_FRAME_LOCAL_NED, Status.PASS),
    ("ODOMETRY", mavlink.MAV_ESTIMATOR_TYPE_VISION, mavlink.MAV_FRAME_LOCAL_FRD, Status.PASS),
    ("VISION_POSITION_ESTIMATE", None, None, Status.PASS),
    ("ODOMETRY", mavlink.MAV_ESTIMATOR_TYPE_MOCAP, mavlink.MAV_FRAME_LOCAL_NED, Status.FAIL),
    ("ODOMETRY", mavlink.MAV_ESTIMATOR_TYPE_VISION, 14, Status.FAIL),  # 14: MAV_FRAME_MOCAP_NED (removed from pymavlink)
    ("ATT_POS_MOCAP", None, None, Status.FAIL),
])
def test_only_forms_ekf2_fuses_pass_the_forward_check(msg, est, frame, status):
    assert checks_pose.evaluate_forward_form(ForwardObservation(msg, est, frame, 10)).status is status
    assert checks_pose.evaluate_forward_form(ForwardObservation(msg, est, frame, 0)).status is Status.FAIL


# --- estimator -------------------------------------------------------------------------
def estimator_obs(offset=(0.0, 0.0, 0.0), n_est=100, hgt_vision=True, health=(True, True, True)):
    t = np.arange(0.0, 3.0, 0.01)
    fwd = [PoseSample(x, x, (0.1 * x, 0.0, -1.0), 0.0) for x in t]
    te = np.linspace(1.2, 2.9, n_est)
    est = [EstimateSample(x, (0.1 * x + offset[0], offset[1], -1.0 + offset[2])) for x in te]
    return EstimatorObservation(fwd, est, 1.0, hgt_vision, health)


def test_an_estimate_on_the_forwarded_pose_passes():
    assert set(by_name(checks_estimator.evaluate_estimator(estimator_obs(), TH.estimator)).values()) \
        == {Status.PASS}


def test_an_estimate_away_from_the_pose_or_absent_fails():
    off = by_name(checks_estimator.evaluate_estimator(estimator_obs((0.5, 0, 0)), TH.estimator))
    assert off["estimator.follows_pose"] is Status.FAIL
    none = by_name(checks_estimator.evaluate_estimator(estimator_obs(n_est=0), TH.estimator))
    assert none["estimator.follows_pose"] is Status.FAIL


def test_a_height_offset_is_tolerated_only_when_height_is_not_referenced_to_vision():
    z = (0.0, 0.0, 0.8)
    assert by_name(checks_estimator.evaluate_estimator(estimator_obs(z, hgt_vision=False),
                                                       TH.estimator))["estimator.follows_pose"] is Status.PASS
    assert by_name(checks_estimator.evaluate_estimator(estimator_obs(z, hgt_vision=True),
                                                       TH.estimator))["estimator.follows_pose"] is Status.FAIL


def test_vision_health_from_sys_status():
    def health(bits):
        return by_name(checks_estimator.evaluate_estimator(estimator_obs(health=bits),
                                                           TH.estimator))["estimator.vision_health"]
    assert health((True, False, False)) is Status.FAIL
    assert health((False, False, False)) is Status.WARN
    assert health(None) is Status.WARN


# --- params ----------------------------------------------------------------------------
LAB = {"COM_OF_LOSS_T": 1.0, "COM_OBL_RC_ACT": 4, "COM_RC_IN_MODE": 0, "EKF2_EV_CTRL": 15,
       "EKF2_HGT_REF": 3, "EKF2_EV_DELAY": 0.0, "EKF2_DELAY_MAX": None}


def params(**changes):
    v = dict(LAB, **changes)
    return by_name(checks_params.evaluate_params(v, {}, TH.params))


def test_a_lab_configuration_passes_every_parameter():
    assert set(params().values()) == {Status.PASS}


@pytest.mark.parametrize("change, name, status", [
    (dict(COM_OF_LOSS_T=0.0), "params.COM_OF_LOSS_T", Status.FAIL),
    (dict(COM_OF_LOSS_T=10.0), "params.COM_OF_LOSS_T", Status.FAIL),
    (dict(COM_OF_LOSS_T=float("nan")), "params.COM_OF_LOSS_T", Status.FAIL),
    (dict(COM_OF_LOSS_T=2.0), "params.COM_OF_LOSS_T", Status.WARN),
    (dict(COM_OBL_RC_ACT=0), "params.COM_OBL_RC_ACT", Status.WARN),
    (dict(COM_OBL_RC_ACT=3), "params.COM_OBL_RC_ACT", Status.WARN),
    (dict(COM_OBL_RC_ACT=5), "params.COM_OBL_RC_ACT", Status.PASS),
    (dict(COM_OBL_RC_ACT=7), "params.COM_OBL_RC_ACT", Status.FAIL),
    (dict(COM_RC_IN_MODE=4), "params.COM_RC_IN_MODE", Status.WARN),
    (dict(COM_RC_IN_MODE=12), "params.COM_RC_IN_MODE", Status.FAIL),
    (dict(EKF2_EV_CTRL=0), "params.EKF2_EV_CTRL", Status.FAIL),
    (dict(EKF2_EV_CTRL=1), "params.EKF2_EV_CTRL", Status.FAIL),
    (dict(EKF2_EV_CTRL=3), "params.EKF2_EV_CTRL", Status.WARN),
    (dict(EKF2_HGT_REF=0), "params.EKF2_HGT_REF", Status.WARN),
    (dict(EKF2_EV_DELAY=250.0), "params.EKF2_EV_DELAY", Status.FAIL),
    (dict(EKF2_EV_DELAY=250.0, EKF2_DELAY_MAX=300.0), "params.EKF2_EV_DELAY", Status.PASS),
])
def test_each_parameter_rule(change, name, status):
    got = params(**change)
    assert got[name] is status
    assert all(v is Status.PASS for k, v in got.items() if k != name)


def test_without_vision_the_external_vision_parameters_are_not_applicable():
    checks = checks_params.evaluate_params(dict(LAB, EKF2_HGT_REF=1), {}, TH.params, "vehicle")
    c = {x.name: x for x in checks}
    for name in ("params.EKF2_EV_CTRL", "params.EKF2_HGT_REF", "params.EKF2_EV_DELAY"):
        assert c[name].status is Status.NA and "no vision is sent" in c[name].detail
    assert c["params.EKF2_EV_CTRL"].value == "15 (hpos+vpos+vel+yaw)"  # what was read, not PASS
    assert c["params.EKF2_HGT_REF"].value == "1 GPS"
    assert c["params.COM_OF_LOSS_T"].status is Status.PASS  # the failsafes still apply
    assert checks_params.evaluate_params(dict(LAB, EKF2_HGT_REF=1), {}, TH.params)[4].status \
        is Status.WARN  # with motion capture the same height reference is judged


def test_an_unreadable_parameter_fails_with_the_reason():
    v = dict(LAB, COM_OF_LOSS_T=None)
    checks = checks_params.evaluate_params(v, {"COM_OF_LOSS_T": "no PARAM_VALUE"}, TH.params)
    c = [x for x in checks if x.name == "params.COM_OF_LOSS_T"][0]
    assert c.status is Status.FAIL and "no PARAM_VALUE" in c.detail


@pytest.mark.parametrize("obs, status", [
    (BatteryObservation(True, 16.4, 95.0), Status.PASS),
    (BatteryObservation(True, 15.0, 30.0), Status.WARN),
    (BatteryObservation(True, 14.0, 10.0), Status.FAIL),
    (BatteryObservation(True, 16.0, None), Status.PASS),
    (BatteryObservation(False, None, None), Status.WARN),
])
def test_battery(obs, status):
    assert checks_params.evaluate_battery(obs, TH.params).status is status


# --- compute ---------------------------------------------------------------------------
def test_compute_judges_controller_time_and_loop_timing():
    good = ComputeObservation("fql-sni", ["x"], [0.05] * 100, [10.0] * 200, 100.0, [0.1] * 201)
    assert set(by_name(checks_compute.evaluate_compute(good, TH.compute)).values()) == {Status.PASS}
    slow = ComputeObservation("fql-sni", ["x"], [7.0] * 100, [10.0] * 150 + [25.0] * 50, 100.0,
                              [0.1] * 150 + [15.0 * k for k in range(1, 52)])
    s = by_name(checks_compute.evaluate_compute(slow, TH.compute))
    assert s["compute.controller"] is Status.FAIL
    assert s["compute.loop_jitter"] is Status.FAIL and s["compute.missed_periods"] is Status.FAIL
    broken = ComputeObservation("nope", ["x"], [], [], 100.0, error="unknown controller kind")
    assert {c.status for c in checks_compute.evaluate_compute(broken, TH.compute)} == {Status.FAIL}


def test_the_deadline_loop_keeps_its_rate():
    class Zero:
        def update(self, e, dt):
            return 0.0
    periods, late = checks_compute.run_deadline_loop([Zero()], 100.0, 0.3)
    assert len(periods) == 29 and len(late) == 30
    assert np.mean(periods) == pytest.approx(10.0, abs=1.0)


# --- offboard --------------------------------------------------------------------------
def test_offboard_acceptance_needs_both_switches_and_no_arming():
    ok = [ModeSwitchOutcome("OFFBOARD", True, ""), ModeSwitchOutcome("back", True, "")]
    assert offboard_probe.evaluate_offboard(ok, armed_seen=False).status is Status.PASS
    assert offboard_probe.evaluate_offboard(ok, armed_seen=True).status is Status.FAIL
    refused = [ModeSwitchOutcome("OFFBOARD", False, "TEMPORARILY_REJECTED"), ok[1]]
    c = offboard_probe.evaluate_offboard(refused, armed_seen=False)
    assert c.status is Status.FAIL and "TEMPORARILY_REJECTED" in c.detail
    assert offboard_probe.evaluate_arm(ok, armed_at_end=True).status is Status.FAIL
