"""The agent SIGKILLed mid-flight (issue 11): judged from the simulator's truth log, not from
what anyone reported.

EXPECTED (written first):
* COM_OBL_RC_ACT = 4 (Land): the vehicle's offboard failsafe fires COM_OF_LOSS_T (1 s) after
  the last setpoint it accepted, within one agent period (10 ms; the vehicle checks every
  4 ms step); the vehicle switches to AUTO.LAND, lands and disarms (COM_DISARM_LAND 2 s).
  flight.csv loses at most its last 0.1 s (its last row's pose time against the truth log's
  last setpoint time); summary.json is the agent's last periodic rewrite (live, flying, the
  periods counted), not the start stub.
* COM_OBL_RC_ACT = 0 (Position) on a vision-only vehicle: the agent refuses to arm (status
  refused, exit 6) and the vehicle never arms; `--offboard-loss-land` sets Land first (the
  vehicle logs the change with the agent as sender), and then a SIGKILL ends in a landing.
* COM_OBL_RC_ACT = 0 with `--allow-unsafe-offboard-loss`: the agent arms (and says so); its
  SIGKILL then leaves the vehicle armed and airborne in a manual mode (the landing check
  above would fail: the negative control of this file).
"""

from __future__ import annotations

import math
import signal
import time

import pytest

from tests import fault_rig as rig

COM_OF_LOSS_T = 1.0
AGENT_PERIOD_S = 0.01
CSV_LOSS_MAX_S = 0.1


def _truth(r: rig.Rig) -> rig.Truth:
    t = r.truth()
    if t is None or not t.rows:
        pytest.skip("the simulator has no truth log (SimConfig.truth_log) in this tree")
    return t


def _kill_mid_flight(tmp_path, speed: float, sim_params: dict, args: list[str], kill_at_s: float,
                     watch_s: float):
    """Fly square, SIGKILL the agent at mission time kill_at_s, let the simulator run watch_s
    vehicle seconds more; returns (rig, truth, wall time of the kill, flight dir)."""
    with rig.Rig(tmp_path, speed, proxy=False, sim_params=sim_params) as r:
        fp = r.start_agent("square", ["--track-scale", "0.3", *args])
        fp.wait_mission_time(kill_at_s, timeout_s=40)
        fp.kill(signal.SIGKILL)
        fp.wait(5)
        summary = fp.summary()
        csv_last = rig.last_csv_time(fp.log_dir / "flight.csv", "t_s")
        events = fp.events()
        deadline = time.monotonic() + watch_s / speed + 10.0
        t_kill_vt = math.nan
        while time.monotonic() < deadline:  # until the vehicle has disarmed, or watch_s passed
            truth = r.truth()
            if truth is not None and truth.rows:
                if math.isnan(t_kill_vt):
                    t_kill_vt = truth.column("t_s")[-1]
                t_end = truth.column("t_s")[-1]
                if t_end - t_kill_vt >= watch_s or (truth.rows["armed"] and not rig._truthy(truth.rows["armed"][-1])):
                    break
            time.sleep(0.1)
        time.sleep(0.2)
        r.sim.stop()
        truth = _truth(r)
    return truth, summary, csv_last, events


def _rep_common(truth: rig.Truth, summary: dict, csv_last: float | None) -> dict:
    fs = truth.first("failsafe")
    last_sp = truth.last_setpoint_t(before_t=fs["t_s"]) if fs else math.nan
    return {"fs": fs, "last_sp": last_sp,
            "failsafe_after_last_setpoint_s": round(fs["t_s"] - last_sp, 4) if fs else None,
            "csv_loss_s": round(last_sp - csv_last, 4) if csv_last is not None and math.isfinite(last_sp) else None,
            "summary": {k: summary.get(k) for k in ("status", "live", "phase", "flight_s")}
            | {"periods": summary.get("counts", {}).get("periods")}}


@pytest.mark.parametrize("how", ["vehicle_param", "offboard_loss_land"])
def test_agent_sigkill_ends_in_a_landing(tmp_path, how):
    """Speed 1 for the vehicle_param case: the log-loss bound (0.1 s) and COM_OF_LOSS_T are
    real seconds; the --offboard-loss-land case flies at 3x."""
    speed = 1.0 if how == "vehicle_param" else 3.0
    sim_params = {"COM_OBL_RC_ACT": 4} if how == "vehicle_param" else {"COM_OBL_RC_ACT": 0}
    args = [] if how == "vehicle_param" else ["--offboard-loss-land"]
    truth, summary, csv_last, events = _kill_mid_flight(tmp_path, speed, sim_params, args, 3.6, 12.0)
    rep = _rep_common(truth, summary, csv_last)
    fs = rep.pop("fs")
    rep.pop("last_sp")
    names = [e["event"] for e in events]
    t_dis = truth.disarm_time(fs["t_s"]) if fs else math.nan
    modes = truth.modes_between(fs["t_s"] if fs else math.inf, t_dis if math.isfinite(t_dis) else math.inf)
    rep.update(speed=speed, modes_after_failsafe=modes,
               height_at_failsafe_m=round(truth.height_at(fs["t_s"]), 2) if fs else None,
               landed_disarmed_after_failsafe_s=round(t_dis - fs["t_s"], 2) if fs and math.isfinite(t_dis) else None)
    if how == "offboard_loss_land":
        p = truth.first("param", detail="COM_OBL_RC_ACT")
        rep["param_change"] = p and {"detail": p["detail"], "sender": p.get("sender")}
        rep["agent_event"] = next((e["detail"] for e in events if e["event"] == "param_set"), None)
    rig.record(f"agent_sigkill[{how}]", "failsafe at COM_OF_LOSS_T (+1 period) after the last setpoint, "
               "AUTO.LAND, landed and disarmed; flight.csv loses <= 0.1 s; summary.json live, not the stub",
               True, rep)
    assert fs is not None, ("no offboard failsafe in the truth log", truth.events)
    assert "armed" in names, names
    assert COM_OF_LOSS_T - 1e-3 <= rep["failsafe_after_last_setpoint_s"] <= COM_OF_LOSS_T + AGENT_PERIOD_S, rep
    assert modes[:1] == ["AUTO.LAND"] or "AUTO.LAND" in modes, rep  # COM_OBL_RC_ACT 4: Land
    assert rep["height_at_failsafe_m"] > 0.5, rep  # it was flying when the agent died
    assert math.isfinite(t_dis) and truth.height_at(t_dis) < 0.1, rep  # landed, then disarmed
    assert rep["landed_disarmed_after_failsafe_s"] < 10.0, rep
    if speed == 1.0:
        assert rep["csv_loss_s"] is not None and 0.0 <= rep["csv_loss_s"] <= CSV_LOSS_MAX_S, rep
    else:  # at 3x the 50 ms wall flush interval is 0.15 s of flight: bound it in wall time
        assert rep["csv_loss_s"] is not None and 0.0 <= rep["csv_loss_s"] / speed <= CSV_LOSS_MAX_S, rep
    s = rep["summary"]
    assert s["status"] == "running" and s["live"] is True and s["phase"] == "flying", s  # not the stub
    # summary.json is rewritten every second of wall time: at 3x it may be 3 s of flight old
    assert s["periods"] and s["periods"] > 100 and s["flight_s"] > 3.6 - 1.0 * speed - 0.1, s
    if how == "offboard_loss_land":
        assert rep["param_change"] and "-> 4" in rep["param_change"]["detail"], rep
        assert rep["param_change"]["sender"] and rep["param_change"]["sender"][0] == 245, rep  # the agent
        assert rep["agent_event"] and "COM_OBL_RC_ACT = 4" in rep["agent_event"], rep


def test_unsafe_offboard_loss_action_refuses_to_arm(tmp_path):
    with rig.Rig(tmp_path, 3.0, proxy=False, sim_params={"COM_OBL_RC_ACT": 0}) as r:
        fp = r.start_agent("square", ["--track-scale", "0.3"])
        rc = fp.wait(40)
        time.sleep(0.2)
        r.sim.stop()
        res = r.result(rc)
        truth = _truth(r)
    v = res.verdict
    rig.record("unsafe_offboard_loss_refused", "COM_OBL_RC_ACT = 0: refused (exit 6), never armed", True,
               {"rc": rc, "verdict": v, "vehicle_armed_ever": math.isfinite(truth.arm_time())})
    assert rc == 6 and res.status == "refused" and v.get("exit_code") == 6, res.describe()
    assert "COM_OBL_RC_ACT" in (v.get("detail") or "") and "--offboard-loss-land" in v["detail"], v
    assert "armed" not in res.names() and not truth.of("arming"), truth.events
    assert math.isnan(truth.arm_time())


def test_allow_unsafe_offboard_loss_arms_and_a_kill_is_left_to_position_mode(tmp_path):
    """The negative control: with Position as the offboard-loss action the agent arms only with
    --allow-unsafe-offboard-loss, and after it dies nothing asks for AUTO.LAND: the vehicle is
    left to POSCTL, which holds for a pilot on sticks. Without sticks PX4 SITL (and our
    simulator, as PX4) lets it sink in POSCTL: measured on PX4 v1.15.4, docs/simulator.md."""
    truth, _, _, events = _kill_mid_flight(
        tmp_path, 3.0, {"COM_OBL_RC_ACT": 0}, ["--allow-unsafe-offboard-loss"], 3.6, 7.0)
    names = [e["event"] for e in events]
    fs = truth.first("failsafe")
    t_end = truth.column("t_s")[-1]
    modes = truth.modes_between(fs["t_s"], t_end) if fs else []
    rep = {"modes_after_failsafe": modes, "watched_s": round(t_end - fs["t_s"], 2) if fs else None,
           "armed_at_end": truth.armed_at(t_end), "height_at_end_m": round(truth.height_at(t_end), 2),
           "auto_land": "AUTO.LAND" in modes, "agent_warned": "offboard_loss_unsafe" in names}
    rig.record("unsafe_offboard_loss_allowed_then_killed",
               "arms with a warning; after the kill the vehicle is left to POSCTL, no AUTO.LAND", True, rep)
    assert "offboard_loss_unsafe" in names and "armed" in names, names
    assert fs is not None, truth.events
    assert modes[:1] == ["POSCTL"] and not rep["auto_land"], rep
