"""The report: the JSON schema of --json and the rich table."""

import io
import json

from offboard.readiness.report import print_report, to_json, write_json
from offboard.readiness.result import Check, Status, exit_code, not_applicable, worst

CHECKS = [Check("pose.rate", Status.PASS, "99.9 Hz", ">= 95 Hz PASS, < 30 Hz FAIL", "1000 poses"),
          Check("params.COM_OBL_RC_ACT", Status.WARN, "0 Position", "Land/Hold PASS", "manual"),
          Check("timesync.rtt_p50", Status.FAIL, "151.20 ms", "<= 10 ms PASS, > 50 ms FAIL", "")]

SCHEMA_KEYS = {"name", "status", "value", "threshold", "detail"}


def assert_schema(data):
    assert isinstance(data, list) and data
    for item in data:
        assert set(item) == SCHEMA_KEYS
        assert item["status"] in ("PASS", "WARN", "FAIL", "N/A")
        assert all(isinstance(item[k], str) for k in SCHEMA_KEYS)
        assert item["name"]


def test_json_is_a_list_of_name_status_value_threshold_detail(tmp_path):
    path = tmp_path / "r.json"
    write_json(CHECKS, path)
    data = json.loads(path.read_text())
    assert_schema(data)
    assert [d["name"] for d in data] == [c.name for c in CHECKS]
    assert data[2] == {"name": "timesync.rtt_p50", "status": "FAIL", "value": "151.20 ms",
                       "threshold": "<= 10 ms PASS, > 50 ms FAIL", "detail": ""}
    assert json.loads(to_json(CHECKS)) == data


def test_the_table_shows_every_check_with_status_value_and_threshold():
    out = io.StringIO()
    print_report(CHECKS, file=out, width=200)
    text = out.getvalue()
    for c in CHECKS:
        assert c.name in text and c.status.value in text and c.value in text
    assert "1 PASS 1 WARN 1 FAIL" in text


def test_exit_code_and_worst_status():
    assert exit_code(CHECKS) == 1
    assert exit_code(CHECKS[:2]) == 0
    assert worst(c.status for c in CHECKS[:2]) is Status.WARN
    assert worst([]) is Status.PASS


def test_not_applicable_is_its_own_status_counted_apart_and_never_fails():
    na = not_applicable("estimator.follows_pose", "nothing forwarded", "--pose vehicle: no vision")
    checks = CHECKS[:2] + [na]
    assert exit_code(checks) == 0 and worst(checks_status(checks)) is Status.WARN
    assert worst([Status.NA]) is Status.NA
    out = io.StringIO()
    print_report(checks, file=out, width=200)
    assert "1 PASS 1 WARN 0 FAIL 1 N/A" in out.getvalue()
    assert json.loads(to_json([na]))[0]["status"] == "N/A"


def checks_status(checks):
    return [c.status for c in checks]
