"""Fuzz the MAVLink receive paths: at least 1,000,000 random and mutated datagrams (default)
into the simulator's receive entry, the agent's ATT_POS_MOCAP decoder and mocap pose source,
and the agent's Link parser; then a live simulator process over real UDP, and ``fqlsni fly
square`` against that same, still running simulator.

    pip install -e '.[fuzz]'                       # atheris + coverage
    nice -n 19 python benchmarks/fuzz_mavlink.py   # 1e6 frames, ~10 min on one core
    python benchmarks/fuzz_mavlink.py --frames 20000 --engine plain --no-fly   # quick look

Engines: ``atheris`` (default when installed): libFuzzer's coverage-guided loop over the
bytecode-instrumented project modules, pymavlink's parser and tomllib, with a custom mutator
that mixes libFuzzer's byte mutations, the same mutations with the MAVLink CRCs (and
signatures) recomputed, and the harness's structure-aware frame operators; one worker process
per target. ``plain``: the harness's seeded mutation loop (what the test suite's smoke runs).

Each target's share of ``--frames``: SHARES below. For every target the script prints inputs,
inputs/s, findings by kind (crash = uncaught exception, hang = > 1 s for one input,
violation, swallowed, divergence), libFuzzer's edge coverage (seeds -> end) and the line
coverage of the target's modules from replaying the final corpus under coverage.py (seeds
alone -> seeds + what the fuzzer kept). Reproducers of findings are written to ``--out``.
Exit code 0 when there are no crashes and no hangs and ``square`` completed (the acceptance
criteria); violations, swallowed exceptions and divergences are listed as bugs too.
See docs/fuzzing.md.
"""

from __future__ import annotations

import argparse
import json
import mmap
import os
import random
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import fuzz_harness as H  # noqa: E402

# share of --frames per target; "udp_sim" is the live simulator process over real UDP
SHARES = {"sim": 0.18, "sim_signed": 0.10, "link": 0.12, "link_signed": 0.08, "mocap_decode": 0.14,
          "mocap_source": 0.16, "mocap_stream": 0.06, "udp_sim": 0.16}
# modules instrumented for atheris' coverage feedback (the receive paths and what they call)
INSTRUMENT = ["simulator", "sitl_bridge", "offboard.agent.fast_mavlink", "offboard.agent.pose_sources",
              "offboard.agent.pose_gate", "offboard.mission", "offboard.scenario", "pymavlink.dialects",
              "tomllib"]
NOT_INSTRUMENTED = ["simulator._dynamics", "simulator.plant", "sitl_bridge.gc_pacer"]  # numba-compiled
HARD_TIMEOUT_S = 20  # libFuzzer's own -timeout: an input stuck in C code (the soft watchdog cannot interrupt)
MAX_LEN = {"frames": 2048, "toml": 16384}


def have_atheris() -> bool:
    try:
        import atheris  # noqa: F401
        return True
    except ImportError:
        return False


# ============================================================================ worker (one target)
def worker(args) -> int:
    """One target in this process: atheris or plain; writes result.json into --workdir."""
    wdir = Path(args.workdir)
    corpus = wdir / "corpus"
    corpus.mkdir(parents=True, exist_ok=True)
    if args.engine == "atheris":
        import atheris
        with atheris.instrument_imports(include=INSTRUMENT, exclude=NOT_INSTRUMENTED):
            target = H.make_target(args.worker)
    else:
        target = H.make_target(args.worker)
    seeds = target.seeds()
    seed_dir = wdir / "seeds"
    seed_dir.mkdir(exist_ok=True)
    for i, s in enumerate(seeds):
        (seed_dir / f"seed-{i:04d}").write_bytes(s)
        (corpus / f"seed-{i:04d}").write_bytes(s)
    rec = H.Recorder(target.name, Path(args.out))
    wd = H.Watchdog()
    mut = H.Mutator(target, args.seed)
    kind = "toml" if isinstance(target, H.TomlTarget) else "frames"
    max_len = MAX_LEN[kind]
    # the input being run, for the parent when this process is killed (a hard hang)
    cur = open(wdir / "current.bin", "w+b")
    cur.truncate(4 + max(max_len, 65536))
    mm = mmap.mmap(cur.fileno(), 0)
    state = {"n": 0, "t0": time.monotonic(), "slowest": 0.0}

    def finish() -> None:
        wall = time.monotonic() - state["t0"]
        wd.close()
        after, err = {}, ""
        try:
            after = target.after()
        except Exception as exc:  # noqa: BLE001
            rec.record("violation" if isinstance(exc, H.ContractViolation) else "crash", b"", exc,
                       key=f"post-run check: {exc}"[:120])
            err = repr(exc)
        res = {"target": target.name, "engine": args.engine, "inputs": state["n"], "wall_s": wall,
               "rate": state["n"] / wall if wall > 0 else 0.0, "slowest_s": state["slowest"],
               "after": after, "after_error": err,
               "findings": [vars(f) for f in rec.findings.values()]}
        (wdir / "result.json").write_text(json.dumps(res, indent=1, default=str))
        try:
            target.close()
        except Exception:  # noqa: BLE001
            pass

    def one(data: bytes) -> None:
        n = len(data)
        mm[0:4] = n.to_bytes(4, "little")
        mm[4:4 + n] = data
        state["slowest"] = max(state["slowest"], H.run_one(target, data, rec, wd))
        state["n"] += 1
        if state["n"] % 5000 == 0:
            (wdir / "progress").write_text(str(state["n"]))

    if args.engine == "plain":
        for data in mut.inputs(args.runs):
            before = len(rec.findings)
            one(data)
            if len(rec.findings) > before:
                mut.pool.append(data)
        finish()
        return 0

    import atheris

    def test_one_input(data: bytes) -> None:
        one(data)
        if state["n"] >= args.runs:
            finish()
            sys.stdout.flush()
            sys.stderr.write(f"FUZZ_DONE {state['n']}\n")
            sys.stderr.flush()
            os._exit(0)

    def custom_mutator(data: bytes, max_size: int, seed: int) -> bytes:
        rng = random.Random(seed)
        r = rng.random()
        if r < 0.4:
            return atheris.Mutate(data, max_size)
        if r < 0.6 and kind == "frames":
            return H.fix_frames(atheris.Mutate(data, max_size))[:max_size]
        return mut.mutate(data, rng, max_size)[:max_size]

    argv = [sys.argv[0], str(corpus), f"-max_len={max_len}", f"-timeout={HARD_TIMEOUT_S}",
            f"-seed={args.seed + 1}", f"-artifact_prefix={wdir}/", "-print_final_stats=0",
            "-rss_limit_mb=3072", f"-runs={args.runs * 4}"]
    if kind == "toml":
        dict_path = wdir / "toml.dict"
        dict_path.write_text(toml_dictionary(target))
        argv.append(f"-dict={dict_path}")
    state["t0"] = time.monotonic()
    atheris.Setup(argv, test_one_input, custom_mutator=custom_mutator)
    atheris.Fuzz()
    finish()  # libFuzzer ran out of -runs first (it counts its own re-runs too)
    return 0


def toml_dictionary(target) -> str:
    """libFuzzer dictionary: every key and string value of the shipped files, TOML syntax."""
    words = set()
    for v in target.vocab():
        if isinstance(v, str) and v and len(v) < 40:
            words.add(v)
    words |= {"[", "]", "[[", "]]", "=", "\"", "{", "}", ",", "true", "false", "nan", "inf", "-inf", "1e400",
              "[[phase]]", "[mission]", "[limits]", "[authority]", "[scenario]", "[reference.z]",
              "[disturbance.wind]", "[disturbance.gust]", "[disturbance.dryden]"}

    def esc(w: str) -> str:
        return "".join(c if 0x20 <= ord(c) < 0x7F and c not in '"\\' else f"\\x{ord(c):02x}" for c in w)
    return "\n".join(f'"{esc(w)}"' for w in sorted(words)) + "\n"


# ============================================================================ replay / coverage
def replay(args) -> int:
    """Run the files of --replay DIR through a target (no atheris) under coverage.py; print JSON
    with line coverage of the target's modules and the findings (reproducer check)."""
    files = sorted(p for d in args.replay for p in Path(d).iterdir() if p.is_file())
    cov = None
    try:
        import coverage
        cov = coverage.Coverage(data_file=None, include=[str(H.ROOT / "*")])
        cov.start()
    except ImportError:
        pass
    target = H.make_target(args.worker)
    rec = H.Recorder(target.name, None)
    for f in files:
        H.run_one(target, f.read_bytes(), rec, None)
    out = {"files": len(files), "findings": [vars(x) for x in rec.findings.values()], "coverage": {}}
    if cov is not None:
        cov.stop()
        tot_s = tot_m = 0
        for mod in target.modules:
            path = str(H.ROOT / mod)
            try:
                _, stmts, _, missing, _ = cov.analysis2(path)
            except Exception:  # noqa: BLE001 - not measured (module renamed / not imported)
                continue
            out["coverage"][mod] = [len(stmts) - len(missing), len(stmts)]
            tot_s += len(stmts)
            tot_m += len(missing)
        out["coverage"]["total"] = [tot_s - tot_m, tot_s]
    target.close()
    print("REPLAY_JSON " + json.dumps(out, default=str))
    return 0


def _replay_cov(target: str, dirs: list[Path]) -> dict:
    p = subprocess.run([sys.executable, __file__, "--worker", target, "--replay", *map(str, dirs)],
                       capture_output=True, text=True, timeout=1800)
    for line in p.stdout.splitlines():
        if line.startswith("REPLAY_JSON "):
            return json.loads(line[len("REPLAY_JSON "):])
    return {"error": (p.stderr or p.stdout)[-800:]}


# ============================================================================ parent
_COV_RE = re.compile(r"cov: (\d+) ft: (\d+) corp: (\d+)")


def run_target(name: str, runs: int, engine: str, base: Path, out: Path, seed: int, coverage: bool,
               log=print) -> dict:
    """One worker process for one target, then (atheris) the coverage replay."""
    wdir = base / name
    wdir.mkdir(parents=True, exist_ok=True)
    cmd = [sys.executable, __file__, "--worker", name, "--runs", str(runs), "--engine", engine,
           "--workdir", str(wdir), "--out", str(out), "--seed", str(seed)]
    t0 = time.monotonic()
    with open(wdir / "worker.log", "w") as logf:
        proc = subprocess.Popen(cmd, stdout=logf, stderr=subprocess.STDOUT)
        # generous: the worker's own time limits (soft 1 s per input, libFuzzer's 20 s) end it first
        try:
            rc = proc.wait(timeout=max(600.0, runs / 200.0))
        except subprocess.TimeoutExpired:
            proc.kill()
            rc = proc.wait()
    wall = time.monotonic() - t0
    text = (wdir / "worker.log").read_text(errors="replace")
    res_path = wdir / "result.json"
    if res_path.exists():
        res = json.loads(res_path.read_text())
    else:  # the worker died: libFuzzer's crash/timeout artifact or the input it was on
        res = {"target": name, "engine": engine, "inputs": 0, "wall_s": wall, "rate": 0.0, "findings": [],
               "after": {}}
        art = sorted(wdir.glob("crash-*")) + sorted(wdir.glob("timeout-*")) + sorted(wdir.glob("oom-*"))
        cur = wdir / "current.bin"
        repro = str(art[0]) if art else ""
        if not art and cur.exists():
            raw = cur.read_bytes()
            n = int.from_bytes(raw[:4], "little")
            p = out / f"{name}-worker-died-input.bin"
            out.mkdir(parents=True, exist_ok=True)
            p.write_bytes(raw[4:4 + n])
            repro = str(p)
        kind = "hang" if "timeout" in repro or "ALARM" in text else "crash"
        res["findings"].append({"kind": kind, "target": name, "key": f"worker exited {rc}",
                                "message": text[-1500:], "reproducer": repro, "count": 1, "trace": ""})
    res["worker_rc"] = rc
    covs = _COV_RE.findall(text)
    if covs:
        inited = re.search(r"INITED cov: (\d+) ft: (\d+)", text)
        res["libfuzzer"] = {"edges_seeds": int(inited.group(1)) if inited else None,
                            "features_seeds": int(inited.group(2)) if inited else None,
                            "edges": int(covs[-1][0]), "features": int(covs[-1][1]), "corpus": int(covs[-1][2])}
    if coverage:
        seeds_cov = _replay_cov(name, [wdir / "seeds"])
        final = _replay_cov(name, [wdir / "corpus"])
        res["line_coverage"] = {"seeds": seeds_cov.get("coverage"), "final": final.get("coverage"),
                                "corpus_files": final.get("files")}
        # every finding must reproduce from its file alone (no state from earlier inputs)...
        res["replayed_findings"] = final.get("findings", [])
    log(summary_line(res))
    return res


def summary_line(res: dict) -> str:
    k = {}
    for f in res.get("findings", []):
        k[f["kind"]] = k.get(f["kind"], 0) + f["count"]
    lf = res.get("libfuzzer") or {}
    lc = (res.get("line_coverage") or {})
    cov = ""
    if lf:
        cov += f" edges {lf.get('edges_seeds')}->{lf.get('edges')}"
    if lc.get("final") and "total" in lc["final"]:
        a = lc["seeds"]["total"] if lc.get("seeds") and "total" in lc["seeds"] else None
        b = lc["final"]["total"]
        cov += f" lines {(100 * a[0] / a[1]) if a and a[1] else 0:.1f}%->{100 * b[0] / max(b[1], 1):.1f}%"
    return (f"{res['target']:13s} {res['inputs']:>9,d} inputs {res['wall_s']:7.1f} s {res['rate']:8.0f}/s"
            f"  crash {k.get('crash', 0)} hang {k.get('hang', 0)} violation {k.get('violation', 0)}"
            f" swallowed {k.get('swallowed', 0)} divergence {k.get('divergence', 0)}{cov}")


# ---------------------------------------------------------------------------- live simulator
# Frames the UDP phase does not send when their CRC is valid: they are commands the vehicle
# obeys (arm, mode, parameters, setpoints, vision fused by its EKF, signing set-up). From the
# pinned client address they would legitimately change the vehicle that `square` then flies
# (unsigned, PX4 obeys them too: docs/security.md); they are fuzzed in-process (target "sim").
WITHHELD = {"COMMAND_LONG", "COMMAND_INT", "PARAM_SET", "SET_ATTITUDE_TARGET", "SET_POSITION_TARGET_LOCAL_NED",
            "VISION_POSITION_ESTIMATE", "ODOMETRY", "SETUP_SIGNING", "SET_MODE", "PARAM_EXT_SET"}


def udp_phase(n: int, seed: int, base: Path, fly: bool, speed: float = 3.0, rate_hz: float = 4000.0,
              log=print) -> dict:
    """n datagrams into a live simulator process (its offboard UDP port, from the address the
    agent then uses), then `fqlsni fly square` against that same process."""
    import socket

    from simulator.launch import FaultConfig, SimConfig, free_udp_port, start_simulator

    M = H._mav()
    cfg = SimConfig(speed=speed, offboard_port=free_udp_port(), vehicle_port=free_udp_port(), gcs_port=0,
                    pose_port=free_udp_port(), faults=FaultConfig(param_overrides={"COM_OBL_RC_ACT": 4}))
    gen = H.Mutator(H.FrameTarget(), seed)
    check = M.MAVLink(None, 1, 1)
    res = {"target": "udp_sim", "engine": "plain", "inputs": 0, "withheld": 0, "findings": []}
    t0 = time.monotonic()
    with start_simulator(cfg) as sim:
        # the fuzzer speaks from the agent's own address: the simulator latches its first client
        # (as PX4 does) and must keep serving that address after the flood
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind((cfg.host, cfg.offboard_port))
        sock.setblocking(False)
        dest = sim.vehicle_address
        sent = withheld = 0
        t_send = time.monotonic()
        for data in gen.inputs(n * 3):
            if sent >= n:
                break
            check.buf, check.buf_index, check.expected_length = bytearray(), 0, 8
            check.robust_parsing = True
            try:
                types = {m.get_type() for m in check.parse_buffer(data) or []}
            except Exception:  # noqa: BLE001
                types = set()
            if types & WITHHELD:
                withheld += 1
                continue
            try:
                sock.sendto(data, dest)
            except OSError:
                pass
            sent += 1
            if sent % 256 == 0:
                while True:
                    try:
                        sock.recv(65535)
                    except (BlockingIOError, InterruptedError):
                        break
                ahead = sent / rate_hz - (time.monotonic() - t_send)
                if ahead > 0:
                    time.sleep(ahead)
                if sent % 8192 == 0 and not sim.alive():
                    break
        time.sleep(0.5)
        sock.close()
        res.update(inputs=sent, withheld=withheld, send_wall_s=time.monotonic() - t_send)
        alive = sim.alive()
        res["alive_after_fuzz"] = alive
        if not alive:
            res["findings"].append({"kind": "crash", "target": "udp_sim", "key": "simulator process died",
                                    "message": sim.log_tail(), "reproducer": "", "count": 1})
        if fly and alive:
            logdir = base / "fly_square"
            cmd = [sys.executable, "-m", "offboard.cli", "fly", "square", "--connect", sim.offboard_url,
                   "--pose", f"mocap:{sim.pose_url}", "--speed", f"{speed:g}", "--no-live", "--no-plots",
                   "--log", str(logdir)]
            tf = time.monotonic()
            p = subprocess.run(cmd, capture_output=True, text=True, timeout=300,
                               env=dict(os.environ, MPLBACKEND="Agg"))
            summ = {}
            try:
                summ = json.loads((logdir / "summary.json").read_text())
            except (OSError, ValueError):
                pass
            status = summ.get("status", "no summary")
            res["fly"] = {"cmd": " ".join(cmd[1:]), "rc": p.returncode, "status": status,
                          "wall_s": time.monotonic() - tf,
                          "rmse": {k: v.get("rmse") for k, v in summ.get("metrics", {}).items()},
                          "tail": (p.stdout + p.stderr)[-1500:] if status != "completed" else ""}
        res["sim_log_dropped"] = [ln for ln in sim.log_tail(400).splitlines() if "dropped" in ln][:20]
        sim.stop()
        res["sim_stats"] = sim.stats
        res["sim_rc"] = sim.returncode
    res["wall_s"] = time.monotonic() - t0
    res["rate"] = res["inputs"] / res["send_wall_s"] if res.get("send_wall_s") else 0.0
    for ln in res["sim_log_dropped"]:
        res["findings"].append({"kind": "swallowed", "target": "udp_sim", "key": ln[:120], "message": ln,
                                "reproducer": "", "count": 1})
    fl = res.get("fly", {})
    log(summary_line(res) + (f"  withheld {withheld}; fly square: {fl.get('status')} (rc {fl.get('rc')}, "
                             f"{fl.get('wall_s', 0):.0f} s)" if fly else f"  withheld {withheld}"))
    return res


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=float, default=1e6, help="datagrams in total over the targets (default 1e6)")
    ap.add_argument("--engine", choices=("atheris", "plain"), default=None,
                    help="default: atheris if installed, else plain")
    ap.add_argument("--targets", default=",".join(SHARES), help=f"comma list of {', '.join(SHARES)}")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=None, help="reproducers and the JSON report (default: a temp dir)")
    ap.add_argument("--json", default=None, help="write the report here")
    ap.add_argument("--no-fly", action="store_true", help="skip `fly square` after the UDP phase")
    ap.add_argument("--no-coverage", action="store_true", help="skip the coverage replay")
    # internal
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    ap.add_argument("--runs", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--workdir", help=argparse.SUPPRESS)
    ap.add_argument("--replay", nargs="+", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.replay:
        return replay(args)
    if args.worker:
        return worker(args)
    engine = args.engine or ("atheris" if have_atheris() else "plain")
    if engine == "atheris" and not have_atheris():
        print("atheris is not installed: pip install -e '.[fuzz]' (or --engine plain)", file=sys.stderr)
        return 2
    out = Path(args.out or tempfile.mkdtemp(prefix="fqlsni-fuzz-"))
    out.mkdir(parents=True, exist_ok=True)
    base = out / "work"
    names = [t for t in args.targets.split(",") if t]
    share = sum(SHARES[t] for t in names)
    total = int(args.frames)
    print(f"fuzz_mavlink: {total:,d} datagrams, engine {engine}, targets {', '.join(names)}; output {out}")
    t0 = time.monotonic()
    results = []
    for t in names:
        n = max(1, int(round(total * SHARES[t] / share)))
        if t == "udp_sim":
            results.append(udp_phase(n, args.seed, base, fly=not args.no_fly))
        else:
            results.append(run_target(t, n, engine, base, out, args.seed, not args.no_coverage))
    wall = time.monotonic() - t0
    report = summarise(results, wall, engine)
    (Path(args.json) if args.json else out / "report.json").write_text(json.dumps(report, indent=1, default=str))
    print(report_text(report))
    return 0 if report["ok"] else 1


def summarise(results: list[dict], wall: float, engine: str) -> dict:
    kinds = {}
    for r in results:
        for f in r.get("findings", []):
            kinds[f["kind"]] = kinds.get(f["kind"], 0) + f["count"]
    inputs = sum(r["inputs"] for r in results)
    fly = [r["fly"] for r in results if "fly" in r]
    # the acceptance criteria: no uncaught exception, no hang, `square` flown afterwards;
    # violations / swallowed / divergences are bugs of another kind, listed and reported
    ok = not any(kinds.get(k) for k in ("crash", "hang")) and all(f["status"] == "completed" for f in fly)
    return {"engine": engine, "inputs": inputs, "wall_s": wall, "findings_by_kind": kinds, "ok": ok,
            "fly": fly, "targets": results}


def report_text(rep: dict) -> str:
    lines = [f"total {rep['inputs']:,d} inputs in {rep['wall_s']:.0f} s wall ({rep['engine']}); findings "
             f"{rep['findings_by_kind'] or 'none'}",
             f"acceptance (0 uncaught exceptions, 0 hangs{', square completed' if rep['fly'] else ''}): "
             f"{'PASS' if rep['ok'] else 'FAIL'}"]
    for r in rep["targets"]:
        for f in r.get("findings", []):
            lines.append(f"  [{f['kind']}] {r['target']}: {f['key']} x{f['count']}  {f.get('reproducer', '')}")
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
