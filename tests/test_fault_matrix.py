"""The fault matrix (issue 11): each fault through the real MAVLink path (tests/fault_rig.py:
a UDP proxy between the simulator and a `fqlsni fly` subprocess), the EXPECTED reaction
written first (the table below, also the source of docs/reliability.md "Fault matrix
(measured)"), the MEASURED reaction asserted.

Where the expectations come from (read the code, not hopes):
* pose watchdog, offboard/agent/safety.py with the mission's Limits (pose_timeout_s 0.1,
  hold_s 0.5): age <= 1.5 periods ok; <= 0.1 s predict and keep tracking; <= 0.6 s hold level
  at hover thrust; beyond: pose_lost -> AUTO.LAND (verdict failsafe, exit 4). The age of a
  dropout of D is D plus one frame spacing (10 ms) plus the mocap latency (10 ms): 50 ms ->
  ~0.07 s (predict), 200 ms -> ~0.22 s (hold), 0.5 s -> ~0.52 s (hold: 80 ms inside the
  0.6 s land limit), 2 s -> land.
* pose gate, offboard/agent/pose_gate.py: not_newer (<= 0.1 s back), time_backwards (> 0.1 s
  back), time_future (> 0.05 s ahead of the expected vehicle time); nothing rejected moves the
  newest mark. A stamp 0.2 s ahead is beyond it: rejected, no lock-out. A stamp 40 ms ahead is
  inside: accepted, then the ~4 real poses behind it are rejected (not_newer) until the
  vehicle clock passes it: at most 0.05 s on prediction, no hold.
* link: link_timeout_s 3 s (vehicle clock); the vehicle's own offboard failsafe fires after
  COM_OF_LOSS_T = 1 s without setpoints and runs COM_OBL_RC_ACT = 4 (Land). So a link loss
  longer than 1 s ends OFFBOARD at the vehicle whatever the agent thinks: 2 s is below the
  agent's timeout but the vehicle lands itself and the agent, when the link is back, sees
  AUTO.LAND: offboard_lost, failsafe (exit 4). At PX4's 1 Hz HEARTBEAT a 2 s outage is a 3 s
  gap between heartbeats, link_timeout_s exactly: the test judges the agent by the gap the
  proxy measured (link_lost, exit 3, is right when the gap passes 3 s).
* verdicts, offboard/agent/verdict.py: the first failure decides, except link_lost overrides
  pose_lost. With no link the agent stops link_lost_exit_s (2 s wall) after it has nothing
  left to do.

Flights: the non-terminal cases share one flight (`square`, full length, faults 1.5 s apart,
each judged inside its own window of vehicle time); the time stamp cases whose gate reason
would collide fly a second short one; every terminal case flies alone (`square`,
--track-scale 0.3). Speed 3 (what the agent holds on 2 loaded cores, docs/agent.md).
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass

import pytest

from tests import fault_rig as rig
from tests.fault_rig import Fault

SPEED = 3.0
SHORT = ["--track-scale", "0.3"]
PERIOD_S = 0.01
POSE_TIMEOUT_S, HOLD_S = 0.1, 0.5  # offboard/mission.py Limits defaults (square.toml keeps them)
COM_OF_LOSS_T = 1.0
LINK_TIMEOUT_S = 3.0  # AgentConfig.link_timeout_s
LINK_LOST_EXIT_S = 2.0  # AgentConfig.link_lost_exit_s (wall)


@dataclass(frozen=True)
class Case:
    name: str
    flight: str  # which flight carries it
    fault: str  # what is done
    expected: str  # the reaction the design and the code predict (written before measuring)


# ---------------------------------------------------------------------------------------
# EXPECTED, written first (docs/reliability.md is generated from this and the measurements)
# ---------------------------------------------------------------------------------------
EXPECTED = {c.name: c for c in [
    Case("pose_dropout_50ms", "shared", "all ATT_POS_MOCAP captured in 50 ms dropped",
         "predict through the gap (age ~0.07 s <= pose_timeout_s 0.1): late poses counted, "
         "no hold, flight completed"),
    Case("pose_dropout_200ms", "shared", "all ATT_POS_MOCAP captured in 200 ms dropped",
         "predict 0.1 s, then pose_hold (level, hover thrust) until the first pose after the gap, "
         "pose_restored, tracking again, completed"),
    Case("pose_dropout_500ms", "shared", "all ATT_POS_MOCAP captured in 0.5 s dropped",
         "hold as for 200 ms, ~0.4 s long; the gap's age (~0.52 s) stays below pose_timeout_s + "
         "hold_s = 0.6 s: no pose_lost, pose_restored, completed"),
    Case("pose_dropout_2s", "alone", "all ATT_POS_MOCAP captured in 2 s dropped",
         "hold at +0.1 s, pose_lost at +0.6 s: AUTO.LAND asked; verdict failsafe (pose_lost), "
         "exit 4; the vehicle lands and disarms (truth log)"),
    Case("pose_latency_20ms", "shared", "frames held back 20 ms for 0.6 s (order kept)",
         "one gap of ~20 ms at the spike's start: late poses predicted, no hold, completed"),
    Case("pose_latency_50ms", "shared", "frames held back 50 ms for 0.6 s",
         "gap ~50 ms: predicted periods, no hold (age < 0.1 s), stale poses flown, completed"),
    Case("pose_latency_100ms", "shared", "frames held back 100 ms for 0.6 s",
         "gap ~0.11 s: at the edge of pose_timeout_s, at most a hold of a few periods, "
         "then tracking on 100 ms old poses; no pose_lost, completed"),
    Case("pose_time_backwards_1s", "shared", "every 10th frame for 0.5 s re-stamped 1 s back",
         "each rejected as time_backwards (counted), newest mark kept, no hold, completed"),
    Case("pose_time_backwards_50ms", "gate2", "every 10th frame for 0.5 s re-stamped 50 ms back",
         "each rejected as not_newer (inside backwards_s 0.1), no hold, completed"),
    Case("pose_time_forward_5s", "shared", "every 10th frame for 0.5 s re-stamped 5 s ahead",
         "each rejected as time_future (> future_s 0.05), real poses never locked out, completed"),
    Case("pose_time_forward_1000s", "gate2", "every 10th frame for 0.5 s re-stamped 1000 s ahead",
         "each rejected as time_future, the mission clock does not jump, completed"),
    Case("pose_time_forward_0.2s", "gate3", "one frame re-stamped 0.2 s ahead (beyond future_s 0.05 s)",
         "rejected as time_future; the real poses go on being used (no lock-out, no hold); completed"),
    Case("pose_time_forward_40ms", "gate3", "one frame re-stamped 40 ms ahead (inside future_s 0.05 s)",
         "accepted (inside the bound): the ~4 real poses behind it are rejected as not_newer until "
         "the vehicle clock passes it; at most ~0.05 s flown on prediction, no hold; completed"),
    Case("link_loss_0.5s", "shared", "vehicle link dropped both ways for 0.5 s",
         "below COM_OF_LOSS_T 1 s and link_timeout_s 3 s: the vehicle stays in OFFBOARD on the "
         "last setpoint, no link_lost, no failsafe, completed"),
    Case("link_loss_2s", "alone", "vehicle link dropped both ways for 2 s",
         "agent: below link_timeout_s 3 s, no link_lost; vehicle: offboard failsafe after "
         "COM_OF_LOSS_T 1 s -> AUTO.LAND (COM_OBL_RC_ACT 4); when the link is back the agent "
         "sees AUTO.LAND: offboard_lost, verdict failsafe, exit 4; the vehicle lands, disarms"),
    Case("link_loss_5s", "alone", "vehicle link dropped both ways for 5 s",
         "vehicle failsafe at +1 s -> AUTO.LAND; agent link_lost at ~+3 s, lands by itself while "
         "it has poses; link back at +5 s: the vehicle is landing/landed, the agent sees it "
         "disarm and ends; verdict link_lost (first failure), exit 3"),
    Case("simulator_killed", "alone", "the simulator SIGKILLed mid-flight (poses and link gone)",
         "pose_lost at ~+0.6 s, link_lost at ~+3-4 s vehicle clock (overrides pose_lost), exit "
         "link_lost_exit_s 2 s later: exit 3 within ~4.5 s wall at x3; the summary says the "
         "last known state (armed, mode, height)"),
    Case("disk_full", "alone", "the log directory's tmpfs filled mid-flight (and never freed)",
         "rows and events that cannot be written are counted, log_write_failed says what was lost; "
         "the flight goes on, lands and disarms: completed, exit 0"),
    Case("disk_full_transient", "alone", "the log tmpfs full for 2.5 s vehicle, then freed",
         "as disk_full, and once space is back the final summary.json records the event and "
         "the counts; rows after the gap are written again"),
    Case("cpu_starvation", "alone", "a busy process pinned on the agent's core for the whole flight",
         "the agent is slower: late poses counted; completed (or a defined failsafe); "
         "the vehicle lands and disarms"),
]}


def _measured(case: str, ok: bool, **values) -> None:
    rig.record(case, EXPECTED[case].expected if case in EXPECTED else "", ok, values)


# ---------------------------------------------------------------------------------------
# rig self-checks (fast, no flight): the rig's faults are what they claim
# ---------------------------------------------------------------------------------------
def _mocap_frame(t_usec: int, seq: int = 7) -> bytes:
    from pymavlink.dialects.v20 import common as mavlink

    mav = mavlink.MAVLink(None, srcSystem=200, srcComponent=1)
    mav.seq = seq
    msg = mav.att_pos_mocap_encode(t_usec, [1.0, 0.0, 0.0, 0.0], 0.5, -0.25, -1.0, [math.nan] + [0.0] * 20)
    return msg.pack(mav)


def test_retimed_frame_is_valid_mavlink_with_the_new_stamp():
    from offboard.agent.fast_mavlink import decode_att_pos_mocap

    f = _mocap_frame(12_345_000)
    g = rig.retime_att_pos_mocap(f, -1_000_000)
    msgs = rig.decode_frames(g)
    assert len(msgs) == 1 and msgs[0].time_usec == 11_345_000
    assert msgs[0].get_seq() == 7 and msgs[0].get_srcSystem() == 200 and msgs[0].get_srcComponent() == 1
    assert (msgs[0].x, msgs[0].y, msgs[0].z) == pytest.approx((0.5, -0.25, -1.0))
    fast = decode_att_pos_mocap(g)  # the agent's own decoder checks the CRC
    assert fast is not None and fast[2] == 0 and fast[0][0][0] == 11_345_000
    bad = bytearray(g)
    bad[-1] ^= 0xFF
    assert decode_att_pos_mocap(bytes(bad))[2] == 1  # a wrong CRC would have been caught


def test_split_frames_and_schedule_windows():
    a, b = _mocap_frame(1_000_000), _mocap_frame(1_010_000, seq=8)
    frames = rig.split_frames(a + b)
    assert [(s, e, m) for s, e, m in frames] == [(0, len(a), 138), (len(a), len(a) + len(b), 138)]
    assert rig.frame_time_usec(a + b, len(a)) == 1_010_000
    assert rig.split_frames(b"\x00junk") is None and rig.split_frames(a[:-3]) is None
    p = rig.FaultProxy(rig.free_udp_port(), rig.free_udp_port(), 2.0,
                       [Fault("pose_dropout", 1.0, 0.5), Fault("link_loss", 0.5, 1.0, anchor="boot")])
    try:
        assert p._window(p.faults[0]) is None  # anchored at arming: inactive before it
        p.t_arm_vt = 10.0
        assert p._window(p.faults[0]) == (11.0, 11.5)
        assert p._active(p.faults[0], 11.2, 0.0) and not p._active(p.faults[0], 11.5, 0.0)
        assert p._active(p.faults[1], 1.49, 0.0) and not p._active(p.faults[1], 0.49, 0.0)
    finally:
        p.stop()
    with pytest.raises(ValueError):
        Fault("pose_teleport", 0.0, 1.0)


# ---------------------------------------------------------------------------------------
# analysis helpers
# ---------------------------------------------------------------------------------------
def _window(f: Fault) -> tuple[float, float]:
    assert f.window_vt is not None, f"fault {f.name} never became active (vehicle never armed?)"
    return f.window_vt


def _events_in(res: rig.FlightResult, name: str, t0: float, t1: float) -> list[dict]:
    return [e for e in res.events if e.get("event") == name and e.get("t_s") is not None
            and t0 <= e["t_s"] <= t1]


def _rows_in(csvd: dict, t0: float, t1: float) -> list[int]:
    return [i for i, t in enumerate(csvd["t_s"]) if t0 <= t <= t1]


def _xy_err(csvd: dict, idx: list[int]) -> float:
    return max((math.hypot(csvd["ref_x"][i] - csvd["x"][i], csvd["ref_y"][i] - csvd["y"][i]) for i in idx),
               default=math.nan)


def _window_report(res: rig.FlightResult, csvd: dict, f: Fault, after_s: float = 1.0,
                   until: float = math.inf) -> dict:
    """What happened inside a fault's window (vehicle time) and after_s after it (not past
    ``until``, the next fault's start). Hold durations from the events' wall clock x speed
    (event t_s is the pose clock, and a delayed pose restores tracking with an old stamp)."""
    w0, w1 = _window(f)
    t1 = min(w1 + after_s, until - 0.01)
    idx = _rows_in(csvd, w0, t1)
    holds = _events_in(res, "pose_hold", w0, t1)
    restored = [e for e in res.events if e.get("event") == "pose_restored" and holds
                and e.get("wall_s", 0) >= holds[0].get("wall_s", 0)][:1]
    hold_s = ((restored[0]["wall_s"] - holds[0]["wall_s"]) * SPEED) if holds and restored else math.nan
    ages = [csvd["pose_age_ms"][i] for i in idx]
    return {
        "hits": f.hits, "window_vt": [round(w0, 3), round(w1, 3)],
        "rows": len(idx), "predicted_rows": sum(int(csvd["predicted"][i]) for i in idx),
        "max_pose_age_ms": round(max(ages, default=math.nan), 1),
        "hold": bool(holds), "hold_at_s": round(holds[0]["t_s"] - w0, 3) if holds else None,
        "hold_s": round(hold_s, 3) if math.isfinite(hold_s) else None,
        "restored": bool(restored),
        "pose_lost": bool(_events_in(res, "pose_lost", w0, t1)),
        "link_lost": bool(_events_in(res, "link_lost", w0, t1)),
        "verdicts": [e["detail"] for e in _events_in(res, "verdict", w0, t1)],
        "max_xy_err_m": round(_xy_err(csvd, idx), 4),
    }


def _next_start(res: rig.FlightResult, f: Fault) -> float:
    """Vehicle time of the next fault's start in the same flight (inf if none)."""
    w0 = _window(f)[0]
    later = [d["window_vt"][0] for d in res.proxy["faults"] if d["window_vt"] and d["window_vt"][0] > w0 + 1e-6]
    return min(later, default=math.inf)


def _baseline_xy_err(csvd: dict, faults: list[Fault]) -> float:
    """Largest x/y tracking error of the square phase outside every fault window (+1.5 s)."""
    wins = [_window(f) for f in faults]
    idx = [i for i, (t, ph) in enumerate(zip(csvd["t_s"], csvd["phase"]))
           if ph == "square" and not any(a - 0.05 <= t <= b + 1.5 for a, b in wins)]
    return _xy_err(csvd, idx)


def _truth_or_skip(res: rig.FlightResult) -> rig.Truth:
    if res.truth is None or not res.truth.rows:
        pytest.skip("the simulator has no truth log (SimConfig.truth_log, helper B) in this tree")
    return res.truth


def _assert_landed_and_disarmed(truth: rig.Truth, after_t: float, within_s: float = 15.0) -> float:
    """The plant on the ground and disarmed after after_t (truth log); returns the disarm time."""
    t_dis = truth.disarm_time(after_t)
    assert math.isfinite(t_dis) and t_dis - after_t <= within_s, \
        f"vehicle not disarmed within {within_s} s after t={after_t:.2f} (truth log)"
    assert truth.height_at(t_dis) < 0.1, f"disarmed at height {truth.height_at(t_dis):.2f} m"
    return t_dis


# ---------------------------------------------------------------------------------------
# the shared flight: every non-terminal case, 1.5 s apart, square at full length
# ---------------------------------------------------------------------------------------
SHARED = {  # case -> Fault (start in vehicle seconds after arming; the track runs 4..21 s)
    "pose_dropout_50ms": Fault("pose_dropout", 4.5, 0.05),
    "pose_dropout_200ms": Fault("pose_dropout", 6.0, 0.2),
    "pose_dropout_500ms": Fault("pose_dropout", 7.5, 0.5),
    "pose_latency_20ms": Fault("pose_delay", 9.5, 0.6, value=20.0),
    "pose_latency_50ms": Fault("pose_delay", 11.0, 0.6, value=50.0),
    "pose_latency_100ms": Fault("pose_delay", 12.5, 0.6, value=100.0),
    "pose_time_backwards_1s": Fault("pose_time_shift", 14.0, 0.5, value=-1.0, every=10),
    "pose_time_forward_5s": Fault("pose_time_shift", 15.5, 0.5, value=5.0, every=10),
    "link_loss_0.5s": Fault("link_loss", 17.5, 0.5),
}
GATE2 = {
    "pose_time_backwards_50ms": Fault("pose_time_shift", 4.5, 0.5, value=-0.05, every=10),
    "pose_time_forward_1000s": Fault("pose_time_shift", 6.0, 0.5, value=1000.0, every=10),
}
GATE3 = {"pose_time_forward_0.2s": Fault("pose_time_shift", 4.5, 0.01, value=0.2),
         "pose_time_forward_40ms": Fault("pose_time_shift", 7.5, 0.01, value=0.04)}


@pytest.fixture(scope="module")
def shared_flight(tmp_path_factory):
    faults = list(SHARED.values())
    res = rig.fly(tmp_path_factory.mktemp("shared"), "square", faults, SPEED, timeout_s=90)
    return res, res.csv(), faults


@pytest.fixture(scope="module")
def gate2_flight(tmp_path_factory):
    faults = list(GATE2.values())
    res = rig.fly(tmp_path_factory.mktemp("gate2"), "square", faults, SPEED, ["--track-scale", "0.5"],
                  timeout_s=60)
    return res, res.csv(), faults


@pytest.fixture(scope="module")
def gate3_flight(tmp_path_factory):
    faults = list(GATE3.values())
    res = rig.fly(tmp_path_factory.mktemp("gate3"), "square", faults, SPEED, SHORT, timeout_s=60)
    return res, res.csv(), faults


def _fault(res: rig.FlightResult, f: Fault) -> Fault:
    """The proxy's copy of the fault after the flight (hits, resolved window)."""
    for d in res.proxy["faults"]:
        if d["name"] == f.name:
            g = Fault(d["kind"], d["start_s"], d["duration_s"], d["value"], d["anchor"], d["every"], d["name"])
            g.hits, g.seen, g.window_vt = d["hits"], d["seen"], tuple(d["window_vt"]) if d["window_vt"] else None
            return g
    raise AssertionError(f"fault {f.name} not in the proxy's report")


def test_shared_flight_completes(shared_flight):
    res, csvd, faults = shared_flight
    ok = res.rc == 0 and res.status == "completed"
    _measured("shared_flight", ok, rc=res.rc, status=res.status, verdict=res.verdict,
              counts=res.summary.get("counts"), rejections=res.summary.get("rejections"),
              rmse={k: round(res.summary["metrics"][k]["rmse"], 4) for k in "xyz"} if res.summary.get("metrics") else None,
              baseline_xy_err_m=round(_baseline_xy_err(csvd, [_fault(res, f) for f in faults]), 4),
              wall_s=round(res.wall_s, 1))
    assert ok, res.describe()
    assert not res.proxy["error"], res.proxy["error"]
    # the only poses the gate rejected are the re-stamped ones (and the first lock's run-in):
    # no real pose was locked out by a dropout, a latency spike, a time jump or the link loss
    gate = {k: v for k, v in _gate(res).items() if k != "acquiring"}
    assert gate == {"time_backwards": 5, "time_future": 5}, gate
    for f in faults:
        assert _fault(res, f).hits > 0, f"fault {f.name} was never applied: {res.proxy}"


@pytest.mark.parametrize("case", ["pose_dropout_50ms", "pose_dropout_200ms", "pose_dropout_500ms"])
def test_pose_dropout_burst(shared_flight, case):
    res, csvd, _ = shared_flight
    f = _fault(res, SHARED[case])
    rep = _window_report(res, csvd, f, until=_next_start(res, f))
    dur = f.duration_s
    # the frames dropped are exactly the window's (100 Hz capture grid)
    ok_hits = abs(f.hits - round(dur * 100)) <= 1
    if dur <= POSE_TIMEOUT_S - 0.03:
        ok = not rep["hold"] and rep["predicted_rows"] >= 1 and not rep["pose_lost"]
    else:
        ok = (rep["hold"] and rep["restored"] and not rep["pose_lost"]
              and POSE_TIMEOUT_S - 0.005 <= rep["hold_at_s"] <= POSE_TIMEOUT_S + 0.05
              and abs(rep["hold_s"] - (dur - POSE_TIMEOUT_S)) <= 0.08)
    ok = ok and ok_hits and res.status == "completed"
    _measured(case, ok, **rep)
    assert ok_hits, (f.hits, dur)
    assert ok, (rep, res.describe())


@pytest.mark.parametrize("case", ["pose_latency_20ms", "pose_latency_50ms", "pose_latency_100ms"])
def test_pose_latency_spike(shared_flight, case):
    res, csvd, faults = shared_flight
    f = _fault(res, SHARED[case])
    rep = _window_report(res, csvd, f, until=_next_start(res, f))
    base = _baseline_xy_err(csvd, [_fault(res, g) for g in faults])
    d_ms = f.value
    rep["baseline_xy_err_m"] = round(base, 4)
    ok = f.hits >= 50 and not rep["pose_lost"] and res.status == "completed"
    if d_ms < 90:
        ok = ok and not rep["hold"]
    else:  # at the edge: a hold, if any, is a few periods and ends with the first delayed pose
        ok = ok and (not rep["hold"] or (rep["restored"] and rep["hold_s"] is not None and rep["hold_s"] <= 0.05))
    # the gap at the spike's start is seen: predicted periods, roughly d / period of them
    ok = ok and rep["predicted_rows"] >= max(1, int(d_ms / 10) - 3)
    # flying on stale poses for 0.6 s costs little tracking: within 5 cm of the clean error
    ok = ok and rep["max_xy_err_m"] <= base + 0.05
    _measured(case, ok, **rep)
    assert ok, (rep, res.describe())


def _gate(res: rig.FlightResult) -> dict:
    return (res.summary.get("rejections") or {}).get("pose_gate", {})


@pytest.mark.parametrize("case,reason", [("pose_time_backwards_1s", "time_backwards"),
                                         ("pose_time_forward_5s", "time_future")])
def test_pose_time_jump_rejected(shared_flight, case, reason):
    res, csvd, _ = shared_flight
    f = _fault(res, SHARED[case])
    rep = _window_report(res, csvd, f, after_s=0.5, until=_next_start(res, f))
    gate = _gate(res)
    rep["gate"] = gate
    # every re-stamped frame rejected for this reason, and only those (one case per reason here)
    ok = f.hits == 5 and gate.get(reason, 0) == f.hits and not rep["hold"] and res.status == "completed"
    # the real poses around them were used: no lock-out (rows keep coming at the pose rate)
    ok = ok and rep["rows"] >= 0.8 * (f.duration_s + 0.5) / PERIOD_S
    _measured(case, ok, **rep)
    assert ok, (rep, res.describe())


def test_pose_time_forward_beyond_the_bound(gate3_flight):
    """A stamp 0.2 s ahead (future_s is 0.05 s): rejected, the real poses keep coming."""
    case = "pose_time_forward_0.2s"
    res, csvd, _ = gate3_flight
    f = _fault(res, GATE3[case])
    rep = _window_report(res, csvd, f, after_s=1.0)
    gate = _gate(res)
    rep["gate"] = gate
    w0, _ = _window(f)
    idx = _rows_in(csvd, w0, w0 + 0.3)
    rep["predicted_rows_0.3s"] = sum(int(csvd["predicted"][i]) for i in idx)
    ok = (f.hits == 1 and gate.get("time_future", 0) == 1 and rep["predicted_rows_0.3s"] <= 3
          and not rep["hold"] and not rep["pose_lost"] and res.status == "completed")
    _measured(case, ok, **rep)
    assert ok, (rep, res.describe())


def test_pose_time_forward_inside_the_bound(gate3_flight):
    """A stamp 40 ms ahead (inside future_s 0.05 s) is accepted; the ~4 real poses behind it
    are rejected as not_newer until the vehicle clock passes it; no hold."""
    case = "pose_time_forward_40ms"
    res, csvd, _ = gate3_flight
    f = _fault(res, GATE3[case])
    rep = _window_report(res, csvd, f, after_s=1.0)
    gate = _gate(res)
    rep["gate"] = gate
    w0, _ = _window(f)
    idx = _rows_in(csvd, w0, w0 + 0.3)
    rep["predicted_rows_0.3s"] = sum(int(csvd["predicted"][i]) for i in idx)
    behind = gate.get("not_newer", 0) + gate.get("time_backwards", 0)
    rep["real_poses_rejected_behind_it"] = behind
    ok = (f.hits == 1 and 2 <= behind <= 6 and rep["predicted_rows_0.3s"] <= 8
          and not rep["hold"] and not rep["pose_lost"] and res.status == "completed")
    _measured(case, ok, **rep)
    assert ok, (rep, res.describe())


def test_link_loss_half_second(shared_flight):
    case = "link_loss_0.5s"
    res, csvd, _ = shared_flight
    f = _fault(res, SHARED[case])
    rep = _window_report(res, csvd, f, until=_next_start(res, f))
    ok = f.hits > 50 and not rep["link_lost"] and not _events_in(res, "offboard_lost", *_window(f)) \
        and res.status == "completed"
    truth = res.truth
    if truth is not None and truth.rows:
        w0, w1 = _window(f)
        rep["vehicle_failsafe"] = truth.first("failsafe", w0 - 0.1) is not None
        rep["vehicle_modes"] = truth.modes_between(w0, w1 + 1.0)
        ok = ok and not rep["vehicle_failsafe"] and rep["vehicle_modes"] == ["OFFBOARD"]
    _measured(case, ok, **rep)
    assert ok, (rep, res.describe())


@pytest.mark.parametrize("case,reason", [("pose_time_backwards_50ms", "not_newer"),
                                         ("pose_time_forward_1000s", "time_future")])
def test_pose_time_jump_rejected_second_flight(gate2_flight, case, reason):
    res, csvd, _ = gate2_flight
    f = _fault(res, GATE2[case])
    rep = _window_report(res, csvd, f, after_s=0.5, until=_next_start(res, f))
    gate = _gate(res)
    rep["gate"] = gate
    ok = f.hits == 5 and gate.get(reason, 0) == f.hits and not rep["hold"] and res.status == "completed"
    ok = ok and rep["rows"] >= 0.8 * (f.duration_s + 0.5) / PERIOD_S
    if reason == "time_future":  # the mission clock did not jump: the flight took its planned length
        ok = ok and abs(res.summary.get("flight_s", 0) - (3 + 0.5 + 0.5 * 17 + 2.5)) < 2.0
        rep["flight_s"] = res.summary.get("flight_s")
    _measured(case, ok, **rep)
    assert ok, (rep, res.describe())


# ---------------------------------------------------------------------------------------
# terminal cases: one flight each
# ---------------------------------------------------------------------------------------
def test_pose_dropout_2s_lands(tmp_path):
    case = "pose_dropout_2s"
    fault = Fault("pose_dropout", 4.5, 2.0)
    res = rig.fly(tmp_path, "square", [fault], SPEED, SHORT, timeout_s=60, settle_s=0.3)
    truth = _truth_or_skip(res)
    f = _fault(res, fault)
    w0, _ = _window(f)
    hold = _events_in(res, "pose_hold", w0, w0 + 2.0)
    lost = _events_in(res, "pose_lost", w0, w0 + 2.0)
    land = truth.first("mode", w0, detail="-> AUTO.LAND")
    t_dis = truth.disarm_time(w0)
    rep = {"rc": res.rc, "verdict": res.verdict, "hits": f.hits,
           "hold_at_s": round(hold[0]["t_s"] - w0, 3) if hold else None,
           "pose_lost_at_s": round(lost[0]["t_s"] - w0, 3) if lost else None,
           "release": "release" in res.names(),
           "vehicle_auto_land_at_s": round(land["t_s"] - w0, 3) if land else None,
           "vehicle_disarmed_at_s": round(t_dis - w0, 2) if math.isfinite(t_dis) else None,
           "max_xy_from_origin_m": round(truth.max_xy_after(w0), 2), "wall_s": round(res.wall_s, 1)}
    ok = (res.rc == 4 and res.verdict.get("status") == "failsafe" and res.verdict.get("cause") == "pose_lost"
          and bool(hold) and bool(lost)
          and POSE_TIMEOUT_S + HOLD_S - 0.005 <= rep["pose_lost_at_s"] <= POSE_TIMEOUT_S + HOLD_S + 0.06
          and land is not None and land["t_s"] - lost[0]["t_s"] < 0.3  # the agent's AUTO.LAND request
          and math.isfinite(t_dis) and truth.height_at(t_dis) < 0.1 and "disarmed" in res.names())
    _measured(case, ok, **rep)
    assert ok, (rep, res.describe())


def _link_truth(truth: rig.Truth, w0: float) -> dict:
    fs = truth.first("failsafe", w0 - 0.1)
    last_sp = truth.last_setpoint_t(before_t=fs["t_s"] if fs else w0 + 1.5)
    t_dis = truth.disarm_time(w0)
    return {"fs": fs, "last_sp": last_sp, "t_dis": t_dis,
            "vehicle_failsafe_after_last_setpoint_s": round(fs["t_s"] - last_sp, 3) if fs else None,
            "vehicle_failsafe_at_s": round(fs["t_s"] - w0, 3) if fs else None,
            "vehicle_modes": truth.modes_between(w0, t_dis if math.isfinite(t_dis) else math.inf),
            "vehicle_disarmed_at_s": round(t_dis - w0, 2) if math.isfinite(t_dis) else None}


def _vehicle_failsafe_landed(truth: rig.Truth, lt: dict) -> bool:
    """The vehicle's offboard failsafe COM_OF_LOSS_T after the last setpoint (within one agent
    period), then AUTO.LAND (COM_OBL_RC_ACT 4), on the ground, disarmed."""
    return (lt["fs"] is not None and abs(lt["fs"]["t_s"] - lt["last_sp"] - COM_OF_LOSS_T) <= PERIOD_S
            and "AUTO.LAND" in lt["vehicle_modes"] and math.isfinite(lt["t_dis"])
            and truth.height_at(lt["t_dis"]) < 0.1)


def test_link_loss_2s_vehicle_failsafe_lands(tmp_path):
    """2 s of outage is below link_timeout_s, but the vehicle's HEARTBEAT is 1 Hz: the gap
    between the heartbeats around the outage is 2-3 s (3 s unless the outage starts on a
    heartbeat), so the agent's link_lost is decided by that gap; the vehicle's own failsafe
    fires after COM_OF_LOSS_T either way."""
    case = "link_loss_2s"
    fault = Fault("link_loss", 4.5, 2.0)
    res = rig.fly(tmp_path, "square", [fault], SPEED, SHORT, timeout_s=60, settle_s=0.3)
    truth = _truth_or_skip(res)
    f = _fault(res, fault)
    w0, w1 = _window(f)
    gap, hb_before, _ = rig.heartbeat_gap(res.proxy["heartbeats_vt"], w0, w1)
    lt = _link_truth(truth, w0)
    ll = _events_in(res, "link_lost", w0, w1 + 5)
    ol = _events_in(res, "offboard_lost", w0, w1 + 5)
    rep = {"rc": res.rc, "verdict": res.verdict, "hits": f.hits, "heartbeat_gap_s": round(gap, 3),
           "agent_link_lost": bool(ll),
           "link_lost_after_last_heartbeat_s": round(ll[0]["t_s"] - hb_before, 3) if ll else None,
           "offboard_lost_at_s": round(ol[0]["t_s"] - w0, 2) if ol else None, "wall_s": round(res.wall_s, 1),
           **{k: v for k, v in lt.items() if k not in ("fs", "last_sp", "t_dis")}}
    if gap > LINK_TIMEOUT_S + 0.05:  # the heartbeat gap decides; +-50 ms: the agent's wall-clock age
        agent_ok = bool(ll) and res.rc == 3 and res.verdict.get("status") == "link_lost"
    elif gap < LINK_TIMEOUT_S - 0.05:
        agent_ok = not ll and res.rc == 4 and res.verdict.get("cause") == "offboard_lost"
    else:
        agent_ok = (res.rc, res.verdict.get("status")) in ((3, "link_lost"), (4, "failsafe"))
    ok = agent_ok and bool(ol or ll) and f.hits > 100 and _vehicle_failsafe_landed(truth, lt)
    _measured(case, ok, **rep)
    assert ok, (rep, res.describe())


def test_link_loss_5s_link_lost(tmp_path):
    case = "link_loss_5s"
    fault = Fault("link_loss", 4.5, 5.0)
    res = rig.fly(tmp_path, "square", [fault], SPEED, SHORT, timeout_s=60, settle_s=0.3)
    truth = _truth_or_skip(res)
    f = _fault(res, fault)
    w0, w1 = _window(f)
    gap, hb_before, _ = rig.heartbeat_gap(res.proxy["heartbeats_vt"], w0, w1)
    ll = _events_in(res, "link_lost", w0, w1)
    lt = _link_truth(truth, w0)
    rep = {"rc": res.rc, "verdict": res.verdict, "hits": f.hits, "heartbeat_gap_s": round(gap, 3),
           "link_lost_at_s": round(ll[0]["t_s"] - w0, 2) if ll else None,
           "link_lost_after_last_heartbeat_s": round(ll[0]["t_s"] - hb_before, 3) if ll else None,
           "agent_land": "landing by the agent" in (res.verdict.get("detail") or ""),
           "after_link_back": [(e["event"], round(e["t_s"] - w0, 2)) for e in res.events
                               if e.get("t_s") and e["t_s"] > w1 and e["event"] not in ("phase", "command_ok", "vehicle")],
           "wall_s": round(res.wall_s, 1), **{k: v for k, v in lt.items() if k not in ("fs", "last_sp", "t_dis")}}
    # link_lost link_timeout_s after the last heartbeat the agent heard (its check runs every
    # period; its age is wall time x speed), it lands by itself, the verdict stays link_lost
    ok = (res.rc == 3 and res.verdict.get("status") == "link_lost" and bool(ll) and rep["agent_land"]
          and LINK_TIMEOUT_S - 0.02 <= rep["link_lost_after_last_heartbeat_s"] <= LINK_TIMEOUT_S + 0.15
          and _vehicle_failsafe_landed(truth, lt))
    _measured(case, ok, **rep)
    assert ok, (rep, res.describe())


def test_simulator_killed_agent_exits_link_lost(tmp_path):
    case = "simulator_killed"
    with rig.Rig(tmp_path, SPEED, proxy=False) as r:
        fp = r.start_agent("square", SHORT)
        fp.wait_mission_time(5.0, timeout_s=40)
        t_kill = time.monotonic()
        r.sim.proc.kill()
        rc = fp.wait(30)
        exit_s = fp.t_exit - t_kill
        res = r.result(rc)
    names = res.names()
    # link_lost link_timeout_s after the last 1 Hz heartbeat (<= 1 s before the kill), then
    # link_lost_exit_s (wall), then the process ends (no plots): + 1.5 s for teardown and load
    bound = (LINK_TIMEOUT_S + 1.0) / SPEED + LINK_LOST_EXIT_S + 1.5
    v = res.verdict
    rep = {"rc": rc, "exit_after_kill_s": round(exit_s, 2), "bound_s": round(bound, 2), "verdict": v,
           "events": [n for n in names if n not in ("phase", "command_ok", "vehicle", "param")],
           "summary_live": res.summary.get("live")}
    wall = {e["event"]: e.get("wall_s") for e in reversed(res.events)}  # first occurrence wins
    if "link_lost" in wall and "link_lost_exit" in wall:
        rep["link_lost_to_exit_event_s"] = round(wall["link_lost_exit"] - wall["link_lost"], 2)
    if "pose_lost" in wall and "link_lost" in wall:
        rep["pose_lost_to_link_lost_s"] = round(wall["link_lost"] - wall["pose_lost"], 2)
    ok = (rc == 3 and v.get("status") == "link_lost" and exit_s <= bound and "pose_lost" in names
          and "link_lost" in names and names.index("pose_lost") < names.index("link_lost")
          and "last seen" in (v.get("detail") or "") and res.summary.get("live") is False)
    _measured(case, ok, **rep)
    assert ok, (rep, res.describe())


def _disk_full_flight(tmp_path, free_after_s: float | None):
    with rig.small_tmpfs(tmp_path / "mnt", "8m") as mnt:
        with rig.Rig(tmp_path, SPEED, proxy=False, log_dir=mnt / "log") as r:
            fp = r.start_agent("square", SHORT)
            fp.wait_mission_time(4.0, timeout_s=40)
            filled = rig.fill_disk(mnt)
            t_full = rig.last_csv_time(mnt / "log" / "flight.csv") or math.nan
            if free_after_s is not None:  # flight.csv cannot show the time while the disk is full
                time.sleep(free_after_s / SPEED)
                os.unlink(mnt / "filler.bin")
            rc = fp.wait(60)
            time.sleep(0.3)
            r.sim.stop()
            res = r.result(rc)
            csvd = res.csv()
            lines = (mnt / "log" / "flight.csv").read_text(errors="replace").splitlines()
            n = len(lines[0].split(",")) if lines else 0
            res.extra["torn_csv_lines"] = sum(1 for ln in lines[1:] if len(ln.split(",")) != n)
    return res, csvd, filled, t_full


def test_disk_full_flight_goes_on(tmp_path):
    case = "disk_full"
    res, csvd, filled, _ = _disk_full_flight(tmp_path, None)
    out = res.output
    rep = {"rc": res.rc, "filled_bytes": filled, "csv_rows_on_disk": len(csvd.get("t_s", [])),
           # the agent's own account of the loss (log_write_failed's text names the file), not a crash
           "stdout_mentions_log_loss": "log_write_failed" in out or "flight.csv:" in out or "events.jsonl:" in out,
           "crashed": "agent crashed" in out or "Traceback" in out,
           "summary_on_disk_status": res.summary.get("status"),
           "summary_on_disk_live": res.summary.get("live"), "wall_s": round(res.wall_s, 1),
           "torn_csv_lines": res.extra.get("torn_csv_lines")}
    ok = res.rc == 0
    truth = res.truth
    if truth is not None and truth.rows:
        t_dis = truth.disarm_time(truth.arm_time() + 1.0)
        rep["vehicle_disarmed_on_ground"] = math.isfinite(t_dis) and truth.height_at(t_dis) < 0.1
        ok = ok and rep["vehicle_disarmed_on_ground"]
    # an event says what was lost: where the operator can still read it (the disk is full)
    ok = ok and rep["stdout_mentions_log_loss"] and not rep["crashed"]
    _measured(case, ok, **rep)
    assert ok, (rep, res.describe())


def test_disk_full_transient_is_reported_in_the_summary(tmp_path):
    case = "disk_full_transient"
    res, csvd, _, t_full = _disk_full_flight(tmp_path, 2.5)
    s = res.summary
    ev = [e for e in s.get("events", []) if e.get("event") == "log_write_failed"]
    c = s.get("counts", {})
    log = s.get("log", {})
    t = csvd.get("t_s", [])
    gaps = [round(b - a, 3) for a, b in zip(t, t[1:]) if b - a > 0.1]
    rep = {"rc": res.rc, "status": s.get("status"), "live": s.get("live"), "log": log,
           "rows": c.get("rows"), "rows_written": c.get("rows_written"), "rows_dropped": c.get("rows_dropped"),
           "csv_rows_on_disk": len(t), "csv_gaps_s": gaps, "event": ev[0]["detail"] if ev else None,
           "torn_csv_lines": res.extra.get("torn_csv_lines")}
    lost_rows = (c.get("rows", 0) - len(t))
    rep["rows_missing_from_csv"] = lost_rows
    ok = (res.rc == 0 and s.get("status") == "completed" and s.get("live") is False and bool(ev)
          and bool(log.get("error")) and lost_rows > 0
          and (c.get("rows_dropped", 0) > 0 or log.get("flush_failures", 0) > 0)
          and len(t) > 0 and t[-1] > (t_full or 0) + 1.0  # rows after the gap reach the disk again
          # the summary's account of the loss is the loss (a torn line may join two)
          and abs(log.get("rows_lost", -99) - lost_rows) <= 2)
    _measured(case, ok, **rep)
    assert ok, (rep, res.describe())


def test_cpu_starvation_of_the_agent(tmp_path):
    case = "cpu_starvation"
    if (os.cpu_count() or 1) < 2:
        pytest.skip("needs 2 cores: the simulator on one, the agent and the hog on the other")
    agent_cpu, sim_cpu = 1, 0
    with rig.Rig(tmp_path, SPEED, proxy=False) as r:
        rig.pin_process(r.sim.pid, {sim_cpu})
        with rig.cpu_hogs(agent_cpu, n=1) as hogs:
            c0 = [rig.cpu_seconds(h.pid) or 0.0 for h in hogs]
            assert all(os.sched_getaffinity(h.pid) == {agent_cpu} for h in hogs)
            t0 = time.monotonic()
            fp = r.start_agent("square", SHORT, cpus={agent_cpu})
            allowed = os.sched_getaffinity(fp.pid)
            rc = fp.wait(90)
            wall = time.monotonic() - t0
            hog_share = sum((rig.cpu_seconds(h.pid) or 0.0) - a for h, a in zip(hogs, c0)) / wall
        time.sleep(0.3)
        r.sim.stop()
        res = r.result(rc)
    c = res.summary.get("counts", {})
    tm = res.summary.get("timing") or {}
    rep = {"rc": rc, "verdict": res.verdict, "agent_cpus": sorted(allowed), "hog_cpu_share": round(hog_share, 2),
           "periods": c.get("periods"), "late_poses": c.get("late_poses"), "skipped_poses": c.get("skipped_poses"),
           "overruns": c.get("overruns"), "hold_periods": c.get("hold_periods"),
           "compute_p99_ms": round(tm.get("compute_p99_ms", math.nan), 2),
           "period_jitter_p99_ms": round(tm.get("period_jitter_p99_ms", math.nan), 2),
           "rmse": {k: round(res.summary["metrics"][k]["rmse"], 4) for k in "xyz"} if res.summary.get("metrics") else None}
    defined = res.verdict.get("status") in ("completed", "failsafe", "lost_control")
    # the hog ran on the agent's core (its share is lower when the machine is loaded anyway)
    ok = (allowed == {agent_cpu} and hog_share > 0.15 and defined and rc == rig.EXIT_CODES[res.verdict["status"]]
          and (c.get("late_poses", 0) + c.get("skipped_poses", 0)) > 0)
    truth = res.truth
    if truth is not None and truth.rows:
        t_dis = truth.disarm_time(truth.arm_time() + 1.0)
        rep["vehicle_disarmed_on_ground"] = math.isfinite(t_dis) and truth.height_at(t_dis) < 0.1
        ok = ok and rep["vehicle_disarmed_on_ground"]
    _measured(case, ok, **rep)
    assert ok, (rep, res.describe())
