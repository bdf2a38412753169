"""The agent's references (a mixin of offboard.agent.loop.Agent): the mission's reference at a
pose time relative to the arming pose, evaluated one period ahead after the send, and the
agent's own landing (where the vehicle is, or at the nearest point inside the fence)."""

from __future__ import annotations

from offboard.agent import safety
from offboard.agent.estimator import State
from offboard.mission import RefPoint


class ReferenceMixin:
    def _phase_kind(self, ref: RefPoint) -> str:
        if self._land_override is not None:
            return "land"
        return self.mission.phases[ref.phase_index].kind

    def _rel(self, s: State) -> tuple[float, float, float]:
        x0, y0, d0 = self.origin.pos_ned_m
        return s.pos_ned_m[0] - x0, s.pos_ned_m[1] - y0, d0 - s.pos_ned_m[2]

    def _reference_ahead(self, t: float, s: State, rel) -> RefPoint:
        """The reference at t, from the one evaluated ahead after the last send when t is
        the pose time it was evaluated for (the usual case), else evaluated now. Exact either
        way: the same function of the same t (and the same landing override)."""
        ahead = self._ref_ahead
        self._ref_ahead = None
        if ahead is not None and ahead[0] == t and ahead[1] is self._land_override:
            self.counts["refs_ahead"] += 1
            return ahead[2]
        return self._reference(t, s, rel)

    def _prepare_next_reference(self) -> None:
        """After the send: evaluate the reference for the pose due next (one period on in the
        pose clock, computed exactly as the estimator computes its time from time_usec)."""
        last = self.estimator.last_pose
        if last is None or self.phase != "flying":
            return
        t_next = (last.time_usec + self._period_usec) * 1e-6
        self._ref_ahead = (t_next, self._land_override, self._reference(t_next, None, None))

    def _reference(self, t: float, s: State, rel) -> RefPoint:
        tm = t - self.t_arm
        ref = self.traj(tm, self.cascade.ff_preview_s)
        if self._land_override is None:
            return ref
        t0, h0, x, y = self._land_override
        h = max(h0 - self.cfg.agent_land_speed_m_s * max(0.0, t - t0), -0.2)  # t0: descent start
        return RefPoint(tm, ref.phase_index, "land", x, y, h, ref.yaw, None, None, False)

    def _start_agent_land(self, t: float, s: State, into_fence: bool = False, hold_s: float = 0.0) -> None:
        """Land where the vehicle is (or at the nearest point inside the fence), after holding
        its height for ``hold_s``."""
        rel = self._rel(s)
        x, y = rel[0], rel[1]
        if into_fence:
            x, y = safety.clamp_into_fence(x, y, self.mission.limits)
        self._land_override = (t + hold_s, max(rel[2], 0.0), x, y)
