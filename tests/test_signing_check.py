"""`fqlsni check` and signing: the probe against a real signing peer, the verdicts, the CLI."""

from __future__ import annotations

import subprocess
import sys
import time

import pytest

from offboard.readiness.checks_signing import SigningProbe, evaluate_signing, probe_signing
from offboard.readiness.result import Status
from signing_peer import SigningPeer, free_udp_port
from sitl_bridge import connect
from sitl_bridge.signing import generate_key, write_key

pytestmark = pytest.mark.timeout(90)


def probe(vehicle_key, our_key, tmp_path):
    kf = None
    if our_key is not None:
        kf = tmp_path / f"ours-{time.monotonic_ns()}.key"
        write_key(kf, our_key)
    port = free_udp_port()
    with connect(f"udpin://127.0.0.1:{port}", wait_heartbeat_s=None, signing_key=kf) as link:
        peer = SigningPeer(port, vehicle_key)
        try:
            deadline = time.monotonic() + 3
            while time.monotonic() < deadline and not link.policy.accepted:
                time.sleep(0.02)
            if not link.target_system:  # a keyed link never targets an unauthenticated vehicle:
                link.target_system, link.target_component = 1, 1  # address it by hand
                link._transport.pin(("127.0.0.1", peer.port))
            time.sleep(0.2)
            return probe_signing(link, timeout_s=0.5, retries=1), peer
        finally:
            peer.close()


def test_matching_keys_pass_as_enforced(tmp_path):
    key = generate_key()
    p, peer = probe(key, key, tmp_path)
    assert p.signed_answered and not p.unsigned_answered and p.valid_signed_frames
    assert peer.policy.counts.get("unsigned", 0) >= 1  # the vehicle dropped our unsigned probe
    c = evaluate_signing(p)
    assert c.status is Status.PASS and c.value == "enforced"


def test_a_vehicle_with_another_key_fails(tmp_path):
    p, _ = probe(generate_key(), generate_key(), tmp_path)
    c = evaluate_signing(p)
    assert c.status is Status.FAIL and c.value == "other key" and p.valid_signed_frames == 0
    assert not p.signed_answered and not p.unsigned_answered


def test_a_vehicle_without_key_fails_when_we_sign(tmp_path):
    p, _ = probe(None, generate_key(), tmp_path)
    assert p.signed_answered and p.unsigned_answered  # it took both, but we drop all its frames
    c = evaluate_signing(p)
    assert c.status is Status.FAIL and c.value == "vehicle unsigned"


def test_a_signing_vehicle_fails_an_unkeyed_check(tmp_path):
    p, _ = probe(generate_key(), None, tmp_path)
    assert p.signed_answered is None and not p.unsigned_answered and p.vehicle_signed_frames
    c = evaluate_signing(p)
    assert c.status is Status.FAIL and "--signing-key" in c.detail


def test_no_signing_anywhere_warns(tmp_path):
    p, _ = probe(None, None, tmp_path)
    c = evaluate_signing(p)
    assert c.status is Status.WARN and c.value == "signing off"


@pytest.mark.parametrize("probe_, status", [
    (SigningProbe(True, True, True, 10, 10, {}), Status.WARN),  # signs with our key, not enforced
    (SigningProbe(True, False, True, 10, 10, {}), Status.FAIL),  # rejects our signed frames
    (SigningProbe(False, None, True, 10, 0, {}), Status.WARN),  # signs, takes unsigned
    (SigningProbe(False, None, False, 0, 0, {}), Status.FAIL),  # no answer at all
])
def test_other_verdicts(probe_, status):
    assert evaluate_signing(probe_).status is status


def fqlsni(*args, timeout=60):
    return subprocess.run([sys.executable, "-m", "offboard.cli", "check", *args],
                          capture_output=True, text=True, timeout=timeout)


def test_check_cli_refuses_a_bad_key_file_with_exit_2(tmp_path):
    f = tmp_path / "k.key"
    f.write_text("00" * 32)
    f.chmod(0o644)
    r = fqlsni("--connect", "udpin://127.0.0.1:1", "--signing-key", str(f))
    assert r.returncode == 2 and "chmod 600" in r.stderr and "Traceback" not in r.stderr


def test_check_cli_fails_a_vehicle_that_signs_with_another_key(tmp_path):
    ours = tmp_path / "ours.key"
    write_key(ours, generate_key())
    overlay = tmp_path / "ci.toml"
    overlay.write_text("[link]\nconnect_timeout_s = 2.0\nrequest_timeout_s = 0.3\n")
    port = free_udp_port()
    peer = SigningPeer(port, generate_key())
    try:
        r = fqlsni("--connect", f"udpin://127.0.0.1:{port}", "--signing-key", str(ours),
                   "--thresholds", str(overlay), "--duration", "1")
    finally:
        peer.close()
    assert r.returncode == 1, r.stdout + r.stderr
    assert "link.target" in r.stdout and "link.signing_accepted" in r.stdout
    assert "other key" in r.stdout


@pytest.mark.timeout(180)
def test_check_cli_against_the_signing_builtin_simulator_passes_enforced(tmp_path):
    launch = pytest.importorskip("simulator.launch")
    if "signing_key" not in launch.SimConfig.__dataclass_fields__:
        pytest.skip("this simulator cannot sign")
    from test_check_faults import CI_OVERLAY

    key = tmp_path / "fleet.key"
    write_key(key, generate_key())
    overlay = tmp_path / "ci.toml"
    overlay.write_text(CI_OVERLAY)
    out = tmp_path / "report.json"
    r = fqlsni("--duration", "2", "--signing-key", str(key), "--thresholds", str(overlay), "--json", str(out),
               timeout=150)
    import json
    checks = {c["name"]: c for c in json.loads(out.read_text())}
    assert checks["link.signing"]["status"] == "PASS", r.stdout
    assert checks["link.signing_accepted"]["status"] == "PASS" and checks["link.signing_accepted"]["value"] == "enforced"
    assert r.returncode == 0, r.stdout + r.stderr


def test_stale_vehicle_timestamps_are_named_not_mistaken_for_another_key():
    c = evaluate_signing(SigningProbe(True, False, False, 50, 0, {"stale_timestamp": 50}))
    assert c.status is Status.FAIL and c.value == "stale timestamps"
