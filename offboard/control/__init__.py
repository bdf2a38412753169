"""Pure control laws: FL (3.1.17), SNI, FQL-SNI, fuzzy-SNI, Z-N PID, NI checks.

``make_channel_controller(kind, channel, seed=0)`` builds one scalar channel controller
(:class:`ChannelController`) with the tuned gains of ``offboard/config/gains.toml``.
"""

from __future__ import annotations

from pathlib import Path

from offboard.control.base import ChannelController
from offboard.control.channels import AGENT_CHANNELS, ALL_CHANNELS, RATE_MODE_CHANNELS, U_CHANNELS
from offboard.control.fql import FQLConfig
from offboard.control.fql_sni import FQLSNIController
from offboard.control.fql_stiffness import StiffnessConfig, StiffnessFQLController
from offboard.control.fuzzy_sni import FuzzySNIController
from offboard.control.gains import load_gains
from offboard.control.pid import PIDController
from offboard.control.sni import SNIController

KINDS = ("fql-sni", "fuzzy-sni", "sni", "pid", "fql-stiffness")

__all__ = ["ChannelController", "make_channel_controller", "KINDS", "ALL_CHANNELS", "U_CHANNELS",
           "AGENT_CHANNELS", "RATE_MODE_CHANNELS", "FQLConfig", "StiffnessConfig"]


def make_channel_controller(kind: str, channel: str, seed: int = 0, *,
                            fql: FQLConfig | None = None,
                            gains_path: str | Path | None = None,
                            stiffness: StiffnessConfig | None = None) -> ChannelController:
    """A fresh controller of ``kind`` (fql-sni | fuzzy-sni | sni | pid | fql-stiffness) for ``channel``.

    ``channel`` is roll | pitch | yaw | z (U level, after the feedback linearisation; z is
    height up) or x | y | h (the agent's outer loop, NED north / east and height up, output
    = desired acceleration m/s^2) or roll_rate_mode | pitch_rate_mode | yaw_rate_mode (the
    agent's attitude channels when it sends body rates). ``seed`` seeds the FQL exploration (fql-sni,
    fql-stiffness; the other kinds are deterministic); ``stiffness`` configures fql-stiffness. Raises ValueError for an unknown kind/channel or a broken gains file.
    """
    if kind not in KINDS:
        raise ValueError(f"unknown controller kind {kind!r} (known: {', '.join(KINDS)})")
    if channel not in ALL_CHANNELS:
        raise ValueError(f"unknown channel {channel!r} (known: {', '.join(ALL_CHANNELS)})")
    table = load_gains(gains_path)
    if channel not in table:
        raise ValueError(f"gains file has no [{channel}] table (re-run `fqlsni tune`)")
    g = table[channel]
    if kind == "sni":
        return SNIController(g.sni, guard=g.guard, v_limit=g.v_limit)
    if kind == "fql-sni":
        return FQLSNIController(g.sni, cfg=fql or FQLConfig(), seed=seed, guard=g.guard, v_limit=g.v_limit)
    if kind == "fql-stiffness":
        return StiffnessFQLController(g.sni, e_scale=g.e_scale, cfg=stiffness or StiffnessConfig(), seed=seed,
                                      guard=g.guard, v_limit=g.v_limit)
    if kind == "fuzzy-sni":
        return FuzzySNIController(g.sni, e_scale=g.e_scale, guard=g.guard, v_limit=g.v_limit)
    return PIDController(g.pid, v_limit=g.v_limit)
