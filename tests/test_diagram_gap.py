"""studies/diagram_gap.py on one real arm: the replay's pools are the Diagram's, its
results file has every protocol cell, a bad --arms is refused before any work, and a
resumed run keeps the recorded sessions (and refuses the rows of other arguments)."""

import json
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "studies"))
import diagram_gap  # noqa: E402

ARM = "ROM_Subject1_healthyL_Active"


def test_the_presentable_pool_is_the_diagrams_pool():
    from reach_drake.scenario import PoolConfig, pool_mask
    from reach_drake.space import SPACE

    q = SPACE.grid(8)
    keep = diagram_gap.presentable(q)
    np.testing.assert_array_equal(keep, pool_mask(q, config=PoolConfig(), p_WShoulder=[1.10, -0.20, 0.72 + 0.333]))
    assert 1000 < keep.sum() < 1396  # the clear-path rule drops the postures in the table


@pytest.mark.slow  # the whole replay on one arm, then two thirds of it again: 9 min on a slow host under load (`pytest -m slow tests/test_diagram_gap.py`)
def test_diagram_gap_on_one_arm_writes_every_cell_and_resumes(tmp_path, data_dir):
    out = tmp_path / "gap"
    args = ["--out", str(out), "--data-dir", str(data_dir), "--arms", ARM, "--seeds", "1", "--ref-seeds", "1"]
    assert diagram_gap.main(args) == 0
    r = json.loads((out / "results.json").read_text())
    # a run killed after the first pool: its rows only; the resumed run redoes the rest
    rows = (out / "rows.jsonl").read_text().splitlines()
    kept = [ln for ln in rows if '"key": "uniform/' in ln or '"header"' in ln]
    assert 1 < len(kept) < len(rows)
    (out / "rows.jsonl").write_text("\n".join(kept) + "\n")
    assert diagram_gap.main(args + ["--resume"]) == 0
    again = json.loads((out / "results.json").read_text())
    assert again["complete"] is True and again["cells"] == r["cells"]  # deterministic replay
    assert len((out / "rows.jsonl").read_text().splitlines()) == len(rows)
    assert r["complete"] is True and r["arms"] == [ARM]
    assert r["pools"]["uniform"] == 4096 and r["pools"]["grid"] == 4096
    assert set(r["cells"]) == {f"{p}/{o}/{b}" for p in diagram_gap.POOLS for o in diagram_gap.OUTCOMES
                               for b in diagram_gap.BANKS}
    for cell in r["cells"].values():
        assert list(cell["per_arm"]) == [ARM]
        assert all(0.0 <= v <= 1.0 for v in cell["iou"].values())


def test_diagram_gap_refuses_an_unknown_arm_before_any_work(tmp_path, data_dir):
    with pytest.raises(SystemExit):
        diagram_gap.main(["--out", str(tmp_path / "gap"), "--data-dir", str(data_dir), "--arms", "ROM_nobody"])
    assert not (tmp_path / "gap").exists()


def _fake_rows(tmp_path, data_dir, arms, curve_of):
    """A rows log of every session of a one-seed replay of ``arms`` (curves from
    ``curve_of(key)``), as a finished run would leave it."""
    from reach_drake.envelopes import load_learning_rom_dir
    from reach_drake.results import ResultsRun
    from reach_drake.scenario import DEFAULT_SCENARIO_FILE, load_scenario

    lapse = float(load_scenario(filename=DEFAULT_SCENARIO_FILE).belief.to_config(real=True).lapse)
    subjects = {r.name: r.subject for r in load_learning_rom_dir(data_dir)}
    out = tmp_path / "gap"
    run = ResultsRun(out, command="studies/diagram_gap.py",
                     config=diagram_gap.run_config(arms, data_dir, 1, 1, 20, lapse))
    keys = [diagram_gap.session_key(p, o, b, arms[i], r, s)
            for (p, b), v in diagram_gap.session_plan([subjects[x] for x in arms], 1, 1).items()
            for o, i, r, s in v]
    for k in keys:
        run.add(k, {"curve": curve_of(k)})
    return out, keys


def test_resuming_a_finished_run_recomputes_nothing_and_summarises_its_rows(tmp_path, data_dir):
    arms = [ARM, "ROM_Subject0_healthyR_Active"]
    curve_of = lambda k: {"5": 0.1, "10": 0.2, "20": 0.5 if k.startswith("grid/") else 0.3}  # noqa: E731
    out, keys = _fake_rows(tmp_path, data_dir, arms, curve_of)
    # 3 pools x (latent: likelihood + membership; references, one seed: the same) per arm
    assert len(keys) == len(set(keys)) == 3 * 2 * 2 * len(arms)
    assert diagram_gap.main(["--out", str(out), "--data-dir", str(data_dir), "--arms", ",".join(arms),
                             "--seeds", "1", "--ref-seeds", "1", "--resume"]) == 0
    r = json.loads((out / "results.json").read_text())
    assert r["complete"] is True and r["progress"] == {"done": len(keys), "total": len(keys)}
    assert set(r["cells"]) == {f"{p}/{o}/{b}" for p in diagram_gap.POOLS for o in diagram_gap.OUTCOMES
                               for b in diagram_gap.BANKS}
    for name, cell in r["cells"].items():
        want = 0.5 if name.startswith("grid/") else 0.3
        assert cell["iou"] == {"5": 0.1, "10": 0.2, "20": want} and cell["sessions"] == len(arms)
        assert cell["per_arm"] == {a: [want] for a in arms}


def test_resume_refuses_the_rows_of_other_arguments(tmp_path, data_dir):
    out, _ = _fake_rows(tmp_path, data_dir, [ARM], lambda k: {"5": 0.0, "10": 0.0, "20": 0.0})
    before = (out / "rows.jsonl").read_text()
    with pytest.raises(SystemExit):  # two outcome seeds instead of the recorded one
        diagram_gap.main(["--out", str(out), "--data-dir", str(data_dir), "--arms", ARM,
                          "--seeds", "2", "--ref-seeds", "1", "--resume"])
    assert (out / "rows.jsonl").read_text() == before  # nothing lost


def test_the_acquisition_enters_the_run_configuration_only_when_it_is_not_entropy():
    """Runs made before --acquisition existed (entropy) keep their configuration, so they
    still resume; a BALD run is another configuration."""
    base = diagram_gap.run_config([ARM], "d", 5, 5, 20, 0.05)
    assert "acquisition" not in base
    assert diagram_gap.run_config([ARM], "d", 5, 5, 20, 0.05, "entropy") == base
    assert diagram_gap.run_config([ARM], "d", 5, 5, 20, 0.05, "bald") == {**base, "acquisition": "bald"}
    # likewise the lapse mode: coin (the runs before --lapse-mode) adds nothing
    assert diagram_gap.run_config([ARM], "d", 5, 5, 20, 0.05, "entropy", "coin") == base
    assert diagram_gap.run_config([ARM], "d", 5, 5, 20, 0.05, "bald", "miss") == {
        **base, "acquisition": "bald", "lapse_mode": "miss"}
