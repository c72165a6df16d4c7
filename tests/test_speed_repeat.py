"""studies/speed_repeat.py: bench speed in fresh processes, summarised per bank; a failed run
is recorded with its error and the others go on (the measured numbers are in the README)."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "studies"))
import speed_repeat  # noqa: E402

SCRIPT = Path(__file__).resolve().parents[1] / "studies" / "speed_repeat.py"
SMALL = ["--n", "200", "--m", "64", "--cycles", "20", "--session", "10", "--tree-depth", "2", "--threads", "1"]


def test_summary_counts_the_runs_that_reach_the_target():
    runs = [{"results": {"fast_hz": r, "fast_hz_cpu": r - 1,
                         "banks": {"model": {"fast_hz": r - 500, "fast_hz_cpu": r - 500}}}}
            for r in (1000.0, 3000.0, 2500.0)] + [{"error": "boom"}]
    s = speed_repeat.summarise(runs, 2000.0)
    assert s["main"]["fast_hz"] == {"median": 2500.0, "min": 1000.0, "max": 3000.0, "n": 3, "reached": 2}
    assert s["main"]["fast_hz_cpu"]["median"] == 2499.0
    assert s["model"]["fast_hz"]["reached"] == 2 and s["model"]["fast_hz"]["n"] == 3  # 2,000 counts


def test_runs_in_fresh_processes_and_writes_a_complete_file(tmp_path, monkeypatch):
    def no_temporary():
        raise AssertionError("--keep was given: no temporary directory should be made")

    monkeypatch.setattr(speed_repeat.tempfile, "TemporaryDirectory", no_temporary)
    out = tmp_path / "repeat.json"
    assert speed_repeat.main(["--runs", "2", "--out", str(out), "--keep", str(tmp_path / "runs"), "--",
                              *SMALL, "--extra-banks", ""]) == 0
    d = json.loads(out.read_text())
    assert d["complete"] is True and d["progress"] == {"done": 2, "total": 2}
    assert [r["returncode"] for r in d["runs"]] == [0, 0]
    assert d["summary"]["main"]["fast_hz"]["n"] == 2 and d["summary"]["main"]["fast_hz"]["median"] > 0
    assert (tmp_path / "runs" / "run_1" / "results.json").is_file()


def test_a_failed_run_is_recorded_and_all_failed_exits_1(tmp_path):
    out = tmp_path / "repeat.json"
    assert speed_repeat.main(["--runs", "2", "--out", str(out), "--", *SMALL, "--cycles", "0"]) == 1
    d = json.loads(out.read_text())
    assert len(d["runs"]) == 2 and all("--cycles" in r["error"] for r in d["runs"])
    assert d["summary"] == {} and d["complete"] is True


@pytest.mark.parametrize("argv, word", [(["--runs", "0"], "--runs"), (["--", "--quiet"], "--quiet")])
def test_bad_options_are_one_usage_line(tmp_path, argv, word):
    p = subprocess.run([sys.executable, str(SCRIPT), "--out", str(tmp_path / "o.json"), *argv],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and word in p.stderr and "Traceback" not in p.stderr
