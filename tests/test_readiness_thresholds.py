"""Loading and validating offboard/config/readiness.toml and user overlays."""

import subprocess
import sys

import pytest

from offboard.readiness.thresholds import DEFAULT_PATH, ThresholdsError, load_thresholds


def test_the_packaged_file_holds_every_threshold_with_the_documented_numbers():
    th = load_thresholds()
    assert th.link.heartbeat_min_rate_hz == 0.9 and th.link.heartbeat_max_gap_s == 3.0
    assert th.pose.expected_rate_hz == 100.0 and th.pose.rate_fail_below_hz == 30.0
    assert th.pose.gap_fail_ms == 200.0  # EKF2 EV_MAX_INTERVAL
    assert th.params.obl_rc_act_pass == [4, 5]
    assert th.params.ev_ctrl_required_bits == 3
    assert th.telemetry.rates_hz["ATTITUDE_QUATERNION"] == 50.0
    assert th.pose.dropout_gap_periods == 1.8  # PX4's 8/16 ms stamps at 100 Hz stay whole
    assert th.ready.wait_s == 90.0  # PX4 v1.15.4 SIH is ready ~36 s after boot


def test_every_key_of_the_packaged_file_carries_a_comment_above_it():
    lines = DEFAULT_PATH.read_text().splitlines()
    for i, line in enumerate(lines):
        if "=" in line and not line.startswith("#"):
            block = [l for l in lines[max(0, i - 8):i] if l.strip()]
            assert any(l.startswith("#") for l in block), f"undocumented: {line}"


def test_an_overlay_changes_only_its_keys(tmp_path):
    f = tmp_path / "lab.toml"
    f.write_text("[pose]\nage_fail_ms = 80\nage_warn_ms = 30\n[link]\nsigning_off = 'warn'\n")
    th = load_thresholds(f)
    assert th.pose.age_fail_ms == 80.0 and th.pose.age_warn_ms == 30.0
    assert th.link.signing_off == "warn"
    assert th.pose.gap_fail_ms == 200.0  # untouched


@pytest.mark.parametrize("text, words", [
    ("[pose]\nage_fail = 1\n", ["[pose]", "unknown key 'age_fail'"]),
    ("[posee]\nage_fail_ms = 1\n", ["unknown section [posee]"]),
    ("[pose]\nage_fail_ms = 'fast'\n", ["[pose] age_fail_ms", "must be a number"]),
    ("[pose]\nage_fail_ms = -3\n", ["age_fail_ms", ">= 0"]),
    ("[pose]\nage_warn_ms = 90\n", ["age_warn_ms (90.0) must be <= age_fail_ms"]),
    ("[params]\nobl_rc_act_pass = [4, 'x']\n", ["obl_rc_act_pass[1]", "whole number"]),
    ("[link]\nmavlink1 = 'maybe'\n", ["mavlink1", "fail, warn"]),
    ("[telemetry]\nrates_hz = { ATTITUDE = 0 }\n", ["rates_hz.ATTITUDE", "> 0"]),
    ("[offboard]\nsetpoint_rate_hz = 1\n", ["setpoint_rate_hz", "more than 2 Hz"]),
    ("[pose]\ndropout_gap_periods = 0.5\n", ["dropout_gap_periods", ">= 1"]),
    ("[pose]\nrate_warn_ratio = 1.5\n", ["rate_warn_ratio", "(0, 1]"]),
    ("[ready]\npoll_s = 0\n", ["[ready] poll_s", "(0, 5]"]),
    ("[pose\nage = 1\n", ["not valid TOML"]),
])
def test_a_broken_file_names_the_file_the_key_and_the_problem(tmp_path, text, words):
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(ThresholdsError) as info:
        load_thresholds(f)
    msg = str(info.value)
    assert str(f) in msg
    for w in words:
        assert w in msg


def test_a_missing_file_is_a_clear_error(tmp_path):
    with pytest.raises(ThresholdsError, match="not found"):
        load_thresholds(tmp_path / "nope.toml")


def test_the_command_reports_a_broken_thresholds_file_without_a_traceback(tmp_path):
    f = tmp_path / "bad.toml"
    f.write_text("[pose]\nage_fail_ms = 'fast'\n")
    r = subprocess.run([sys.executable, "-m", "offboard.cli", "check", "--thresholds", str(f)],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert "age_fail_ms" in r.stderr and "must be a number" in r.stderr
    assert "Traceback" not in r.stderr
