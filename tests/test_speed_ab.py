"""studies/speed_ab.py: the paired speed comparison's parsing, its interval, and a tiny run
(the measured comparisons are in the README, not here: timings are not asserted)."""
import json
import runpy
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "studies" / "speed_ab.py"
MOD = runpy.run_path(str(SCRIPT))


def test_fields_are_parsed_and_checked():
    assert MOD["parse_fields"]("acquisition=bald, lapse=0.05,tree_depth=3,lapse_mode=miss", "--a") == {
        "acquisition": "bald", "lapse": 0.05, "tree_depth": 3, "lapse_mode": "miss"}
    assert MOD["parse_fields"]("", "--base") == {}
    with pytest.raises(SystemExit, match="'speed=3' is not FIELD=VALUE"):
        MOD["parse_fields"]("speed=3", "--a")
    with pytest.raises(SystemExit, match="'lapse' is not FIELD=VALUE"):
        MOD["parse_fields"]("lapse", "--b")


def test_ratio_interval_resamples_paired_participants():
    rng = np.random.default_rng(0)
    ta = rng.uniform(0.5, 1.5, (12, 2))
    lo, hi = MOD["bootstrap_ratio"](ta, ta / 2, 0)  # B twice as fast for every participant
    assert lo == pytest.approx(2.0) and hi == pytest.approx(2.0)
    tb = ta * rng.uniform(0.8, 1.2, ta.shape)  # B equal in expectation: the interval has width
    lo, hi = MOD["bootstrap_ratio"](ta, tb, 0)
    assert lo < ta.sum() / tb.sum() < hi and hi - lo > 0.01


def test_a_tiny_run_writes_both_rates_and_a_bad_setting_is_named(tmp_path):
    out = tmp_path / "ab.json"
    r = subprocess.run([sys.executable, str(SCRIPT), "--a", "lapse=0", "--b", "lapse=0.05,lapse_mode=miss",
                        "--bank", "synthetic", "--n", "60", "--m", "64", "--sessions", "3", "--session", "5",
                        "--out", str(out)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    res = json.loads(out.read_text())
    assert res["configs"]["B"]["lapse_mode"] == "miss" and res["configs"]["A"]["lapse"] == 0
    assert np.array(res["A"]["session_wall_s"]).shape == (3, 2) and res["A"]["hz"] > 0
    lo, hi = res["ratio_b_over_a"]["wall_ci95"]
    assert lo <= hi
    r = subprocess.run([sys.executable, str(SCRIPT), "--a", "lapse=2", "--b", "lapse=0", "--out",
                        str(tmp_path / "bad.json")], capture_output=True, text=True, timeout=120)
    assert r.returncode != 0 and "lapse must be in [0, 1); got 2" in r.stderr
    assert not (tmp_path / "bad.json").exists()


def test_a_belief_file_runs_another_version_of_the_engine_as_a(tmp_path):
    import reach_drake.belief as installed

    copy = tmp_path / "belief_other.py"
    copy.write_text(Path(installed.__file__).read_text())
    out = tmp_path / "ab.json"
    r = subprocess.run([sys.executable, str(SCRIPT), "--a", "", "--b", "", "--a-belief", str(copy),
                        "--bank", "synthetic", "--n", "60", "--m", "64", "--sessions", "2", "--session", "5",
                        "--rounds", "1", "--out", str(out)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    res = json.loads(out.read_text())
    assert res["a_belief"] == str(copy) and res["A"]["hz"] > 0 and res["B"]["hz"] > 0
    r = subprocess.run([sys.executable, str(SCRIPT), "--a", "", "--b", "", "--a-belief", str(tmp_path / "none.py")],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and f"--a-belief {tmp_path / 'none.py'}: no such file" in r.stderr
