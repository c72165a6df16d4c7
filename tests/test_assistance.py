"""Tests of reach_drake.assistance (pure): the gain, posterior statistics, task-space
reachability and each placement policy's rule on a known field."""

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from test_body import box_field  # noqa: E402

from reach_drake import assistance as A  # noqa: E402
from reach_drake.belief import Belief, BeliefConfig, CandidatePool  # noqa: E402
from reach_drake.body import TABLE_TOP_SIZE, TABLE_TOP_Z, hand_ik  # noqa: E402
from reach_drake.field import FieldParams, evaluate  # noqa: E402
from reach_drake.space import SPACE  # noqa: E402

Z = 0.78  # grasp height of the test items [m]
# shoulder flexion <= 40 deg, elbow <= 120 deg: along y = -0.2 at Z the estimated
# boundary lies near x = 0.515 m (f ~ +0.07 at 0.50, -0.015 at 0.52), inside arm's length
LIMITED = box_field([-20, -40, -70, 0], [100, 40, 70, 120])
WIDE = box_field([-20, -40, -70, 0], [100, 70, 70, 120])


def known(params):
    return A.KnownField(lambda q: evaluate(params, q))


def line(xs, y=-0.2):
    xs = np.asarray(xs, dtype=float)
    return np.column_stack([xs, np.full(xs.size, y), np.full(xs.size, Z)])


# ----------------------------------------------------------------------- gain
def test_assistance_gain_is_eq_15():
    assert A.assistance_gain(0.0) == pytest.approx(0.5)
    assert A.assistance_gain(0.05, 0.05) == pytest.approx(1 / (1 + np.e))
    assert A.assistance_gain(-0.05, 0.05) == pytest.approx(1 - 1 / (1 + np.e))
    g = A.assistance_gain(np.array([-1.0, -0.1, 0.0, 0.1, 1.0]), 0.1)
    assert np.all(np.diff(g) < 0) and g[0] > 0.9999 and g[-1] < 1e-4
    with pytest.raises(ValueError, match="gamma_assist"):
        A.assistance_gain(0.0, 0.0)


def test_default_gamma_is_the_beliefs():
    assert A.DEFAULT_GAMMA == BeliefConfig().gamma
    assert A.DEFAULT_BIAS == pytest.approx(4 * BeliefConfig().gamma)


def test_table_size_matches_the_model_file():
    text = (Path(__file__).parents[1] / "models" / "table.sdf").read_text()
    assert f"<size>{TABLE_TOP_SIZE[0]:g} {TABLE_TOP_SIZE[1]:g} 0.04</size>" in text
    assert "<pose>0 0 0.70 0 0 0</pose>" in text and TABLE_TOP_Z == pytest.approx(0.70 + 0.02)


# ----------------------------------------------------------------- estimates
def test_posterior_field_statistics_match_the_belief():
    members = FieldParams.stack([LIMITED, WIDE, box_field([-20, -40, -70, 0], [100, 20, 70, 100])])
    w = np.array([0.5, 0.3, 0.2])
    post = A.PosteriorField(members, w * 7.0)  # unnormalised weights are normalised
    q = SPACE.sample_uniform(np.random.default_rng(0), 300)
    F = evaluate(members, q)
    np.testing.assert_allclose(post.mean(q), w @ F)
    np.testing.assert_allclose(post.p_reach(q), w @ (1 / (1 + np.exp(-F / post.gamma))))
    belief = Belief(CandidatePool(q, F), BeliefConfig(method="dense"), prior_logits=np.log(w))
    for level in (0.1, 0.2, 0.45, 0.6, 0.95):
        np.testing.assert_allclose(post.quantile(q, level), belief.lower_bound(level), atol=1e-6)
    # the quantile is a lower bound that rises with the level
    assert np.all(post.quantile(q, 0.2) <= post.quantile(q, 0.8))


def test_from_weights_keeps_the_top_mass_in_bank_order():
    bank = FieldParams.stack([LIMITED, WIDE, LIMITED, WIDE])
    w = np.array([1e-6, 0.6, 0.4 - 1e-6, 0.0])
    post = A.PosteriorField.from_weights(bank, w, mass=0.99)
    np.testing.assert_array_equal(post.members, [1, 2])
    assert post.dropped_mass == pytest.approx(1e-6)
    np.testing.assert_allclose(post.weights.sum(), 1.0)
    with pytest.raises(ValueError, match="one entry per bank member"):
        A.PosteriorField.from_weights(bank, w[:3])
    # from a Belief over the same bank: its weights, its gamma
    q = SPACE.sample_uniform(np.random.default_rng(2), 40)
    belief = Belief(CandidatePool(q, evaluate(bank, q)), BeliefConfig(method="dense", gamma=0.07),
                    prior_logits=np.log(np.maximum(w, 1e-300)))
    post2 = A.PosteriorField.from_belief(belief, bank, mass=0.99)
    np.testing.assert_array_equal(post2.members, [1, 2])
    assert post2.gamma == 0.07
    np.testing.assert_allclose(post2.mean(q), belief.weights[[1, 2]] @ evaluate(bank, q)[[1, 2]]
                               / belief.weights[[1, 2]].sum())


def test_shifted_estimate_adds_the_bias():
    post = A.PosteriorField(FieldParams.stack([LIMITED, WIDE]), [0.5, 0.5])
    q = SPACE.sample_uniform(np.random.default_rng(1), 50)
    s = A.Shifted(post, -0.2)
    np.testing.assert_allclose(s.mean(q), post.mean(q) - 0.2)
    np.testing.assert_allclose(s.quantile(q, 0.3), post.quantile(q, 0.3) - 0.2)
    assert np.all(s.p_reach(q) <= post.p_reach(q))


# ------------------------------------------------------- task-space reachability
def test_predicted_reachable_is_the_best_field_value_over_the_ik_set():
    est = known(LIMITED)
    pts = line(np.arange(0.30, 0.62, 0.04))
    ok, best_q, score = A.predicted_reachable(pts, est)
    for p, o, q, s in zip(pts, ok, best_q, score):
        Q, valid = hand_ik(p, n_swivel=A.DEFAULT_N_SWIVEL)
        if not valid.any():
            assert s == -np.inf and not o and np.isnan(q).all()
            continue
        f = evaluate(LIMITED, Q[valid])
        assert s == pytest.approx(f.max())
        assert o == (f.max() >= 0)
        assert evaluate(LIMITED, q[None])[0] == pytest.approx(s)
    # near the shoulder's front the box allows it, far out it does not
    assert ok[0] and not ok[-1]
    # the estimated boundary lies between 0.50 and 0.52 on this line
    ok2, _, _ = A.predicted_reachable(line([0.50, 0.52]), est)
    np.testing.assert_array_equal(ok2, [True, False])


def test_lower_statistic_is_more_conservative_than_the_mean():
    post = A.PosteriorField(FieldParams.stack([LIMITED, WIDE]), [0.3, 0.7])
    pts = line(np.arange(0.30, 0.60, 0.02))
    ok_mean, _, s_mean = A.predicted_reachable(pts, post, statistic="mean")
    ok_low, _, s_low = A.predicted_reachable(pts, post, statistic="lower", level=0.2)
    assert np.all(s_low <= s_mean + 1e-12)
    assert ok_mean.sum() > ok_low.sum()
    with pytest.raises(ValueError, match="statistic"):
        A.predicted_reachable(pts, post, statistic="median")


# ------------------------------------------------------------------ policies
def _boundary_x(est, statistic="mean"):
    xs = np.arange(0.30, 0.62, 0.002)
    ok, _, _ = A.predicted_reachable(line(xs), est, statistic=statistic)
    return xs[np.argmin(ok)]  # first unreachable x along the line


def test_just_right_leaves_reachable_items_and_places_others_just_inside_the_boundary():
    est = known(LIMITED)
    near = A.plan_placement("just_right", [0.40, -0.2, Z], est)
    assert not near.move and near.predicted_reachable
    np.testing.assert_allclose(near.target_p_W, [0.40, -0.2, Z])

    item = np.array([0.60, -0.2, Z])
    far = A.plan_placement("just_right", item, est, inset_m=0.02)
    assert far.move and far.predicted_reachable and not np.isfinite(far.score_item)
    assert far.target_p_W[2] == Z  # stays at the item's height, on the table
    assert A.DEFAULT_TABLE.contains(far.target_p_W[None])[0]
    # on the segment toward the comfortable spot, 2 cm inside the boundary
    comfort = A.comfortable_spot(Z)
    direction = (comfort - item) / np.linalg.norm(comfort - item)
    assert np.allclose(np.cross(far.target_p_W - item, direction), 0.0, atol=1e-9)
    boundary = _boundary_x(est)
    assert far.target_p_W[0] == pytest.approx(boundary - 0.02, abs=0.004)
    # moved no more than needed: 1 cm short of the boundary's far side is unreachable
    back = far.target_p_W - 0.03 * direction
    assert not A.predicted_reachable(back[None], est)[0][0]


def test_always_help_always_moves_to_the_comfortable_spot():
    est = known(LIMITED)
    for x in (0.35, 0.60):
        p = A.plan_placement("always_help", [x, -0.2, Z], est)
        assert p.move
        np.testing.assert_allclose(p.target_p_W, A.comfortable_spot(Z))
    spot = A.comfortable_spot(0.8)
    assert spot[0] >= A.DEFAULT_TABLE.lower[0] and spot[1] == pytest.approx(-0.2)


def test_under_and_over_predict_shift_the_boundary_by_the_bias():
    est = known(LIMITED)
    # items just inside / just outside the unbiased boundary, by less than the bias
    inside = np.array([0.49, -0.2, Z])
    outside = np.array([0.53, -0.2, Z])
    s_in = A.predicted_reachable(inside[None], est)[2][0]
    s_out = A.predicted_reachable(outside[None], est)[2][0]
    assert 0 < s_in < A.DEFAULT_BIAS and -A.DEFAULT_BIAS < s_out < 0
    assert not A.plan_placement("just_right", inside, est).move
    assert A.plan_placement("under_predict", inside, est).move  # over-assists
    assert A.plan_placement("just_right", outside, est).move
    assert not A.plan_placement("over_predict", outside, est).move  # under-assists
    # when both move an item, under-predict places it closer to the person
    far = np.array([0.60, -0.2, Z])
    under = A.plan_placement("under_predict", far, est)
    right = A.plan_placement("just_right", far, est)
    over = A.plan_placement("over_predict", far, est)
    assert under.target_p_W[0] < right.target_p_W[0] < over.target_p_W[0]
    # and each puts it just inside its own biased boundary
    assert under.score_target == pytest.approx(0.0, abs=0.12)
    assert under.score_target >= 0


def test_conservative_uses_the_lower_credible_bound():
    # 30% of the posterior on the narrower field: the 0.2 quantile is that field
    post = A.PosteriorField(FieldParams.stack([LIMITED, WIDE]), [0.3, 0.7])
    item = np.array([0.60, -0.2, Z])
    right = A.plan_placement("just_right", item, post)
    cons = A.plan_placement("conservative", item, post)
    assert cons.move and right.move
    assert cons.target_p_W[0] < right.target_p_W[0]
    lower_narrow = A.predicted_reachable(cons.target_p_W[None], known(LIMITED))[0][0]
    assert lower_narrow  # inside the narrower member's envelope
    assert cons.target_p_W[0] == pytest.approx(_boundary_x(known(LIMITED)) - 0.02, abs=0.004)


def test_unknown_policy_and_bad_item_are_rejected():
    est = known(LIMITED)
    with pytest.raises(ValueError, match="policy"):
        A.plan_placement("helpful", [0.4, -0.2, Z], est)
    with pytest.raises(ValueError, match="item_p_W"):
        A.plan_placement("just_right", [0.4, np.nan, Z], est)


def test_no_reachable_spot_anywhere_falls_back_to_the_comfortable_spot():
    nothing = A.KnownField(lambda q: -np.ones(len(q)))
    p = A.plan_placement("just_right", [0.60, -0.2, Z], nothing, grid_step=0.2)
    assert p.move and not p.predicted_reachable
    np.testing.assert_allclose(p.target_p_W, A.comfortable_spot(Z))


def test_bench_assistance_quick_run_writes_the_timings(tmp_path):
    import json

    from reach_drake.cli import main

    out = tmp_path / "bench"
    assert main(["bench", "assistance", "--quick", "--queries", "3", "--max-members", "30",
                 "--out", str(out)]) == 0
    res = json.loads((out / "results.json").read_text())
    assert res["users"] == 1 and res["caps"] == [30] and res["hand_ik_ms"] > 0
    row = res["rows"][0]["caps"]["30"]
    assert set(row["plan_placement_s"]) == {f"{p}/{i}" for p in A.POLICIES for i in ("far", "near")}
    assert row["max_target_shift_vs_first_cap_m"] == 0.0
    assert row["members"] == 30 and 0 < row["dropped_mass"] < 1
