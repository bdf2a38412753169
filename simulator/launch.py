"""Start the MAVLink simulator as a subprocess and hand back where to talk to it.

```python
from simulator.launch import SimConfig, FaultConfig, start_simulator
with start_simulator(SimConfig(speed=10.0, offboard_port=free_udp_port(), ...)) as sim:
    sim.offboard_url   # 'udpin://127.0.0.1:<offboard_port>' for the client
    sim.pose_url       # 'udpin://127.0.0.1:<pose_port>' where the mocap stream arrives
```
The vehicle runs in its own process (``python -m simulator ...``) so that it has a core of
its own; ``start_simulator`` returns once the process reports that its sockets are bound
and its loop runs: the vehicle then boots as PX4 does (``SimConfig.preflight_s``,
``simulator.boot``), so a client waits for it to be ready to arm. ``stop()`` sends SIGINT, waits, then kills on timeout.
"""

from __future__ import annotations

import json
import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass, field

from simulator.boot import BUILTIN_PREFLIGHT_S, BootModel

READY_TAG = "FQLSNI_SIM_READY"
STATS_TAG = "FQLSNI_SIM_STATS"
WIND_MODELS = ("none", "dryden", "gust", "both", "steady", "all")


@dataclass(frozen=True)
class FaultConfig:
    """Impairments of the simulated vehicle, for proving that readiness checks can fail.

    Defaults are a healthy vehicle. Times are simulated (equal to wall time at speed 1).
    """

    pose_rate_hz: float = 100.0  # mocap stream rate
    pose_latency_ms: float | None = None  # None: the mocap model's nominal latency (10 ms)
    pose_dropout: float = 0.0  # probability that a mocap frame is lost
    link_delay_ms: float = 0.0  # one-way delay added in each direction of both MAVLink links
    link_loss: float = 0.0  # probability that a MAVLink datagram is lost, each direction
    no_heartbeat: bool = False  # the vehicle never sends HEARTBEAT
    param_overrides: dict = field(default_factory=dict)  # PX4 name -> value, applied at boot

    def validate(self) -> "FaultConfig":
        if not (math.isfinite(self.pose_rate_hz) and 0.0 < self.pose_rate_hz <= 1000.0):
            raise ValueError(f"pose_rate_hz must be in (0, 1000], got {self.pose_rate_hz!r}")
        if self.pose_latency_ms is not None and not (math.isfinite(self.pose_latency_ms)
                                                     and 0.0 <= self.pose_latency_ms <= 10000.0):
            raise ValueError(f"pose_latency_ms must be in [0, 10000], got {self.pose_latency_ms!r}")
        for name in ("pose_dropout", "link_loss"):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0.0 <= v <= 1.0):
                raise ValueError(f"{name} must be a probability in [0, 1], got {v!r}")
        if not (math.isfinite(self.link_delay_ms) and 0.0 <= self.link_delay_ms <= 10000.0):
            raise ValueError(f"link_delay_ms must be in [0, 10000], got {self.link_delay_ms!r}")
        from simulator.px4_params import ParamStore, build_specs
        probe = ParamStore(build_specs())
        for k, v in self.param_overrides.items():
            if k == "MPC_THR_HOVER":
                continue  # its default depends on the vehicle; range still checked at boot
            probe.set(k, v)  # raises ParamError (a ValueError) naming the parameter
        return self


@dataclass(frozen=True)
class SimConfig:
    """How to run the simulator: physics options, addresses, faults."""

    speed: float = 1.0
    wind: str = "none"
    uncertainty: float = 0.0
    seed: int = 0
    sysid: int = 1
    offboard_port: int = 14540  # where the offboard-API client listens
    vehicle_port: int = 14580  # the vehicle's own port on that link
    gcs_port: int = 14550  # where a ground station listens (0: no GCS link)
    gcs_local_port: int = 0  # the vehicle's own port on the GCS link (0: any free port)
    pose_port: int = 14560  # where the mocap stream is sent (0: no pose stream)
    host: str = "127.0.0.1"  # where clients are
    bind_host: str = "127.0.0.1"  # what the vehicle binds to (loopback unless asked)
    own_position: bool = False  # give the vehicle its own position estimate (as SIH's GPS)
    pose_position_std_m: float = 3e-4
    pose_attitude_std_deg: float = 0.15
    vehicle_file: str | None = None  # TOML with VehicleParams fields
    faults: FaultConfig = FaultConfig()
    ready_timeout_s: float = 60.0
    allow_sysids: tuple[int, ...] = ()  # who may send to the vehicle (empty: anyone, as PX4)
    signing_key: str | None = None  # signing key file (PX4's SD-card key); None: key in memory only
    truth_log: str | None = None  # CSV of the plant's true state (+ '.events.jsonl'); None: none
    # boot (simulator.boot): arming refused and no attitude telemetry until then, simulated s;
    # short here (the built-in simulator of `fqlsni fly`); `fqlsni sim` defaults to PX4 SIH's 36.5 s
    preflight_s: float = BUILTIN_PREFLIGHT_S

    def validate(self) -> "SimConfig":
        if not (math.isfinite(self.speed) and 0.0 < self.speed <= 1000.0):
            raise ValueError(f"speed must be in (0, 1000], got {self.speed!r}")
        if self.wind not in WIND_MODELS:
            raise ValueError(f"wind must be one of {', '.join(WIND_MODELS)}, got {self.wind!r}")
        if not (math.isfinite(self.uncertainty) and -0.9 < self.uncertainty < 10.0):
            raise ValueError(f"uncertainty must be a fraction in (-0.9, 10), got {self.uncertainty!r}")
        if not (1 <= self.sysid <= 250):
            raise ValueError(f"sysid must be in 1..250, got {self.sysid}")
        for name in ("offboard_port", "vehicle_port", "gcs_port", "gcs_local_port", "pose_port"):
            if not (0 <= getattr(self, name) <= 65535):
                raise ValueError(f"{name} must be in 0..65535, got {getattr(self, name)}")
        if self.offboard_port == 0:
            raise ValueError("offboard_port must be a real port (the client listens there)")
        for name in ("pose_position_std_m", "pose_attitude_std_deg"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"{name} must be finite and >= 0, got {v!r}")
        self.faults.validate()
        BootModel(self.preflight_s)  # ValueError naming preflight_s
        for sid in self.allow_sysids:
            if not (isinstance(sid, int) and 1 <= sid <= 255):
                raise ValueError(f"allow_sysids: a MAVLink system id is 1..255, got {sid!r}")
        if self.signing_key is not None:
            from sitl_bridge.signing import read_key_file
            if os.path.exists(self.signing_key):
                read_key_file(self.signing_key)  # SigningKeyError (a ValueError): mode, format
            elif not os.path.isdir(os.path.dirname(os.path.abspath(self.signing_key))):
                raise ValueError(f"signing_key: the directory of {self.signing_key} does not exist")
        if self.truth_log is not None:
            parent = os.path.dirname(os.path.abspath(self.truth_log))
            if not os.path.isdir(parent):
                raise ValueError(f"truth_log: directory {parent} does not exist")
        return self

    def to_argv(self) -> list[str]:
        """The ``python -m simulator`` arguments for this configuration."""
        f = self.faults
        argv = ["--speed", repr(self.speed), "--wind", self.wind, "--uncertainty", repr(self.uncertainty),
                "--seed", str(self.seed), "--sysid", str(self.sysid),
                "--offboard-port", str(self.offboard_port), "--vehicle-port", str(self.vehicle_port),
                "--gcs-port", str(self.gcs_port), "--gcs-local-port", str(self.gcs_local_port),
                "--pose-port", str(self.pose_port), "--host", self.host, "--bind", self.bind_host,
                "--pose-noise-m", repr(self.pose_position_std_m),
                "--pose-noise-deg", repr(self.pose_attitude_std_deg),
                "--fault-pose-rate-hz", repr(f.pose_rate_hz), "--fault-pose-dropout", repr(f.pose_dropout),
                "--fault-link-delay-ms", repr(f.link_delay_ms), "--fault-link-loss", repr(f.link_loss),
                "--preflight-s", repr(self.preflight_s)]
        if f.pose_latency_ms is not None:
            argv += ["--fault-pose-latency-ms", repr(f.pose_latency_ms)]
        if f.no_heartbeat:
            argv.append("--fault-no-heartbeat")
        for k, v in f.param_overrides.items():
            argv += ["--param", f"{k}={v!r}"]
        if self.own_position:
            argv.append("--own-position")
        if self.vehicle_file:
            argv += ["--vehicle", str(self.vehicle_file)]
        for sid in self.allow_sysids:
            argv += ["--allow-sysid", str(sid)]
        if self.signing_key is not None:
            argv += ["--signing-key", str(self.signing_key)]
        if self.truth_log is not None:
            argv += ["--truth-log", str(self.truth_log)]
        return argv


def free_udp_port(host: str = "127.0.0.1") -> int:
    """A UDP port that is free right now on host (bind to 0 and ask)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


class SimulatorError(RuntimeError):
    """The simulator process failed to start or died."""


class SimHandle:
    """A running simulator process. Use as a context manager, or call stop()."""

    def __init__(self, cfg: SimConfig, proc: subprocess.Popen, info: dict, out: deque, err: deque) -> None:
        self.config = cfg
        self.proc = proc
        self.info = info
        self._out = out
        self._err = err
        self.stats: dict | None = None
        self.returncode: int | None = None

    @property
    def offboard_url(self) -> str:
        return f"udpin://{self.config.host}:{self.config.offboard_port}"

    @property
    def pose_url(self) -> str:
        return f"udpin://{self.config.host}:{self.config.pose_port}"

    @property
    def gcs_url(self) -> str:
        return f"udpin://{self.config.host}:{self.config.gcs_port}"

    @property
    def vehicle_address(self) -> tuple[str, int]:
        return (self.config.bind_host, int(self.info["vehicle_port"]))

    @property
    def pid(self) -> int:
        return self.proc.pid

    def alive(self) -> bool:
        return self.proc.poll() is None

    def log_tail(self, n: int = 40) -> str:
        return "\n".join(list(self._err)[-n:])

    def stop(self, timeout_s: float = 10.0) -> int:
        """Stop cleanly (SIGINT), kill after timeout_s; returns the exit code."""
        if self.proc.poll() is None:
            try:
                self.proc.send_signal(signal.SIGINT)
                self.proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=5.0)
        self.returncode = self.proc.returncode
        deadline = time.monotonic() + 2.0
        while self.stats is None and time.monotonic() < deadline:
            for line in list(self._out):
                if line.startswith(STATS_TAG):
                    try:
                        self.stats = json.loads(line[len(STATS_TAG):])
                    except ValueError:
                        pass
            if self.stats is None:
                time.sleep(0.02)
        return self.returncode

    def __enter__(self) -> "SimHandle":
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


def _pump(stream, sink: deque, ready: threading.Event | None, info: dict) -> None:
    for raw in iter(stream.readline, ""):
        line = raw.rstrip("\n")
        sink.append(line)
        if ready is not None and line.startswith(READY_TAG):
            try:
                info.update(json.loads(line[len(READY_TAG):]))
            except ValueError:
                info["error"] = f"bad ready line: {line!r}"
            ready.set()
    stream.close()
    if ready is not None:
        ready.set()


def start_simulator(cfg: SimConfig = SimConfig(), python: str | None = None) -> SimHandle:
    """Spawn ``python -m simulator`` with cfg; return once the vehicle is up."""
    cfg.validate()
    cmd = [python or sys.executable, "-u", "-m", "simulator", *cfg.to_argv()]
    env = dict(os.environ, MAVLINK20="1", PYTHONUNBUFFERED="1", FQLSNI_SIM_PARENT_PID=str(os.getpid()))
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                            start_new_session=True)
    out: deque = deque(maxlen=2000)
    err: deque = deque(maxlen=2000)
    info: dict = {}
    ready = threading.Event()
    threading.Thread(target=_pump, args=(proc.stdout, out, ready, info), daemon=True).start()
    threading.Thread(target=_pump, args=(proc.stderr, err, None, {}), daemon=True).start()
    handle = SimHandle(cfg, proc, info, out, err)
    if not ready.wait(cfg.ready_timeout_s) or "vehicle_port" not in info:
        handle.stop(timeout_s=3.0)
        time.sleep(0.1)
        raise SimulatorError(f"simulator did not come up (exit {proc.returncode}):\n{handle.log_tail()}")
    return handle
