"""Signing benchmark: what MAVLink 2 signing adds to the agent's 100 Hz period.

Per control period the agent packs and sends two frames by hand (offboard/agent/
fast_mavlink.py): SET_ATTITUDE_TARGET and the forwarded pose (ODOMETRY). With a key both get
the 13-byte signature (one SHA-256 each). This times, per period, the pair packed unsigned
and signed through a real ``Link``'s encoder objects (``SigningState.mavlink_signing()``), in
paced periods like the loop's (a sleep between, cold caches), and reports p50 / p99 / max of
each and the added cost (goal: p99 added <= 0.05 ms). It also times pymavlink's own signed
encoder for the same pair, and the receive side: one ``ReceivePolicy.accept`` of a signed
ATT_POS_MOCAP (SHA-256 + replay table) against an unsigned one. Prints figures; never asserts.

    python benchmarks/bench_signing.py --periods 3000      (or: fqlsni bench signing; ~80 s)
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from pymavlink.dialects.v20 import common as M

from offboard.agent.fast_mavlink import AttitudeTargetPacker, OdometryForwarder
from sitl_bridge.mocap import ForwardConfig, Pose
from sitl_bridge.rx_policy import ReceivePolicy
from sitl_bridge.signing import SigningConfig, SigningState, generate_key


class _Null:
    def write(self, data):
        pass


class _L:
    def __init__(self, mav):
        self.mav = mav

    def send(self, msg):
        self.mav.send(msg)


def _pair_times(mav, periods: int, pace_s: float, pymavlink: bool = False) -> np.ndarray:
    p = AttitudeTargetPacker(1, 1)
    fwd = OdometryForwarder(_L(mav), ForwardConfig())
    cov = list(fwd._cov)
    out = np.empty(periods)
    for k in range(periods):
        q = (0.999, 0.01, -0.02, 0.03 + 1e-6 * k)
        pose = Pose(1_000_000 + 10_000 * k, (0.01, -0.2, -1.0), q)
        if pace_s:
            time.sleep(pace_s)
        t0 = time.perf_counter_ns()
        if pymavlink:
            mav.send(mav.set_attitude_target_encode(k, 1, 1, 7, list(q), 0, 0, 0, 0.45))
            mav.send(mav.odometry_encode(pose.time_usec, M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_BODY_FRD,
                                         *pose.pos_ned_m, list(q), *(float("nan"),) * 6, cov,
                                         [float("nan")] + [0.0] * 20, 0, M.MAV_ESTIMATOR_TYPE_VISION, 100))
        else:
            mav.send(p.set_attitude(q, 0.45, k))
            fwd.forward(pose)
        out[k] = (time.perf_counter_ns() - t0) * 1e-6
    return out


def _accept_times(policy, frames, pace_s: float) -> np.ndarray:
    parser = M.MAVLink(None)
    msgs = [parser.parse_buffer(f)[0] for f in frames]
    out = np.empty(len(msgs))
    for k, m in enumerate(msgs):
        if pace_s:
            time.sleep(pace_s)
        t0 = time.perf_counter_ns()
        policy.accept(m)
        out[k] = (time.perf_counter_ns() - t0) * 1e-6
    return out


def _row(name: str, ms: np.ndarray) -> str:
    return (f"  {name:<40} p50 {np.percentile(ms, 50):7.4f}  p99 {np.percentile(ms, 99):7.4f}  "
            f"max {ms.max():7.4f} ms")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--periods", type=int, default=3000, help="periods per variant (default 3000)")
    ap.add_argument("--pace-ms", type=float, default=10.0,
                    help="sleep between periods, as the 100 Hz loop (0: back to back)")
    a = ap.parse_args()
    n, pace = max(100, a.periods), max(0.0, a.pace_ms) * 1e-3
    key = generate_key()
    state = SigningState(SigningConfig(key, 1))

    plain = M.MAVLink(_Null(), 245, 191)
    signed = M.MAVLink(_Null(), 245, 191)
    signed.signing = state.mavlink_signing()
    ref = M.MAVLink(_Null(), 245, 191)
    ref.signing = SigningState(SigningConfig(key, 2)).mavlink_signing()

    _pair_times(plain, 200, 0.0)  # warm up
    _pair_times(signed, 200, 0.0)
    # interleave the variants in blocks so machine noise hits both alike
    u, s = [], []
    for _ in range(10):
        u.append(_pair_times(plain, n // 10, pace))
        s.append(_pair_times(signed, n // 10, pace))
    u, s = np.concatenate(u), np.concatenate(s)
    r = _pair_times(ref, max(100, n // 5), pace, pymavlink=True)

    tx = M.MAVLink(None, 200, 1)
    tx.signing = SigningState(SigningConfig(key, 0)).mavlink_signing()
    m = min(n, 1000)
    mocap_signed = [tx.att_pos_mocap_encode(k, [1, 0, 0, 0], 0, 0, -1).pack(tx) for k in range(m)]
    txu = M.MAVLink(None, 200, 1)
    mocap_plain = [txu.att_pos_mocap_encode(k, [1, 0, 0, 0], 0, 0, -1).pack(txu) for k in range(m)]
    acc_s = _accept_times(ReceivePolicy(SigningState(SigningConfig(key, 3)), allow_sysids={200}),
                          mocap_signed, pace)
    acc_u = _accept_times(ReceivePolicy(None, allow_sysids={200}), mocap_plain, pace)

    print(f"signing cost per 100 Hz period ({n} periods, paced {a.pace_ms:g} ms)")
    print(_row("pack+send pair, unsigned (fast path)", u))
    print(_row("pack+send pair, signed (fast path)", s))
    print(_row("pack+send pair, signed (pymavlink)", r))
    added50 = np.percentile(s, 50) - np.percentile(u, 50)
    added99 = np.percentile(s, 99) - np.percentile(u, 99)
    print(f"  added by signing the pair:  p50 {added50:+.4f} ms  p99 {added99:+.4f} ms  "
          f"(goal p99 <= +0.05 ms: {'met' if added99 <= 0.05 else 'NOT met'})")
    print(_row("receive policy, unsigned ATT_POS_MOCAP", acc_u))
    print(_row("receive policy, signed ATT_POS_MOCAP", acc_s))


if __name__ == "__main__":
    main()
