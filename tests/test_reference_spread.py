"""studies/reference_spread.py: --resume keeps the spreads a run already wrote."""

import json
import runpy
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "studies" / "reference_spread.py"
_REPO = Path(__file__).resolve().parents[1]
# ../shared beside the repository (or beside a folder of git worktrees holding it)
DATA = next((d for d in (_REPO.parent / "shared/data/learning_rom", _REPO.parents[1] / "shared/data/learning_rom")
             if d.is_dir()), _REPO.parent / "shared/data/learning_rom")


def _main():
    return runpy.run_path(str(SCRIPT), run_name="reference_spread")


def _out(tmp_path, ns, **over):
    """A finished run's file (every spread written) with the given fields changed."""
    names = sorted(p.stem for p in DATA.glob("*.mat"))
    rows = [{"shift_deg": s, "stretch_sigma": t, "per_arm": {}, "oracle_500": 0.1 * i, "oracle_all": 0.2 * i}
            for i, (s, t) in enumerate(ns["SPREADS"])]
    settings = {"members": 1000, "seed": 0, "data": names}
    settings.update(over)
    doc = {"rows": rows, "settings": settings, **settings, "complete": True, "wall_s": 1.0}
    p = tmp_path / "spread.json"
    p.write_text(json.dumps(doc))
    return p


def test_resume_keeps_a_finished_run_and_computes_nothing(tmp_path, capsys):
    ns = _main()
    out = _out(tmp_path, ns)
    before = out.read_text()
    assert ns["main"]([str(DATA), "--out", str(out), "--resume"]) == 0
    assert out.read_text() == before  # nothing recomputed or rewritten
    assert f"resuming: {len(ns['SPREADS'])} of {len(ns['SPREADS'])}" in capsys.readouterr().out


def test_resume_refuses_another_runs_file(tmp_path, capsys):
    ns = _main()
    out = _out(tmp_path, ns, seed=3)
    with pytest.raises(SystemExit):
        ns["main"]([str(DATA), "--out", str(out), "--resume"])
    err = capsys.readouterr().err
    assert "was written with seed = 3, not 0" in err
    with pytest.raises(SystemExit):
        ns["main"]([str(DATA), "--resume"])
    assert "--resume needs --out" in capsys.readouterr().err
