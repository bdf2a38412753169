"""``offboard/config/gains.toml``: the tuned gains of every channel (written by ``fqlsni tune``).

One table per channel with sub-tables ``sni`` (gamma, tau_s, kappa, guard_span,
kappa_margin), ``pid`` (kp, ki, kd, n_filter and the relay results ku, tu_s, k_v),
``limits`` (v_limit, e_scale) and ``guard`` (the NI guard box every learner's gain request is
projected into: gamma_min/max, tau_min_s/max_s, kappa_min/max, and the phase-margin floor
every point of it keeps, ``phase_margin_floor_deg``; ``guard_box.py``; files without it get the box
of guard_span and kappa_margin with no upper bound on kappa). Reading validates every number and names the file and key
on error; the file is generated, never typed by hand.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

from offboard.control.channels import ALL_CHANNELS, RATE_MODE_CHANNELS
from offboard.control.ni_check import NIGuard
from offboard.control.pid import PIDGains
from offboard.control.sni import SNIGains

DEFAULT_GAINS_PATH = Path(__file__).resolve().parent.parent / "config" / "gains.toml"


@dataclass(frozen=True)
class ChannelGains:
    """Everything the factory needs for one channel."""

    channel: str
    sni: SNIGains
    guard: NIGuard
    pid: PIDGains
    v_limit: float
    e_scale: float
    extra: dict
    lead_s: float = 0.0  # rate-command lead the channel was tuned with (rates-mode channels)  # tuning provenance (cost, ku, tu_s, k_v ...), for logs and docs
    ff_preview_s: float = 0.0  # reference feed-forward preview the channel was tuned with (x, y, h)
    guard_pm_floor_deg: float = -math.inf  # phase margin every point of the guard box keeps (-inf: none declared)


def _num(table: dict, key: str, where: str) -> float:
    if key not in table:
        raise ValueError(f"{where}: missing key '{key}'")
    v = table[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ValueError(f"{where}: '{key}' must be a finite number, got {v!r}")
    return float(v)


def parse_gains(data: dict, source: str = "gains") -> dict[str, ChannelGains]:
    """Validate a parsed gains document; raises ValueError naming ``source`` and the key."""
    out = {}
    for ch in ALL_CHANNELS:
        if ch in RATE_MODE_CHANNELS and ch not in data:
            continue  # files from before the rates-mode channels: the factory names what is missing
        if ch not in data or not isinstance(data[ch], dict):
            raise ValueError(f"{source}: no table [{ch}] (re-run `fqlsni tune`)")
        t = data[ch]
        for sub in ("sni", "pid", "limits"):
            if not isinstance(t.get(sub), dict):
                raise ValueError(f"{source}: no table [{ch}.{sub}] (re-run `fqlsni tune`)")
        s, p, lim = t["sni"], t["pid"], t["limits"]
        w = f"{source} [{ch}.sni]"
        try:
            sni = SNIGains(_num(s, "gamma", w), _num(s, "tau_s", w), _num(s, "kappa", w))
            guard = NIGuard.around(sni.gamma, sni.tau_s, sni.kappa, span=_num(s, "guard_span", w),
                                   kappa_margin=_num(s, "kappa_margin", w))
            pm_floor = -math.inf
            if isinstance(t.get("guard"), dict):
                w = f"{source} [{ch}.guard]"
                guard = _guard(t["guard"], sni, w)
                if "phase_margin_floor_deg" in t["guard"]:
                    pm_floor = _num(t["guard"], "phase_margin_floor_deg", w)
            w = f"{source} [{ch}.pid]"
            pid = PIDGains(_num(p, "kp", w), _num(p, "ki", w), _num(p, "kd", w), _num(p, "n_filter", w))
            w = f"{source} [{ch}.limits]"
            v_limit, e_scale = _num(lim, "v_limit", w), _num(lim, "e_scale", w)
            if v_limit <= 0 or e_scale <= 0:
                raise ValueError("v_limit and e_scale must be > 0")
            lead_s = _num(lim, "lead_s", w) if "lead_s" in lim else 0.0
            if lead_s < 0:
                raise ValueError("lead_s must be >= 0")
            preview = _num(lim, "ff_preview_s", w) if "ff_preview_s" in lim else 0.0
            if preview < 0:
                raise ValueError("ff_preview_s must be >= 0")
        except ValueError as exc:
            msg = str(exc)
            raise ValueError(msg if msg.startswith(source) else f"{w}: {msg}") from exc
        extra = {k: v for k, v in {**s, **p}.items() if isinstance(v, (int, float))}
        out[ch] = ChannelGains(ch, sni, guard, pid, v_limit, e_scale, extra, lead_s, preview, pm_floor)
    return out


GUARD_KEYS = ("gamma_min", "gamma_max", "tau_min_s", "tau_max_s", "kappa_min", "kappa_max")


def _guard(table: dict, sni: SNIGains, where: str) -> NIGuard:
    """The declared box; it must hold the initial gains (a learner starts inside it)."""
    guard = NIGuard(*(_num(table, k, where) for k in GUARD_KEYS))
    if not guard.contains(sni.gamma, sni.tau_s, sni.beta):
        raise ValueError(f"{where}: the box does not contain the initial gains {sni}")
    return guard


@lru_cache(maxsize=8)
def _load_cached(path: str, mtime: float) -> dict[str, ChannelGains]:
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise ValueError(f"{p}: cannot read gains file: {exc} (run `fqlsni tune`)") from exc
    return parse_gains(data, str(p))


def load_gains(path: str | Path | None = None) -> dict[str, ChannelGains]:
    """The gains of every channel from ``path`` (default: the packaged gains.toml)."""
    p = Path(path) if path is not None else DEFAULT_GAINS_PATH
    try:
        mtime = p.stat().st_mtime
    except OSError as exc:
        raise ValueError(f"{p}: gains file not found (run `fqlsni tune`)") from exc
    return _load_cached(str(p), mtime)


def _fmt(v) -> str:
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    return repr(float(v))


def dump_gains(doc: dict, header: str) -> str:
    """TOML text of ``doc`` ({section: {key: value} or {sub: {key: value}}}) with a comment header."""
    lines = [f"# {line}" if line else "#" for line in header.splitlines()]
    for name, table in doc.items():
        flat = {k: v for k, v in table.items() if not isinstance(v, dict)}
        if flat:
            lines += ["", f"[{name}]"] + [f"{k} = {_fmt(v)}" for k, v in flat.items()]
        for sub, st in table.items():
            if isinstance(st, dict):
                lines += ["", f"[{name}.{sub}]"] + [f"{k} = {_fmt(v)}" for k, v in st.items()]
    return "\n".join(lines) + "\n"
