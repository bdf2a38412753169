"""The airframe parameters applied over MAVLink to a PX4-like peer on real UDP: each name's type as
PX4 reports it (INT32 bytewise), every value read back, the EKF origin of a vision-only set-up,
PX4's SYSTEM_TIME measured against our clock."""

from __future__ import annotations

import os
import socket
import struct
import threading
import time

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

from simulator.hil.airframe import ParamApplier  # noqa: E402
from simulator.launch import free_udp_port  # noqa: E402

INT_PARAMS = {"CA_ROTOR_COUNT", "EKF2_EV_CTRL"}


def px4_peer(port: int, store: dict, seen: dict, stop: threading.Event) -> None:
    """PX4's GCS link in miniature: HEARTBEAT + SYSTEM_TIME at 20 Hz to port, PARAM_* answered."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(0.05)
    tx, rx = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1), mavlink2.MAVLink(None)
    dest = ("127.0.0.1", port)

    def value(name: str):
        typ = mavlink2.MAV_PARAM_TYPE_INT32 if name in INT_PARAMS else mavlink2.MAV_PARAM_TYPE_REAL32
        v = store.get(name, 0.0)
        wire = struct.unpack("<f", struct.pack("<i", int(v)))[0] if typ == mavlink2.MAV_PARAM_TYPE_INT32 else v
        return tx.param_value_encode(name.encode(), wire, typ, 100, 0).pack(tx)

    while not stop.is_set():
        s.sendto(tx.heartbeat_encode(mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_PX4, 0, 0, 3).pack(tx), dest)
        s.sendto(tx.system_time_encode(0, 1000 + int(time.monotonic() * 1000) % 1000).pack(tx), dest)
        try:
            data, addr = s.recvfrom(65536)
        except socket.timeout:
            continue
        for m in rx.parse_buffer(data) or []:
            t = m.get_type()
            if t == "PARAM_REQUEST_READ":
                s.sendto(value(m.param_id), addr)
            elif t == "PARAM_SET":
                if m.param_type == mavlink2.MAV_PARAM_TYPE_INT32:
                    store[m.param_id] = struct.unpack("<i", struct.pack("<f", m.param_value))[0]
                else:
                    store[m.param_id] = m.param_value
                seen.setdefault("types", {})[m.param_id] = m.param_type
                s.sendto(value(m.param_id), addr)
            elif t == "COMMAND_LONG":
                seen.setdefault("commands", []).append((m.command, m.param1, m.param2))
                s.sendto(tx.command_ack_encode(m.command, mavlink2.MAV_RESULT_ACCEPTED).pack(tx), addr)
            elif t == "SET_GPS_GLOBAL_ORIGIN":
                seen["origin"] = (m.latitude, m.longitude, m.altitude)
    s.close()


def test_params_set_with_px4s_types_and_origin_and_clock():
    port = free_udp_port()
    store, seen, stop = {}, {}, threading.Event()
    peer = threading.Thread(target=px4_peer, args=(port, store, seen, stop), daemon=True)
    peer.start()
    logs: list[str] = []
    params = {"CA_ROTOR_COUNT": 4, "CA_ROTOR0_KM": -0.023962, "EKF2_EV_CTRL": 15}
    app = ParamApplier(params, f"udpin://127.0.0.1:{port}", lambda: 2_000_000, logs.append, timeout_s=5.0,
                       origin=(47.397742, 8.545594, 0.0))
    app.start()
    assert app.done.wait(15.0)
    time.sleep(0.3)
    app.stop()
    stop.set()
    app.join(5.0)
    peer.join(2.0)
    assert app.errors == {} and app.applied == {"CA_ROTOR_COUNT": 4.0, "CA_ROTOR0_KM": float(
        struct.unpack("<f", struct.pack("<f", -0.023962))[0]), "EKF2_EV_CTRL": 15.0}
    assert store["CA_ROTOR_COUNT"] == 4 and store["EKF2_EV_CTRL"] == 15  # bytewise INT32, not 4.0 as float bits
    assert seen["types"]["CA_ROTOR_COUNT"] == mavlink2.MAV_PARAM_TYPE_INT32
    assert seen["types"]["CA_ROTOR0_KM"] == mavlink2.MAV_PARAM_TYPE_REAL32
    assert (mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, 2.0, 1e5) in seen["commands"]  # SYSTEM_TIME at 10 Hz
    assert seen["origin"] == (473977420, 85455940, 0)  # degE7, mm
    assert app.clock.samples > 0 and all(lag >= 0 for lag in app.clock.lag_ms)  # 2000 ms ours vs 1000..1999
    assert any("3 of 3 set" in s for s in logs)
