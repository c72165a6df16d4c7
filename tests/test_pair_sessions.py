"""studies/pair_sessions.py: calibrate sessions paired by participant."""

import json
import runpy
from pathlib import Path

import pytest

_SCRIPT = Path(__file__).resolve().parents[1] / "studies" / "pair_sessions.py"


def _session(folder: Path, name: str, index: int, iou: float) -> None:
    (folder / name).mkdir(parents=True)
    (folder / name / "results.json").write_text(json.dumps(
        {"participant": {"source": "population", "index": index, "seed": 1000000 + index}, "final_iou": iou}))


def test_sessions_pair_by_participant_not_by_folder_name(tmp_path):
    main = runpy.run_path(str(_SCRIPT))["main"]
    a, b = tmp_path / "a", tmp_path / "b"
    for i, (ia, ib) in enumerate([(0.5, 0.6), (0.7, 0.6), (0.4, 0.6)]):
        _session(a, f"p{i}", i, ia)
        _session(b, f"run{2 - i}", i, ib)  # other folder names, other order
    out = tmp_path / "pair.json"
    assert main([str(a), str(b), "--out", str(out)]) == 0
    res = json.loads(out.read_text())
    assert res["a_final_iou"] == [0.5, 0.7, 0.4] and res["b_final_iou"] == [0.6, 0.6, 0.6]
    assert res["paired_mean"] == pytest.approx(0.2 / 3) and (res["better"], res["worse"]) == (2, 1)
    lo, hi = res["ci95_bootstrap_participants"]
    assert -0.1 <= lo < res["paired_mean"] < hi <= 0.2  # within the differences' range
    _session(b, "extra", 7, 0.1)
    with pytest.raises(SystemExit, match="index=7"):
        main([str(a), str(b)])
    with pytest.raises(SystemExit, match="no \\*/results.json"):
        main([str(a), str(tmp_path / "empty")])
