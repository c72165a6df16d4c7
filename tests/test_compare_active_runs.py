"""studies/compare_active_runs.py: the paired difference of two bench active runs."""

import json
import runpy
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "studies" / "compare_active_runs.py"


def _run_dir(folder: Path, curves: dict, method: str = "ours", more: dict | None = None) -> Path:
    """A bench active folder with ``curves`` as method ``method`` and ``more`` as others."""
    folder.mkdir()
    lines = [json.dumps({"header": True, "format": 1})]
    for m, cs in {method: curves, **(more or {})}.items():
        for (setting, user, name, subject), curve in cs.items():
            row = {"setting": setting, "user": user, "name": name, "subject": subject,
                   "method": m, "curve": curve}
            lines.append(json.dumps({"key": f"{setting}/{m}/{user}", "row": row}))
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


def test_pairs_compare_two_methods_of_one_run(tmp_path):
    users = [("real", u, f"arm{u % 2}#{u // 2}", f"S{u % 2}") for u in range(4)]
    a = {k: [0.1, 0.2, 0.3] for k in users}
    b = {k: [0.1, 0.2, 0.3 + (0.1 if k[3] == "S1" else 0.0)] for k in users}
    run = _run_dir(tmp_path / "run", a, more={"ours_eiou": b})
    main = runpy.run_path(str(SCRIPT))["main"]
    out = tmp_path / "cmp.json"
    assert main([str(run), str(run), "--pairs", "ours:ours_eiou", "--out", str(out)]) == 0
    r = json.loads(out.read_text())["settings"]["real"]["ours_eiou"]
    assert (r["a_method"], r["b_method"], r["users"]) == ("ours", "ours_eiou", 4)
    assert r["diff"] == pytest.approx([0.0, 0.0, 0.05])
    assert r["diff_ci95"][2] == pytest.approx([0.0, 0.1])  # two subjects resampled: S0 gains 0, S1 0.1
    with pytest.raises(SystemExit, match="not A_METHOD:B_METHOD"):
        main([str(run), str(run), "--pairs", "ours"])
