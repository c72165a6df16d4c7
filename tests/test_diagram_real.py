"""studies/diagram_real.py: Diagram sessions on a real arm, rows, summary, bad options."""

import json
import runpy
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "studies" / "diagram_real.py"
ARM = "ROM_Subject1_impairedR_Active"


def test_one_session_is_recorded_and_summarised(tmp_path, data_dir):
    main = runpy.run_path(str(SCRIPT))["main"]
    out = tmp_path / "out"
    assert main(["--out", str(out), "--seeds", "1", "--queries", "2", "--variants", "latent",
                 "--arms", ARM, "--data-dir", str(data_dir)]) == 0
    res = json.loads((out / "results.json").read_text())
    assert res["complete"] is True
    text = json.dumps(res)
    assert ARM in text and "latent" in text
    rows = [json.loads(line) for line in (out / "rows.jsonl").read_text().splitlines()]
    row = next(r["row"] for r in rows if r.get("key") == f"latent/{ARM}/0")
    assert "error" not in row, row.get("error")
    assert 0.0 <= row["final_iou"] <= 1.0 and len(row["iou"]) == 3  # before and after 2 queries
    assert row["presented"] == 2


def test_bad_options_name_the_value(tmp_path, data_dir):
    main = runpy.run_path(str(SCRIPT))["main"]
    with pytest.raises(SystemExit, match="unknown variant 'both'"):
        main(["--out", str(tmp_path), "--variants", "both", "--data-dir", str(data_dir)])
    with pytest.raises(SystemExit, match="must be >= 1"):
        main(["--out", str(tmp_path), "--seeds", "0", "--data-dir", str(data_dir)])
    with pytest.raises(SystemExit, match="is not a folder"):
        main(["--out", str(tmp_path), "--data-dir", str(tmp_path / "nowhere")])
