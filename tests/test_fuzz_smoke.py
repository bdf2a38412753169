"""Short smoke of the fuzzers (benchmarks/fuzz_mavlink.py, benchmarks/fuzz_toml.py): the same
targets, mutators and watchdog as the 1e6-frame run, driven by the plain seeded mutation loop
(no atheris needed), a few thousand inputs per target; plus proof that the harness catches a
broken decoder, a hang and a broken loader contract, and the regressions the fuzzer found.
docs/fuzzing.md has the long run's figures."""

from __future__ import annotations

import sys
import time
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import fuzz_harness as H  # noqa: E402

pytestmark = pytest.mark.timeout(120)

N_FRAMES = 2500
N_TOML = 1500
# Open bugs the fuzzer found in code other helpers own (reported; docs/fuzzing.md "Findings").
# The smoke tolerates exactly these keys; test_known_open_findings_still_reproduce fails once
# one is fixed, so that it is then removed here.
KNOWN_OPEN: set[str] = set()  # findings not fixed yet (their reproducers must still fail)


def _run(name: str, n: int, tmp_path: Path, seed: int = 3) -> H.RunResult:
    target = H.make_target(name)
    try:
        return H.run_plain(target, n, seed=seed, out_dir=tmp_path)
    finally:
        target.close()


def _unexpected(res: H.RunResult) -> list[str]:
    return [f"{f.kind}: {f.key} x{f.count} ({f.message[:200]}) {f.reproducer}" for f in res.findings
            if f.kind in ("crash", "hang", "violation") and f"{f.kind}: {f.key}" not in KNOWN_OPEN]


@pytest.mark.parametrize("name", ["sim", "sim_signed", "mocap_decode", "mocap_source", "mocap_stream", "link",
                                  "link_signed"])
def test_frames_smoke_no_crash_no_hang(name, tmp_path):
    res = _run(name, N_FRAMES, tmp_path)
    assert res.inputs == N_FRAMES
    assert not _unexpected(res), _unexpected(res)
    assert res.slowest_s < H.HANG_S
    if name.startswith("sim"):
        rx = res.after["rx"]
        # the CRC-fixed mutations get past the parser: many inputs decode into messages
        assert rx["messages"] > 0.5 * N_FRAMES, rx
        assert res.after["steps"] > 0
    if name == "mocap_decode":
        assert res.after["samples"] > 50  # the fast path decodes mutated-but-valid frames
    if name.startswith("mocap_s"):
        assert res.after["poses"] > 50


@pytest.mark.parametrize("name", ["mission", "scenario"])
def test_toml_smoke_only_the_documented_error(name, tmp_path):
    res = _run(name, N_TOML, tmp_path)
    assert not _unexpected(res), _unexpected(res)
    assert res.after["loaded"] > 20 and res.after["refused"] > 200  # both sides of the contract reached


# ---------------------------------------------------------------------------- the harness can fail
def _broken_decoder(data: bytes):
    """decode_att_pos_mocap with the bounds check of the header dropped (an off-by-one a
    refactoring could introduce): IndexError on a datagram cut inside a header."""
    from offboard.agent import fast_mavlink
    if data and data[0] == 0xFD and len(data) < 12:
        return data[len(data) + 3]  # reads past the end
    return fast_mavlink.decode_att_pos_mocap(data)


def test_harness_catches_an_injected_decoder_bug(tmp_path):
    target = H.MocapDecodeTarget(decoder=_broken_decoder)
    res = H.run_plain(target, N_FRAMES, seed=3, out_dir=tmp_path)
    crashes = [f for f in res.findings if f.kind == "crash"]
    assert crashes and crashes[0].key.startswith("IndexError"), res.findings
    repro = Path(crashes[0].reproducer).read_bytes()
    with pytest.raises(IndexError):  # the reproducer file alone triggers it
        _broken_decoder(repro)
    assert res.inputs == N_FRAMES  # and the run went on after the crash


def test_harness_catches_a_decoder_that_invents_samples(tmp_path):
    def lax(data):  # a sample out of nothing: the differential check against pymavlink sees it
        return ([(1, (float("nan"), 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 200, 1)], 0, 0)
    res = H.run_plain(H.MocapDecodeTarget(decoder=lax), 50, seed=1, out_dir=tmp_path)
    assert res.count("divergence") == 50


def test_harness_catches_a_wrong_result_shape(tmp_path):
    res = H.run_plain(H.MocapDecodeTarget(decoder=lambda d: ([], -1, 0)), 20, seed=1, out_dir=tmp_path)
    assert res.count("violation") == 20


class _SlowTarget(H.FrameTarget):
    name = "slow"

    def feed(self, data: bytes) -> None:
        if len(data) % 97 == 5:  # a pure-Python endless loop on some inputs
            while True:
                pass


def test_watchdog_records_a_hang_and_goes_on(tmp_path):
    t0 = time.monotonic()
    res = H.run_plain(_SlowTarget(), 400, seed=2, out_dir=tmp_path)
    hangs = [f for f in res.findings if f.kind == "hang"]
    assert hangs and Path(hangs[0].reproducer).exists()
    assert len(Path(hangs[0].reproducer).read_bytes()) % 97 == 5
    assert res.inputs == 400
    assert time.monotonic() - t0 < 1.5 * H.HANG_S * (res.count("hang") + 1) + 5


def test_loader_contract_breach_is_a_crash(tmp_path, monkeypatch):
    t = H.MissionTarget()
    real = t.load

    def leaky(path):
        if b"phase" not in Path(path).read_bytes():
            raise KeyError("phase")  # not MissionError: would be a traceback in `fqlsni missions`
        return real(path)
    t.load = leaky
    res = H.run_plain(t, 600, seed=1, out_dir=tmp_path)
    t.close()
    assert any(f.kind == "crash" and f.key.startswith("KeyError") for f in res.findings)


# ---------------------------------------------------------------------------- regressions
MISSION_HEAD = b'[mission]\nname = "m"\n[[phase]]\nkind = "takeoff"\nheight_m = 1.0\nduration_s = 3.0\n'
LAND = b'[[phase]]\nkind = "land"\n'


@pytest.mark.parametrize("body", [
    MISSION_HEAD + b'[[phase]]\nkind = "hold"\nduration_s = ' + b"9" * 400 + b"\n" + LAND,  # OverflowError
    MISSION_HEAD + b'[[phase]]\nkind = "hold"\nduration_s = ' + b"9" * 4400 + b"\n" + LAND,  # int() digit limit
    MISSION_HEAD + b'[[phase]]\nkind = "track"\nduration_s = 2.0\nx = {type = {a = 1}}\n' + LAND,  # TypeError
    MISSION_HEAD.replace(b'"m"', b'"\xff\xfe"'),  # UnicodeDecodeError
    MISSION_HEAD + b"a = " + b"[" * 3000 + b"]" * 3000 + b"\n",  # RecursionError in tomllib
    MISSION_HEAD + b'[[phase]]\nkind = "track"\nduration_s = 2.0\nx = {type = "sine", amplitude_m = 0.1, '
                   b'period_s = 5e-324}\n' + LAND,  # sin(inf): ValueError math domain error (atheris found it)
    MISSION_HEAD + b'[[phase]]\nkind = "track"\nduration_s = 2.0\npath = {type = "figure8", size_x_m = 1.0, '
                   b'size_y_m = 1.0, period_s = 5e-324}\n' + LAND,  # period / 2 == 0: ZeroDivisionError
], ids=["int-beyond-float", "int-4400-digits", "dict-as-type", "not-utf8", "nested-3000", "tiny-period",
        "figure8-tiny-period"])
def test_mission_loader_refuses_with_mission_error(tmp_path, body):
    from offboard.mission import MissionError, load_mission
    p = tmp_path / "m.toml"
    p.write_bytes(body)
    with pytest.raises(MissionError):
        load_mission(p)


SCEN = (b'[scenario]\nname = "s"\nduration_s = 2.0\n'
        + b"".join(b'[reference.%s]\nkind = "step"\namplitude = 0.1\n' % c for c in (b"roll", b"pitch", b"yaw"))
        + b'[reference.z]\nkind = "square"\namplitude = 0.1\nperiod_s = 1.0\n')


@pytest.mark.parametrize("body", [
    SCEN.replace(b"duration_s = 2.0", b"duration_s = " + b"1" * 400),  # OverflowError in isfinite
    SCEN + b"cycles = " + b"1" * 400 + b"\n",  # loaded, then OverflowError in values()
    SCEN + b"a = " + b"[" * 3000 + b"]" * 3000 + b"\n",  # RecursionError
    SCEN.replace(b'"s"', b'"\xff"'),  # not UTF-8: a ValueError naming the file
], ids=["int-beyond-float", "huge-cycles", "nested-3000", "not-utf8"])
def test_scenario_loader_refuses_with_value_error(tmp_path, body):
    from offboard.scenario import load_scenario
    p = tmp_path / "s.toml"
    p.write_bytes(body)
    with pytest.raises(ValueError) as ei:
        load_scenario(p)
    assert str(p) in str(ei.value)


def test_setup_signing_beyond_48_bits_is_refused(tmp_path):
    """Found by the fuzzer (docs/fuzzing.md, finding 9): a SETUP_SIGNING whose uint64
    initial_timestamp is beyond the 48 bits a signature carries used to push the signing
    clock to 2^62 (every new stream then stale, our own timestamps wrapped). Now refused."""
    from sitl_bridge.signing import MAX_TIMESTAMP_10US, SetupSigningResult, SigningConfig, SigningState

    M = H._mav()
    t = H.SimTarget()
    try:
        frame = H.Encoder().pack(M.MAVLink_setup_signing_message(1, 1, H.FUZZ_KEY, 2**62))
        t.feed(frame)
        notes = {f"{k}: {key}" for k, key, _ in t.pop_notes()}
    finally:
        t.close()
    assert not {n for n in notes if "48 bits" in n}, notes
    st = SigningState(SigningConfig(None))
    msg = M.MAVLink_setup_signing_message(1, 1, list(bytes(range(1, 33))), 2**62)
    assert st.handle_setup_signing(msg, signed=False, armed=False, own_sysid=1, own_compid=1) \
        == SetupSigningResult.BAD_TIMESTAMP and not st.active
    assert st.next_timestamp_10us() <= MAX_TIMESTAMP_10US
