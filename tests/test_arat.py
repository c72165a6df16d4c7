"""``reach-drake study arat --quick``: the results file, the true envelope contracting."""

import json

import numpy as np
import pytest

from reach_drake.cli import main as cli_main
from reach_drake.studies.arat import candidate_goals, schedule


@pytest.fixture(autouse=True)
def network_unrestricted(monkeypatch):
    monkeypatch.delenv("DRAKE_ALLOW_NETWORK", raising=False)


def test_schedule_rises_and_candidates_span_shelf_and_table():
    s = schedule(True)
    assert s[0] < s[-1] and all(b >= a for a, b in zip(s, s[1:]))
    goals = candidate_goals()
    assert len(np.unique(np.round(goals[:, 2], 3))) == 2  # shelf and table


@pytest.mark.slow  # ~2.5 min of CPU (two sessions of the 10,000-member belief)
def test_quick_arat_results(tmp_path):
    assert cli_main(["study", "arat", "--quick", "--out", str(tmp_path)]) == 0
    r = json.loads((tmp_path / "results.json").read_text())
    assert r["complete"] is True and r["schedule"] == schedule(True)
    assert set(r["methods"]) == {"plain", "adaptive"}
    # The band's rising tension really contracts the true envelope (static truth).
    tv = r["truth_volume"]
    assert tv[-1] < 0.5 * tv[0]
    for m in r["methods"].values():
        assert len(m["trials"]) == len(m["volume"]) == len(m["iou"]) == len(r["schedule"])
        assert isinstance(m["failures"], int)
        assert all(0 <= v <= 1 for v in m["iou"])
        # attempts agree with the truth they were judged against: a spot the person truly
        # could not reach was never retrieved
        for t in m["trials"]:
            for a in t["attempts"]:
                assert not (a["y"] == 1 and not a["truly_reachable"])
    assert (tmp_path / "arat.png").stat().st_size > 10_000
