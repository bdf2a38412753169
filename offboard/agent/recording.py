"""What the agent records: the CSV row of each period, the metrics record, timing, the
rejection counters and summary.json (live every second, whole at the end). A mixin of
``offboard.agent.loop.Agent``: it reads the agent's state, never shapes a setpoint."""

from __future__ import annotations

import math
import time

import numpy as np

from offboard.agent.estimator import State
from offboard.agent.cascade import Command
from offboard.mission import RefPoint

CHANNELS = ("x", "y", "z", "roll", "pitch", "yaw")


class RecordingMixin:
    def _columns(self) -> list[str]:
        cols = ["t_s", "t_mission_s", "phase"]
        for c in CHANNELS:
            cols += [f"ref_{c}", c]
        cols += ["vx", "vy", "vz", "p", "q", "r",
                 "sp_qw", "sp_qx", "sp_qy", "sp_qz", "sp_p", "sp_q", "sp_r", "sp_thrust_norm",
                 "thrust_n", "hover_norm", "bias_x_m_s2", "bias_y_m_s2"]
        cols += [f"v_{n}" for n in self.cascade.ch]
        cols += [f"ff_{n}" for n in self._ff_cols]
        cols += [f"gain_{ch}_{k}" for ch, k in self._gain_cols]
        cols += ["pose_age_ms", "pose_latency_ms", "vehicle_att_err_deg", "predicted", "compute_ms", "period_ms"]
        return cols

    def _record(self, t: float, ref: RefPoint, s: State, cmd: Command | None, kind: str) -> None:
        """The period's CSV row (a tuple, formatted by the log's writer thread) and the metrics
        record; runs after the setpoint has been sent."""
        tm = t - self.t_arm
        x, y, z = s.pos_ned_m
        roll, pitch, yaw = s.euler_rad
        if cmd is not None:
            r = cmd.refs_abs
            rx, ry, rz, rroll, rpitch, ryaw = r["x"], r["y"], r["z"], r["roll"], r["pitch"], r["yaw"]
        else:
            x0, y0, d0 = self.origin.pos_ned_m
            rx, ry, rz, rroll, rpitch, ryaw = (x0 + ref.x, y0 + ref.y, d0 - ref.h, 0.0, 0.0,
                                               self.origin.yaw_rad + ref.yaw)
        head = (t, tm, ref.phase, rx, x, ry, y, rz, z, rroll, roll, rpitch, pitch, ryaw, yaw,
                *s.vel_ned_m_s, *s.rates_frd_rad_s)
        if cmd is not None:
            gains = self.cascade.gains()
            v = cmd.v
            body = (*cmd.quat_wxyz, *cmd.rates_frd_rad_s, cmd.thrust_norm, cmd.thrust_n, self.hover.value,
                    *self.bias.value,
                    *[v.get(n, math.nan) for n in self.cascade.ch],
                    *[cmd.ff.get(n, math.nan) for n in self._ff_cols],
                    *[gains[ch].get(k, math.nan) for ch, k in self._gain_cols])
        else:
            body = self._nan_body_head + (self.hover.value, *self.bias.value) + self._nan_body_tail
        age_ms = self._age_s * 1e3
        self.log.row(head + body + (age_ms, self._latency_ms, math.degrees(self._vehicle_att_err),
                                    int(s.predicted), self.compute_ms.last,
                                    self.period_ms.last))
        if kind in ("track", "hold"):  # what the metrics cover
            self._rec.append(tm, (rx, ry, rz, rroll, rpitch, ryaw), (x, y, z, roll, pitch, yaw))
        p = self.progress
        p.t_s, p.mission_phase, p.late = tm, ref.phase, self.counts["late_poses"]
        p.errors = {"x": rx - x, "y": ry - y, "z": rz - z, "roll": rroll - roll, "pitch": rpitch - pitch,
                    "yaw": (ryaw - yaw + math.pi) % (2 * math.pi) - math.pi}

    def metrics(self) -> dict:
        """RMSE, SO, settling time per channel over the track and hold phases."""
        if len(self._rec) < 10:
            return {}
        return self._rec.summary()

    def timing(self, nominal_ms: float) -> dict:
        """p50/p99/max (ms) of compute (pose in -> setpoint sent), the control law inside it, the
        logging after it, and the period jitter |period - nominal|."""
        out: dict[str, float] = {"period_nominal_ms": nominal_ms}
        series = {"compute": self.compute_ms, "control": self.control_ms, "log": self.log_ms,
                  "period_jitter": self.jitter_ms}
        for name, v in series.items():  # whole-flight percentiles, to 1 % (flight_stats)
            out[f"{name}_p50_ms"] = v.percentile(50)
            out[f"{name}_p99_ms"] = v.percentile(99)
            out[f"{name}_max_ms"] = v.max
        return out

    def _gc_summary(self) -> dict:
        """Collections the pacer ran after sends, per generation, and their durations (ms)."""
        p = np.asarray(self.gc.pause_ms) if self.gc.pause_ms else np.zeros(1)
        return {"paced": self.gc.enabled, "collections": list(self.gc.collections),
                "pause_p50_ms": float(np.percentile(p, 50)), "pause_p99_ms": float(np.percentile(p, 99)),
                "pause_max_ms": float(p.max())}

    def _check_log_health(self) -> None:
        """A log file that could not be written (disk full) is an event, once: what was lost."""
        c = self.log.counters
        if c.error and not self._log_error_reported:
            self._log_error_reported = True
            self._event("log_write_failed", f"{c.error}; rows dropped so far {c.rows_dropped}, failed flushes "
                        f"{c.flush_failures} (rows buffered then are lost), events dropped {c.events_dropped}; "
                        "the flight goes on", rows_dropped=c.rows_dropped, flush_failures=c.flush_failures)

    def _report_rejections(self) -> None:
        """events.jsonl: a ``rejected_input`` event (totals by port and reason) each second in
        which something new was rejected."""
        now = self.rejections()
        now["pose_gate"].pop("acquiring", None)  # the first lock, not a rejection of real input
        if now != self._rejections_reported and any(now.values()):
            self._rejections_reported = now
            self._event("rejected_input", "; ".join(f"{k}: {v}" for k, v in now.items() if v), totals=now)

    def _link_stats(self) -> dict | None:
        """The vehicle link's receive statistics: port, pinned peer, accepted, rejected by
        reason, signing (sitl_bridge.connection.Link.rx_stats)."""
        stats = getattr(self.link, "rx_stats", None)
        try:
            return stats() if stats is not None else None
        except Exception as exc:  # statistics never cost the summary
            return {"error": str(exc)}

    def rejections(self) -> dict:
        """Every rejected input, by port and reason (summary.json, docs/security.md)."""
        out = {"pose_gate": {k: v for k, v in self.gate.counts.items() if v}}
        src = getattr(self.pose, "rejections", None)
        if src is not None:
            out[f"pose_source {getattr(self.pose, 'url', type(self.pose).__name__)}"] = dict(src)
        rej = getattr(self.link, "rx_rejects", None)
        if rej is not None:
            out[f"vehicle_link {self.link.endpoint}"] = dict(rej)
        return out

    def _summary(self, live: bool = False) -> dict:
        """The run's summary; ``live``: the cheap form written every second during the flight
        (no metrics, no timing percentiles)."""
        nominal_ms = self.cfg.period_s / self.cfg.clock_rate * 1e3
        metrics = None
        if not live:
            try:
                metrics = self.metrics()
            except Exception as exc:  # metrics must never cost the log
                metrics = {"error": str(exc)}
        return {
            "mission": self.mission.name, "mission_source": self.mission.source,
            "controller": self.cfg.controller, "setpoint": self.cfg.setpoint,
            "speed": self.cfg.clock_rate, "vehicle": self.vehicle_label, "status": self.status,
            "exit_code": self.verdict.exit_code, "verdict": self.verdict.as_dict(), "live": live,
            "phase": self.phase, "error": self.error, "metrics": metrics, "events": self.log.events,
            "rejections": self.rejections(),
            "vehicle_link": self._link_stats(),
            "authority": {"tripped": self.monitor.tripped, "longest_run_s": dict(self.monitor.worst)},
            "log": {"error": self.log.counters.error, "flush_failures": self.log.counters.flush_failures,
                    "events_dropped": self.log.counters.events_dropped,
                    "summary_failures": self.log.counters.summary_failures,
                    "rows_on_disk": self.log.counters.rows_on_disk, "rows_lost": self.log.counters.rows_lost},
            "counts": dict(self.counts, rows=self.log.rows, rows_written=self.log.counters.rows_written,
                           rows_dropped=self.log.counters.rows_dropped, forwarded_poses=
                           self.forwarder.sent if self.forwarder else 0),
            "hover_thrust_norm": {"initial": getattr(self, "hover_initial", None),
                                  "final": self.hover.value if self.hover else None},
            "drag_per_s": {"value": getattr(self, "drag_per_s", None), "known": getattr(self, "drag_known", None)},
            "accel_bias_ned_m_s2": {"final": list(self.bias.value), "updates": self.bias.updates,
                                    "enabled": self.bias.cfg.enabled},
            "timing": None if live else self.timing(nominal_ms),
            "gc": self._gc_summary(),
            "flight_s": (self._t - self.t_arm) if math.isfinite(self.t_arm) else 0.0,
            "wall_s": time.monotonic() - self._wall0,
            "files": {"csv": str(self.log.csv_path), "events": str(self.log.events_path),
                      "summary": str(self.log.summary_path)},
        }
