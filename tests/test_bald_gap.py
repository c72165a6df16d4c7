"""studies/bald_gap.py: the session plan pairs every entropy session with a BALD one, the
summary's BALD-minus-entropy difference is paired by participant (seeds averaged first),
and bad arguments are refused before any work."""

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "studies"))
import bald_gap  # noqa: E402


def test_every_entropy_session_has_its_bald_twin():
    sessions = bald_gap.plan(users=3, seeds=2)
    keys = {bald_gap.session_key(p, o, a, u, s) for p, a, o, u, s in sessions}
    assert len(keys) == len(sessions) == 3 * 2 * 3 * (2 + 1 + 1)  # pools x acquisitions x users x outcome runs
    assert len(bald_gap.plan(3, 2, pools=("grid",), outcomes=("shell",))) == 2 * 3
    for p, a, o, u, s in sessions:
        other = "bald" if a == "entropy" else "entropy"
        assert bald_gap.session_key(p, o, other, u, s) in keys
    assert {s for _, _, o, _, s in sessions if o != "likelihood"} == {0}  # deterministic: one seed


def _row(v20, v5=0.5, v10=0.6):
    return {"curve": {"5": v5, "10": v10, "20": v20}}


def test_summary_pairs_by_participant_and_averages_seeds_first():
    rows = {
        # participant 0: entropy seeds 0.6, 0.8 (mean 0.7); bald 0.75 -> +0.05
        "uniform/likelihood/entropy/u0/s0": _row(0.6), "uniform/likelihood/entropy/u0/s1": _row(0.8),
        "uniform/likelihood/bald/u0/s0": _row(0.7), "uniform/likelihood/bald/u0/s1": _row(0.8),
        # participant 1: 0.5 vs 0.4 -> -0.10
        "uniform/likelihood/entropy/u1/s0": _row(0.5), "uniform/likelihood/bald/u1/s0": _row(0.4),
        # participant 2 only has an entropy session: in the mean, not in the paired difference
        "uniform/likelihood/entropy/u2/s0": _row(0.9),
        "grid/membership/entropy/u0/s0": _row(0.3), "grid/membership/bald/u0/s0": _row(0.3),
        "grid/membership/entropy/u1/s0": _row(0.2), "grid/membership/bald/u1/s0": _row(0.5),
    }
    cells = bald_gap.summarise(rows)
    assert set(cells) == {"uniform/likelihood", "grid/membership"}
    u = cells["uniform/likelihood"]
    assert u["entropy"]["20"] == pytest.approx(np.mean([0.7, 0.5, 0.9]))
    assert u["bald"]["20"] == pytest.approx(np.mean([0.75, 0.4]))
    mean, lo, hi = u["bald_minus_entropy"]["20"]
    assert mean == pytest.approx((0.05 - 0.10) / 2)
    assert -0.10 - 1e-9 <= lo <= mean <= hi <= 0.05 + 1e-9
    assert (u["better"], u["worse"], u["participants"], u["sessions"]) == (1, 1, 2, 7)
    g = cells["grid/membership"]
    assert (g["better"], g["worse"]) == (1, 0)  # a tie counts as neither
    assert g["bald_minus_entropy"]["5"][0] == pytest.approx(0.0)


@pytest.mark.parametrize("args", [["--users", "1"], ["--queries", "10"], ["--lapse", "1.5"], ["--seeds", "0"],
                                  ["--pools", "grid,nowhere"], ["--outcomes", ""]])
def test_bad_arguments_are_refused_before_any_work(tmp_path, args):
    with pytest.raises(SystemExit) as e:
        bald_gap.main(["--out", str(tmp_path / "out")] + args)
    assert e.value.code == 2
    assert not (tmp_path / "out").exists()


def test_shell_outcomes_count_the_tolerance_box_around_the_envelope():
    """A configuration just outside the envelope on one joint is reached within the
    tolerance box, one further out is not; inside stays inside."""
    from reach_drake.field import evaluate
    from reach_drake.population import TEST_POPULATION_SEED, generate

    params = generate(1, seed=TEST_POPULATION_SEED).params[0]
    rng = np.random.default_rng(0)
    from reach_drake.space import SPACE

    q = SPACE.lower + rng.random((4000, 4)) * (SPACE.upper - SPACE.lower)
    f = evaluate(params, q)
    tol = np.deg2rad(3.0)
    y = bald_gap.shell_outcomes(params, q, tol)
    assert np.all(y[f >= 0] == 1)  # the lattice holds q itself
    assert 0 < int((y[f < 0] == 1).sum()) < int((f < 0).sum())  # some of the outside, not all
    assert np.array_equal(bald_gap.shell_outcomes(params, q, 0.0), (f >= 0).astype(int))
    wider = bald_gap.shell_outcomes(params, q, 2 * tol)
    assert np.all(wider >= y) and wider.sum() > y.sum()
