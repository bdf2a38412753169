"""Wind: Dryden continuous turbulence, the 1-cos discrete gust, steady wind, and their sum.

Every output is the wind velocity in local NED, m/s (the velocity of the air; the plant
sees the air-relative velocity v - wind). Formulas and sources: docs/disturbances.md.

- Dryden, MIL-F-8785C / MIL-HDBK-1797 low-altitude model (h < 1000 ft), shaping filters
  discretised with ``scipy.signal.cont2discrete`` (ZOH) and run with ``lfilter`` on blocks
  of pre-drawn Gaussian noise at the control period (100 Hz by default), not per physics
  sub-step.
- 1-cos gust as the MATLAB Discrete Wind Gust block (MIL-F-8785C): per axis
  v = Vm/2 (1 - cos(pi x / dm)) for 0 <= x <= dm, Vm beyond, x the distance travelled
  through the air since the start time (x = V (t - t_start)).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy import signal

FT_PER_M = 1.0 / 0.3048
M_PER_FT = 0.3048
KNOT_M_S = 0.514444


def _finite(name: str, value: float) -> float:
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return value


# ----------------------------------------------------------------------------- Dryden
@dataclass(frozen=True)
class DrydenConfig:
    """Low-altitude Dryden turbulence (MIL-F-8785C); SI in, feet used inside as the standard."""

    wind_speed_20ft_m_s: float = 6.0  # W20, mean wind at 20 ft (light 15 kt = 7.7 m/s)
    altitude_m: float = 1.5  # the paper's hold altitude; clamped to [10 ft, 1000 ft]
    airspeed_m_s: float | None = None  # V of Taylor's frozen field; None: max(W20, floor)
    airspeed_floor_m_s: float = 1.0
    direction_rad: float = 0.0  # azimuth of the mean wind the u axis lies along (0 = north)

    def validate(self) -> "DrydenConfig":
        for name in ("wind_speed_20ft_m_s", "altitude_m", "airspeed_floor_m_s", "direction_rad"):
            _finite(name, getattr(self, name))
        if self.wind_speed_20ft_m_s < 0:
            raise ValueError("wind_speed_20ft_m_s must be >= 0")
        if self.airspeed_floor_m_s <= 0:
            raise ValueError("airspeed_floor_m_s must be > 0")
        if self.airspeed_m_s is not None and not (_finite("airspeed_m_s", self.airspeed_m_s) > 0):
            raise ValueError("airspeed_m_s must be > 0")
        return self

    @property
    def airspeed(self) -> float:
        """V (m/s) used to turn the spatial spectra into temporal ones."""
        if self.airspeed_m_s is not None:
            return float(self.airspeed_m_s)
        return max(self.wind_speed_20ft_m_s, self.airspeed_floor_m_s)

    @property
    def altitude_ft(self) -> float:
        return min(max(self.altitude_m * FT_PER_M, 10.0), 1000.0)

    def intensities_m_s(self) -> tuple[float, float, float]:
        """(sigma_u, sigma_v, sigma_w): sigma_w = 0.1 W20, sigma_u/sigma_w = 1/(0.177+0.000823h)^0.4."""
        h = self.altitude_ft
        sigma_w = 0.1 * self.wind_speed_20ft_m_s
        sigma_u = sigma_w / (0.177 + 0.000823 * h) ** 0.4
        return sigma_u, sigma_u, sigma_w

    def scale_lengths_m(self) -> tuple[float, float, float]:
        """(L_u, L_v, L_w): L_w = h, L_u = L_v = h/(0.177+0.000823h)^1.2 (h in ft, returned in m)."""
        h = self.altitude_ft
        lu = h / (0.177 + 0.000823 * h) ** 1.2
        return lu * M_PER_FT, lu * M_PER_FT, h * M_PER_FT


def dryden_transfer_functions(cfg: DrydenConfig) -> list[tuple[np.ndarray, np.ndarray]]:
    """(num, den) of H_u, H_v, H_w in s (MIL-HDBK-1797 forms):

    H_u = sigma_u sqrt(2 L_u/(pi V)) / (1 + (L_u/V) s)
    H_v = sigma_v sqrt(L_v/(pi V)) (1 + sqrt(3) (L_v/V) s) / (1 + (L_v/V) s)^2, H_w alike.
    """
    v = cfg.airspeed
    (su, sv, sw), (lu, lv, lw) = cfg.intensities_m_s(), cfg.scale_lengths_m()
    tu, tv, tw = lu / v, lv / v, lw / v
    hu = (np.array([su * math.sqrt(2 * lu / (math.pi * v))]), np.array([tu, 1.0]))
    out = [hu]
    for s, l, t in ((sv, lv, tv), (sw, lw, tw)):
        k = s * math.sqrt(l / (math.pi * v))
        out.append((np.array([k * math.sqrt(3.0) * t, k]), np.array([t * t, 2 * t, 1.0])))
    return out


def dryden_psd(cfg: DrydenConfig, f_hz: np.ndarray) -> np.ndarray:
    """Analytic one-sided PSD in (m/s)^2/Hz of (u, v, w) at f_hz: S(f) = 2 pi |H(j 2 pi f)|^2.

    With the MIL convention sigma^2 = integral_0^inf |H(j w)|^2 dw.
    Returns shape (3, len(f_hz)).
    """
    w = 2 * np.pi * np.asarray(f_hz, dtype=float)
    rows = []
    for num, den in dryden_transfer_functions(cfg):
        _, h = signal.freqs(num, den, worN=w)
        rows.append(2 * np.pi * np.abs(h) ** 2)
    return np.array(rows)


@lru_cache(maxsize=64)
def _discrete_filters(cfg: DrydenConfig, dt_s: float) -> tuple[tuple[np.ndarray, np.ndarray], ...]:
    """(b, a) of the ZOH-discretised H_u, H_v, H_w at dt_s, designed once per configuration
    (cont2discrete costs ~6 ms, a study flies thousands of runs of one configuration); the
    arrays are read-only, shared by every generator of that configuration."""
    out = []
    for num, den in dryden_transfer_functions(cfg):
        b, a, _ = signal.cont2discrete((num, den), dt_s, method="zoh")
        b = np.atleast_1d(np.squeeze(b)).copy()
        a = np.atleast_1d(np.squeeze(a)).copy()
        b.flags.writeable = a.flags.writeable = False
        out.append((b, a))
    return tuple(out)


class DrydenTurbulence:
    """Seeded Dryden generator on a fixed time grid of dt_s; continuous across blocks.

    Driving noise: independent N(0, pi/dt_s) samples held over each period, the discrete
    stand-in for white noise of one-sided intensity 1 per rad/s (docs/disturbances.md).
    """

    def __init__(self, cfg: DrydenConfig = DrydenConfig(), dt_s: float = 0.01, seed: int = 0) -> None:
        self.cfg = cfg.validate()
        if not (_finite("dt_s", dt_s) > 0):
            raise ValueError("dt_s must be > 0")
        self.dt_s = float(dt_s)
        self._rng = np.random.default_rng(seed)
        self._filters = [(b, a, np.zeros(max(len(a), len(b)) - 1)) for b, a in _discrete_filters(cfg, self.dt_s)]
        c, s = math.cos(cfg.direction_rad), math.sin(cfg.direction_rad)
        # wind-axes (u along the mean wind, v to its right, w down) -> NED
        self._to_ned = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])

    def generate(self, n: int) -> np.ndarray:
        """The next n samples (n, 3) NED m/s; successive calls continue the same record."""
        noise = self._rng.standard_normal((n, 3)) * math.sqrt(math.pi / self.dt_s)
        uvw = np.empty((n, 3))
        for i, (b, a, zi) in enumerate(self._filters):
            uvw[:, i], zf = signal.lfilter(b, a, noise[:, i], zi=zi)
            self._filters[i] = (b, a, zf)
        return uvw @ self._to_ned.T


# ----------------------------------------------------------------------------- gust, steady
@dataclass(frozen=True)
class GustConfig:
    """1-cos discrete gust (MATLAB Discrete Wind Gust block form), NED amplitudes."""

    amplitude_ned_m_s: tuple[float, float, float] = (2.0, 2.0, 0.5)  # Vm per axis
    length_m: float = 20.0  # dm, distance over which the gust builds up
    start_s: float = 5.0
    airspeed_m_s: float = 6.0  # V: distance into the gust x = V (t - start)
    return_to_zero: bool = False  # True: full 1-cos over 2 dm, back to 0 (a gust "bump")

    def validate(self) -> "GustConfig":
        for x in self.amplitude_ned_m_s:
            _finite("gust amplitude", x)
        if not (_finite("length_m", self.length_m) > 0 and _finite("airspeed_m_s", self.airspeed_m_s) > 0):
            raise ValueError("gust length_m and airspeed_m_s must be > 0")
        _finite("start_s", self.start_s)
        return self


def gust_profile(cfg: GustConfig, t_s) -> np.ndarray:
    """Gust wind (len(t), 3) NED m/s at times t_s: Vm/2 (1 - cos(pi x/dm))."""
    t = np.atleast_1d(np.asarray(t_s, dtype=float))
    x = cfg.airspeed_m_s * (t - cfg.start_s)
    dm = cfg.length_m
    shape = 0.5 * (1.0 - np.cos(np.pi * np.clip(x, 0.0, dm) / dm))
    if cfg.return_to_zero:
        shape = np.where(x > dm, 0.5 * (1.0 - np.cos(np.pi * np.clip(x, 0.0, 2 * dm) / dm)), shape)
    shape = np.where(x < 0.0, 0.0, shape)
    return shape[:, None] * np.asarray(cfg.amplitude_ned_m_s, dtype=float)[None, :]


# ----------------------------------------------------------------------------- sum
@dataclass(frozen=True)
class WindConfig:
    """Which components a WindField sums, and the magnitude limit of the sum."""

    steady_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gust: GustConfig | None = None
    dryden: DrydenConfig | None = None
    max_speed_m_s: float | None = 5.0  # the paper's "maximum of 5 m/s": |wind| is scaled down to it


def wind_preset(model: str) -> WindConfig:
    """Named configurations: none, steady, gust, dryden, all (the components of the paper's
    disturbed case; the packaged disturbed scenario's own numbers are in its TOML file)."""
    model = model.lower()
    if model == "none":
        return WindConfig()
    if model == "steady":
        return WindConfig(steady_ned_m_s=(2.0, 1.0, 0.0))
    if model == "gust":
        return WindConfig(gust=GustConfig())
    if model == "dryden":
        return WindConfig(dryden=DrydenConfig())
    if model == "all":
        return WindConfig(steady_ned_m_s=(1.0, 0.5, 0.0), gust=GustConfig(), dryden=DrydenConfig())
    raise ValueError(f"unknown wind model {model!r} (none, steady, gust, dryden, all)")


class WindField:
    """Sum of steady + gust + Dryden (NED m/s), on a grid of dt_s for the turbulence.

    ``at(t_s)`` (one control step) and ``sample(t_array)`` give the same values: the
    turbulence is held over each grid period [k dt, (k+1) dt); it is drawn lazily in
    blocks so the record does not depend on how it is queried.
    """

    BLOCK = 4096
    KEEP = 1 << 20  # rows kept (2.9 h at 100 Hz, 25 MB)

    def __init__(self, cfg: WindConfig = WindConfig(), dt_s: float = 0.01, seed: int = 0) -> None:
        if cfg.gust is not None:
            cfg.gust.validate()
        for x in cfg.steady_ned_m_s:
            _finite("steady wind", x)
        if cfg.max_speed_m_s is not None and not (_finite("max_speed_m_s", cfg.max_speed_m_s) > 0):
            raise ValueError("max_speed_m_s must be > 0")
        self.cfg = cfg
        self.dt_s = float(dt_s)
        self._steady = np.asarray(cfg.steady_ned_m_s, dtype=float)
        self._gust_amp = None if cfg.gust is None else np.asarray(cfg.gust.amplitude_ned_m_s, dtype=float)
        self._dryden = None if cfg.dryden is None else DrydenTurbulence(cfg.dryden, dt_s, seed)
        self._turb = np.zeros((0, 3))  # turbulence rows from grid index _turb_start on
        self._turb_start = 0

    def _turbulence(self, idx: np.ndarray) -> np.ndarray:
        """Turbulence rows at grid indices idx, extending the record as needed.

        Memory stays bounded on long runs: at most KEEP rows behind the newest request
        are kept; asking for older rows is a ValueError.
        """
        if self._dryden is None or len(idx) == 0:
            return np.zeros((len(idx), 3))
        lo, hi = int(idx.min()), int(idx.max())
        if lo < self._turb_start:
            raise ValueError(f"wind record before t = {self._turb_start * self.dt_s:.2f} s was discarded")
        if hi - lo >= self.KEEP:
            raise ValueError(f"a wind query may span at most {self.KEEP * self.dt_s:.0f} s")
        while self._turb_start + len(self._turb) <= hi:
            missing = hi + 1 - (self._turb_start + len(self._turb))
            n_new = min(-(-missing // self.BLOCK) * self.BLOCK, self.KEEP)
            self._turb = np.vstack([self._turb, self._dryden.generate(n_new)])
            drop = min(len(self._turb) - self.KEEP, lo - self._turb_start)
            if drop > 0:
                self._turb = self._turb[drop:]
                self._turb_start += drop
        return self._turb[idx - self._turb_start]

    def sample(self, t_s) -> np.ndarray:
        """Wind (len(t), 3) NED m/s at times t_s >= 0."""
        t = np.atleast_1d(np.asarray(t_s, dtype=float))
        if not np.all(np.isfinite(t)) or np.any(t < 0):
            raise ValueError("wind times must be finite and >= 0")
        w = np.broadcast_to(self._steady, (len(t), 3)).copy()
        if self.cfg.gust is not None:
            w += gust_profile(self.cfg.gust, t)
        idx = np.floor(t / self.dt_s + 1e-9).astype(np.int64)
        w += self._turbulence(idx)
        vmax = self.cfg.max_speed_m_s
        if vmax is not None:
            speed = np.linalg.norm(w, axis=1)
            scale = np.where(speed > vmax, vmax / np.maximum(speed, 1e-300), 1.0)
            w *= scale[:, None]
        return w

    def at(self, t_s: float) -> np.ndarray:
        """Wind (3,) NED m/s at one time (for a control step); equals ``sample([t_s])[0]``."""
        t = float(t_s)
        if not (math.isfinite(t) and t >= 0):
            raise ValueError("wind times must be finite and >= 0")
        w = self._steady.copy()
        g = self.cfg.gust
        if g is not None and t > g.start_s:
            x = g.airspeed_m_s * (t - g.start_s)
            if g.return_to_zero and x > 2 * g.length_m:
                shape = 0.0
            elif g.return_to_zero or x < g.length_m:
                shape = 0.5 * (1.0 - math.cos(math.pi * x / g.length_m))
            else:
                shape = 1.0
            w += shape * self._gust_amp
        if self._dryden is not None:
            k = int(math.floor(t / self.dt_s + 1e-9)) - self._turb_start
            if not 0 <= k < len(self._turb):
                w += self._turbulence(np.array([k + self._turb_start]))[0]
            else:
                w += self._turb[k]
        vmax = self.cfg.max_speed_m_s
        if vmax is not None:
            speed = math.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2])
            if speed > vmax:
                w *= vmax / speed
        return w

    def record(self, duration_s: float) -> tuple[np.ndarray, np.ndarray]:
        """(t_s, wind) on the grid 0, dt, ..., < duration_s."""
        n = int(round(duration_s / self.dt_s))
        t = np.arange(n) * self.dt_s
        chunk = self.KEEP // 2
        return t, np.concatenate([self.sample(t[i:i + chunk]) for i in range(0, n, chunk)] or
                                 [np.zeros((0, 3))])


def make_wind(model: str, seed: int = 0, dt_s: float = 0.01) -> WindField:
    """A WindField of a named preset (see ``wind_preset``)."""
    return WindField(wind_preset(model), dt_s=dt_s, seed=seed)
