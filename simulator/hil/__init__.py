"""Our plant as PX4's MAVLink simulator backend (``simulator_mavlink``, HIL_SENSOR / HIL_GPS /
HIL_ACTUATOR_CONTROLS over TCP, lockstep). One job per module:

| module | job |
|---|---|
| ``geo`` | home position, NED <-> WGS-84 (flat earth), the magnetic field and ISA atmosphere at home |
| ``sensors`` | IMU / magnetometer / barometer / GPS measurement models (noise, bias), FRD and NED |
| ``encode`` | HIL_SENSOR, HIL_GPS, HIL_STATE_QUATERNION, HEARTBEAT in PX4 v1.15.4's units and bits |
| ``actuators`` | HIL_ACTUATOR_CONTROLS (PX4 motor order, 0..1) -> our rotor speeds |
| ``airframe`` | the PX4 parameter file of the paper's vehicle: read, derive, apply over MAVLink |
| ``lockstep`` | the TCP server PX4 connects to; the lockstep exchange, stall detection |
| ``loop`` | plant, wind, events, pose stream and the above, run in lockstep |

docs/px4_hil.md tells how to run it.
"""
