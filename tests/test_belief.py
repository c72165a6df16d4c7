"""Belief over embeddings (paper Sec. V): update, acquisition, selection, fast = dense."""

import json
import math

import numpy as np
import pytest
from scipy.special import expit

from reach_drake.belief import Belief, BeliefConfig, CandidatePool, binary_entropy, log_sigmoid
from reach_drake.space import SPACE


def pool_of(F, configs=None, seed=0, **kw):
    F = np.asarray(F, dtype=float)
    if configs is None:
        configs = CandidatePool.sample_configs(F.shape[1], seed)
    return CandidatePool(configs, F, **kw)


def both(pool, **cfg):
    return (Belief(pool, BeliefConfig(method="fast", **cfg)),
            Belief(pool, BeliefConfig(method="dense", **cfg)))


# ------------------------------------------------------------------ update (Eq. 13-14)
def test_update_matches_hand_computed_tempered_bayes():
    F = np.array([[0.30, -0.10, 0.05, 0.40, -0.20],
                  [-0.25, 0.15, -0.05, 0.10, 0.30],
                  [0.05, 0.05, 0.20, -0.30, 0.00]])
    gamma, eta = 0.1, 0.7
    prior = np.log([0.5, 0.3, 0.2])
    obs = [(2, 1), (4, 0), (0, 1)]

    def sig(x):
        return 1.0 / (1.0 + math.exp(-x))

    post = []
    for i in range(3):  # p(z_i | D) ∝ p(z_i) prod_t p(y_t | q_t, z_i)^eta
        v = math.exp(prior[i])
        for j, y in obs:
            p1 = sig(F[i, j] / gamma)
            v *= (p1 if y == 1 else 1.0 - p1) ** eta
        post.append(v)
    post = np.array(post) / sum(post)

    pool = pool_of(F)
    for method in ("fast", "dense"):
        b = Belief(pool, BeliefConfig(gamma=gamma, eta=eta, method=method), prior_logits=prior)
        for j, y in obs:
            b.update(j, y)
        np.testing.assert_allclose(b.weights, post, rtol=1e-6)  # F is stored in float32
        assert b.weights.sum() == pytest.approx(1.0, abs=1e-15)
        np.testing.assert_allclose(np.exp(b.log_weights), b.weights, rtol=1e-12)
        F32 = F.astype(np.float32).astype(float)
        np.testing.assert_allclose(b.predictive(), post @ expit(F32 / gamma), rtol=1e-6)  # Eq. 11
        fbar = post @ F32
        np.testing.assert_allclose(b.mean_field(), fbar, rtol=1e-5, atol=1e-9)
        np.testing.assert_allclose(b.field_variance(), post @ (F32 - fbar) ** 2, rtol=1e-5, atol=1e-12)
        assert b.n_observations == 3 and b.history[1].index == 4 and b.history[1].y == 0


def test_log_sigmoid_is_stable_and_exact():
    z = np.array([-1e4, -50.0, -1.0, 0.0, 1.0, 50.0, 1e4])
    ref = -np.logaddexp(0.0, -z)
    np.testing.assert_allclose(log_sigmoid(z), ref, rtol=1e-15, atol=0)
    assert np.all(np.isfinite(log_sigmoid(z)))
    np.testing.assert_allclose(binary_entropy([0.0, 0.5, 1.0, 0.1]),
                               [0.0, math.log(2.0), 0.0, -0.1 * math.log(0.1) - 0.9 * math.log(0.9)])


def test_update_at_a_configuration_uses_pool_values_or_field_fn():
    F = np.array([[0.3, -0.2, 0.1], [-0.1, 0.2, 0.0]])
    configs = CandidatePool.sample_configs(3, 5)
    extra = SPACE.lower + 0.5 * SPACE.span

    def field_fn(q):
        q = np.atleast_2d(q)
        return np.stack([np.full(len(q), 0.2), np.full(len(q), -0.3)])

    pool = CandidatePool(configs, F, field_fn=field_fn)
    a, b = Belief(pool), Belief(pool)
    a.update(configs[1], 1)  # the same configuration as pool index 1
    b.update(1, 1)
    np.testing.assert_array_equal(a.logits, b.logits)
    assert a.history[0].index == 1
    a.update(extra, 0)
    assert a.history[1].index is None
    expected = b.logits + 0.5 * log_sigmoid(-np.array([0.2, -0.3]) / 0.05)
    np.testing.assert_allclose(a.logits, expected, rtol=1e-12)
    np.testing.assert_allclose(a.predictive(extra[None]), a.weights @ expit(field_fn(extra) / 0.05))
    j, f = a.locate(configs[2])  # what BeliefSystem's observations use
    assert j == 2 and f is not None and np.array_equal(f, pool.FT[2]) and np.allclose(f, F[:, 2])
    j, f = a.locate(extra)
    assert j is None and np.array_equal(f, [0.2, -0.3]) and a.locate(extra, need_field=False) == (None, None)


# ---------------------------------------------------------------- acquisition (Eq. 12)
def test_gate_excludes_candidates_far_from_the_boundary():
    # candidate 0: the embeddings disagree (p_bar ~ 1/2, top entropy) but f_bar = 1.25 > delta
    # candidate 1: p_bar ~ 0.81 and f_bar = 0.075 inside the gate; candidate 2: confident
    F = np.array([[3.0, 0.10, 2.0],
                  [-0.5, 0.05, 1.5]])
    configs = np.array([SPACE.lower + f * SPACE.span for f in (0.2, 0.5, 0.8)])
    pool = pool_of(F, configs)
    for b in both(pool, delta=0.3):
        assert b.select_queries(1)[0] == 1
        assert np.isneginf(b.acquisition_scores()[[0, 2]]).all()
    for b in both(pool, delta=None):
        assert b.select_queries(1)[0] == 0
    # no candidate inside the gate: fall back to plain entropy
    for b in both(pool, delta=0.01):
        assert b.select_queries(1)[0] == 0
    fast, _ = both(pool, delta=0.01, tree_depth=0)
    fast.select_queries(1)
    assert fast.last_selection.gate_fallback


def test_min_distance_spreads_a_batch_and_excludes_queried_neighbourhoods():
    rng = np.random.default_rng(3)
    m = 40
    configs = CandidatePool.sample_configs(m, 1)
    # a tight cluster of the three most uncertain candidates
    centre = SPACE.lower + 0.5 * SPACE.span
    configs[:3] = centre + np.array([0.0, 0.01, 0.02])[:, None] * SPACE.span
    F = rng.normal(-1.0, 0.3, (20, m))
    F[:10, :3] = 0.6
    F[10:, :3] = -0.6  # half the embeddings reach the cluster, half do not
    pool = pool_of(F, configs)
    for b in both(pool, min_distance=0.1, delta=None):
        picks = b.select_queries(3)
        x = pool.normalized[picks]
        d = np.linalg.norm(x[:, None] - x[None], axis=-1)[np.triu_indices(3, 1)]
        assert (d >= 0.1).all(), d
        assert picks[0] in (0, 1, 2) and not set(picks[1:]) & {0, 1, 2}
        b.update(int(picks[0]), 1)
        assert not set(b.select_queries(3)) & {0, 1, 2}
    # a query without an outcome (exclude) keeps later picks away without changing the posterior
    for b in both(pool, min_distance=0.1, delta=None, tree_depth=2):
        first = int(b.select_queries(1)[0])
        w = b.weights
        b.exclude(first)
        np.testing.assert_array_equal(b.weights, w)
        assert b.n_observations == 0 and int(b.select_queries(1)[0]) not in (0, 1, 2)
    # every candidate within the distance of a query: the constraint is dropped
    for b in both(pool, min_distance=10.0, delta=None, tree_depth=0):
        b.update(0, 1)
        assert len(set(b.select_queries(5))) == 5


def test_bald_prefers_disagreement_over_aleatoric_noise():
    # A (index 1): both hypotheses sit on the boundary (p_i = 1/2 each: noise, no disagreement)
    # B (index 2): they disagree sharply; elsewhere they agree
    F = np.array([[1.0, 0.0, 1.0, -1.0],
                  [1.0, 0.0, -0.99, -1.0]])
    pool = pool_of(F)
    for b in both(pool, acquisition="bald", delta=None):
        assert b.select_queries(1)[0] == 2
        s = b.acquisition_scores()
        assert s[2] == pytest.approx(math.log(2.0), abs=1e-6) and s[1] == pytest.approx(0.0, abs=1e-12)
    for b in both(pool, acquisition="entropy", delta=None):
        assert b.select_queries(1)[0] == 1  # entropy cannot tell noise from disagreement


def test_lower_bound_is_the_posterior_quantile():
    F = np.array([[-0.4, 0.1], [0.0, 0.2], [0.3, -0.5], [0.6, 0.4]])
    pool = pool_of(F)
    b = Belief(pool, prior_logits=np.log([0.1, 0.2, 0.3, 0.4]))
    Ff = F.astype(np.float32).astype(float)
    np.testing.assert_array_equal(b.lower_bound(0.05), Ff[[0, 2], [0, 1]])
    np.testing.assert_array_equal(b.lower_bound(0.25), Ff[[1, 2], [0, 1]])
    np.testing.assert_array_equal(b.lower_bound(0.65), Ff[[3, 3], [0, 1]])
    assert (b.lower_bound(0.05) <= b.mean_field()).all()


# ------------------------------------------------------------------------- stability
@pytest.mark.parametrize("gamma", [0.05, 1e-3])
def test_ten_thousand_contradictory_updates_stay_finite(gamma):
    rng = np.random.default_rng(7)
    F = rng.normal(0.0, 0.5, (60, 25))
    pool = pool_of(F)
    fast, dense = both(pool, gamma=gamma, tree_depth=0, min_distance=0.0)
    for t in range(10_000):
        j = int(rng.integers(25)) if t % 3 else 4
        y = (t // 3) % 2 if t % 3 == 0 else int(rng.integers(2))  # index 4 flips every time
        fast.update(j, y)
        dense.update(j, y)
    for b in (fast, dense):
        assert np.isfinite(b.logits).all() and np.isfinite(b.log_weights).all()
        w = b.weights
        assert np.isfinite(w).all() and w.sum() == pytest.approx(1.0, abs=1e-12)
        p = b.predictive()
        assert np.isfinite(p).all() and (p >= 0).all() and (p <= 1).all()
    np.testing.assert_array_equal(fast.logits, dense.logits)
    np.testing.assert_array_equal(fast.select_queries(3), dense.select_queries(3))


# ----------------------------------------------------------------------- error paths
def test_invalid_inputs_raise_value_errors_naming_the_value():
    configs = CandidatePool.sample_configs(5, 0)
    F = np.zeros((3, 5))
    with pytest.raises(ValueError, match=r"\(N, 5\)"):
        CandidatePool(configs, np.zeros((3, 4)))
    bad = F.copy()
    bad[2, 3] = np.nan
    with pytest.raises(ValueError, match=r"\(2, 3\)"):
        CandidatePool(configs, bad)
    outside = configs.copy()
    outside[1, 2] = 5.0
    with pytest.raises(ValueError, match="shoulder_rotation"):
        CandidatePool(outside, F)
    b = Belief(CandidatePool(configs, F))
    for y in (2, 0.5, -1, "yes", None, np.nan):
        with pytest.raises(ValueError, match="y must be 0 or 1"):
            b.update(0, y)
    for j in (-1, 5, 100):
        with pytest.raises(ValueError, match=f"index {j} out of range"):
            b.update(j, 1)
    q = configs[0].copy()
    q[3] = -1.0  # elbow hyperextension beyond the space
    with pytest.raises(ValueError, match="elbow_flexion"):
        b.update(q, 1)
    with pytest.raises(ValueError, match="shape"):
        b.update(np.zeros(3), 1)
    with pytest.raises(ValueError, match="field_fn"):
        b.update(SPACE.lower + 0.5 * SPACE.span, 1)  # not a pool candidate, no field_fn
    with pytest.raises(ValueError, match=r"prior_logits\[1\]"):
        b.reset([0.0, np.nan, 0.0])
    with pytest.raises(ValueError, match="shape"):
        b.reset([0.0, 0.0])
    with pytest.raises(ValueError, match="k must be"):
        b.select_queries(0)
    with pytest.raises(ValueError, match="level"):
        b.lower_bound(1.5)
    assert b.n_observations == 0  # nothing was applied by the failed calls
    for kw in ({"eta": 1.5}, {"eta": 0.0}, {"gamma": 0.0}, {"gamma": np.inf}, {"delta": -0.1},
               {"min_distance": -1.0}, {"acquisition": "ucb"}, {"method": "gpu"},
               {"prune_mass": 1.0}, {"tree_depth": -1}, {"blas_threads": 0}):
        with pytest.raises(ValueError, match=next(iter(kw))):
            BeliefConfig(**kw)


# ----------------------------------------------------------------- fast == dense
@pytest.mark.parametrize("acquisition,delta,k,tree", [
    ("entropy", 0.3, 1, 4), ("entropy", 0.1, 1, 0), ("entropy", None, 3, 0),
    ("bald", 0.3, 1, 3), ("bald", None, 2, 0),
])
def test_fast_engine_picks_what_the_dense_engine_picks(acquisition, delta, k, tree):
    from reach_drake.studies.bench_speed import random_fields
    from reach_drake.field import evaluate

    rng = np.random.default_rng(11)
    configs = CandidatePool.sample_configs(300, 2)
    F = evaluate(random_fields(400, 5), configs, chunk=1)
    truth = evaluate(random_fields(3, 99), configs, chunk=1)
    pool = CandidatePool(configs, F)
    fast, dense = both(pool, acquisition=acquisition, delta=delta, tree_depth=tree)
    worst = 0.0
    for f_true in truth:
        fast.reset()
        dense.reset()
        for _ in range(40):
            jf, jd = fast.select_queries(k), dense.select_queries(k)
            np.testing.assert_array_equal(jf, jd)
            if not fast.last_selection.from_tree:
                p, bound = fast.predictive_estimate()
                err = np.abs(p - dense.predictive_estimate()[0]).max()
                assert err <= bound + 1e-12
                worst = max(worst, bound)
            j = int(jd[0])
            y = int(rng.random() < expit(f_true[j] / 0.05))
            fast.update(j, y)
            dense.update(j, y)
    assert worst <= 0.5 * fast.config.prune_mass + 1e-4  # the interval's half-width


@pytest.mark.parametrize("acquisition,delta", [("entropy", 0.3), ("entropy", 0.05), ("bald", 0.05)])
def test_fast_equals_dense_under_noise_gate_fallback_and_exhausted_candidates(acquisition, delta):
    # unstructured fields and coin-flip outcomes: the gate often empties (fallback) and
    # the minimum distance excludes more and more of the small pool
    rng = np.random.default_rng(0)
    pool = pool_of(rng.normal(-0.2, 0.5, (300, 200)), seed=1)
    fast, dense = both(pool, acquisition=acquisition, delta=delta, tree_depth=3)
    for _ in range(120):
        jd = dense.select_queries(2)
        np.testing.assert_array_equal(fast.select_queries(2), jd)
        y = int(rng.random() < 0.5)
        fast.update(int(jd[0]), y)
        dense.update(int(jd[0]), y)


@pytest.mark.parametrize("near_nats", [20.0, 2.0])
def test_fast_equals_dense_with_near_row_verification_and_parallel_sums(monkeypatch, near_nats):
    # the code paths of large banks, at test size: first verifications over the rows near
    # the best (with the rest's mass bounding them; 2 nats leaves wide intervals that must
    # fall back to all rows), two BLAS threads for the running sums and big batches
    from reach_drake.belief import _FastEngine
    from reach_drake.field import evaluate
    from reach_drake.studies.bench_speed import random_fields

    monkeypatch.setattr(_FastEngine, "_NEAR_MIN_ALIVE", 0)
    monkeypatch.setattr(_FastEngine, "_NEAR_NATS", near_nats)
    monkeypatch.setattr(_FastEngine, "_PARALLEL_ROWS", 1)
    rng = np.random.default_rng(5)
    configs = CandidatePool.sample_configs(256, 4)
    pool = CandidatePool(configs, evaluate(random_fields(1200, 6), configs, chunk=1))
    truth = evaluate(random_fields(2, 98), configs, chunk=1)
    fast, dense = both(pool, tree_depth=0)
    near_used = 0
    for f_true in truth:
        fast.reset()
        dense.reset()
        for _ in range(60):
            j = int(dense.select_queries(1)[0])
            assert int(fast.select_queries(1)[0]) == j
            near_used += fast._engine.nrows is not None and fast._engine.nrows.size < 1200
            y = int(rng.random() < expit(f_true[j] / 0.05))
            fast.update(j, y)
            dense.update(j, y)
    assert near_used > 20  # the near-row path was taken


def test_gate_settling_and_tightening_keep_the_dense_engines_picks(monkeypatch):
    # fields that are all well outside after a few failures: the gate empties for many
    # picks in a row, so the engine settles it up front (from the heaviest rows of the
    # row-major table, with the rest as a bound) and tightens its pruned sums when the
    # fallback walk would verify too many candidates; the picks must stay the dense ones
    from reach_drake.belief import _FastEngine

    calls = {"tighten": 0, "early": 0, "few_rows": 0, "many_rows": 0}
    real_bounds, real_tighten = _FastEngine._fbar_bounds, _FastEngine._tighten

    def bounds(self, cols):
        f, df = real_bounds(self, cols)
        # the interval must hold the f_bar of the definition (float64 over every row)
        exact = (self.FT[cols].astype(np.float64) @ self.w) / self.z
        assert np.all(np.abs(f - exact) <= df + 1e-12)
        calls["early"] += self.fell_back
        heavy = np.sort(self.w)[::-1].cumsum() < (1 - self._SETTLE_REST) * self.z
        calls["few_rows" if heavy.sum() < self.n // 4 else "many_rows"] += 1
        return f, df

    def tighten(self):
        calls["tighten"] += 1
        real_tighten(self)

    monkeypatch.setattr(_FastEngine, "_fbar_bounds", bounds)
    monkeypatch.setattr(_FastEngine, "_tighten", tighten)
    rng = np.random.default_rng(3)
    n, m = 2000, 400
    F = rng.normal(-0.6, 0.25, (n, m)) + rng.normal(0, 0.3, (n, 1))
    F[: n // 10] += 0.8  # a tenth of the bank has a real envelope
    pool = pool_of(F, seed=2)
    fast, dense = both(pool, delta=0.1, tree_depth=0)
    fallbacks = 0
    for session in range(3):
        fast.reset()
        dense.reset()
        for _ in range(60):
            jd = int(dense.select_queries(1)[0])
            assert int(fast.select_queries(1)[0]) == jd
            fallbacks += fast.last_selection.gate_fallback
            y = int(rng.random() < 0.2)
            fast.update(jd, y)
            dense.update(jd, y)
    assert fallbacks > 10 and calls["early"] > 5  # settled up front after a fallback
    # a reset forgets the fallback, also when building the policy tree picked with it
    treed = Belief(pool, BeliefConfig(delta=0.1, tree_depth=3))
    assert treed._engine.last is not None and treed.engine_state()[3] is False
    assert calls["tighten"] > 0 and calls["few_rows"] > 0 and calls["many_rows"] > 0


def test_bench_speed_quick_run_writes_the_results(tmp_path):
    from reach_drake.cli import main

    out = tmp_path / "speed"
    assert main(["bench", "speed", "--out", str(out), "--n", "500", "--m", "256",
                 "--cycles", "50", "--quiet", "--extra-banks", ""]) == 0  # shipped banks: test_bench_speed
    res = json.loads((out / "results.json").read_text())
    assert {"fast_hz", "dense_hz", "same_choice_fraction"} <= set(res)
    assert res["fast_hz"] > 0 and res["dense_hz"] > 0
    assert res["same_choice_fraction"] == 1.0
    assert res["n"] == 500 and res["m"] == 256 and res["cycles"] == 50
    # BALD with a lapse rate (what calibrate runs for a real participant): the same check
    assert main(["bench", "speed", "--out", str(tmp_path / "bald"), "--n", "500", "--m", "256", "--cycles", "50",
                 "--quiet", "--extra-banks", "", "--acquisition", "bald", "--lapse", "0.05"]) == 0
    res = json.loads((tmp_path / "bald" / "results.json").read_text())
    assert res["belief_config"]["acquisition"] == "bald" and res["belief_config"]["lapse"] == 0.05
    assert res["same_choice_fraction"] == 1.0
    # without the pool's tail table: recorded, and the same picks as the dense engine's
    assert main(["bench", "speed", "--out", str(tmp_path / "off"), "--n", "500", "--m", "256", "--cycles", "50",
                 "--quiet", "--extra-banks", "", "--tail-table", "off"]) == 0
    res = json.loads((tmp_path / "off" / "results.json").read_text())
    assert res["belief_config"]["tail_table"] is False and res["same_choice_fraction"] == 1.0
    with pytest.raises(SystemExit):
        main(["bench", "speed", "--out", str(tmp_path / "bad"), "--tail-table", "maybe"])
    assert not (tmp_path / "bad").exists()


def test_lapse_rate_bounds_the_cost_of_one_contradicting_outcome():
    from scipy.special import expit

    f = np.array([-2.0, -0.05, 0.0, 0.05, 2.0])
    pool = pool_of(np.stack([f, -f, f[::-1]]).T, seed=3)
    plain = Belief(pool, BeliefConfig(tree_depth=0))
    eps = 0.05
    lapsed = Belief(pool, BeliefConfig(tree_depth=0, lapse=eps))
    for y in (0, 1):
        p_y = expit((f if y else -f) / 0.05)  # P(y | q, z) without lapse
        expected = np.log(eps / 2 + (1 - eps) * p_y)
        np.testing.assert_allclose(lapsed.log_likelihood(f, y), expected, rtol=1e-12)
        np.testing.assert_allclose(plain.log_likelihood(f, y), np.log(p_y), rtol=1e-9, atol=1e-15)
    # a member 2 rad inside that fails loses at most log(2 / eps) nats, not ~40
    assert lapsed.log_likelihood(f, 0)[-1] >= np.log(eps / 2) - 1e-12
    assert plain.log_likelihood(f, 0)[-1] < -30
    for bad in (-0.1, 1.0, np.nan):
        with pytest.raises(ValueError, match="lapse"):
            BeliefConfig(lapse=bad)


def test_bald_with_a_lapse_rate_scores_the_mutual_information_of_the_lapsed_outcome():
    """H[p_bar_eps] - sum_i w_i H[p_i_eps], p_eps = eps / 2 + (1 - eps) p, by hand."""
    from scipy.special import expit

    from reach_drake.belief import binary_entropy

    rng = np.random.default_rng(5)
    F = rng.normal(0.0, 0.3, (6, 40))
    pool = pool_of(F, seed=7)
    eps = 0.05
    b = Belief(pool, BeliefConfig(tree_depth=0, lapse=eps, acquisition="bald", delta=None, min_distance=0.0))
    for j, y in ((3, 1), (11, 0)):
        b.update(j, y)
    w = b.weights
    sig = eps / 2 + (1 - eps) * expit(pool.F.astype(float) / 0.05)  # the pool stores float32
    want = binary_entropy(w @ sig) - w @ binary_entropy(sig)
    got = b.acquisition_scores()
    ok = np.isfinite(got)
    assert ok.sum() >= len(got) - 2  # at most the two queried candidates are excluded
    np.testing.assert_allclose(got[ok], want[ok], rtol=1e-10, atol=1e-12)
    # the lapse is in the score: BALD without it, after the same outcomes, scores otherwise
    plain = Belief(pool, BeliefConfig(tree_depth=0, acquisition="bald", delta=None, min_distance=0.0))
    for j, y in ((3, 1), (11, 0)):
        plain.update(j, y)
    assert np.abs(plain.acquisition_scores()[ok] - want[ok]).max() > 1e-3


def test_a_miss_lapse_caps_failures_but_not_successes_outside_the_envelope():
    """lapse_mode="miss": p(y = 1) = (1 - eps) sigmoid(f / gamma) by hand; a member 2 rad
    inside that fails loses at most log(1 / eps) nats, one 2 rad outside that succeeds
    loses the full sigmoid penalty (the coin lapse capped both at log(2 / eps))."""
    from scipy.special import expit

    f = np.array([-2.0, -0.05, 0.0, 0.05, 2.0])
    pool = pool_of(np.stack([f, -f, f[::-1]]).T, seed=3)
    eps = 0.05
    miss = Belief(pool, BeliefConfig(tree_depth=0, lapse=eps, lapse_mode="miss"))
    coin = Belief(pool, BeliefConfig(tree_depth=0, lapse=eps))
    s = expit(f / 0.05)
    np.testing.assert_allclose(miss.log_likelihood(f, 1), np.log((1 - eps) * s), rtol=1e-12)
    np.testing.assert_allclose(miss.log_likelihood(f, 0), np.log(eps + (1 - eps) * (1 - s)), rtol=1e-12)
    assert miss.log_likelihood(f, 0)[-1] >= np.log(eps) - 1e-12  # a failure 2 rad inside
    assert miss.log_likelihood(f, 1)[0] < -30 < coin.log_likelihood(f, 1)[0]  # a success 2 rad outside
    # the posterior after a success far outside one member and inside the others
    miss.update(0, 1)
    coin.update(0, 1)
    assert miss.weights[0] < 1e-6 < coin.weights[0]
    with pytest.raises(ValueError, match="lapse_mode"):
        BeliefConfig(lapse=eps, lapse_mode="guess")


def test_bald_with_a_miss_lapse_scores_the_mutual_information_of_the_lapsed_outcome():
    """H[p_bar_eps] - sum_i w_i H[p_i_eps] with p_eps = (1 - eps) p, by hand; the bulk
    keys peak where the lapsed outcome is a coin, p_bar = 1 / (2 (1 - eps))."""
    from scipy.special import expit

    from reach_drake.belief import binary_entropy, lapse_peak, lapsed

    assert lapse_peak(0.05, "miss") == pytest.approx(0.5 / 0.95) and lapse_peak(0.05, "coin") == 0.5
    assert lapsed(lapse_peak(0.05, "miss"), 0.05, "miss") == pytest.approx(0.5)
    rng = np.random.default_rng(5)
    pool = pool_of(rng.normal(0.0, 0.3, (6, 40)), seed=7)
    eps = 0.05
    b = Belief(pool, BeliefConfig(tree_depth=0, lapse=eps, lapse_mode="miss", acquisition="bald",
                                  delta=None, min_distance=0.0))
    for j, y in ((3, 1), (11, 0)):
        b.update(j, y)
    w = b.weights
    sig = (1 - eps) * expit(pool.F.astype(float) / 0.05)
    want = binary_entropy(w @ sig) - w @ binary_entropy(sig)
    got = b.acquisition_scores()
    ok = np.isfinite(got)
    np.testing.assert_allclose(got[ok], want[ok], rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("acquisition", ["entropy", "bald"])
@pytest.mark.parametrize("mode", ["coin", "miss"])
def test_fast_engine_picks_what_the_dense_engine_picks_with_a_lapse_rate(acquisition, mode):
    rng = np.random.default_rng(8)
    pool = pool_of(rng.normal(-0.1, 0.4, (500, 300)), seed=4)
    fast, dense = both(pool, lapse=0.05, lapse_mode=mode, tree_depth=3, acquisition=acquisition)
    pruned = 0
    for t in range(50):
        jd = int(dense.select_queries(1)[0])
        assert int(fast.select_queries(1)[0]) == jd
        if t >= 3:  # after the policy tree's picks, the engine's sums are this posterior's
            pruned += fast._engine.m_out > 0  # the bulk bounds carried dropped mass (BALD: its E H floor)
            if acquisition == "bald":  # the bulk lower bound of E H[p_i] holds at every candidate
                elo = fast._engine._bulk_bounds()[2]
                assert (elo <= fast._pool_stats(bald=True)["e"] + 1e-12).all()
        y = int(rng.random() < 0.4)
        fast.update(jd, y)
        dense.update(jd, y)
    np.testing.assert_allclose(fast.log_weights, dense.log_weights)
    assert pruned > 10


def test_engines_on_one_pool_share_its_row_major_table():
    """The fast engine's row-major copy of F and its per-candidate max |f| belong to the
    pool: made once, read-only, equal to F, and shared by every engine on that pool."""
    rng = np.random.default_rng(3)
    F = rng.normal(0.0, 0.3, (40, 300)).astype(np.float32)
    pool = CandidatePool(SPACE.sample_uniform(rng, 300), F)
    a = Belief(pool, BeliefConfig(tree_depth=0))._engine
    b = Belief(pool, BeliefConfig(tree_depth=0, acquisition="bald", lapse=0.05))._engine
    assert a.Fr is b.Fr is pool.F_rows and a.colmax is pool.abs_max
    assert pool.F_rows.flags.c_contiguous and not pool.F_rows.flags.writeable
    np.testing.assert_array_equal(pool.F_rows, F)
    np.testing.assert_array_equal(pool.abs_max, np.abs(F).max(axis=0))


def test_engines_share_the_tables_they_have_in_common_and_only_while_they_live():
    """S / ST depend on gamma, H / HT also on the lapse: engines on one pool share what
    they have in common, the values are the definitions (flushed below 1e-19), and the
    pool holds them only while an engine does."""
    import gc

    from reach_drake.belief import lapsed

    rng = np.random.default_rng(4)
    F = rng.normal(0.0, 0.3, (30, 200)).astype(np.float32)
    pool = CandidatePool(SPACE.sample_uniform(rng, 200), F)
    mk = lambda **kw: Belief(pool, BeliefConfig(tree_depth=0, **kw))  # noqa: E731
    ent, bald, miss, other = mk(), mk(acquisition="bald"), mk(acquisition="bald", lapse=0.05, lapse_mode="miss"), \
        mk(gamma=0.1)
    e, b, m, o = (x._engine for x in (ent, bald, miss, other))
    assert e.S is b.S is m.S and e.ST is m.ST and o.S is not e.S
    assert e.H is None and b.H is not m.H and b.HT is not m.HT
    sig = expit(F.astype(np.float64) / 0.05)
    sig[sig < 1e-19] = 0.0
    np.testing.assert_array_equal(e.S, sig.astype(np.float32))
    np.testing.assert_array_equal(m.ST, sig.T.astype(np.float32))
    h = binary_entropy(lapsed(expit(F.astype(np.float64) / 0.05), 0.05, "miss"))
    h[h < 1e-19] = 0.0
    np.testing.assert_array_equal(m.H, h.astype(np.float32))
    assert not (e.S.flags.writeable or m.H.flags.writeable)
    assert len(pool._tables) == 8  # S, ST for two gammas; H, HT for two lapses
    del ent, bald, miss, other, e, b, m, o
    gc.collect()
    assert len(pool._tables) == 0


def test_a_pool_pickles_without_its_engine_caches():
    """A pool goes to worker processes (the executor pickles payloads): its shared engine
    tables stay behind and are remade there."""
    import pickle

    rng = np.random.default_rng(5)
    F = rng.normal(0.0, 0.3, (20, 80)).astype(np.float32)
    pool = CandidatePool(SPACE.sample_uniform(rng, 80), F)
    b = Belief(pool, BeliefConfig(tree_depth=0))
    copy = pickle.loads(pickle.dumps(pool))
    assert len(copy._tables) == 0 and copy._F_rows is None
    np.testing.assert_array_equal(copy.F_rows, F)
    c = Belief(copy, BeliefConfig(tree_depth=0))
    np.testing.assert_array_equal(c._engine.S, b._engine.S)
    assert int(c.select_queries(1)[0]) == int(b.select_queries(1)[0])


@pytest.mark.parametrize("lapse, mode", [(0.0, "coin"), (0.05, "coin"), (0.05, "miss")])
def test_the_pools_likelihood_tails_give_the_same_session_bit_for_bit(monkeypatch, lapse, mode):
    """Updates at pool candidates read log1p(exp(-|f / gamma|)) from the pool's table
    (made once per gamma, read-only): the table is that definition, and a session (policy
    tree, picks and log-weights) equals, bit for bit, one that computes it at every update
    (the table disabled by its size cap, or by BeliefConfig.tail_table)."""
    import reach_drake.belief as bel

    rng = np.random.default_rng(6)
    F = rng.normal(0.0, 0.4, (300, 500)).astype(np.float32)
    F[0, :5] = [0.0, 1e-8, -3.0, 3.0, 40.0]  # a tail of log 2, ~0, and exp underflow far out
    configs = SPACE.sample_uniform(rng, 500)
    pool = CandidatePool(configs, F)
    table = pool.log_sigmoid_tails(0.05)
    np.testing.assert_array_equal(table, np.log1p(np.exp(-np.abs(F.T.astype(np.float64) / 0.05))))
    assert pool.log_sigmoid_tails(0.05) is table and not table.flags.writeable
    for y in (0, 1):
        b = Belief(pool, BeliefConfig(tree_depth=0, lapse=lapse, lapse_mode=mode))
        np.testing.assert_array_equal(b.log_likelihood(pool.FT[7], y, tail=table[7]),
                                      b.log_likelihood(pool.FT[7], y))

    def session(p, **kw):
        b = Belief(p, BeliefConfig(tree_depth=3, lapse=lapse, lapse_mode=mode, **kw))
        picks = []
        for _ in range(12):
            j = int(b.select_queries(1)[0])
            picks.append(j)
            b.update(j, int(F[0, j] > -0.05))
        return b, picks

    with_table, picks = session(pool)
    off, picks_off = session(pool, tail_table=False)
    monkeypatch.setattr(bel, "TAIL_TABLE_MAX_BYTES", 0)
    capped, picks_capped = session(CandidatePool(configs, F))
    assert with_table._tails is table and off._tails is None and capped._tails is False
    assert picks == picks_off == picks_capped
    np.testing.assert_array_equal(with_table.log_weights, off.log_weights)
    np.testing.assert_array_equal(with_table.log_weights, capped.log_weights)
