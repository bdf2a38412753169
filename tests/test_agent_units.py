"""Agent parts without I/O: estimator, filters, hover-thrust estimate, safety, flight log."""

from __future__ import annotations

import json
import math
import threading
import time

import numpy as np
import pytest

from offboard.agent import safety
from offboard.agent.estimator import StateEstimator, body_to_euler_rates, euler_to_body_rates
from offboard.agent.filters import LowPass, butter_lowpass_sos
from offboard.agent.hover import HoverThrustEstimator
from offboard.control.translational_fl import quat_from_euler
from offboard.flightlog import FlightLog
from offboard.mission import Limits
from sitl_bridge.mocap import Pose


def test_lowpass_passes_dc_and_attenuates_nyquist():
    lp = LowPass(10.0, 100.0, n=1)
    out = [lp.step((1.0,))[0] for _ in range(200)]
    assert out[-1] == pytest.approx(1.0, abs=1e-6)
    lp.reset()
    alt = [lp.step(((-1.0) ** k,))[0] for k in range(200)]
    assert max(abs(v) for v in alt[-50:]) < 0.05


@pytest.mark.parametrize("order", [1, 2, 3, 4, 5, 6])
@pytest.mark.parametrize("cutoff_hz, rate_hz", [(10.0, 100.0), (2.0, 100.0), (0.3, 100.0), (45.0, 100.0), (5.0, 250.0)])
def test_butterworth_design_is_scipys(order, cutoff_hz, rate_hz):
    """The hand-written design has scipy.signal.butter's response (and, for order 2, its
    coefficients): the same filter, without importing scipy.signal at every agent start."""
    from scipy import signal

    ours = np.array(butter_lowpass_sos(order, cutoff_hz, rate_hz))
    ref = signal.butter(order, cutoff_hz, fs=rate_hz, output="sos")
    w = np.linspace(0.0, np.pi, 257)
    _, h_ours = signal.sosfreqz(ours, worN=w)
    _, h_ref = signal.sosfreqz(ref, worN=w)
    assert np.max(np.abs(h_ours - h_ref)) < 1e-12
    x = np.zeros(300)
    x[0] = 1.0
    assert np.max(np.abs(signal.sosfilt(ours, x) - signal.sosfilt(ref, x))) < 1e-12
    if order == 2:
        assert np.allclose(ours, ref, rtol=0, atol=1e-14)


def test_estimator_velocity_and_rates_from_poses():
    est = StateEstimator()
    vx, yaw_rate = 0.8, 0.5
    for k in range(300):
        t = k * 0.01
        est.update(Pose(int(1e6 + t * 1e6), (vx * t, 0.0, -1.0), quat_from_euler(0, 0, yaw_rate * t)))
    s = est.state
    assert s.vel_ned_m_s[0] == pytest.approx(vx, abs=1e-3)
    assert s.rates_frd_rad_s[2] == pytest.approx(yaw_rate, abs=1e-3)
    assert s.euler_rates_rad_s[2] == pytest.approx(yaw_rate, abs=1e-3)
    p = s.predict(s.t_s + 0.05)
    assert p.predicted and p.pos_ned_m[0] == pytest.approx(s.pos_ned_m[0] + vx * 0.05, abs=1e-3)


def test_estimator_rejects_stale_and_nan_poses():
    est = StateEstimator()
    assert est.update(Pose(2_000_000, (0, 0, 0), (1, 0, 0, 0))) is not None
    assert est.update(Pose(2_000_000, (0, 0, 0), (1, 0, 0, 0))) is None
    assert est.update(Pose(2_010_000, (math.nan, 0, 0), (1, 0, 0, 0))) is None
    assert est.rejected == 2


def test_euler_body_rate_maps_are_inverse():
    e, r = (0.3, -0.2, 1.0), (0.4, -0.1, 0.7)
    assert euler_to_body_rates(e, body_to_euler_rates(e, r)) == pytest.approx(r, abs=1e-12)


def test_hover_estimate_converges_to_true_hover_thrust():
    # true vehicle 15 % heavier: hover needs 0.5 * 1.15; the controller starts from 0.5
    est = HoverThrustEstimator(0.5)
    true = 0.575
    for _ in range(1500):
        u = 0.55
        acc_up = 9.81 * (u / true - 1.0)
        est.update(u, 0.0, acc_up, 0.01, airborne=True, saturated=False)
    assert est.value == pytest.approx(true, rel=0.01)


def test_hover_estimate_frozen_on_ground_and_when_saturated():
    est = HoverThrustEstimator(0.5)
    for _ in range(500):
        est.update(0.1, 0.0, 0.0, 0.01, airborne=False, saturated=False)
        est.update(0.9, 0.0, 0.0, 0.01, airborne=True, saturated=True)
    assert est.value == 0.5


def test_pose_watchdog_predicts_then_holds_then_lands():
    lim = Limits(pose_timeout_s=0.1, hold_s=0.5)
    assert safety.pose_watchdog(0.01, 0.01, lim) == safety.OK
    assert safety.pose_watchdog(0.05, 0.01, lim) == safety.PREDICT
    assert safety.pose_watchdog(0.3, 0.01, lim) == safety.HOLD
    assert safety.pose_watchdog(0.7, 0.01, lim) == safety.LAND


def test_geofence_breach_and_clamp():
    lim = Limits(fence_xy_m=2.0, fence_h_max_m=2.0)
    assert safety.check_fence(1.9, -1.9, 1.9, lim) is None
    b = safety.check_fence(0.0, -2.5, 1.0, lim)
    assert b.axis == "y" and "geofence" in str(b)
    assert safety.check_fence(0, 0, 2.2, lim).axis == "h"
    assert safety.clamp_into_fence(3.0, -0.5, lim) == (pytest.approx(1.8), -0.5)


def test_flight_log_survives_without_close(tmp_path):
    log = FlightLog(tmp_path, ["t_s", "x"])
    for k in range(25):
        assert log.row((k * 0.01, float("nan") if k == 3 else 1.0))
    log.event(0.2, "pose_lost", "no pose")
    # no close(): what a crash leaves behind, 0.15 s later (the writer flushes every 0.05 s)
    time.sleep(0.15)
    lines = (tmp_path / "flight.csv").read_text().splitlines()
    assert lines[0] == "t_s,x" and len(lines) == 1 + 25
    assert lines[4].endswith("nan")
    ev = [json.loads(x) for x in (tmp_path / "events.jsonl").read_text().splitlines()]
    assert ev[0]["event"] == "pose_lost" and ev[0]["t_s"] == 0.2
    log.write_summary({"metrics": {"x": {"rmse": float("nan")}}})
    assert json.loads((tmp_path / "summary.json").read_text())["metrics"]["x"]["rmse"] is None
    log.row((0.25, 2.0))
    log.close()  # writes what is still queued
    assert len((tmp_path / "flight.csv").read_text().splitlines()) == 27
    assert log.counters.rows == log.counters.rows_written == 26 and log.counters.rows_dropped == 0
    assert not log.row((0.3, 1.0)) and log.counters.rows_dropped == 1  # after close: refused, counted


def test_flight_log_counts_rows_it_cannot_queue(tmp_path):
    log = FlightLog(tmp_path, ["t_s"], queue_rows=4)
    blocker = threading.Event()
    real = log._writer._csv

    class Stalled:  # a stalled disk
        def writerow(self, r):
            blocker.wait(2.0)
            return real.writerow(r)
    log._writer._csv = Stalled()
    accepted = sum(log.row((float(k),)) for k in range(50))
    blocker.set()
    log.close()
    c = log.counters
    assert accepted == c.rows and c.rows + c.rows_dropped == 50 and c.rows_dropped >= 40
    assert len((tmp_path / "flight.csv").read_text().splitlines()) == 1 + c.rows_written == 1 + c.rows


def test_pose_plugin_loads_a_factory_and_rejects_bad_specs(tmp_path, monkeypatch):
    from offboard.agent.pose_sources import load_plugin

    (tmp_path / "fake_vicon.py").write_text(
        "from sitl_bridge.mocap import Pose\n"
        "class Client:\n"
        "    def __init__(self, rate_hz=100.0): self.k = 0\n"
        "    def receive(self, timeout_s):\n"
        "        self.k += 1\n"
        "        return Pose(self.k * 10000, (0.0, 0.0, -1.0), (1.0, 0.0, 0.0, 0.0))\n"
        "    def close(self): pass\n"
        "def open(**kw): return Client(**kw)\n"
        "def broken(**kw): return object()\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    src = load_plugin("fake_vicon:open", rate_hz=50.0)
    assert src.receive(0.01).pos_ned_m == (0.0, 0.0, -1.0)
    with pytest.raises(ValueError, match="lacks receive"):
        load_plugin("fake_vicon:broken")
    with pytest.raises(ValueError, match="expected 'package.module:factory'"):
        load_plugin("fake_vicon")
    with pytest.raises(ValueError, match="no_such_module"):
        load_plugin("no_such_module:open")


def _cascade_state(t=0.0):
    from offboard.agent.estimator import State

    return State(t, (0.0, 0.0, -1.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0),
                 (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))


def test_cascade_feeds_reference_acceleration_forward_within_the_limits():
    """v = r'' + C(e): at zero error the x/y/h channels command the reference acceleration;
    a huge r'' is limited to ff_fraction of the tilt / thrust authority."""
    import dataclasses

    from offboard.agent.cascade import Cascade, CascadeConfig, Origin
    from offboard.mission import RefPoint

    lim = Limits()
    cas = Cascade(CascadeConfig(controller="sni", limits=lim, ff_preview_s=(0.0, 0.0, 0.0)))
    hover = HoverThrustEstimator(0.45)
    origin = Origin((0.0, 0.0, 0.0), 0.0)
    r = RefPoint(0.0, 0, "track", 0.0, 0.0, 1.0, 0.0, None, None, False, ddx=0.6, ddy=-0.3, ddh=0.2)
    cmd = cas.step(_cascade_state(), r, origin, 0.01, hover)
    assert cmd.ff == {"x": 0.6, "y": -0.3, "h": 0.2}
    assert cmd.v["x"] == pytest.approx(0.0, abs=1e-9)
    # pitch forward (negative) for +x acceleration: tan(pitch) = -a_x / (g + a_h)
    assert math.tan(-cmd.att_sp_rad[1]) == pytest.approx(0.6 / (9.81 + 0.2), rel=0.02)
    big = dataclasses.replace(r, ddx=100.0, ddy=100.0, ddh=100.0)
    cmd = Cascade(CascadeConfig(controller="sni", limits=lim, ff_preview_s=(0, 0, 0))).step(
        _cascade_state(), big, origin, 0.01, hover)
    a_max = 0.5 * 9.81 * math.tan(lim.tilt_max_rad)
    assert math.hypot(cmd.ff["x"], cmd.ff["y"]) == pytest.approx(a_max)
    assert 9.81 + cmd.ff["h"] < (lim.thrust_max_norm / 0.45) * 9.81
    assert not cmd.limited
    off = Cascade(CascadeConfig(controller="sni", limits=lim, feedforward=False)).step(
        _cascade_state(), r, origin, 0.01, hover)
    assert off.ff == {"x": 0.0, "y": 0.0, "h": 0.0}
