"""--resume of the one-file diagnosis scripts studies/level_shift_oracle.py and
studies/evidence_replay.py: a finished file is kept (nothing recomputed), another run's
file is refused with the setting that differs."""

import json
import runpy
from pathlib import Path

import pytest

_REPO = Path(__file__).resolve().parents[1]


def _script(name):
    return runpy.run_path(str(_REPO / "studies" / f"{name}.py"), run_name=name)


def test_level_shift_oracle_resumes_its_arms_and_refuses_other_settings(tmp_path, capsys, data_dir):
    data, names = data_dir, sorted(p.stem for p in data_dir.glob("*.mat"))
    ns = _script("level_shift_oracle")
    from reach_drake.references import DEFAULT_LEVEL_DEG, DEFAULT_PER_REFERENCE

    levels = sorted({0.0, float(DEFAULT_LEVEL_DEG)})
    settings = {"data": names, "shifts_rad": list(ns["SHIFTS"]), "levels_deg": levels,
                "per_reference": DEFAULT_PER_REFERENCE}
    # made-up values no run could give (0.5 + i / 100): kept only if nothing is recomputed
    arms = {n: {"fixed": {f"{b:g}": 0.5 + i / 100 for b in ns["SHIFTS"]},
                "random": {f"{lv:g}": 0.5 + i / 100 for lv in levels}} for i, n in enumerate(names)}
    out = tmp_path / "level.json"
    out.write_text(json.dumps({"settings": settings, "arms": arms, "complete": False}))
    assert ns["main"]([str(data), "--out", str(out), "--resume"]) == 0
    doc = json.loads(out.read_text())
    assert doc["arms"] == arms and doc["complete"] and doc["settings"] == settings
    assert doc["mean"]["fixed"]["0"] == pytest.approx(0.5 + (len(names) - 1) / 200)
    assert f"resuming: {len(names)} of {len(names)} arms" in capsys.readouterr().out
    settings["per_reference"] += 1
    out.write_text(json.dumps({"settings": settings, "arms": arms}))
    with pytest.raises(SystemExit):
        ns["main"]([str(data), "--out", str(out), "--resume"])
    assert f"per_reference = {DEFAULT_PER_REFERENCE + 1}, not {DEFAULT_PER_REFERENCE}" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        ns["main"]([str(data), "--resume"])
    assert "--resume needs --out" in capsys.readouterr().err


def test_evidence_replay_resumes_its_users_and_refuses_other_settings(tmp_path, capsys, data_dir):
    data, names = data_dir, sorted(p.stem for p in data_dir.glob("*.mat"))
    ns = _script("evidence_replay")
    settings = {"data": names, "users": 1, "queries": 4, "seed": 0}
    rows = [{"setting": s, "user": 0, "name": "made up", "bank_log_evidence": 1.0} for s in ("in_distribution", "real")]
    out = tmp_path / "evidence.json"
    out.write_text(json.dumps({"rows": rows, "settings": settings, **settings, "complete": True}))
    before = out.read_text()
    assert ns["main"]([str(data), "--users", "1", "--queries", "4", "--out", str(out), "--resume"]) == 0
    assert out.read_text() == before  # every user was there: nothing run or rewritten
    assert "resuming: 2 of 2 users" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        ns["main"]([str(data), "--users", "1", "--queries", "5", "--out", str(out), "--resume"])
    assert "was written with queries = 4, not 5" in capsys.readouterr().err
