"""Issue 12's acceptance on a real PX4 v1.15.4 SITL (SIH): every mission x controller x setpoint
kind flown with PX4 (re)started just before each command, plus `fqlsni check` and a flight
made impossible on purpose. Prints a markdown table (docs/px4_sitl.md) and writes JSON lines.

    python benchmarks/px4_acceptance.py --px4-out /work/px4out [--missions square,hover]
        [--controllers sni,pid] [--setpoints attitude] [--restart each|once] [--out FILE]
        [--check] [--impossible]

Needs the PX4 SITL scripts (../shared/px4-sitl: start.sh / stop.sh, or --px4-scripts DIR).
Each flight: `fqlsni fly MISSION --connect udpin://0.0.0.0:14540 --pose vehicle
--offboard-loss-land --controller C --setpoint S`; recorded: exit code, status, cause, wait for
readiness, RMSE x/y/z in PX4's own estimate, and the "Disarming denied" lines PX4's console
printed during the flight. One flight takes the PX4 boot (~37 s) plus the mission.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
URL = "udpin://0.0.0.0:14540"
MISSIONS = ("hover", "square", "figure8", "paper")
CONTROLLERS = ("fql-sni", "fuzzy-sni", "sni", "pid")
SETPOINTS = ("attitude", "rates")


class PX4:
    def __init__(self, out_dir: Path, scripts: Path):
        self.out, self.scripts = out_dir, scripts
        self.log = out_dir / "px4.log"

    def start(self, wait_ready: bool = False, params: dict | None = None) -> float:
        self.stop()
        env = dict(os.environ)
        if not wait_ready:
            env["NO_WAIT_READY"] = "1"
        t0 = time.monotonic()
        subprocess.run(["bash", str(self.scripts / "start.sh"), str(self.out)], env=env, check=True,
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        if params:
            set_params(params)
        return time.monotonic() - t0

    def stop(self) -> None:
        subprocess.run(["bash", str(self.scripts / "stop.sh"), str(self.out)], stdout=subprocess.DEVNULL,
                       stderr=subprocess.DEVNULL)

    def log_size(self) -> int:
        return self.log.stat().st_size if self.log.exists() else 0

    def log_since(self, offset: int) -> str:
        if not self.log.exists():
            return ""
        with open(self.log, "rb") as f:
            f.seek(offset)
            return f.read().decode(errors="replace")


def set_params(params: dict) -> None:
    """PARAM_SET over PX4's offboard link (then closed, so the agent can bind 14540)."""
    sys.path.insert(0, str(REPO))
    from sitl_bridge import connect

    with connect(URL, wait_heartbeat_s=30) as link:
        for name, value in params.items():
            link.get_param(name)  # learns the type (PX4's INT32 go bytewise)
            link.set_param(name, value)


def fly(mission: str, controller: str, setpoint: str, log_dir: Path, extra=()) -> dict:
    cmd = [sys.executable, "-m", "offboard.cli", "fly", mission, "--connect", URL, "--pose", "vehicle",
           "--offboard-loss-land", "--controller", controller, "--setpoint", setpoint, "--no-live",
           "--no-plots", "--log", str(log_dir), *extra]
    t0 = time.monotonic()
    p = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=400)
    out = {"exit": p.returncode, "wall_s": round(time.monotonic() - t0, 1)}
    try:
        s = json.loads((log_dir / "summary.json").read_text())
    except (OSError, ValueError):
        out["status"] = "no summary"
        out["stdout_tail"] = (p.stdout + p.stderr)[-800:]
        return out
    m = s.get("metrics") or {}
    v = s.get("verdict") or {}
    ready = [e for e in s.get("events", []) if e["event"] == "progress" and "ready to arm after" in e["detail"]]
    out.update(status=s["status"], cause=v.get("cause"), detail=v.get("detail"),
               rmse_x_m=(m.get("x") or {}).get("rmse"), rmse_y_m=(m.get("y") or {}).get("rmse"),
               rmse_z_m=(m.get("z") or {}).get("rmse"),
               bias_final_m_s2=(s.get("accel_bias_ned_m_s2") or {}).get("final"),
               ready_wait=ready[0]["detail"] if ready else "",
               hover=s.get("hover_thrust_norm"))
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--px4-out", required=True, type=Path)
    ap.add_argument("--px4-scripts", type=Path, default=REPO.parent / "shared" / "px4-sitl")
    ap.add_argument("--missions", default=",".join(MISSIONS))
    ap.add_argument("--controllers", default=",".join(CONTROLLERS))
    ap.add_argument("--setpoints", default=",".join(SETPOINTS))
    ap.add_argument("--restart", choices=("each", "once"), default="each")
    ap.add_argument("--check", action="store_true", help="also `fqlsni check` right after boot")
    ap.add_argument("--impossible", action="store_true",
                    help="also a square with SIH_T_MAX lowered below hover (must fail, non-zero exit)")
    ap.add_argument("--px4-param", action="append", default=[], metavar="NAME=VALUE",
                    help="set this PX4 parameter after each start (repeatable)")
    ap.add_argument("--settle", type=float, default=0.0,
                    help="seconds to wait after PX4 started before each flight (0: fly right after boot)")
    ap.add_argument("--extra", default="", help="extra fly options, space separated")
    ap.add_argument("--out", type=Path, default=Path(tempfile.gettempdir()) / "px4_acceptance.jsonl")
    a = ap.parse_args()
    px4 = PX4(a.px4_out.resolve(), a.px4_scripts.resolve())
    params = {k: float(v) for k, v in (x.split("=", 1) for x in a.px4_param)}
    logs = Path(tempfile.mkdtemp(prefix="px4acc-"))
    rows = []
    out = open(a.out, "a")

    def record(row):
        rows.append(row)
        out.write(json.dumps(row) + "\n")
        out.flush()
        print(json.dumps(row), flush=True)

    try:
        if a.check:
            px4.start()
            off = px4.log_size()
            t0 = time.monotonic()
            p = subprocess.run([sys.executable, "-m", "offboard.cli", "check", "--connect", URL, "--pose", "vehicle"],
                               cwd=REPO, capture_output=True, text=True, timeout=400)
            record({"case": "check", "exit": p.returncode, "wall_s": round(time.monotonic() - t0, 1),
                    "fail_lines": [x for x in p.stdout.splitlines() if "FAIL" in x][:10]})
            px4.log_since(off)
        first = True
        for mission in a.missions.split(","):
            for controller in a.controllers.split(","):
                for setpoint in a.setpoints.split(","):
                    if a.restart == "each" or first:
                        px4.start(params=params)
                        first = False
                        time.sleep(a.settle)
                    off = px4.log_size()
                    r = fly(mission, controller, setpoint, logs / f"{mission}-{controller}-{setpoint}",
                            a.extra.split())
                    console = px4.log_since(off)
                    flight_dir = logs / f"{mission}-{controller}-{setpoint}"
                    flight_dir.mkdir(parents=True, exist_ok=True)  # fly may have failed before making it
                    (flight_dir / "px4_console.log").write_text(console)
                    r.update(case="fly", mission=mission, controller=controller, setpoint=setpoint,
                             disarm_denied=console.count("Disarming denied"))
                    record(r)
        if a.impossible:
            px4.start(params={"SIH_T_MAX": 1.2})  # 4 x 1.2 N < the SIH quad's weight (1 kg)
            off = px4.log_size()
            r = fly("square", "sni", "attitude", logs / "impossible")
            r.update(case="impossible (SIH_T_MAX 1.2 N)", disarm_denied=px4.log_since(off).count("Disarming denied"))
            record(r)
    finally:
        px4.stop()
        out.close()
    print()
    print("| mission | controller | setpoint | exit | status | RMSE x / y / z (m) | Disarming denied |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        if r.get("case") == "fly" or r.get("case", "").startswith("impossible"):
            f = lambda v: "-" if v is None else f"{v:.3f}"  # noqa: E731
            print(f"| {r.get('mission', 'square')} | {r.get('controller', 'sni')} | {r.get('setpoint', 'attitude')} | "
                  f"{r['exit']} | {r.get('status')}{' [' + r['cause'] + ']' if r.get('cause') else ''} | "
                  f"{f(r.get('rmse_x_m'))} / {f(r.get('rmse_y_m'))} / {f(r.get('rmse_z_m'))} | {r.get('disarm_denied')} |")
    ok = all(r["exit"] == 0 and not r.get("disarm_denied") for r in rows if r.get("case") in ("fly", "check"))
    print(f"\nlogs in {logs}; JSON lines in {a.out}; all passed: {ok}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
