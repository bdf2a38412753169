"""PX4-behaviour conformance suite: a plain pymavlink client against a PX4 endpoint.

Endpoint: the environment variable FQLSNI_PX4_URL (e.g. ``udpin://0.0.0.0:14540`` for PX4
SITL's offboard-API link). Unset, each test starts our simulator (``simulator.launch``) on
free loopback ports with its own position estimate (as SITL's simulated GPS), at
FQLSNI_SIM_SPEED (default 4) x real time, booting as PX4 does with a short preflight period.

``px4``: a client on a vehicle ready to arm (``Px4Client.wait_ready``: it may have just
booted). ``booting_px4``: a client on a vehicle still in its preflight period (our simulator
just started; an external PX4 only if it booted less than ``BOOT_TEST_MAX_AGE_S`` ago,
otherwise the test is skipped).
"""

from __future__ import annotations

import os
import sys

import pytest

sys.path.insert(0, os.path.dirname(__file__))
from px4_client import EXTERNAL_URL, SIM_SPEED, Px4Client, _leave_safe, ready_client  # noqa: E402

# preflight of the simulators the suite starts (simulated s; our attitude is valid from
# half of it): the ready wait shows in every test, yet costs ~0.3 s of wall time at speed 4
SIM_PREFLIGHT_S = 1.0
BOOT_SIM_PREFLIGHT_S = 5.0  # the boot tests need time to act inside the period
BOOT_TEST_MAX_AGE_S = 25.0  # PX4 SIH's preflight lasts ~36 s: later, nothing of it is left to test


def _sim_config(preflight_s: float):
    from simulator.launch import SimConfig, free_udp_port
    return SimConfig(speed=SIM_SPEED, offboard_port=free_udp_port(), vehicle_port=free_udp_port(),
                     gcs_port=0, pose_port=0, own_position=True, preflight_s=preflight_s)


@pytest.fixture
def px4():
    """A connected client on a vehicle ready to arm; our simulator unless FQLSNI_PX4_URL is set."""
    if EXTERNAL_URL:
        client = ready_client(EXTERNAL_URL)
        yield client
        _leave_safe(client)
        client.close()
        return
    from simulator.launch import start_simulator
    with start_simulator(_sim_config(SIM_PREFLIGHT_S)) as sim:
        client = ready_client(sim.offboard_url)
        try:
            yield client
        finally:
            client.close()


@pytest.fixture
def booting_px4():
    """A connected client on a vehicle in its preflight period (not yet ready to arm)."""
    if EXTERNAL_URL:
        client = Px4Client(EXTERNAL_URL).connect()
        if client.vehicle_s > BOOT_TEST_MAX_AGE_S:
            client.close()
            pytest.skip(f"the autopilot booted {client.vehicle_s:.0f} s ago: its preflight period is over "
                        "(start it with NO_WAIT_READY=1 and run the suite at once)")
        yield client
        _leave_safe(client)
        client.close()
        return
    from simulator.launch import start_simulator
    with start_simulator(_sim_config(BOOT_SIM_PREFLIGHT_S)) as sim:
        client = Px4Client(sim.offboard_url).connect()
        try:
            yield client
        finally:
            client.close()
