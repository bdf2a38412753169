"""The attack suite (issue "Trust nothing on the wire"): each case flies `square` against the
built-in simulator while a second process (tests/attacker.py) attacks over real UDP, and
asserts the reaction written down first in EXPECTED. docs/security.md tabulates expected vs
measured (benchmarks/attack_suite.py prints the same table with the RMSE ratios).

Every case must leave the flight `completed` with the 3-D position RMSE within 30 % (+2 mm)
of a clean flight of the same seed (tests/attack_rig.py says why: clean flights at 3x on this
machine spread by about +-20 %; an accepted forged pose costs centimetres), and the rejections
counted by reason. A flight out of that bound is flown once more only when the agent's own
counts show CPU starvation (late poses + overruns > 2x the clean flight's + 50).
"""

from __future__ import annotations

import pytest

from tests.attack_rig import fly, fly_unaffected, unaffected

# the flood's rate per port in the suite: at 5,000/s (15k/s in all, the rate the issue measured;
# benchmarks/attack_suite.py flies that) the attacker's own Python loop takes one of the two
# cores, and the flight then measures CPU starvation (tests/test_fault_matrix.py), not parsing
FLOOD_RATE_HZ = "2000"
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
    "mitm_poses_1m_off": (None, ["--delay", "1.5", "--duration", "3", "--offset-m", "1.0"],
                          ("pose_gate", "position_jump"),
                          "forged twins 1 m off with the real sender's ids and address, 5 ms after each "
                          "real pose: the innovation gate rejects them; never forwarded; flight unaffected"),
    "mitm_twins_1ms": (None, ["--delay", "1.5", "--duration", "3", "--offset-m", "0.02", "--twin-dt-ms", "1"],
                       ("pose_gate", "too_soon"),
                       "twins 2 cm off stamped 1 ms after each real pose (inside the position bound, but "
                       "a 20 m/s velocity spike): rejected as too soon; flight unaffected"),
    "mitm_future_5s": (None, ["--delay", "1.5", "--duration", "1", "--future-s", "5"],
                       ("pose_gate", "time_future"),
                       "one pose 5 s ahead: rejected, the newest mark does not move, no lock-out"),
    "mitm_future_1000s": (None, ["--delay", "1.5", "--duration", "1", "--future-s", "1000"],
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
                    "--rate-hz", FLOOD_RATE_HZ, "--duration", "4"], None,
                   ("pose_source", "foreign_address"),
                   "random and bit-flipped frames to all three ports: no crash, flight unaffected, counted"),
}


# signing on (the simulator and the agent share a key; the attacker has none, or a wrong one):
# case -> (attacker argv or None, link-mitm argv or None, simulator rejection reason, reaction)
# With signing on, the attacker sits IN the vehicle link's path (tests/attacker.py link-mitm:
# the simulator's pinned peer is the attacker's socket), where pinning cannot help and only the
# signature does. case -> (link-mitm argv, simulator rejection reason, reaction)
IN_PATH = ["--delay", "1.5", "--duration", "2"]  # wall s after arming: in the square
EXPECTED_SIGNED = {
    "commands_unsigned": (IN_PATH + ["--inject", "commands", "--sysid", "250"], "unsigned",
                          "forced DISARM, DO_SET_MODE POSCTL, PARAM_SET COM_OF_LOSS_T = 0.1, 90 deg roll "
                          "setpoints from sysid 250, unsigned: rejected, counted"),
    "commands_wrong_key": (IN_PATH + ["--inject", "commands", "--sysid", "250", "--key", "{wrong_key}"],
                           "bad_signature", "the same, signed with a wrong key: rejected, counted"),
    "forged_vision_wrong_key": (IN_PATH + ["--inject", "vision", "--sysid", "245", "--key", "{wrong_key}"],
                                "bad_signature", "vision ODOMETRY 1 m off as our sysid, a wrong key: rejected"),
    "replay_same_link": (IN_PATH + ["--replay-after", "0.5"], "replay",
                         "the agent's own signed setpoints captured and replayed 0.5 s later: rejected "
                         "(timestamps must increase per (sysid, compid, link id))"),
    "replay_other_link_id": (IN_PATH + ["--replay-after", "0.5", "--other-link-id"], "bad_signature",
                             "replayed with another link id: the signature covers it, rejected"),
    "rogue_setup_signing": (IN_PATH + ["--inject", "setup-signing", "--sysid", "250"], "unsigned",
                            "SETUP_SIGNING with a new key, then a blank one, unsigned: rejected, the key "
                            "stays, our signed stream goes on"),
    "second_agent": (IN_PATH + ["--inject", "second-agent", "--sysid", "245"], "unsigned",
                     "a second agent (sysid 245, unsigned heartbeat and setpoints): rejected"),
}


@pytest.fixture(scope="module")
def keys(tmp_path_factory):
    from sitl_bridge.signing import generate_key, write_key

    d = tmp_path_factory.mktemp("keys")
    write_key(d / "vehicle.key", generate_key())
    write_key(d / "wrong.key", generate_key())
    return str(d / "vehicle.key"), str(d / "wrong.key")


@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    f = fly(tmp_path_factory.mktemp("clean"))
    assert f.rc == 0 and f.summary["status"] == "completed", f.out
    return f


@pytest.fixture(scope="module")
def clean_mitm(tmp_path_factory):
    """The clean flight through the same in-path proxy, forging nothing: the reference of the
    mitm cases (the proxy's own forwarding delay and CPU share are not the attack's doing; against
    the direct flight a loaded run measured 0.019 m vs 0.009 m for one forged pose)."""
    f = fly(tmp_path_factory.mktemp("clean_mitm"), mitm=["--delay", "1.5", "--duration", "0"])
    assert f.rc == 0 and f.summary["status"] == "completed", f.out
    assert f.attacker["forged"] == 0 and f.attacker["forwarded"] > 0, f.attacker
    return f


def _counted(summary: dict, port: str, reason: str) -> int:
    return sum(v.get(reason, 0) for k, v in summary["rejections"].items() if k.startswith(port))


# the suite flies the distinct cases; benchmarks/attack_suite.py flies every one (docs/security.md):
# sysid 99 is the same path as sysid 200 (dropped by address), 2k/s junk as 10k/s, and the
# 5 s future stamp is also a fault-matrix case (tests/test_fault_matrix.py)
SUITE_CASES = [c for c in EXPECTED if c not in ("forged_poses_sysid99", "junk_link_2k", "mitm_future_5s")]


@pytest.mark.timeout(150)
@pytest.mark.parametrize("case", SUITE_CASES)
def test_attack_leaves_the_flight_complete(tmp_path, request, case):
    attack, mitm, (port, reason), _ = EXPECTED[case]
    ref = request.getfixturevalue("clean_mitm" if mitm else "clean")
    f = fly_unaffected(ref, tmp_path, attack, mitm=mitm)
    s = f.summary
    assert f.rc == 0 and s["status"] == "completed", (s["verdict"], f.out[-2000:])
    assert unaffected(f, ref), (f.rmse_m, ref.rmse_m, s["counts"])
    assert _counted(s, port, reason) > 0, s["rejections"]
    if mitm and "future" in case:
        # no lock-out: the real poses kept coming in (no hold, no prediction run)
        assert f.attacker["forged"] == 1 and "pose_hold" not in f.names(), f.names()
        assert s["counts"]["late_poses"] < 0.05 * s["counts"]["periods"]
    if mitm and "off" in case:  # every forged twin rejected: forged poses were never forwarded
        assert _counted(s, "pose_gate", "position_jump") >= 0.9 * f.attacker["forged"], (s["rejections"], f.attacker)
        assert s["counts"]["forwarded_poses"] <= s["counts"]["poses"] + s["counts"]["skipped_poses"]
    if mitm and "twins" in case:  # every twin rejected: none inside the 4 ms of an accepted pose got in
        assert _counted(s, "pose_gate", "too_soon") >= 0.95 * f.attacker["forged"] > 50, (s["rejections"], f.attacker)
    if case.startswith("junk"):
        # the junk went to the link: every datagram of it counted, none answered
        assert _counted(s, "vehicle_link", "foreign_address") >= 0.5 * f.attacker["sent"], s["rejections"]
        assert f.attacker["received"] == 0  # nothing of ours (setpoints, forwarded poses) went to it


@pytest.fixture(scope="module")
def clean_signed_link(tmp_path_factory, keys):
    """The signed clean flight through the same vehicle-link proxy, forging nothing: the
    reference of the link-mitm cases (as clean_mitm is of the pose-path ones; against the direct
    flight a replay case measured 13.3 mm vs 7.5 mm with nothing accepted)."""
    f = fly(tmp_path_factory.mktemp("clean_signed_link"), link_mitm=IN_PATH[:2] + ["--duration", "0"], key=keys[0])
    assert f.rc == 0 and f.summary["status"] == "completed", f.out
    assert f.attacker["forwarded"] > 0 and not f.attacker["captured"] + f.attacker["injected"], f.attacker
    assert f.sim_stats["rx"]["rejected"].get("unsigned", 0) == 0, f.sim_stats["rx"]  # our frames signed
    return f


@pytest.fixture(scope="module")
def clean_signed_mitm(tmp_path_factory, keys):
    """The signed clean flight through the pose-path proxy, forging nothing."""
    f = fly(tmp_path_factory.mktemp("clean_signed_mitm"), mitm=["--delay", "1.5", "--duration", "0"], key=keys[0])
    assert f.rc == 0 and f.summary["status"] == "completed", f.out
    assert f.attacker["forged"] == 0 and f.attacker["forwarded"] > 0, f.attacker
    return f


# the suite flies one case per defence of the signed link (unsigned, replay); benchmarks/attack_suite.py
# flies every one (docs/security.md). Without a flight, tests/test_sim_security.py checks on the
# simulator's real sockets what the others fly: wrongly signed commands rejected and obeyed when
# signed (the bad_signature path: commands_wrong_key, forged_vision_wrong_key, another link id),
# SETUP_SIGNING as PX4 takes it (rogue_setup_signing); a second agent is the unsigned path.
SIGNED_SUITE_CASES = ["commands_unsigned", "replay_same_link"]


@pytest.mark.timeout(150)
@pytest.mark.parametrize("case", SIGNED_SUITE_CASES)
def test_attack_with_signing_leaves_the_flight_complete(tmp_path, keys, clean_signed_link, case):
    link_mitm, reason, _ = EXPECTED_SIGNED[case]
    link_mitm = [a.replace("{wrong_key}", keys[1]) for a in link_mitm]
    f = fly_unaffected(clean_signed_link, tmp_path, link_mitm=link_mitm, key=keys[0])
    s = f.summary
    assert f.rc == 0 and s["status"] == "completed", (s["verdict"], f.out[-2000:])
    assert unaffected(f, clean_signed_link), (f.rmse_m, clean_signed_link.rmse_m, s["counts"])
    rejected = f.sim_stats["rx"]["rejected"]
    assert rejected.get(reason, 0) > 0, f.sim_stats["rx"]
    names = f.names()
    assert "disarmed_in_flight" not in names and "offboard_lost" not in names
    sent = f.attacker["replayed"] + f.attacker["injected"]
    assert sent > 10 and rejected[reason] >= 0.9 * sent, (f.attacker, rejected)


@pytest.mark.timeout(150)
def test_without_signing_an_in_path_attacker_disarms_the_vehicle_and_the_agent_says_so(tmp_path):
    """What signing is for: with it off, PX4 v1.15 (and our simulator) obey a forced DISARM
    from anyone on the path. The flight is lost; the run must say so, not `completed`."""
    f = fly(tmp_path, link_mitm=IN_PATH + ["--inject", "commands", "--sysid", "250"])
    s = f.summary
    assert f.rc == 4 and s["status"] == "failsafe", (s["verdict"], f.out[-1500:])
    assert s["verdict"]["cause"] in ("disarmed_in_flight", "offboard_lost"), s["verdict"]
    changed = [e for e in f.events if e["event"] == "param_changed"]
    assert any("COM_OF_LOSS_T" in e["detail"] for e in changed), f.names()


@pytest.mark.timeout(150)
def test_without_signing_an_allow_list_stops_other_systems(tmp_path):
    """`fqlsni sim --allow-sysid 245`: the in-path commands from sysid 250 are dropped."""
    f = fly(tmp_path, link_mitm=IN_PATH + ["--inject", "commands", "--sysid", "250"],
            sim={"allow_sysids": (245,)})
    assert f.rc == 0 and f.summary["status"] == "completed", (f.summary["verdict"], f.out[-1500:])
    assert f.sim_stats["rx"]["rejected"].get("sysid_not_allowed", 0) >= 0.9 * f.attacker["injected"], f.sim_stats["rx"]


@pytest.mark.timeout(150)
def test_signed_mocap_stream_rejects_forged_poses_in_path(tmp_path, keys, clean_signed_mitm):
    """With a key, the built-in simulator signs its pose stream and the agent accepts only
    signed poses: unsigned twins injected in the pose path (a bridge or switch taken over)
    are rejected at the source, before the plausibility gate sees them."""
    f = fly_unaffected(clean_signed_mitm, tmp_path, mitm=["--delay", "1.5", "--duration", "3", "--offset-m", "0.02"],
                       key=keys[0])
    s = f.summary
    assert f.rc == 0 and s["status"] == "completed", (s["verdict"], f.out[-1500:])
    src = next(v for k, v in s["rejections"].items() if k.startswith("pose_source"))
    assert src.get("unsigned", 0) >= 0.9 * f.attacker["forged"] > 50, (src, f.attacker)
    assert unaffected(f, clean_signed_mitm), (f.rmse_m, clean_signed_mitm.rmse_m, s["counts"])


@pytest.mark.timeout(150)
def test_a_stream_of_only_rejected_poses_is_pose_loss(tmp_path):
    """The real poses replaced by forged ones 1 m off (in the pose path): every one is
    rejected, none resets the pose deadline, so after pose_timeout_s + hold_s it is pose loss:
    the agent hands the vehicle to AUTO.LAND and the run says failsafe (pose_lost), exit 4."""
    f = fly(tmp_path, mitm=["--delay", "1.5", "--duration", "5", "--offset-m", "1.0", "--replace"])
    s = f.summary
    assert f.rc == 4 and s["status"] == "failsafe" and s["verdict"]["cause"] == "pose_lost", (s["verdict"], f.out[-1500:])
    names = f.names()
    assert names.index("pose_hold") < names.index("pose_lost")
    assert "rejected poses" in s["verdict"]["detail"] and "position_jump" in s["verdict"]["detail"]
    assert s["counts"]["forwarded_poses"] <= s["counts"]["poses"] + s["counts"]["skipped_poses"]
