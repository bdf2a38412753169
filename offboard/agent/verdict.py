"""A flight's verdict: how it ended, why, and the exit code that says so.

``completed`` (exit 0) only when every phase ran as planned (the mission's own landing,
touchdown, disarm), the vehicle stayed inside the fence and control authority held.
Everything else is a failing status with its cause (the event that decided it), one exit
code per class (docs/agent.md, "Exit codes"):

| status | exit | class |
|---|---|---|
| completed | 0 | the mission as planned |
| crashed | 1 | an exception inside the agent (a bug; the vehicle was asked to AUTO.LAND) |
| bad_input | 2 | a mission, option, key or vehicle file error; nothing flew |
| link_lost | 3 | no vehicle link: cannot connect, HEARTBEAT lost, the simulator died |
| failsafe | 4 | a safety reaction ended the mission: pose lost, geofence, left OFFBOARD, disarmed in flight, no touchdown |
| lost_control | 5 | a control-authority monitor tripped (offboard.agent.monitors) |
| refused | 6 | the vehicle refused OFFBOARD/arming, or the pre-arm check refused to arm |
| interrupted | 130 | Ctrl-C or SIGTERM |

The first failure decides, with one exception: a lost link overrides a pose-loss failsafe
(when the simulator or the vehicle dies, the poses stop first, then the link).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

EXIT_CODES = {"completed": 0, "crashed": 1, "bad_input": 2, "link_lost": 3, "failsafe": 4,
              "lost_control": 5, "refused": 6, "interrupted": 130}
RUNNING = "running"


@dataclass
class Verdict:
    status: str = RUNNING
    cause: str = ""
    detail: str = ""
    t_s: float = math.nan

    @property
    def exit_code(self) -> int | None:
        """None while running."""
        return EXIT_CODES.get(self.status)

    @property
    def failed(self) -> bool:
        return self.status not in (RUNNING, "completed")

    def fail(self, status: str, cause: str, detail: str, t_s: float) -> bool:
        """Record a failure; True if it became (or replaced) the verdict."""
        if status not in EXIT_CODES or status == "completed":
            raise ValueError(f"not a failing status: {status!r}")
        overrides = status == "link_lost" and self.status == "failsafe" and self.cause == "pose_lost"
        if self.status != RUNNING and not overrides and not (status == "crashed"):
            return False
        self.status, self.cause, self.detail, self.t_s = status, cause, detail, t_s
        return True

    def complete(self) -> None:
        """The mission ended as planned (only if nothing failed)."""
        if self.status == RUNNING:
            self.status = "completed"

    def as_dict(self) -> dict:
        return {"status": self.status, "exit_code": self.exit_code, "cause": self.cause,
                "detail": self.detail, "t_s": self.t_s if math.isfinite(self.t_s) else None}
