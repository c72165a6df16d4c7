"""studies/compare_active_runs.py: the paired difference of two bench active runs."""

import json
import runpy
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "studies" / "compare_active_runs.py"


def _run_dir(folder: Path, curves: dict) -> Path:
    folder.mkdir()
    lines = [json.dumps({"header": True, "format": 1})]
    for (setting, user, name, subject), curve in curves.items():
        row = {"setting": setting, "user": user, "name": name, "subject": subject,
               "method": "ours", "curve": curve}
        lines.append(json.dumps({"key": f"{setting}/ours/{user}", "row": row}))
    (folder / "rows.jsonl").write_text("\n".join(lines) + "\n")
    (folder / "results.json").write_text(json.dumps({"queries": [0, 10, 20]}))
    return folder


def test_paired_difference_and_its_interval(tmp_path):
    users = [("in_distribution", u, f"user{u}", None) for u in range(4)]
    a = {k: [0.1, 0.2 + 0.01 * k[1], 0.3] for k in users}
    b = {k: [0.1, 0.25 + 0.01 * k[1], 0.3 + 0.02 * k[1]] for k in users}
    main = runpy.run_path(str(SCRIPT))["main"]
    out = tmp_path / "cmp.json"
    assert main([str(_run_dir(tmp_path / "a", a)), str(_run_dir(tmp_path / "b", b)), "--out", str(out)]) == 0
    r = json.loads(out.read_text())["settings"]["in_distribution"]["ours"]
    assert r["users"] == 4
    assert r["diff"] == pytest.approx([0.0, 0.05, 0.03])  # the 20-query gains 0, .02, .04, .06
    lo, hi = r["diff_ci95"][2]
    assert 0.0 <= lo <= 0.03 <= hi <= 0.06
    assert r["diff_ci95"][1] == pytest.approx([0.05, 0.05])  # the same gain for every user


def test_different_users_are_refused(tmp_path):
    a = {("real", 0, "armA", "S0"): [0.1, 0.2, 0.3]}
    b = {("real", 0, "armB", "S0"): [0.1, 0.2, 0.3]}
    main = runpy.run_path(str(SCRIPT))["main"]
    with pytest.raises(SystemExit, match="different users"):
        main([str(_run_dir(tmp_path / "a", a)), str(_run_dir(tmp_path / "b", b))])
