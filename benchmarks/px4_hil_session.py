"""PX4 v1.15.4 SITL on our physics (``fqlsni sim --px4``, docs/px4_hil.md): boot, ``fqlsni check``,
missions flown by the agent with ``--pose mocap``, the lockstep figures; optionally the speed PX4 and
we reach as fast as possible, and the same missions on the built-in firmware model for comparison.

    python benchmarks/px4_hil_session.py --px4-out /work/px4out --check --missions square paper --builtin
    python benchmarks/px4_hil_session.py --px4-out /work/px4out --max-speed-s 60 --missions

One PX4 session per run (hold the machine's PX4 lock: ``--lock FILE``). ``HilSession`` is also
what tests/test_px4_hil_sitl.py uses.
"""

from __future__ import annotations

import argparse
import fcntl
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
SCRIPTS = REPO.parent / "shared" / "px4-sitl"
URL = "udpin://0.0.0.0:14540"
POSE = "mocap:udpin://0.0.0.0:14560"
STATS_TAG = "FQLSNI_SIM_STATS"


@contextmanager
def px4_lock(path: str | None):
    """The machine's PX4 lock (flock), if a path is given."""
    if not path:
        yield
        return
    with open(path, "a") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


class HilSession:
    """Our simulator listening for PX4, then PX4 SITL (none_iris) connected to it."""

    def __init__(self, px4_out: str, sim_args: list[str], log_dir: Path) -> None:
        self.px4_out = str(px4_out)
        self.bin = Path(px4_out) / "PX4-Autopilot/build/px4_sitl_default/bin"
        self.sim_args = sim_args
        self.log_dir = log_dir
        self.sim: subprocess.Popen | None = None
        self.stats: dict | None = None
        self.t0 = 0.0

    def start(self) -> "HilSession":
        self.log_dir.mkdir(parents=True, exist_ok=True)
        cmd = [sys.executable, "-u", "-m", "simulator", "--px4", "tcp://127.0.0.1:4560", *self.sim_args]
        self.sim = subprocess.Popen(cmd, cwd=REPO, stdout=open(self.log_dir / "sim.out", "w"),
                                    stderr=open(self.log_dir / "sim.err", "w"), start_new_session=True)
        deadline = time.monotonic() + 30.0
        while "FQLSNI_SIM_READY" not in (self.log_dir / "sim.out").read_text():
            if self.sim.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"simulator did not come up:\n{(self.log_dir / 'sim.err').read_text()}")
            time.sleep(0.1)
        env = dict(os.environ, EXTERNAL_PHYSICS="1")
        subprocess.run(["bash", str(SCRIPTS / "start.sh"), self.px4_out], env=env, check=True, cwd=REPO,
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        self.t0 = time.monotonic()
        return self

    def px4(self, *args: str) -> str:
        """A command on the running PX4 (bin/px4-<cmd>), e.g. px4('commander', 'mode', 'auto:loiter')."""
        p = subprocess.run([str(self.bin / f"px4-{args[0]}"), *args[1:]], capture_output=True, text=True, timeout=20)
        return p.stdout + p.stderr

    def stop(self) -> dict:
        subprocess.run(["bash", str(SCRIPTS / "stop.sh"), self.px4_out], stdout=subprocess.DEVNULL,
                       stderr=subprocess.DEVNULL)
        if self.sim is not None and self.sim.poll() is None:
            self.sim.send_signal(signal.SIGINT)
            try:
                self.sim.wait(10)
            except subprocess.TimeoutExpired:
                self.sim.kill()
                self.sim.wait(5)
        for line in (self.log_dir / "sim.out").read_text().splitlines():
            if line.startswith(STATS_TAG):
                self.stats = json.loads(line[len(STATS_TAG):])
        try:
            (self.log_dir / "px4.log").write_text(Path(self.px4_out, "px4.log").read_text(errors="replace"))
        except OSError:
            pass
        return self.stats or {}

    def __enter__(self) -> "HilSession":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


def fqlsni(*args: str, timeout_s: float = 300.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "offboard.cli", *args], cwd=REPO, capture_output=True, text=True,
                          timeout=timeout_s)


def check(json_path: Path, speed: float = 1.0) -> tuple[int, list]:
    p = fqlsni("check", "--connect", URL, "--pose", POSE, "--wait-ready", "60", "--speed", repr(speed),
               "--json", str(json_path))
    try:
        return p.returncode, json.loads(json_path.read_text())
    except (OSError, ValueError):
        return p.returncode, []


def fly(mission: str, log_dir: Path, speed: float = 1.0, connect: bool = True, extra=()) -> dict:
    args = ["fly", mission, "--no-live", "--no-plots", "--log", str(log_dir), "--speed", repr(speed), *extra]
    if connect:
        args += ["--connect", URL, "--pose", POSE, "--offboard-loss-land"]
    p = fqlsni(*args)
    try:
        s = json.loads((log_dir / "summary.json").read_text())
    except (OSError, ValueError):
        s = {"status": f"no summary (exit {p.returncode})", "metrics": {}}
    s["exit"] = p.returncode
    return s


def rmse(s: dict) -> str:
    m = s.get("metrics") or {}
    return " / ".join(f"{m[c]['rmse']:.3f}" if c in m and m[c].get("rmse") is not None else "-" for c in "xyz")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--px4-out", default=os.environ.get("FQLSNI_PX4_SITL", "/work/px4out"))
    ap.add_argument("--missions", nargs="*", default=["square", "paper"])
    ap.add_argument("--speed", type=float, default=1.0, help="sim and agent speed factor")
    ap.add_argument("--gps", choices=("on", "none"), default="none")
    ap.add_argument("--wind", default="all")
    ap.add_argument("--uncertainty", type=float, default=0.15)
    ap.add_argument("--check", action="store_true", help="fqlsni check first")
    ap.add_argument("--builtin", action="store_true", help="also fly the missions on the built-in simulator")
    ap.add_argument("--max-speed-s", type=float, default=0.0,
                    help="first a separate session: PX4 on our physics as fast as possible for S wall seconds")
    ap.add_argument("--agent-arg", action="append", default=[], metavar="ARG",
                    help="extra `fqlsni fly` argument for every flight (repeatable), e.g. --agent-arg=--drag-per-s=0")
    ap.add_argument("--lock", default="/work/scratch/px4.lock" if Path("/work/scratch").is_dir() else None)
    ap.add_argument("--out", default=None, help="log directory (default: a temporary one)")
    a = ap.parse_args()
    out = Path(a.out or tempfile.mkdtemp(prefix="px4_hil_"))
    sim_args = ["--wind", a.wind, "--uncertainty", repr(a.uncertainty), "--px4-gps", a.gps]
    rows = []
    if a.max_speed_s > 0:
        with px4_lock(a.lock), HilSession(a.px4_out, [*sim_args, "--speed", "0"], out / "maxspeed") as s:
            time.sleep(a.max_speed_s)
        st = s.stats or {}
        print(f"as fast as possible: x{st.get('speed_achieved')} over {st.get('locked_wall_s')} s wall "
              f"({st.get('locked_sim_s')} s simulated, PX4 idle on the ground), lockstep "
              f"mismatch {st.get('lockstep', {}).get('time_mismatch_max_us')} us", flush=True)
    if a.check or a.missions:
        with px4_lock(a.lock), HilSession(a.px4_out, [*sim_args, "--speed", repr(a.speed)], out / "hil") as s:
            if a.check:
                rc, res = check(out / "check.json", a.speed)
                fails = [r["name"] for r in res if r.get("status") == "FAIL"]
                counts = {k: sum(r.get("status") == k for r in res) for k in ("PASS", "WARN", "FAIL", "N/A")}
                print(f"fqlsni check: exit {rc}, {counts}, FAIL: {fails or 'none'}", flush=True)
            for i, mission in enumerate(a.missions):
                if i:
                    s.px4("commander", "mode", "auto:loiter")  # the last flight leaves PX4 in OFFBOARD
                    time.sleep(2.0 / max(a.speed, 1.0))
                r = fly(mission, out / f"hil_{mission}", a.speed, extra=a.agent_arg)
                rows.append(("PX4 on our physics", mission, r))
                print(f"PX4 on our physics: {mission}: {r.get('status')} (exit {r['exit']}), RMSE x/y/z {rmse(r)} m",
                      flush=True)
        st = s.stats or {}
        ls = st.get("lockstep", {})
        print(f"lockstep: {ls.get('locked_steps')} of {ls.get('steps')} steps locked, controls time mismatch max "
              f"{ls.get('time_mismatch_max_us')} us, stale dropped {ls.get('stale_dropped')}, stalls "
              f"{ls.get('stalls_reported')}, longest PX4 wait {ls.get('px4_wait_max_s', 0):.3f} s, our longest gap "
              f"{ls.get('our_gap_max_s', 0):.3f} s; PX4 SYSTEM_TIME lag {st.get('px4_clock')}; speed x"
              f"{st.get('speed_achieved')} asked x{st.get('speed_asked')}", flush=True)
    if a.builtin:
        for mission in a.missions:
            r = fly(mission, out / f"builtin_{mission}", 3.0, connect=False,
                    extra=("--wind", a.wind, "--uncertainty", repr(a.uncertainty), *a.agent_arg))
            rows.append(("built-in firmware model", mission, r))
            print(f"built-in firmware model: {mission}: {r.get('status')} (exit {r['exit']}), RMSE x/y/z {rmse(r)} m",
                  flush=True)
    print(f"logs: {out}")
    print("\n| vehicle | mission | status | RMSE x / y / z (m) |\n|---|---|---|---|")
    for who, mission, r in rows:
        print(f"| {who} | {mission} | {r.get('status')} | {rmse(r)} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
