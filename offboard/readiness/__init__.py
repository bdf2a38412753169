"""``fqlsni check``: the hardware-in-the-loop readiness test.

Modules: ``result`` (the `Check` record), ``stats`` (pure stream statistics),
``thresholds`` (``offboard/config/readiness.toml``), ``observations`` (what was seen),
``checks_*`` (one group of checks each, pure), ``recorder`` / ``pose_monitor`` /
``offboard_probe`` (the I/O on `sitl_bridge` links), ``vehicle_wait`` (the bounded wait
for a booting vehicle, ``vehicle.ready``), ``promised_rate`` (the rate a pose stream is
promised at), ``runner`` (the session),
``simulated`` (the built-in simulator as a vehicle), ``report`` (rich table, JSON).
See docs/readiness.md.
"""
