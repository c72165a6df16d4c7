"""studies/heldout_starts.py writes what it prints to --out, atomically, with a completion marker."""

import json
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "studies"))
import heldout_starts  # noqa: E402


def test_heldout_starts_writes_its_rows_to_out(tmp_path, capsys):
    out = tmp_path / "starts.json"
    assert heldout_starts.main(["--users", "2", "--out", str(out)]) == 0
    data = json.loads(out.read_text())
    assert data["complete"] is True and len(data["rows"]) == 1
    row = data["rows"][0]
    assert row["checkpoint"] == "shipped" and row["users"] == 2
    for start in ("mean", "nearest"):
        assert 0.0 <= row[start]["heldout_iou"] <= 1.0 and row[start]["seconds"] > 0
    printed = [json.loads(line) for line in capsys.readouterr().out.splitlines() if line.startswith("{")]
    assert printed == data["rows"]


def test_heldout_starts_refuses_no_users(tmp_path):
    with pytest.raises(SystemExit):
        heldout_starts.main(["--users", "0", "--out", str(tmp_path / "x.json")])
    assert not (tmp_path / "x.json").exists()
