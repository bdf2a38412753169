"""Tracking metrics of a recorded run: RMSE (4.1), steady-state offset SO (4.2), settling
time, and control smoothness (total variation). Pure functions on arrays.

Conventions (also in docs/model.md, "Metrics"):
- the error is e = ref - meas; yaw errors are wrapped to [-pi, pi);
- SO is max |e| over the last ``n_last`` (500) samples; a record shorter than that uses
  all of its samples (the paper's index range j = T-500..T clipped at j > 0);
- settling time: the band is ``band_fraction`` (2 %) of the reference's range
  (max - min, the step size for a step) but at least the channel's absolute floor; the
  settling time is the time, from ``t_s[0]``, of the first sample after the last one
  outside the band. It is 0 if the error never leaves the band and NaN if the last sample
  is outside it (never settled). The same rule applies to non-step references;
- a channel with NaN/inf in its error gets NaN metrics (no exception mid-comparison).
"""

from __future__ import annotations

import math

import numpy as np

N_LAST_DEFAULT = 500
BAND_FRACTION_DEFAULT = 0.02
# absolute floor of the settling band per channel (rad for angles, m for positions)
SETTLING_FLOOR = {"roll": 0.005, "pitch": 0.005, "yaw": 0.005,
                  "z": 0.01, "h": 0.01, "x": 0.01, "y": 0.01}
DEFAULT_FLOOR = 0.005
ANGLE_CHANNELS = ("roll", "pitch", "yaw")


def wrap_pi(a):
    """Angles wrapped to [-pi, pi)."""
    return (np.asarray(a, dtype=float) + np.pi) % (2 * np.pi) - np.pi


def tracking_error(ref, meas, wrap: bool = False) -> np.ndarray:
    """e = ref - meas (same length), optionally wrapped as an angle."""
    r = np.asarray(ref, dtype=float).ravel()
    m = np.asarray(meas, dtype=float).ravel()
    if r.shape != m.shape:
        raise ValueError(f"ref and meas lengths differ: {r.size} vs {m.size}")
    e = r - m
    return wrap_pi(e) if wrap else e


def rmse(e) -> float:
    """(4.1): sqrt(1/T sum e_j^2)."""
    e = np.asarray(e, dtype=float).ravel()
    if e.size == 0:
        raise ValueError("rmse of an empty record")
    return float(np.sqrt(np.mean(e * e)))


def steady_state_offset(e, n_last: int = N_LAST_DEFAULT) -> float:
    """(4.2): max |e_j| over the last n_last samples (all samples if fewer)."""
    e = np.asarray(e, dtype=float).ravel()
    if e.size == 0:
        raise ValueError("steady-state offset of an empty record")
    if n_last < 1:
        raise ValueError("n_last must be >= 1")
    return float(np.max(np.abs(e[-n_last:])))


def settling_band(ref, channel: str | None = None, band_fraction: float = BAND_FRACTION_DEFAULT,
                  floor: float | None = None) -> float:
    """max(band_fraction * (max(ref) - min(ref)), floor); floor defaults per channel."""
    r = np.asarray(ref, dtype=float)
    if floor is None:
        floor = SETTLING_FLOOR.get(channel or "", DEFAULT_FLOOR)
    span = float(np.max(r) - np.min(r)) if r.size else 0.0
    return max(band_fraction * span, floor)


def settling_time(t_s, e, band: float) -> float:
    """Time from t_s[0] after which |e| stays within ``band`` (0: always; NaN: never)."""
    t = np.asarray(t_s, dtype=float).ravel()
    e = np.asarray(e, dtype=float).ravel()
    if t.shape != e.shape:
        raise ValueError(f"t_s and error lengths differ: {t.size} vs {e.size}")
    if t.size == 0:
        raise ValueError("settling time of an empty record")
    outside = np.flatnonzero(np.abs(e) > band)
    if outside.size == 0:
        return 0.0
    k = int(outside[-1])
    if k == t.size - 1:
        return math.nan
    return float(t[k + 1] - t[0])


def total_variation(u) -> np.ndarray | float:
    """Control smoothness: sum_k |u_{k+1} - u_k| (per column for a 2-D array)."""
    a = np.asarray(u, dtype=float)
    if a.shape[0] < 2:
        return np.zeros(a.shape[1:]) if a.ndim > 1 else 0.0
    tv = np.sum(np.abs(np.diff(a, axis=0)), axis=0)
    return float(tv) if a.ndim == 1 else tv


def channel_summary(t_s, ref, meas, channel: str | None = None, *,
                    n_last: int = N_LAST_DEFAULT, band_fraction: float = BAND_FRACTION_DEFAULT,
                    floor: float | None = None) -> dict[str, float]:
    """dict(rmse, so, settling_s) of one channel; angles wrapped for the yaw channel."""
    e = tracking_error(ref, meas, wrap=(channel == "yaw"))
    r = np.asarray(ref, dtype=float)
    span = float(np.max(r) - np.min(r)) if r.size else 0.0
    return error_summary(t_s, e, span, channel, n_last=n_last, band_fraction=band_fraction, floor=floor)


def error_summary(t_s, e, ref_span: float, channel: str | None = None, *,
                  n_last: int = N_LAST_DEFAULT, band_fraction: float = BAND_FRACTION_DEFAULT,
                  floor: float | None = None) -> dict[str, float]:
    """channel_summary from the error record and the reference's range (max - min) alone:
    what a long flight keeps (offboard.agent.flight_stats.ErrorRecord)."""
    e = np.asarray(e, dtype=float).ravel()
    if not np.all(np.isfinite(e)) or not math.isfinite(ref_span):
        return {"rmse": math.nan, "so": math.nan, "settling_s": math.nan}
    if floor is None:
        floor = SETTLING_FLOOR.get(channel or "", DEFAULT_FLOOR)
    band = max(band_fraction * ref_span, floor)
    return {"rmse": rmse(e), "so": steady_state_offset(e, n_last),
            "settling_s": settling_time(t_s, e, band)}


def run_summary(t_s, refs: dict, meas: dict, controls: dict | None = None, **kw) -> dict[str, dict]:
    """channel_summary for every channel in refs (keys must be in meas); adds ``tv`` of
    controls[channel] when given (e.g. {"roll": U2 record})."""
    out = {}
    for ch, r in refs.items():
        if ch not in meas:
            raise ValueError(f"channel {ch!r} has a reference but no measurement")
        out[ch] = channel_summary(t_s, r, meas[ch], ch, **kw)
        if controls and ch in controls:
            out[ch]["tv"] = float(total_variation(np.asarray(controls[ch], dtype=float).ravel()))
    return out


def move_overshoot(ref, meas, min_move: float = 0.2) -> list[float]:
    """Overshoot of every reference move (a ramp or step between two constant stretches).

    A move is a maximal run of samples where the reference changes, whose net change is at
    least ``min_move`` (units of ref). Its overshoot is the largest excursion of ``meas``
    beyond the move's end value, in the direction of the move, from the end of the move
    until the next move starts (or the record ends), as a fraction of the move's size
    (0 when it never passes the end value). Returns one value per move, in order.
    """
    r = np.asarray(ref, dtype=float).ravel()
    m = np.asarray(meas, dtype=float).ravel()
    if r.shape != m.shape:
        raise ValueError(f"ref and meas lengths differ: {r.size} vs {m.size}")
    if r.size < 2:
        return []
    changing = np.abs(np.diff(r)) > 1e-9 * max(1.0, float(np.max(np.abs(r))))
    edges = np.flatnonzero(np.diff(np.concatenate([[0], changing.astype(int), [0]])))
    runs = list(zip(edges[0::2], edges[1::2]))  # [start, end) in diff indices
    out = []
    for i, (a, b) in enumerate(runs):
        size = r[b] - r[a]
        if abs(size) < min_move:
            continue
        nxt = runs[i + 1][0] if i + 1 < len(runs) else r.size - 1
        window = m[b:nxt + 1] - r[b]
        out.append(max(0.0, float(np.max(np.sign(size) * window)) / abs(size)))
    return out
