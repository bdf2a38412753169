"""The vehicle never dies from its own telemetry, never goes deaf when it falls behind the wall
clock, and never lets a NaN/inf setpoint reach the plant.

Regression for the --speed 8 crash: the loop ran hundreds of steps back to back without reading
its sockets whenever it was a few ms behind (setpoints went stale for seconds, the plant
diverged) and then GLOBAL_POSITION_INT's int16 velocity raised struct.error in the telemetry streams.
"""

from __future__ import annotations

import math
import os
import socket
import threading
import time

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as M  # noqa: E402

from sim_rig import hover_in_offboard, steps, vehicle  # noqa: E402  (tests/sim_rig.py)
from simulator.clock import SimClock  # noqa: E402
from simulator.launch import free_udp_port  # noqa: E402
from simulator.telemetry_guard import TxGuardCounters, pack_guarded, saturate_int  # noqa: E402
from simulator.vehicle import CONTROL_DT_S  # noqa: E402


# ---------------------------------------------------------------- telemetry encoding
def test_guard_saturates_every_integer_and_float_field_to_its_wire_type():
    mav = M.MAVLink(None, 1, 1)
    c = TxGuardCounters()
    m = M.MAVLink_global_position_int_message(0, 473977420, 85455940, 488000, 1000, 40000.0, -1e9, math.nan,
                                              36000)
    assert pack_guarded(m, mav, c) is not None
    assert (m.vx, m.vy, m.vz) == (32767, -32768, 0)
    a = M.MAVLink_attitude_message(0, 1e39, math.nan, math.inf, 0.0, 0.0, 0.0)
    assert pack_guarded(a, mav, c) is not None
    assert a.roll == pytest.approx(3.4028234663852886e38) and math.isnan(a.pitch) and a.yaw == math.inf
    assert c.saturated == 2 and c.skipped == 0 and c.by_type == {"GLOBAL_POSITION_INT": 1, "ATTITUDE": 1}
    assert saturate_int(-5, 0, 255) == 0 and saturate_int(2 ** 70, 0, 2 ** 64 - 1) == 2 ** 64 - 1


def test_a_diverged_estimate_is_sent_saturated_and_the_vehicle_keeps_running():
    v = vehicle()
    steps(v, 1.2)
    est = v.estimator.est
    v.estimator.est = type(est)(**{**vars(est), "vel_ned_m_s": (400.0, -1e6, 3e39), "xy_valid": True,
                                   "z_valid": True, "pos_ned_m": (1e9, -1e12, -5e7)})
    for link in v.links:  # every stream due now
        for entry in link.streams.values():
            entry[1] = 0.0
    v.streams.send_due()  # raised struct.error before
    gpi = v.streams.build(M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT)
    assert gpi is not None and v.links[0].pack(gpi) is not None and gpi.vx == 32767
    assert v.tx_guard.saturated > 0 and "GLOBAL_POSITION_INT" in v.tx_guard.by_type
    v.estimator.est = type(est)(**{**vars(est), "pos_ned_m": (math.nan, 0.0, math.inf), "xy_valid": True,
                                   "z_valid": True})
    before = v.tx_guard.skipped + v.tx_guard.saturated
    v.streams.send_due()
    for link in v.links:
        for entry in link.streams.values():
            entry[1] = 0.0
    v.streams.send_due()  # NaN/inf positions: saturated or skipped and counted, never raised
    assert v.tx_guard.skipped + v.tx_guard.saturated > before
    v.close()


# ---------------------------------------------------------------- NaN / inf setpoints
@pytest.mark.parametrize("q, thrust", [((math.nan, 0.0, 0.0, 0.0), 0.5), ((1.0, 0.0, 0.0, 0.0), math.nan),
                                       ((1.0, 0.0, 0.0, 0.0), math.inf), ((0.0, 0.0, 0.0, 0.0), 0.5),
                                       ((1.0, math.inf, 0.0, 0.0), 0.5)])
def test_nan_or_inf_set_attitude_target_is_rejected_and_never_reaches_the_plant(q, thrust):
    v = vehicle()
    _, feed = hover_in_offboard(v)
    feed(v)
    good = v.firmware._att_sp
    client = M.MAVLink(None, 245, 191)
    bad = client.set_attitude_target_encode(0, 1, 1, 0, list(q), 0.0, 0.0, 0.0, thrust).pack(client)
    rejected = v.rx.rejected_setpoints
    for _ in range(50):  # 0.2 s of a bad stream, over the wire path
        v.receive_datagram(bad, ("127.0.0.1", 1), v.links[0])
        v.step()
    assert v.rx.rejected_setpoints == rejected + 50
    assert v.firmware._att_sp is good  # the last usable setpoint still in force
    assert v.nonfinite_commands == 0
    x = v.quad._x
    assert np.isfinite(x).all() and np.isfinite(v._rotor_cmd).all()
    assert abs(x[5]) < 1.0  # still hovering (vertical speed m/s)
    # the bad stream is not an offboard signal: after COM_OF_LOSS_T the failsafe runs
    for _ in range(int(round(1.2 / CONTROL_DT_S))):
        v.receive_datagram(bad, ("127.0.0.1", 1), v.links[0])
        v.step()
    assert v.firmware.counters.failsafes >= 1
    v.close()


# ---------------------------------------------------------------- pacing when behind
def test_clock_reanchors_quickly_and_reports_the_achieved_speed():
    c = SimClock(speed=8.0)
    t0 = time.monotonic()
    c.advance_to(0.004)
    c.check_lag(t0 + 0.5)  # 0.5 s wall late: run slower, never race
    assert c.slips == 1 and c.behind_sim_s == pytest.approx(8.0 * (0.5 - 0.0005), abs=0.05)
    assert c.wall_deadline() == pytest.approx(t0 + 0.5)
    assert c.speed_report(t0 + 0.6) is None  # the window is not over
    rep = c.speed_report(t0 + 2.0)
    assert rep is not None and rep.achieved < 0.9 * 8.0 and "falling behind" in rep.text()


def test_a_vehicle_that_cannot_keep_up_still_answers_every_few_steps():
    """Starve the loop (each physics step costs 3 ms wall, speed 8 wants 0.5 ms): the vehicle
    runs slower, counts the slips, and keeps answering its link within a few steps."""
    port = free_udp_port()
    client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    client.bind(("127.0.0.1", port))
    client.settimeout(0.5)
    v = vehicle(speed=8.0, offboard_port=port)
    step = v.quad.step

    def slow_step(*a, **kw):
        time.sleep(0.003 / 4)  # about 4 physics calls per control step
        return step(*a, **kw)

    v.quad.step = slow_step
    th = threading.Thread(target=v.run, kwargs=dict(duration_s=4.0), daemon=True)
    th.start()
    mav = M.MAVLink(None, 245, 191)
    vehicle_addr = ("127.0.0.1", v.links[0].sock.getsockname()[1])
    parser = M.MAVLink(None, 245, 191)
    parser.robust_parsing = True
    delays = []
    try:
        for k in range(25):
            ts = k + 1
            client.sendto(mav.timesync_encode(0, ts).pack(mav), vehicle_addr)
            t_send = time.monotonic()
            got = False
            while not got and time.monotonic() - t_send < 0.5:
                try:
                    data = client.recv(65535)
                except socket.timeout:
                    break
                for m in parser.parse_buffer(data) or []:
                    if m.get_type() == "TIMESYNC" and m.ts1 == ts and m.tc1 != 0:
                        delays.append(time.monotonic() - t_send)
                        got = True
            time.sleep(0.02)
    finally:
        v.stop()
        th.join(5.0)
        client.close()
        v.close()
    stats = v.stats()
    assert len(delays) >= 23, delays
    assert float(np.percentile(delays, 90)) < 0.05  # a few 3 ms steps, not 0.25 s of deaf catch-up
    assert stats["pacing_slips"] > 0 and stats["achieved_speed"] < 0.8 * 8.0
    assert np.isfinite(v.quad._x).all()
