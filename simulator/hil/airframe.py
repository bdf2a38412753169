"""The PX4 parameter file of the vehicle we simulate, and applying it to PX4 over MAVLink.

File format (``simulator/vehicles/px4_paper_hil.params``): one ``param set NAME VALUE`` a
line, ``#`` comments, so it also pastes into PX4's ``pxh>`` shell. A value with a decimal
point or an exponent is a float; the type actually sent is the one PX4 reports for the name
(PARAM_REQUEST_READ first), so an INT32 parameter is never sent as a float.

``airframe_params(vehicle)`` derives the airframe part from ``VehicleParams`` (geometry,
rotor spin, thrust) in PX4's motor order (``simulator.hil.actuators``); the test checks the
shipped file against it. ``ParamApplier`` sets a file's parameters through PX4's GCS link
(PX4 sends it from UDP 18570 to 14550; we listen on 14550 and answer), reads every value
back, then keeps listening and measures PX4's clock (SYSTEM_TIME) against ours.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from simulator.hil.actuators import PX4_TO_ROTOR
from simulator.params import VehicleParams

VEHICLES_DIR = Path(__file__).resolve().parent.parent / "vehicles"
AIRFRAME_FILE = VEHICLES_DIR / "px4_paper_hil.params"
MOCAP_EKF2_FILE = VEHICLES_DIR / "px4_mocap_ekf2.params"
NO_GPS_PARAMS = {"EKF2_GPS_CTRL": 0, "SYS_HAS_GPS": 0}  # vision-only lab, no GNSS (--px4-gps none)


def parse_params(text: str, where: str = "params") -> dict[str, float | int]:
    """NAME -> value from ``param set NAME VALUE`` lines (``set-default`` too)."""
    out: dict[str, float | int] = {}
    for n, raw in enumerate(text.splitlines(), 1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        parts = line.split()
        if len(parts) != 4 or parts[0] != "param" or parts[1] not in ("set", "set-default"):
            raise ValueError(f"{where}:{n}: expected 'param set NAME VALUE', got {raw.strip()!r}")
        name, value = parts[2].upper(), parts[3]
        if len(name) > 16:
            raise ValueError(f"{where}:{n}: PX4 parameter names have at most 16 characters: {name}")
        try:
            out[name] = float(value) if any(c in value for c in ".eE") else int(value)
        except ValueError:
            raise ValueError(f"{where}:{n}: {name}: {value!r} is not a number") from None
    return out


def load_params(path: str | Path) -> dict[str, float | int]:
    path = Path(path)
    try:
        return parse_params(path.read_text(), str(path))
    except OSError as exc:
        raise ValueError(f"{path}: cannot read parameter file: {exc}") from exc


def airframe_params(v: VehicleParams) -> dict[str, float | int]:
    """PX4 control-allocation parameters for our plus-frame vehicle, PX4 motor order."""
    # our rotors (simulator.mixer): position FRD and spin (+1 counter-clockwise from above)
    pos = {1: (-v.arm_m, 0.0), 2: (0.0, -v.arm_m), 3: (v.arm_m, 0.0), 4: (0.0, v.arm_m)}
    ccw = {1: 1, 2: -1, 3: 1, 4: -1}
    km = round(v.km_n_m_s2 / v.kf_n_s2, 6)  # drag torque per thrust, m
    out: dict[str, float | int] = {"CA_AIRFRAME": 0, "CA_ROTOR_COUNT": 4}
    for ch, rotor in enumerate(PX4_TO_ROTOR):
        px, py = pos[rotor]
        out[f"CA_ROTOR{ch}_PX"] = round(px, 6)
        out[f"CA_ROTOR{ch}_PY"] = round(py, 6)
        out[f"CA_ROTOR{ch}_KM"] = ccw[rotor] * km  # PX4: positive = counter-clockwise
        out[f"CA_ROTOR{ch}_CT"] = round(v.kf_n_s2 * v.rotor_speed_max_rad_s ** 2, 4)  # N at output 1
        out[f"PWM_MAIN_FUNC{ch + 1}"] = 101 + ch  # channel i+1 = Motor i+1
    out["THR_MDL_FAC"] = 0.0  # thrust linear in the output (simulator.hil.actuators)
    out["MPC_THR_HOVER"] = round(v.hover_thrust_norm, 3)
    return out


@dataclass
class ClockWatch:
    """PX4's SYSTEM_TIME time_boot_ms against the time of our last HIL_SENSOR when it arrives (ms,
    both truncated to ms as PX4 does): 0 .. one step (4 ms) when lockstep holds, plus delivery."""

    samples: int = 0
    lag_ms: list = field(default_factory=list)  # ours - PX4's, one per SYSTEM_TIME

    def summary(self) -> dict:
        lags = sorted(self.lag_ms)
        if not lags:
            return {"samples": 0}
        pick = lambda q: round(lags[min(len(lags) - 1, int(q * len(lags)))], 3)  # noqa: E731
        return {"samples": len(lags), "lag_ms_min": round(lags[0], 3), "lag_ms_p50": pick(0.5),
                "lag_ms_p99": pick(0.99), "lag_ms_max": round(lags[-1], 3)}


class ParamApplier(threading.Thread):
    """Sets parameters on PX4 once its MAVLink GCS link is up, then watches its clock."""

    def __init__(self, params: dict, url: str, px4_time_usec, log, timeout_s: float = 120.0,
                 origin: tuple[float, float, float] | None = None) -> None:
        super().__init__(name="px4-params", daemon=True)
        self.origin = origin  # (lat deg, lon deg, alt m): SET_GPS_GLOBAL_ORIGIN for a vehicle without GNSS
        self.params, self.url, self.px4_time_usec, self.log = dict(params), url, px4_time_usec, log
        self.timeout_s = timeout_s
        self.applied: dict[str, float] = {}
        self.errors: dict[str, str] = {}
        self.done = threading.Event()
        self.clock = ClockWatch()
        self._halt = threading.Event()
        self.link = None

    def stop(self) -> None:
        self._halt.set()

    def run(self) -> None:
        from sitl_bridge import connect
        from sitl_bridge.connection import LinkError
        try:
            self.link = connect(self.url, wait_heartbeat_s=self.timeout_s, heartbeat_rate_hz=1.0)
        except (LinkError, OSError) as exc:
            self.errors["*"] = f"no PX4 on {self.url}: {exc}"
            self.log(f"px4 params: {self.errors['*']}")
            self.done.set()
            return
        link = self.link
        link.on("SYSTEM_TIME", self._on_system_time)
        try:
            link.set_message_interval("SYSTEM_TIME", 10.0)
        except Exception as exc:  # the clock watch is a measurement, not a requirement
            self.errors["SYSTEM_TIME"] = str(exc)
        for name, value in self.params.items():
            if self._halt.is_set():
                break
            try:
                link.get_param(name, timeout_s=2.0, retries=5)  # learns PX4's type for the name
                self.applied[name] = link.set_param(name, float(value), timeout_s=2.0, retries=5)
            except Exception as exc:  # ParamError, LinkError: report, go on with the rest
                self.errors[name] = str(exc)
        self.log(f"px4 params: {len(self.applied)} of {len(self.params)} set on PX4 over {self.url}"
                 + (f"; failed: {self.errors}" if self.errors else ""))
        if self.origin is not None:
            self._send_origin()
        self.done.set()
        self._halt.wait()
        link.close()

    def _send_origin(self) -> None:
        """The EKF origin, as a motion-capture lab's ground station sets it: without it a
        vision-only PX4 has no global position, and Hold (its mode after boot) cannot arm."""
        lat, lon, alt = self.origin
        for _ in range(3):
            self.link.send_msg("set_gps_global_origin", self.link.target_system, int(round(lat * 1e7)),
                               int(round(lon * 1e7)), int(round(alt * 1e3)), 0)
            if self._halt.wait(0.5):
                return
        self.log(f"px4 params: EKF origin set to {lat:.7f}, {lon:.7f}, {alt:.1f} m (SET_GPS_GLOBAL_ORIGIN)")

    def _on_system_time(self, m) -> None:
        self.clock.samples += 1
        self.clock.lag_ms.append(self.px4_time_usec() // 1000 - m.time_boot_ms)
