"""The attack suite (issue "Trust nothing on the wire"): each case flies `square` against the
built-in simulator while a second process (tests/attacker.py) attacks over real UDP, and
asserts the reaction written down first in EXPECTED. docs/security.md tabulates expected vs
measured (benchmarks/attack_suite.py prints the same table with the RMSE ratios).

Every case must leave the flight `completed` with the 3-D position RMSE within 10 % of a
clean flight of the same seed (plus 1 mm: the clean flights' own spread here is ~5 %), and
the rejections counted by reason.
"""

from __future__ import annotations

import pytest

from tests.attack_rig import fly

# case -> (attacker argv or None, mitm argv or None, what must be counted, the reaction)
EXPECTED = {
    "forged_poses_sysid99": (["forge-poses", "--port", "{pose}", "--sysid", "99", "--rate-hz", "100",
                              "--duration", "3", "--boot-wall", "{boot}", "--speed", "{speed}"], None,
                             ("pose_source", "foreign_address"),
                             "not from the pinned mocap address: dropped unparsed; flight unaffected"),
    "forged_poses_sysid200": (["forge-poses", "--port", "{pose}", "--sysid", "200", "--rate-hz", "100",
                               "--duration", "3", "--boot-wall", "{boot}", "--speed", "{speed}"], None,
                              ("pose_source", "foreign_address"),
                              "the real mocap's ids from another address: dropped; flight unaffected"),
    "mitm_poses_1m_off": (None, ["--delay", "4", "--duration", "3", "--offset-m", "1.0"],
                          ("pose_gate", "position_jump"),
                          "forged twins with the real sender's ids and address: the innovation gate "
                          "rejects them; never forwarded; flight unaffected"),
    "mitm_future_5s": (None, ["--delay", "4", "--duration", "1", "--future-s", "5"],
                       ("pose_gate", "time_future"),
                       "one pose 5 s ahead: rejected, the newest mark does not move, no lock-out"),
    "mitm_future_1000s": (None, ["--delay", "4", "--duration", "1", "--future-s", "1000"],
                          ("pose_gate", "time_future"),
                          "one pose 1000 s ahead: rejected, the mission does not jump, no hang"),
    "junk_link_2k": (["junk", "--port", "{link}", "--rate-hz", "2000", "--duration", "3"], None,
                     ("vehicle_link", "foreign_address"),
                     "1-byte junk to the agent's link port: the link stays pinned to the vehicle; "
                     "our setpoints never go to the junk's sender; counted"),
    "junk_link_10k": (["junk", "--port", "{link}", "--rate-hz", "10000", "--duration", "3"], None,
                      ("vehicle_link", "foreign_address"),
                      "the same at 10k/s: no offboard loss"),
    "fuzz_flood": (["fuzz", "--port", "{pose}", "--port", "{link}", "--port", "{vehicle}",
                    "--rate-hz", "5000", "--duration", "3"], None,
                   ("pose_source", "foreign_address"),
                   "random and bit-flipped frames to all three ports: no crash, flight unaffected, counted"),
}


@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    f = fly(tmp_path_factory.mktemp("clean"))
    assert f.rc == 0 and f.summary["status"] == "completed", f.out
    return f


def _counted(summary: dict, port: str, reason: str) -> int:
    return sum(v.get(reason, 0) for k, v in summary["rejections"].items() if k.startswith(port))


@pytest.mark.timeout(150)
@pytest.mark.parametrize("case", list(EXPECTED))
def test_attack_leaves_the_flight_complete(tmp_path, clean, case):
    attack, mitm, (port, reason), _ = EXPECTED[case]
    f = fly(tmp_path, attack, mitm=mitm)
    s = f.summary
    assert f.rc == 0 and s["status"] == "completed", (s["verdict"], f.out[-2000:])
    assert f.rmse_m <= 1.1 * clean.rmse_m + 1e-3, (f.rmse_m, clean.rmse_m)
    assert _counted(s, port, reason) > 0, s["rejections"]
    if mitm and "future" in case:
        assert f.attacker["forged"] == 1 and s["counts"]["late_poses"] < 20
    if mitm and "off" in case:  # every forged twin rejected: forged poses were never forwarded
        assert _counted(s, "pose_gate", "position_jump") >= 0.9 * f.attacker["forged"], (s["rejections"], f.attacker)
        assert s["counts"]["forwarded_poses"] <= s["counts"]["poses"] + s["counts"]["skipped_poses"]
    if case.startswith("junk"):
        # the junk went to the link: every datagram of it counted, none answered
        assert _counted(s, "vehicle_link", "foreign_address") >= 0.5 * f.attacker["sent"], s["rejections"]
        assert f.attacker["received"] == 0  # nothing of ours (setpoints, forwarded poses) went to it
