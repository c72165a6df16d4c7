"""Adaptation of the belief to a person who changes (BeliefConfig.forgetting, belief.py)."""

import numpy as np
import pytest
from scipy.special import expit

from reach_drake.belief import Belief, BeliefConfig, CandidatePool, updated_logits
from reach_drake.field import FieldParams, evaluate
from reach_drake.space import SPACE

deg = np.deg2rad


def group(upper_flexion_deg, count, seed):
    """``count`` box fields around an upper shoulder-flexion limit (+-10 deg jitter)."""
    rng = np.random.default_rng(seed)
    lower = np.tile(deg([-20.0, -40.0, -70.0, 0.0]), (count, 1))
    upper = np.tile(deg([120.0, upper_flexion_deg, 80.0, 130.0]), (count, 1))
    upper[:, 1] += deg(rng.uniform(-10, 10, count))
    upper[:, [0, 2, 3]] += deg(rng.uniform(-10, 10, (count, 3)))
    return FieldParams(lower=lower, upper=upper, weights=np.ones((count, 4)),
                       centers=np.zeros((count, 2, 2)), scales=np.ones((count, 2, 2)),
                       rotations=np.zeros((count, 2)), amplitudes=np.zeros((count, 2)),
                       signs=-np.ones(2), pairs=np.array([[1, 3], [0, 2]]))


@pytest.fixture(scope="module")
def setting():
    """Bank: 60 members near flexion <= 150 deg (before) and 60 near <= 70 deg (after)."""
    configs = CandidatePool.sample_configs(600, 4)
    before, after = group(150.0, 60, 1), group(70.0, 60, 2)
    F = np.concatenate([evaluate(before, configs), evaluate(after, configs)])
    truth_before = evaluate(before[0], configs)
    truth_after = evaluate(after[0], configs)
    return CandidatePool(configs, F), truth_before, truth_after


def run(pool, forgetting, schedule, method="dense", seed=0):
    """Active session; outcomes drawn from the truth of each step (seeded per step).
    Returns the picks and the posterior mass on the 'after' group after each update."""
    belief = Belief(pool, BeliefConfig(method=method, forgetting=forgetting, tree_depth=0))
    picks, mass_after = [], []
    for t, truth in enumerate(schedule):
        j = int(belief.select_queries(1)[0])
        y = int(np.random.default_rng([seed, t]).random() < expit(truth[j] / 0.05))
        belief.update(j, y)
        picks.append(j)
        mass_after.append(float(belief.weights[60:].sum()))
    return picks, np.array(mass_after), belief


def test_plain_accumulation_is_unchanged_bit_for_bit():
    rng = np.random.default_rng(0)
    l = rng.normal(size=50)
    ll = -rng.random(50)
    cfg = BeliefConfig()
    assert cfg.forgetting == 1.0
    old_rule = np.add(l, np.multiply(ll.copy(), cfg.eta))  # Eq. 14 as it always was
    assert np.array_equal(updated_logits(l, ll.copy(), cfg), old_rule)
    # lambda rule by hand
    prior = rng.normal(size=50)
    lam = BeliefConfig(forgetting=0.7)
    np.testing.assert_allclose(updated_logits(l, ll.copy(), lam, prior),
                               prior + 0.7 * (l - prior) + lam.eta * ll)
    with pytest.raises(ValueError, match="prior"):
        updated_logits(l, ll.copy(), lam)
    with pytest.raises(ValueError, match="forgetting"):
        BeliefConfig(forgetting=0.0)


def test_forgetting_follows_a_changed_person_faster(setting):
    pool, before, after = setting
    schedule = [before] * 30 + [after] * 15
    _, plain, _ = run(pool, 1.0, schedule)
    _, adapt, _ = run(pool, 0.8, schedule)
    # before the change both believe the 'before' person
    assert plain[29] < 0.05 and adapt[29] < 0.05
    # after the change the forgetting belief moves its mass to the new person sooner
    def first_above(m, level=0.9):
        hit = np.flatnonzero(m[30:] >= level)
        return int(hit[0]) + 1 if hit.size else np.inf
    assert first_above(adapt) < first_above(plain)
    assert adapt[30 + 5] > plain[30 + 5]


def test_with_no_change_forgetting_keeps_the_right_person(setting):
    """The stated bound: with lambda = 0.8 and no change the belief still puts >= 0.85 of
    its mass on the true group after 30 outcomes (measured 0.91; plain accumulation: >= 0.99)."""
    pool, before, after = setting
    _, plain, _ = run(pool, 1.0, [after] * 30)
    _, adapt, _ = run(pool, 0.8, [after] * 30)
    assert plain[-1] >= 0.99
    assert adapt[-1] >= 0.85


def test_fast_engine_still_picks_what_the_dense_engine_picks_with_forgetting(setting):
    pool, before, after = setting
    schedule = [before] * 15 + [after] * 15
    for lam in (0.9, 0.6):
        fast, m_fast, bf = run(pool, lam, schedule, method="fast")
        dense, m_dense, bd = run(pool, lam, schedule, method="dense")
        assert fast == dense
        np.testing.assert_array_equal(bf.logits, bd.logits)


def test_discount_tempers_toward_the_prior(setting):
    pool, before, _ = setting
    prior = np.log(np.r_[np.full(60, 2.0), np.full(60, 1.0)])
    b = Belief(pool, BeliefConfig(method="dense", tree_depth=0), prior_logits=prior)
    for j in range(10):
        b.update(j, int(before[j] >= 0))
    l = b.logits
    b.discount(0.5)
    np.testing.assert_allclose(b.logits, prior + 0.5 * (l - prior))
    np.testing.assert_array_equal(b.prior_logits, prior)
    assert b.n_observations == 10
    b.discount(1.0)
    np.testing.assert_allclose(b.logits, prior + 0.5 * (l - prior))
    with pytest.raises(ValueError, match="factor"):
        b.discount(1.5)
    assert SPACE.contains(pool.configs).all()
