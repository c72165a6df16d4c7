"""studies/vote_oracle.py: a weighted vote of members can beat the best single member (the
search finds the majority of three overlapping sets, which none of them is), it never
reports less than the best single member, and the candidate sets hold the members of best
IoU and of best recall."""

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "studies"))
import vote_oracle  # noqa: E402

from reach_drake.studies.bench_active import iou_packed, pack  # noqa: E402

C = 600


def _set(*ranges):
    o = np.zeros(C, bool)
    for lo, hi in ranges:
        o[lo:hi] = True
    return o


def _members():
    a, b, c = _set((0, 300)), _set((200, 500)), _set((100, 200), (400, 600))
    truth = _set((100, 300), (400, 500))  # covered by at least two of a, b, c
    rng = np.random.default_rng(0)
    noise = rng.random((20, C)) < 0.3  # distractors of low IoU
    return np.vstack([a, b, c, noise]), truth


def test_a_vote_finds_the_majority_no_single_member_is():
    occ, truth = _members()
    single = iou_packed(pack(occ), pack(truth))
    assert single.max() == pytest.approx(0.5)
    best, w = vote_oracle.vote_search(occ.astype(np.float32), truth, single, steps=50)
    assert best == pytest.approx(1.0)
    assert w[:3].sum() > 0.9 and w.sum() == pytest.approx(1.0, abs=1e-5)
    v = (w @ occ.astype(np.float32)) >= 0.5
    assert np.array_equal(v, truth)


def test_the_vote_is_never_below_the_best_single_member():
    occ, truth = _members()
    occ = occ[[0, 5, 6, 7]]  # one good member and distractors: no vote beats it by much
    single = iou_packed(pack(occ), pack(truth))
    best, _ = vote_oracle.vote_search(occ.astype(np.float32), truth, single, steps=20)
    assert best >= single.max() - 1e-12


def test_candidates_hold_the_best_by_iou_and_by_recall():
    occ, truth = _members()
    full = np.ones(C, bool)  # recall 1, IoU 0.5: the best by recall
    occ = np.vstack([occ, full])
    stats = vote_oracle.member_stats(pack(occ), truth, C, chunk=7)
    idx, iou = vote_oracle.candidates(stats, k=2), stats[0]
    np.testing.assert_allclose(iou, iou_packed(pack(occ), pack(truth)))
    assert len(occ) - 1 in idx  # the full set, best recall
    assert set(np.argsort(-iou, kind="stable")[:2]) <= set(idx)
    assert len(idx) <= 4


def test_the_posterior_limit_finds_the_truth_when_the_bank_holds_it():
    """With the truth itself in a bank of generated users, every outcome of the pool
    puts the posterior on it: its estimate and its most probable member have IoU 1."""
    from reach_drake.belief import CandidatePool
    from reach_drake.field import evaluate, evaluate_bank, occupancy_grid
    from reach_drake.population import generate

    pop = generate(6, seed=5)
    q = CandidatePool.sample_configs(300, seed=0)
    bits = pack(occupancy_grid(pop.params))
    truth = 2
    out = vote_oracle.posterior_limit(CandidatePool(q, evaluate_bank(pop.params, q)), bits, bits[truth],
                                      evaluate(pop.params[truth], q), seed=0, counts=(20, 300))
    assert set(out["iou"]) == {"20", "300"}
    assert out["iou"]["300"] == pytest.approx(1.0)
    assert out["map_member_iou"] == pytest.approx(1.0)
    assert out["members_over_1pct"] >= 1


def test_resume_refuses_a_file_of_other_arguments_before_any_work(tmp_path, data_dir):
    out = tmp_path / "vo.json"
    out.write_text('{"config": {"candidates": [3]}, "rows": []}')
    with pytest.raises(SystemExit) as e:
        vote_oracle.main([str(data_dir), "--out", str(out), "--resume", "--candidates", "4"])
    assert e.value.code == 2
    with pytest.raises(SystemExit):
        vote_oracle.main([str(data_dir), "--resume"])  # nothing to continue


@pytest.mark.slow  # decodes the shipped bank twice: ~2 min (`pytest -m slow tests/test_vote_oracle.py`)
def test_a_killed_run_is_marked_partial_and_resumes_to_the_same_rows(tmp_path, data_dir):
    import json

    one = tmp_path / "data"
    one.mkdir()
    (one / "ROM_Subject1_healthyL_Active.mat").symlink_to(data_dir / "ROM_Subject1_healthyL_Active.mat")
    out = tmp_path / "vo.json"
    args = [str(one), "--out", str(out), "--candidates", "4", "--steps", "10", "--generated", "1", "--no-posterior"]
    assert vote_oracle.main(args) == 0
    full = json.loads(out.read_text())
    assert full["complete"] and len(full["rows"]) == 3
    partial = dict(full, rows=full["rows"][:1], complete=False)  # as a run killed after one truth
    partial.pop("summary")
    out.write_text(json.dumps(partial))
    assert vote_oracle.main(args + ["--resume"]) == 0
    again = json.loads(out.read_text())
    assert again["complete"] and again["rows"] == full["rows"] and again["summary"] == full["summary"]
