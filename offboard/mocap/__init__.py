"""Motion-capture systems through libmotioncapture (the optional extra ``fqlsni[mocap]``):
frame conventions (``frames``), the library's client and its connection (``client``).
The pose source the agent reads is ``offboard.agent.mocap_sources``; docs/mocap.md."""
