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


MERGE = SCRIPT.parent / "merge_diagram_real.py"


def _run(folder, sessions):
    from reach_drake.results import ResultsRun

    run = ResultsRun(folder, command="studies/diagram_real.py", config={"test": str(folder)})
    for key, iou in sessions.items():
        run.add(key, {"final_iou": iou, "iou": [0.0, iou]})
    run.write({}, complete=True, total=len(sessions))
    return folder


def test_merge_pairs_sessions_with_a_previous_model(tmp_path):
    main = runpy.run_path(str(MERGE))["main"]
    a0, a1 = "references/ROM_Subject0_healthyR_Active", "references/ROM_Subject1_healthyL_Active"
    r0 = _run(tmp_path / "s0", {f"{a0}/0": 0.5, f"{a0}/1": 0.3})
    r1 = _run(tmp_path / "s1", {f"{a1}/0": 0.2, f"{a0}/1": 0.3})  # a session in both runs: same value
    prev = tmp_path / "prev.json"  # diagram_real.json's per-arm form, seeds in list order
    prev.write_text(json.dumps({"references": {"per_arm": {"ROM_Subject0_healthyR_Active": [0.4, 0.4],
                                                           "ROM_Subject1_healthyL_Active": [0.3]}}}))
    out = tmp_path / "merged.json"
    assert main([str(r0), str(r1), "--out", str(out), "--previous", str(prev)]) == 0
    res = json.loads(out.read_text())
    assert res["variants"]["references"]["sessions"] == 3
    assert res["variants"]["references"]["final_iou"] == pytest.approx((0.5 + 0.3 + 0.2) / 3)
    p = res["paired_vs_previous"]["references"]
    assert p["pairs"] == 3 and p["better"] == 1 and p["worse"] == 2
    assert p["mean"] == pytest.approx(((0.5 - 0.4) + (0.3 - 0.4) + (0.2 - 0.3)) / 3)
    assert p["ci95_over_sessions"][0] <= p["mean"] <= p["ci95_over_sessions"][1]
    # the merged file serves as a previous run itself
    again = tmp_path / "again.json"
    assert main([str(r0), "--out", str(again), "--previous", str(out)]) == 0
    assert json.loads(again.read_text())["paired_vs_previous"]["references"]["mean"] == 0.0
    # one session with two values is an error naming it
    bad = _run(tmp_path / "bad", {f"{a0}/0": 0.9})
    with pytest.raises(SystemExit, match=f"session {a0}/0 differs"):
        main([str(r0), str(bad), "--out", str(tmp_path / "x.json")])
    with pytest.raises(SystemExit, match="no rows.jsonl"):
        main([str(tmp_path), "--out", str(tmp_path / "x.json")])
