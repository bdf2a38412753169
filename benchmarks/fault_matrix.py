"""The fault matrix as a table: run tests/test_fault_matrix.py and tests/test_kill.py (real
flights through tests/fault_rig.py) with FQLSNI_FAULT_MATRIX_OUT set, then print the
markdown table of docs/reliability.md "Fault matrix (measured)": expected (the EXPECTED table
written first in tests/test_fault_matrix.py) against measured, per case.

    python benchmarks/fault_matrix.py                  (both files, ~2.5 min on 2 cores)
    python benchmarks/fault_matrix.py -k dropout       (a subset, pytest -k)
    python benchmarks/fault_matrix.py --from FILE      (render a saved JSON-lines file)
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def _f(v, nd=2, unit=""):
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.{nd}f}{unit}"
    return f"{v}{unit}"


def measured_text(case: str, m: dict) -> str:
    """The few numbers that show the reaction, per kind of case."""
    if case.startswith("pose_dropout") and "pose_lost_at_s" not in m:
        s = f"{m['hits']} frames dropped; {m['predicted_rows']} periods predicted, max age {_f(m['max_pose_age_ms'], 0)} ms"
        if m["hold"]:
            s += f"; hold at +{_f(m['hold_at_s'], 3)} s for {_f(m['hold_s'], 3)} s, restored"
        else:
            s += "; no hold"
        return s + ("; POSE LOST" if m["pose_lost"] else "") + f"; max x/y error {_f(m['max_xy_err_m'] * 100, 1)} cm"
    if case == "pose_dropout_2s":
        return (f"hold at +{_f(m['hold_at_s'], 3)} s, pose_lost at +{_f(m['pose_lost_at_s'], 3)} s, vehicle AUTO.LAND "
                f"at +{_f(m.get('vehicle_auto_land_at_s'), 3)} s, disarmed on the ground at "
                f"+{_f(m.get('vehicle_disarmed_at_s'))} s; {m['verdict'].get('status')} ({m['verdict'].get('cause')}), "
                f"exit {m['rc']}")
    if case.startswith("pose_latency"):
        s = (f"{m['hits']} frames delayed; {m['predicted_rows']} periods predicted, max age "
             f"{_f(m['max_pose_age_ms'], 0)} ms; ")
        s += (f"hold {_f(m['hold_s'], 3)} s" if m["hold"] else "no hold")
        return s + f"; max x/y error {_f(m['max_xy_err_m'] * 100, 1)} cm (clean {_f(m.get('baseline_xy_err_m', 0) * 100, 1)} cm)"
    if case == "pose_time_forward_0.2s":
        g = {k: v for k, v in m.get("gate", {}).items() if k != "acquiring"}
        return (f"rejected: gate {g}; {m['predicted_rows_0.3s']} periods predicted in 0.3 s; "
                f"{'hold' if m['hold'] else 'no hold'}; max x/y error {_f(m['max_xy_err_m'] * 100, 1)} cm")
    if case == "pose_time_forward_40ms":
        g = m.get("gate", {})
        return (f"accepted; then {m['real_poses_rejected_behind_it']} real poses rejected behind it "
                f"({g.get('time_backwards', 0)} time_backwards, {g.get('not_newer', 0)} not_newer) and "
                f"{g.get('position_jump', 0)} position_jump after it; {m['predicted_rows_0.3s']} periods predicted "
                f"in 0.3 s; {'hold ' + _f(m['hold_s'], 3) + ' s; ' if m['hold'] else ''}max x/y error "
                f"{_f(m['max_xy_err_m'] * 100, 1)} cm")
    if case.startswith("pose_time"):
        g = {k: v for k, v in m.get("gate", {}).items() if k != "acquiring"}
        return (f"{m['hits']} frames re-stamped; gate {g}; {'hold' if m['hold'] else 'no hold'}; "
                f"{m['rows']} periods flown in the window; max x/y error {_f(m['max_xy_err_m'] * 100, 1)} cm")
    if case == "link_loss_0.5s":
        return (f"{m['hits']} datagrams dropped; agent: {'link_lost' if m['link_lost'] else 'no link_lost'}; vehicle "
                f"modes {m.get('vehicle_modes')}, {'failsafe' if m.get('vehicle_failsafe') else 'no failsafe'}; "
                f"max x/y error {_f(m['max_xy_err_m'] * 100, 1)} cm")
    if case in ("link_loss_2s", "link_loss_5s"):
        s = (f"heartbeat gap {_f(m['heartbeat_gap_s'], 2)} s; vehicle failsafe {_f(m.get('vehicle_failsafe_after_last_setpoint_s'), 3)} s "
             f"after the last setpoint, modes {m.get('vehicle_modes')}, disarmed on the ground at "
             f"+{_f(m.get('vehicle_disarmed_at_s'))} s; agent: ")
        if m.get("link_lost_after_last_heartbeat_s") is not None:
            s += f"link_lost {_f(m['link_lost_after_last_heartbeat_s'], 3)} s after the last heartbeat"
        else:
            s += "no link_lost"
        if m.get("offboard_lost_at_s") is not None:
            s += f", offboard_lost at +{_f(m['offboard_lost_at_s'])} s"
        return s + f"; {m['verdict'].get('status')} ({m['verdict'].get('cause')}), exit {m['rc']}"
    if case == "simulator_killed":
        return (f"exit {m['rc']} {_f(m['exit_after_kill_s'])} s after the kill (bound {_f(m['bound_s'])} s; "
                f"link_lost -> exit event {_f(m.get('link_lost_to_exit_event_s'))} s); events "
                f"{' > '.join(e for e in m['events'] if e not in ('offboard_loss_action', 'armed'))}; detail "
                f"\"{m['verdict'].get('detail')}\"")
    if case == "disk_full":
        return (f"exit {m['rc']}; vehicle disarmed on the ground: {m.get('vehicle_disarmed_on_ground')}; "
                f"stdout names the loss: {m['stdout_mentions_log_loss']}; summary.json on disk: "
                f"{m['summary_on_disk_status']} (live {m['summary_on_disk_live']}); {m['csv_rows_on_disk']} rows on disk")
    if case == "disk_full_transient":
        return (f"exit {m['rc']}, {m['status']}; {m['rows_missing_from_csv']} rows missing from flight.csv "
                f"(gap {m['csv_gaps_s']} s); the summary counts rows_lost {m['log'].get('rows_lost')} "
                f"(rows on disk {m['log'].get('rows_on_disk')}), flush failures {m['log'].get('flush_failures')}; "
                f"event during the flight: \"{m['event']}\"")
    if case == "cpu_starvation":
        return (f"hog {_f(m['hog_cpu_share'] * 100, 0)} % of a core on the agent's; {m['late_poses']} late + "
                f"{m['skipped_poses']} skipped poses of {m['periods']} periods, {m['overruns']} overruns, compute "
                f"p99 {m['compute_p99_ms']} ms, jitter p99 {m['period_jitter_p99_ms']} ms; {m['verdict'].get('status')}"
                f"{' (' + m['verdict'].get('detail', '') + ')' if m['verdict'].get('detail') else ''}")
    return json.dumps(m)[:300]


def table(rows: list[dict]) -> str:
    from tests.test_fault_matrix import EXPECTED

    latest = {}
    for r in rows:
        latest[r["case"]] = r
    out = ["| case | fault injected | expected (written first) | measured | |", "|---|---|---|---|---|"]
    for name, c in EXPECTED.items():
        r = latest.get(name)
        meas = measured_text(name, r["measured"]) if r else "not run"
        ok = "-" if not r else ("ok" if r["ok"] else "**differs**")
        out.append(f"| {name} | {c.fault} | {c.expected} | {meas} | {ok} |")
    for name, r in latest.items():  # the kill tests and the shared flight
        if name in EXPECTED:
            continue
        m = r["measured"]
        out.append(f"| {name} | | {r['expected']} | {json.dumps(m)[:400]} | {'ok' if r['ok'] else '**differs**'} |")
    return "\n".join(out)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("-k", default=None, help="pytest -k expression")
    p.add_argument("--from", dest="src", default=None, help="render this JSON-lines file instead of running")
    p.add_argument("--save", default=None, help="keep the measured JSON lines here")
    a = p.parse_args(argv)
    if a.src:
        path = Path(a.src)
    else:
        path = Path(a.save) if a.save else Path(tempfile.mkstemp(suffix=".jsonl")[1])
        path.write_text("")
        cmd = [sys.executable, "-m", "pytest", "tests/test_fault_matrix.py", "tests/test_kill.py", "-q",
               "-p", "no:cacheprovider"] + (["-k", a.k] if a.k else [])
        subprocess.run(cmd, cwd=REPO, env=dict(os.environ, FQLSNI_FAULT_MATRIX_OUT=str(path)))
    rows = [json.loads(x) for x in path.read_text().splitlines() if x.strip()]
    print(table(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
