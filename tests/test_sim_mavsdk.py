"""An independent MAVLink implementation (MAVSDK, the ``mavsdk`` package) flies the simulator.

Discover, read telemetry, arm, offboard with attitude + thrust, climb, hold, land, disarm.
"""

from __future__ import annotations

import asyncio
import time

import pytest

from sim_rig import TEST_PREFLIGHT_S
from simulator.launch import SimConfig, free_udp_port, start_simulator

mavsdk = pytest.importorskip("mavsdk.asyncio")
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: E402
from mavsdk.asyncio.plugins.offboard import Attitude, OffboardAsync  # noqa: E402
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync  # noqa: E402

pytestmark = pytest.mark.timeout(150)


async def _until(predicate, wall_s: float, period_s: float = 0.05) -> bool:
    end = time.monotonic() + wall_s
    while time.monotonic() < end:
        if await predicate():
            return True
        await asyncio.sleep(period_s)
    return False


async def test_mavsdk_discovers_arms_flies_offboard_attitude_and_lands():
    cfg = SimConfig(speed=2.0, offboard_port=free_udp_port(), vehicle_port=free_udp_port(), gcs_port=0,
                    pose_port=0, own_position=True, preflight_s=TEST_PREFLIGHT_S)
    with start_simulator(cfg) as sim:
        conf = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
        async with Mavsdk(conf) as drone:
            await drone.add_any_connection(sim.offboard_url)
            system = await drone.first_autopilot(timeout_s=20.0)
            assert system is not None, "MAVSDK did not discover the vehicle"
            tel, action, offboard = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)

            async def ready():  # as on PX4: wait for the pre-arm checks (SYS_STATUS PREARM_CHECK)
                h = await tel.health()
                return h.is_local_position_ok and h.is_home_position_ok and h.is_armable
            assert await _until(ready, 20.0), "health never reported a position and armable"
            att = await tel.attitude_euler()
            assert abs(att.roll_deg) < 5 and abs(att.pitch_deg) < 5
            assert not await tel.armed()

            await action.arm()
            assert await _until(tel.armed, 5.0)
            await offboard.set_attitude(Attitude(0.0, 0.0, 0.0, 0.6))
            await offboard.start()
            assert await offboard.is_active()

            async def high():
                return (await tel.position()).relative_altitude_m > 1.5
            assert await _until(high, 15.0), "no climb under offboard attitude + thrust"
            assert await tel.in_air()
            await offboard.set_attitude(Attitude(0.0, 0.0, 0.0, 0.45))
            await offboard.stop()  # MAVSDK switches to Hold

            await action.land()

            async def disarmed():
                return not await tel.armed()
            assert await _until(disarmed, 40.0), "did not land and disarm"
            assert (await tel.position()).relative_altitude_m < 0.3
