"""Agent benchmark: compute per control period and loop-period jitter at 100 Hz real time.

Flies the built-in simulator at --speed 1 (real time) over loopback UDP with a hover
mission whose hold lasts --duration seconds, exactly as `fqlsni fly` does, and reports
p50 / p99 / max from the agent's own per-period timing (``Agent.timing``):
  compute  = the pose returned by the pose source -> the setpoint datagram sent (goal p99
             <= 0.2 ms); logging is not in it and is reported on its own line
  control  = the pure control law inside that period (estimator + cascade + hover estimate),
             measured in the same run: the ratio compute / control shows what the I/O costs
  jitter   = |period - 10 ms| between successive period starts (goal p99 <= 1 ms)
  missed   = late poses (no pose within 1.5 periods) + compute overruns (> 1 period); goal 0
Then the pure per-period compute of estimator + cascade for each controller, without I/O,
and two figures of the machine itself (``--skip-machine`` to leave them out):
  paced    = the same fql-sni law run once per 10 ms (a sleep between periods, as in the
             loop) against back to back: how much slower code runs with cold caches and
             branch predictors; the loop pays this factor on every period
  io floor = an empty loop at 100 Hz: UDP datagram read -> one datagram sent, no control law
             (the part of "compute" that is the operating system's)
  compiled = the smallest period a rewrite could have: the same read, our ATT_POS_MOCAP
             decoder, ONE numba call doing the arithmetic of the law (9 biquads, Euler
             angles, three 5-rule x 2-output fuzzy Q-learning updates, three SNI sections),
             SET_ATTITUDE_TARGET packed, sent: the floor for "compute" on this machine
Prints figures; never asserts (shared machines are noisy).

    python benchmarks/bench_agent.py --duration 60        (or: fqlsni bench agent --duration 10)
    python benchmarks/bench_agent.py --duration 60 --pin 0,1   (simulator and agent on own cores)
"""

from __future__ import annotations

import argparse
import math
import os
import tempfile
import time

import numpy as np


def hover_mission(hold_s: float):
    from offboard.mission import parse_mission

    return parse_mission({
        "mission": {"name": "bench-hover"},
        "limits": {"fence_xy_m": 1.0, "fence_h_max_m": 1.5},
        "phase": [{"kind": "takeoff", "height_m": 1.0, "duration_s": 2.0},
                  {"kind": "hold", "duration_s": hold_s},
                  {"kind": "land", "duration_s": 4.0}]}, "<bench>")


def flight(duration_s: float, controller: str, setpoint: str,
           pin: tuple[int, int] | None = None) -> dict:
    """One real-time hover flight; ``pin`` = (simulator core, agent core) or None."""
    from offboard.agent import Agent, AgentConfig
    from offboard.agent.pose_sources import MocapLinkSource
    from simulator.launch import SimConfig, free_udp_port, start_simulator
    from sitl_bridge import connect

    cfg = SimConfig(speed=1.0, offboard_port=free_udp_port(), vehicle_port=free_udp_port(), gcs_port=0,
                    pose_port=free_udp_port())
    if pin is not None:
        os.sched_setaffinity(0, {pin[0]})  # the simulator subprocess inherits this core
    with start_simulator(cfg) as sim, tempfile.TemporaryDirectory() as logdir:
        if pin is not None:
            os.sched_setaffinity(0, {pin[1]})
        link = connect(sim.offboard_url, heartbeat_rate_hz=2.0, timesync_rate_hz=1.0)
        pose = MocapLinkSource(sim.pose_url)
        try:
            agent = Agent(link, pose, hover_mission(duration_s), AgentConfig(controller=controller,
                          setpoint=setpoint), logdir)
            summary = agent.run()
            per = agent.period_ms.recent()  # the last 65,536 periods, exactly
            series = {"compute": agent.compute_ms.recent(), "control": agent.control_ms.recent(),
                      "log": agent.log_ms.recent(), "jitter": np.abs(per - 10.0)}
        finally:
            pose.close()
            link.close()
    return {"summary": summary, "series": series}


def _line(name: str, a: np.ndarray, goal: str = "") -> str:
    if a.size == 0:
        return f"  {name:22s} (no samples)"
    return (f"  {name:22s} p50 {np.percentile(a, 50):7.3f} ms   p99 {np.percentile(a, 99):7.3f} ms   "
            f"max {a.max():7.3f} ms   {goal}")


def pure_compute(n: int = 3000) -> list[tuple[str, str, float, float]]:
    from offboard.agent.cascade import Cascade, CascadeConfig, Origin
    from offboard.agent.estimator import StateEstimator
    from offboard.agent.hover import HoverThrustEstimator
    from offboard.mission import Trajectory, resolve
    from sitl_bridge.mocap import Pose

    out = []
    traj = Trajectory(resolve("square"))
    for kind in ("fql-sni", "fuzzy-sni", "sni", "pid"):
        for sp in ("attitude", "rates"):
            cas, est, hov = Cascade(CascadeConfig(controller=kind, setpoint=sp)), StateEstimator(), \
                HoverThrustEstimator(0.45)
            o = Origin((0.0, 0.0, 0.0), 0.0)
            ts = []
            for k in range(n):
                pose = Pose(1_000_000 + 10_000 * k, (0.01 * math.sin(0.01 * k), 0.0, -1.0), (1.0, 0.0, 0.0, 0.0))
                t0 = time.perf_counter()
                s = est.update(pose)
                cas.step(s, traj(6.0 + 0.01 * k), o, 0.01, hov)
                ts.append(time.perf_counter() - t0)
            a = np.asarray(ts[200:]) * 1e3
            out.append((kind, sp, float(np.percentile(a, 50)), float(np.percentile(a, 99))))
    return out


def paced_compute(n: int = 700, period_s: float = 0.01) -> dict[str, tuple[float, float]]:
    """fql-sni attitude estimator + cascade, back to back and once per period (ms p50, p99)."""
    from offboard.agent.cascade import Cascade, CascadeConfig, Origin
    from offboard.agent.estimator import StateEstimator
    from offboard.agent.hover import HoverThrustEstimator
    from offboard.mission import Trajectory, resolve
    from sitl_bridge.mocap import Pose

    traj = Trajectory(resolve("square"))
    out = {}
    for label, pause in (("back to back", 0.0), (f"one per {period_s * 1e3:g} ms", period_s)):
        cas, est, hov = Cascade(CascadeConfig()), StateEstimator(), HoverThrustEstimator(0.45)
        o = Origin((0.0, 0.0, 0.0), 0.0)
        ts = []
        for k in range(n):
            if pause:
                time.sleep(pause)
            pose = Pose(1_000_000 + 10_000 * k, (0.01 * math.sin(0.01 * k), 0.0, -1.0), (1.0, 0.0, 0.0, 0.0))
            ref = traj(6.0 + 0.01 * k)
            t0 = time.perf_counter()
            st = est.update(pose)
            cas.step(st, ref, o, 0.01, hov)
            ts.append(time.perf_counter() - t0)
        a = np.asarray(ts[100:]) * 1e3
        out[label] = (float(np.percentile(a, 50)), float(np.percentile(a, 99)))
    return out


def _timed_replies(handle, payload: bytes, n: int, period_s: float) -> tuple[float, float]:
    """Another process sends ``payload`` every period over loopback UDP; each datagram read
    is answered with ``handle(data)`` (bytes) sent back: read -> sent, ms (p50, p99)."""
    import socket
    import subprocess
    import sys

    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    sender = subprocess.Popen([sys.executable, "-c", (
        "import socket, time\n"
        "s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)\n"
        f"t = time.monotonic()\nfor _ in range({n}):\n"
        f"    t += {period_s}\n    time.sleep(max(0.0, t - time.monotonic()))\n"
        f"    s.sendto({payload!r}, ('127.0.0.1', {rx.getsockname()[1]}))\n")])
    rx.settimeout(2.0)
    ts = []
    try:
        for _ in range(n):
            try:
                data = rx.recv(2048)
            except TimeoutError:
                break
            t0 = time.perf_counter()
            rx.sendto(handle(data), sink.getsockname())
            ts.append(time.perf_counter() - t0)
            sink.recv(2048)  # the reply is drained after the measurement
    finally:
        sender.wait(timeout=n * period_s + 10)
        rx.close()
        sink.close()
    a = np.asarray(ts[50:] or [math.nan]) * 1e3
    return float(np.percentile(a, 50)), float(np.percentile(a, 99))


def io_floor(n: int = 700, period_s: float = 0.01) -> tuple[float, float]:
    """Read a 48-byte datagram, send an 80-byte one: the loop's I/O without any control law."""
    reply = bytes(80)
    return _timed_replies(lambda data: reply, bytes(48), n, period_s)


def _compiled_kernel():
    """A numba kernel with the arithmetic of one fql-sni period (not the law itself: its
    cost, for the compiled-floor figure)."""
    import numba

    @numba.njit(cache=False)
    def kernel(fs, q, u, kk, inp, out):
        for c in range(9):  # the estimator's 2nd-order sections
            x = inp[c % 7]
            b = 16 + 2 * c
            y = 0.2 * x + fs[b]
            fs[b] = 0.3 * x - 0.5 * y + fs[b + 1]
            fs[b + 1] = 0.1 * x - 0.2 * y
            out[c] = y
        w, x, y, z = inp[3], inp[4], inp[5], inp[6]
        out[9] = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
        out[10] = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
        out[11] = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
        j0 = int(fs[0])
        for ch in range(3):  # x, y, h: memberships, greedy/explore, update, SNI section
            e = inp[ch]
            phi = np.empty(5)
            tot = 0.0
            for i in range(5):
                d = e - (i - 2.0)
                phi[i] = math.exp(-2.77 * d * d)
                tot += phi[i]
            a = 0.0
            for o in range(2):
                for i in range(5):
                    best = 1
                    for j in range(3):
                        if q[ch, o, i, j] > q[ch, o, i, best]:
                            best = j
                    if u[j0] < 0.01:
                        best = kk[j0]
                    j0 = (j0 + 1) % u.shape[0]
                    q[ch, o, i, best] += 0.1 * phi[i] / tot * e
                    a += phi[i] / tot * best
            fs[1 + ch] = 0.9 * fs[1 + ch] + 0.05 * (e + fs[4 + ch])
            fs[4 + ch] = e
            out[12 + ch] = (2.0 + 1e-3 * a) * e - fs[1 + ch]
        fs[0] = j0
        return out[12] + out[13] + out[14]

    return kernel


def compiled_floor(n: int = 700, period_s: float = 0.01) -> tuple[float, float]:
    """read -> decode -> one compiled call -> pack -> sent, at 100 Hz (ms p50, p99)."""
    from pymavlink.dialects.v20 import common as mavlink

    from offboard.agent.fast_mavlink import AttitudeTargetPacker, decode_att_pos_mocap

    kernel = _compiled_kernel()
    rng = np.random.default_rng(0)
    fs, q, out, inp = np.zeros(40), np.zeros((3, 2, 5, 3)), np.zeros(16), np.zeros(8)
    u, kk = rng.random(4096), rng.integers(0, 3, 4096)
    kernel(fs, q, u, kk, inp, out)  # compile before timing
    mav = mavlink.MAVLink(None, 200, 1)
    frame = mav.att_pos_mocap_encode(1_000_000, [1.0, 0.0, 0.0, 0.0], 0.1, 0.2, -1.0).pack(mav)

    class _Seq:  # what the packer reads from a link's MAVLink object
        seq, srcSystem, srcComponent = 0, 245, 191

        class signing:
            sign_outgoing = False

    packer, seq = AttitudeTargetPacker(1, 1), _Seq()

    def period(data: bytes) -> bytes:
        (t_usec, quat, pos), = decode_att_pos_mocap(data)[0]
        inp[0], inp[1], inp[2] = pos
        inp[3], inp[4], inp[5], inp[6] = quat
        v = kernel(fs, q, u, kk, inp, out)
        return packer.set_attitude((1.0, 0.0, 0.0, 0.0), 0.45 + 1e-9 * v, t_usec // 1000).pack(seq)

    return _timed_replies(period, frame, n, period_s)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration", type=float, default=60.0, help="seconds of 100 Hz hover in real time")
    ap.add_argument("--controller", default="fql-sni")
    ap.add_argument("--setpoint", default="attitude", choices=("attitude", "rates"))
    ap.add_argument("--skip-flight", action="store_true", help="only the pure compute figures")
    ap.add_argument("--skip-machine", action="store_true", help="leave out the paced / io floor figures")
    ap.add_argument("--pin", metavar="SIM,AGENT", default=None,
                    help="pin the simulator and the agent to these CPU cores, e.g. 0,1 (as on a "
                         "companion computer); default: let the OS schedule both")
    a = ap.parse_args(argv)
    pin = tuple(int(c) for c in a.pin.split(",")) if a.pin else None
    if pin is not None and len(pin) != 2:
        ap.error("--pin needs two cores, e.g. 0,1")
    if not a.skip_flight:
        r = flight(a.duration, a.controller, a.setpoint, pin)
        s, ser = r["summary"], r["series"]
        c = s["counts"]
        comp, ctrl = ser["compute"], ser["control"]
        where = f"simulator on core {pin[0]}, agent on core {pin[1]}" if pin else "unpinned"
        print(f"agent loop, {a.controller}/{a.setpoint}, {where}, {len(comp)} periods at 100 Hz real time "
              f"({s['wall_s']:.1f} s wall, status {s['status']})")
        print(_line("compute (pose->sent)", comp, "(goal p99 <= 0.2 ms)"))
        print(_line("control law (in loop)", ctrl, "(baseline)"))
        if ctrl.size and comp.size:
            print(f"  {'ratio compute/control':22s} p50 {np.percentile(comp, 50) / np.percentile(ctrl, 50):7.2f}"
                  f"      p99 {np.percentile(comp, 99) / np.percentile(ctrl, 99):7.2f}")
        print(_line("after send (log etc.)", ser["log"]))
        print(_line("period jitter", ser["jitter"], "(goal p99 <= 1 ms)"))
        print(f"  missed periods         {c['late_poses'] + c['overruns']} ({c['late_poses']} late poses, "
              f"{c['overruns']} overruns; {c.get('skipped_poses', 0)} stale poses skipped)   (goal 0)")
        print(f"  log rows               {c['rows']} queued, {c.get('rows_written', c['rows'])} written, "
              f"{c.get('rows_dropped', 0)} dropped")
    print("pure compute per period (estimator + cascade, no I/O):")
    for kind, sp, p50, p99 in pure_compute():
        print(f"  {kind:9s} {sp:8s}  p50 {p50:.3f} ms  p99 {p99:.3f} ms")
    if not a.skip_machine:
        print("this machine:")
        paced = paced_compute()
        for label, (p50, p99) in paced.items():
            print(f"  fql-sni law {label:14s} p50 {p50:.3f} ms  p99 {p99:.3f} ms")
        (b50, b99), (c50, c99) = paced.values()
        print(f"  {'cold factor (paced/back to back)':30s} p50 {c50 / b50:5.2f}   p99 {c99 / b99:5.2f}")
        f50, f99 = io_floor()
        print(f"  io floor (read -> sent, no law) p50 {f50:.3f} ms  p99 {f99:.3f} ms")
        k50, k99 = compiled_floor()
        print(f"  compiled floor (decode, 1 numba call, pack, send) p50 {k50:.3f} ms  p99 {k99:.3f} ms")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
