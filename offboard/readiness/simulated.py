"""The built-in simulator as the check's vehicle: started on free loopback ports, so a
running PX4 SITL (14540/14550/14560/14580) is never disturbed."""

from __future__ import annotations

import dataclasses
import socket
from contextlib import contextmanager
from typing import Iterator


class SimulatorUnavailable(RuntimeError):
    """The built-in simulator could not be started."""


def free_udp_ports(n: int) -> list[int]:
    """n distinct UDP ports on 127.0.0.1 that were free a moment ago."""
    socks, ports = [], []
    try:
        while len(ports) < n:
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind(("127.0.0.1", 0))
            socks.append(s)
            ports.append(s.getsockname()[1])
    finally:
        for s in socks:
            s.close()
    return ports


@contextmanager
def simulated_vehicle(speed: float = 1.0, faults=None, seed: int = 0,
                      own_position: bool = False, signing_key: str | None = None,
                      preflight_s: float | None = None) -> Iterator[object]:
    """Start the simulator (optionally with a `FaultConfig`, a signing key file that the
    vehicle then uses as its SD-card key, and the length of its PX4-like boot in simulated
    seconds, None: the simulator's default); yields the running handle with ``offboard_url``
    and ``pose_url``."""
    try:
        from simulator.launch import FaultConfig, SimConfig, start_simulator
    except ImportError as exc:
        raise SimulatorUnavailable(f"the built-in simulator is not available ({exc})") from None
    offboard, vehicle, gcs, pose = free_udp_ports(4)
    extra = {}
    if signing_key is not None:
        if "signing_key" not in {f.name for f in dataclasses.fields(SimConfig)}:
            raise SimulatorUnavailable("this build's simulator cannot sign (SimConfig.signing_key)")
        extra["signing_key"] = str(signing_key)
    if preflight_s is not None and "preflight_s" in {f.name for f in dataclasses.fields(SimConfig)}:
        extra["preflight_s"] = float(preflight_s)  # a simulator without a boot model is ready at once
    cfg = SimConfig(speed=speed, wind="none", uncertainty=0.0, seed=seed,
                    offboard_port=offboard, vehicle_port=vehicle, gcs_port=gcs, pose_port=pose,
                    own_position=own_position, faults=faults if faults is not None else FaultConfig(),
                    **extra)
    try:
        ctx = start_simulator(cfg)
        sim = ctx.__enter__()
    except (OSError, RuntimeError, TimeoutError, ValueError) as exc:
        raise SimulatorUnavailable(f"the built-in simulator did not start: {exc}") from None
    try:
        yield sim
    finally:
        ctx.__exit__(None, None, None)
