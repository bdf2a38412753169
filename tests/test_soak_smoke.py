"""A short smoke of the soak (benchmarks/soak.py): 2 laps in one agent run against one
simulator, every figure the long soak judges is produced; and the soak's criteria can fail
(synthetic data with a trend, a leak, a lap out of band)."""

from __future__ import annotations

import importlib.util
import json
import math
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]


def _soak():
    spec = importlib.util.spec_from_file_location("soak", REPO / "benchmarks" / "soak.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_soak_criteria_can_fail():
    soak = _soak()
    x = np.arange(1, 41)
    rng = np.random.default_rng(0)
    flat = soak.slope_ci(x, 10 + rng.normal(0, 1, x.size))
    assert soak.no_trend(flat, 39)
    rising = soak.slope_ci(x, 10 + 0.2 * x + rng.normal(0, 1, x.size))  # +80 % over the soak
    assert rising["lo"] > 0 and not soak.no_trend(rising, 39)
    falling = soak.slope_ci(x, 30 - 0.2 * x + rng.normal(0, 1, x.size))  # better over time: not a failure
    assert falling["hi"] < 0 and soak.no_trend(falling, 39) and soak.trend_word(falling, 39) == "falling"
    # a leak: 2 % per warm-up-sized step -> fails the 5 % limit; a flat RSS passes
    lap = {"rows": 1700, "rmse": {"x": 3e-3, "y": 3e-3, "z": 1e-3},
           "legs_rmse": {c: [1e-3, 2e-3, 4e-3, 3e-3] for c in "xyz"}, "late_poses": 5, "compute_mean_ms": 0.3,
           "compute_p99_ms": 1.0}
    laps = [dict(lap, lap=k) for k in range(1, 11)]
    laps[7] = dict(laps[7], rmse={"x": 9e-3, "y": 3e-3, "z": 1e-3})  # a lap flown 3x worse in x
    samples = [{"mission_s": 4 + 17 * i, "agent_rss_kb": 100_000 * (1.02 ** i), "sim_rss_kb": 150_000}
               for i in range(12)]
    run = {"rc": 0, "wall_s": 60.0, "samples": samples, "summary": {"status": "completed", "counts": {}},
           "sim_stats": {}}
    res = soak.analyse(run, laps, warmup_laps=1, speed=3.0)
    assert res["memory"]["agent"]["ok"] is False and res["memory"]["sim"]["ok"] is True
    assert res["out_of_band"] == [(8, "x", 0.009)] and not res["verdict"]["laps_in_spread"]
    assert res["verdict"]["all"] is False


@pytest.mark.timeout(90)
def test_soak_smoke_two_laps(tmp_path):
    soak = _soak()
    out = tmp_path / "soak.json"
    rc = soak.main(["--laps", "2", "--speed", "3", "--warmup-laps", "1", "--sample-s", "1",
                    "--out", str(tmp_path / "run"), "--json", str(out), "--quiet"])
    res = json.loads(out.read_text())
    v = res["verdict"]
    assert v["completed"] and res["laps_flown"] == 2, res["flight"]
    assert v["laps_in_spread"], res["out_of_band"]
    for who in ("agent", "sim"):
        m = res["memory"][who]
        assert m["ok"] is not None and m["warm_mb"] > 10 and m["end_mb"] > 10, m
    for name in ("late_poses", "compute_mean_ms", "compute_p99_ms"):
        assert name in res["trends"]
    for lap in res["laps"]:
        assert lap["rows"] > 1000 and all(0 < lap["rmse"][c] < 0.03 for c in "xyz"), lap
        assert 0 <= lap["late_fraction"] < 0.3 and math.isfinite(lap["compute_p99_ms"]), lap
    assert res["machine"]["cores"] >= 1 and res["flight"]["achieved_speed"]
    # 2 laps are too short to judge memory and trends; the exit code is the soak's verdict
    assert rc == (0 if v["all"] else 1)
