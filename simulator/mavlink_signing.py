"""MAVLink 2 signing of the simulated vehicle (PX4 v1.17+ semantics, ``sitl_bridge.signing``).

The key file given with ``--signing-key FILE`` plays PX4's SD-card key: a key in it turns
signing on at boot; a missing or all-zero file means no key, no signing, and a key that
SETUP_SIGNING provisions later is stored there (0600). Without ``--signing-key`` the key
store is memory only (a provisioned key is lost at exit), as a vehicle without SD card.

- One ``SigningState`` for the whole process, shared by every link (PX4 shares its stream
  table between links): a frame recorded on one link cannot be replayed on another.
- Outgoing: every frame of every link is signed while a key is active (GCS link id 0,
  offboard-API link id 1, PX4 SITL's channel order), and the mocap pose stream too (link
  id 2, system 200: the motion-capture system is provisioned with the same key as the
  vehicle, so the agent can authenticate poses; it follows a key change by SETUP_SIGNING,
  since both live in this process).
- Incoming: ``sitl_bridge.rx_policy.ReceivePolicy`` decides (unsigned / bad_signature /
  replay / stale_timestamp rejected, except PX4's unsigned allow-list: HEARTBEAT,
  RADIO_STATUS, ADSB_VEHICLE, COLLISION).
- SETUP_SIGNING (``handle_setup_signing``): as PX4; never while armed; with a key active
  only when signed with it (rotate, or disable with a signed all-zero key). Each outcome
  is said in a STATUSTEXT and logged with its sender.
- Replay table and our timestamp: ``FILE.sim.timestamps.json``, saved once a second (wall)
  from the loop's slack and at exit, reloaded at boot.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from simulator.event_log import sender_of
from simulator.firmware import SEV_CRITICAL, SEV_INFO
from simulator.mavlink_link import Address, Link
from sitl_bridge.rx_policy import is_authenticated
from sitl_bridge.signing import SetupSigningResult, SigningConfig, SigningState

if TYPE_CHECKING:
    from simulator.vehicle import SimVehicle

LINK_IDS = {"gcs": 0, "offboard": 1}
POSE_LINK_ID = 2
ROLE = "sim"
_TEXTS = {
    SetupSigningResult.KEY_ACCEPTED: (SEV_INFO, "signing: key accepted"),
    SetupSigningResult.SIGNING_DISABLED: (SEV_INFO, "signing: disabled"),
    SetupSigningResult.BLANK_KEY_REJECTED: (SEV_CRITICAL, "signing: unsigned blank key rejected"),
    SetupSigningResult.UNSIGNED_REJECTED: (SEV_CRITICAL, "signing: unsigned key change rejected"),
    SetupSigningResult.REJECTED_ARMED: (SEV_CRITICAL, "signing: rejected, vehicle armed"),
    SetupSigningResult.STORAGE_ERROR: (SEV_CRITICAL, "signing: cannot store the key"),
}


def signing_config(key_path: str | None) -> SigningConfig:
    """The vehicle's signing configuration (raises SigningKeyError for a bad key file)."""
    if key_path is None:
        return SigningConfig(None, link_id=LINK_IDS["offboard"])
    return SigningConfig.from_key_file(Path(key_path), link_id=LINK_IDS["offboard"], role=ROLE,
                                       missing_ok=True)


class SigningService:
    """Holds the key store, signs the encoders, handles SETUP_SIGNING."""

    def __init__(self, vehicle: "SimVehicle", key_path: str | None) -> None:
        self.v = vehicle
        self.key_path = key_path
        self.state = SigningState(signing_config(key_path))
        self.setup_results: dict[str, int] = {}

    @property
    def active(self) -> bool:
        return self.state.active

    def bind(self, links: list[Link], pose_mav=None) -> None:
        """Make every encoder sign with the shared state (they sign only while a key is active)."""
        for link in links:
            link.mav.signing = self.state.mavlink_signing(LINK_IDS.get(link.name, 3))
        if pose_mav is not None:
            pose_mav.signing = self.state.mavlink_signing(POSE_LINK_ID)

    def handle_setup_signing(self, m, addr: Address, link: Link) -> None:
        v = self.v
        res = self.state.handle_setup_signing(m, signed=is_authenticated(m), armed=v.firmware.armed,
                                              own_sysid=v.cfg.sysid, own_compid=v.cfg.compid)
        self.setup_results[res.value] = self.setup_results.get(res.value, 0) + 1
        if res is SetupSigningResult.NOT_FOR_US:
            v.rx.foreign += 1
            return
        sev, text = _TEXTS[res]
        v.events.record("signing", f"SETUP_SIGNING: {res.value}", sender_of(m, addr), text, sev)

    def save_if_due(self) -> None:
        self.state.save_if_due()

    def close(self) -> None:
        self.state.save()

    def stats(self) -> dict:
        st = self.state
        return {"active": st.active, "key_file": self.key_path, "setup_signing": dict(self.setup_results),
                "save_error": st.save_error, "load_error": st.load_error}
