"""Pre-arm: can the vehicle land without the agent?

When the agent dies, its setpoints stop: PX4 runs the offboard-loss action COM_OBL_RC_ACT
after COM_OF_LOSS_T (v1.15: 0 Position, 1 Altitude, 2 Stabilized, 3 Return, 4 Land, 5 Hold,
6 Terminate, 7 Disarm) and, when that mode's requirements fail, falls back along its chain
(Position -> Altitude -> Stabilized; Hold/Return -> Land -> Descend). A vehicle whose
position comes from the agent's forwarded poses (the motion-capture lab) loses its position
with the agent, so Position/Altitude end in Stabilized, a manual mode that nobody flies.
``offboard_loss_outcome`` says where each action ends and whether that is a landing.
"""

from __future__ import annotations

from dataclasses import dataclass

ACTIONS = {0: "Position", 1: "Altitude", 2: "Stabilized", 3: "Return", 4: "Land", 5: "Hold",
           6: "Terminate", 7: "Disarm"}
LAND_VALUE = 4


@dataclass(frozen=True)
class OffboardLossOutcome:
    action: int
    ends_in: str  # what the vehicle ends up doing without the agent
    lands: bool  # True: it lands and disarms by itself

    @property
    def text(self) -> str:
        name = ACTIONS.get(self.action, f"unknown ({self.action})")
        return f"COM_OBL_RC_ACT = {self.action} ({name}): {self.ends_in}"


def offboard_loss_outcome(action: int, own_position: bool) -> OffboardLossOutcome:
    """Where PX4's offboard-loss action ends when the agent is gone. ``own_position``: the
    vehicle keeps a position without the agent's poses (GPS, its own vision)."""
    if action in (3, 4, 5):
        how = {3: "returns and lands" if own_position else "no position: lands in place",
               4: "lands in place", 5: "holds, then lands when its battery failsafe acts"
               if own_position else "no position: lands in place"}[action]
        lands = action != 5 or not own_position
        return OffboardLossOutcome(action, how, lands)
    if action == 0:
        return OffboardLossOutcome(action, "holds position until a pilot takes over" if own_position
                                   else "no position: falls back to Altitude, then Stabilized (manual)",
                                   False)
    if action == 1:
        return OffboardLossOutcome(action, "holds altitude, drifting, until a pilot takes over", False)
    if action == 2:
        return OffboardLossOutcome(action, "Stabilized, a manual mode: needs a pilot", False)
    if action == 6:
        return OffboardLossOutcome(action, "flight termination: motors off in the air", False)
    if action == 7:
        return OffboardLossOutcome(action, "disarms in the air", False)
    return OffboardLossOutcome(action, "unknown action", False)
