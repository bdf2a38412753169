"""HIL_ACTUATOR_CONTROLS -> our rotor speeds: PX4's motor order and output range.

What PX4 v1.15.4 sends (SimulatorMavlink::actuator_controls_from_outputs, PWMSim::updateOutputs):
``controls[i]`` is output channel i+1 (PWM_MAIN_FUNCi+1 = Motor i+1 in our airframe file),
scaled to [0, 1] for a non-reversible motor, all zero while disarmed; ``mode`` has bit 128
(MAV_MODE_FLAG_SAFETY_ARMED) when armed; ``flags`` bit 0 = lockstep.

Motor order: PX4's quadrotor + (the order of its "Quadrotor +" airframes): motor 1 right
(+y), 2 left (-y), 3 front (+x), 4 back (-x). Our rotors (``simulator.mixer``) are 1 back,
2 left, 3 front, 4 right, so PX4 motor 1..4 drives our rotor 4, 2, 3, 1. The spin directions
are ours (front/back counter-clockwise, left/right clockwise: the mirror of PX4's stock
Quadrotor +); the airframe file gives PX4 their signs (CA_ROTORn_KM), so its control
allocation computes the right yaw torque.

Output range: with THR_MDL_FAC = 0 (the airframe file) PX4 assumes thrust linear in the
output, so output u gives the rotor ``u`` x its maximum thrust: w = w_max sqrt(u) (our rotor
thrust is kf w^2). Non-finite outputs count and stop that rotor; outputs clip to [0, 1].
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from simulator.params import VehicleParams

# PX4 output channel (0-based) -> our rotor number (1-based, simulator.mixer layout)
PX4_TO_ROTOR = (4, 2, 3, 1)
MODE_FLAG_ARMED = 128
FLAG_LOCKSTEP = 1


@dataclass(frozen=True)
class ActuatorCommand:
    """One HIL_ACTUATOR_CONTROLS as our plant needs it."""

    time_usec: int
    rotor_speed_rad_s: np.ndarray  # our rotor order 1..4
    armed: bool
    lockstep: bool


class ActuatorMap:
    """Maps PX4's normalised motor outputs to our rotor speed commands (rad/s)."""

    def __init__(self, params: VehicleParams) -> None:
        self.w_max = params.rotor_speed_max_rad_s
        self.w_min = params.rotor_speed_min_rad_s
        self.nonfinite = 0  # output values that were NaN/inf
        self._cmd = np.zeros(4)

    def rotor_speeds(self, controls) -> np.ndarray:
        """Our rotor speeds (rad/s, rotors 1..4) for PX4's controls[0..3] in [0, 1]."""
        out = np.zeros(4)
        for ch, rotor in enumerate(PX4_TO_ROTOR):
            u = float(controls[ch])
            if not math.isfinite(u):
                self.nonfinite += 1
                u = 0.0
            u = min(1.0, max(0.0, u))
            out[rotor - 1] = max(self.w_min, self.w_max * math.sqrt(u))
        return out

    def command(self, msg) -> ActuatorCommand:
        """An ActuatorCommand from a decoded pymavlink HIL_ACTUATOR_CONTROLS."""
        armed = bool(msg.mode & MODE_FLAG_ARMED)
        w = self.rotor_speeds(msg.controls) if armed else np.zeros(4)
        return ActuatorCommand(int(msg.time_usec), w, armed, bool(msg.flags & FLAG_LOCKSTEP))
