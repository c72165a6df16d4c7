"""Compositional field: numpy/torch/grid agreement, soft-min limits, box, primitives."""

import numpy as np
import pytest
import torch

from reach_drake.field import (
    FieldParams,
    canonical_order,
    default_structure,
    evaluate,
    evaluate_grid,
    evaluate_torch,
    occupancy_grid,
)
from reach_drake.space import SPACE


def random_params(rng, b=None, per_pair=5, neg=3):
    pairs, signs = default_structure(per_pair, neg)
    k = len(signs)
    lead = () if b is None else (b,)
    lo = SPACE.lower + rng.random(lead + (4,)) * 0.4 * SPACE.span
    up = SPACE.upper - rng.random(lead + (4,)) * 0.4 * SPACE.span
    return FieldParams(
        lower=lo, upper=up, weights=0.5 + rng.random(lead + (4,)),
        centers=SPACE.lower[pairs] + rng.random(lead + (k, 2)) * SPACE.span[pairs],
        scales=0.15 + 0.5 * rng.random(lead + (k, 2)),
        rotations=rng.uniform(-np.pi, np.pi, lead + (k,)),
        amplitudes=0.6 * rng.random(lead + (k,)), signs=signs, pairs=pairs)


def test_numpy_torch_grid_agree():
    rng = np.random.default_rng(1)
    p = random_params(rng, b=4)
    q = SPACE.grid(6)
    f_np = evaluate(p, q)
    f_t = evaluate_torch(p.to_torch(), torch.tensor(q), signs=p.signs, pairs=p.pairs).numpy()
    np.testing.assert_allclose(f_np, f_t, atol=1e-6)
    np.testing.assert_allclose(evaluate_grid(p, 6), f_np, atol=1e-6)
    # single field path
    np.testing.assert_allclose(evaluate(p[2], q), f_np[2], atol=1e-12)
    assert occupancy_grid(p, 6).dtype == bool
    np.testing.assert_array_equal(occupancy_grid(p, 6), f_np >= 0)


def test_torch_path_is_differentiable():
    rng = np.random.default_rng(2)
    p = random_params(rng)
    t = {k: v.clone().requires_grad_(True) for k, v in p.to_torch().items()}
    f = evaluate_torch(t, torch.tensor(SPACE.grid(4)), signs=p.signs, pairs=p.pairs)
    f.sum().backward()
    for name, v in t.items():
        assert v.grad is not None and torch.isfinite(v.grad).all(), name
    assert t["amplitudes"].grad.abs().sum() > 0


@pytest.mark.parametrize("alpha", [5.0, 50.0, 500.0])
def test_soft_min_approaches_min_for_large_alpha(alpha):
    lo, up = SPACE.lower + 0.3, SPACE.upper - 0.3
    p = FieldParams.box(lo, up, alpha=alpha)
    q = SPACE.sample_uniform(np.random.default_rng(0), 500)
    hard = np.min(np.minimum(q - lo, up - q), axis=1)
    soft = evaluate(p, q)
    assert np.all(soft <= hard + 1e-12)  # LogSumExp soft-min is a lower bound
    # and the gap is at most log(8)/alpha (4 joints x 2 sides)
    assert np.max(hard - soft) <= np.log(8) / alpha + 1e-12
    if alpha >= 500:
        assert np.max(hard - soft) < 5e-3


def test_box_only_zero_level_set_matches_box():
    lo, up = SPACE.lower + 0.4, SPACE.upper - 0.5
    p = FieldParams.box(lo, up, alpha=200.0)
    q = SPACE.grid(16)
    inside_box = np.all((q >= lo) & (q <= up), axis=1)
    # points clearly away from the box faces (more than the soft-min gap) agree exactly
    margin = np.min(np.abs(np.concatenate([q - lo, up - q], axis=1)), axis=1)
    clear = margin > np.log(8) / 200.0
    occ = occupancy_grid(p, 16)
    assert clear.sum() > 0.9 * len(q)
    np.testing.assert_array_equal(occ[clear], inside_box[clear])


def test_negative_primitive_carves_and_positive_expands():
    lo, up = SPACE.lower + 0.5, SPACE.upper - 0.5
    pairs = np.array([[0, 1]])
    centre_in = (lo[[0, 1]] + up[[0, 1]]) / 2
    centre_out = np.array([up[0] + 0.2, up[1] + 0.2])
    common = dict(lower=lo, upper=up, weights=np.ones(4), scales=[[0.3, 0.3]],
                  rotations=[0.0], amplitudes=[3.0], pairs=pairs)
    box = FieldParams.box(lo, up)
    carve = FieldParams(centers=[centre_in], signs=[-1.0], **common)
    grow = FieldParams(centers=[centre_out], signs=[1.0], **common)
    occ_box, occ_carve, occ_grow = (occupancy_grid(x) for x in (box, carve, grow))
    assert occ_carve.sum() < occ_box.sum()
    assert np.all(occ_carve <= occ_box)  # only removes
    assert occ_grow.sum() > occ_box.sum()
    assert np.all(occ_grow >= occ_box)  # only adds
    q_mid = np.concatenate([centre_in, (lo[2:] + up[2:]) / 2])[None]
    assert evaluate(box, q_mid)[0] > 0 > evaluate(carve, q_mid)[0]


@pytest.mark.parametrize(
    "change, name",
    [
        (dict(lower=np.zeros(4), upper=-np.ones(4)), "lower must be < upper"),
        (dict(scales=-np.ones((30, 2))), "scales"),
        (dict(weights=np.zeros(4)), "weights"),
        (dict(amplitudes=-np.ones(30)), "amplitudes"),
        (dict(centers=np.full((30, 2), np.nan)), "centers"),
        (dict(centers=np.zeros((29, 2))), "centers"),
        (dict(signs=np.zeros(30)), "signs"),
        (dict(alpha=-1.0), "alpha"),
        (dict(pairs=np.tile([[1, 0]], (30, 1))), "pairs"),
    ],
)
def test_validation_names_the_field(change, name):
    p = random_params(np.random.default_rng(3)).to_dict()
    p.update(change)
    with pytest.raises(ValueError, match=name):
        FieldParams.from_dict(p)


def test_missing_key_is_named():
    d = random_params(np.random.default_rng(3)).to_dict()
    del d["scales"]
    with pytest.raises(ValueError, match="scales"):
        FieldParams.from_dict(d)


def test_canonical_order_sorts_within_groups_and_keeps_the_field():
    rng = np.random.default_rng(4)
    p = random_params(rng, b=3)
    c = canonical_order(p)
    q = SPACE.grid(5)
    np.testing.assert_allclose(evaluate(c, q), evaluate(p, q), atol=1e-12)
    for b in range(3):
        for g in range(0, 30, 5):
            neg = c.centers[b, g:g + 3, 0]
            pos = c.centers[b, g + 3:g + 5, 0]
            assert np.all(np.diff(neg) >= 0) and np.all(np.diff(pos) >= 0)


def test_stack_and_index_round_trip():
    rng = np.random.default_rng(5)
    items = [random_params(rng) for _ in range(3)]
    batch = FieldParams.stack(items)
    assert len(batch) == 3 and batch.batch_shape == (3,)
    np.testing.assert_array_equal(batch[1].centers, items[1].centers)
    with pytest.raises(ValueError, match="structure"):
        FieldParams.stack([items[0], random_params(rng, per_pair=2, neg=1)])


def test_grid_path_is_exact_for_small_boxes_with_large_weights():
    # one shift per field used to underflow here (found by the fit engineer): 9.4 rad off
    mid = (SPACE.lower + SPACE.upper) / 2
    p = FieldParams.box(mid - 0.3, mid + 0.3, weights=[30.0, 1.0, 1.0, 1.0])
    np.testing.assert_allclose(evaluate_grid(p, 8), evaluate(p, SPACE.grid(8)), atol=1e-9)


def test_bank_path_agrees_with_pointwise_path():
    from reach_drake.field import evaluate_bank

    p = random_params(np.random.default_rng(9), b=40)
    q = SPACE.sample_uniform(np.random.default_rng(1), 300)
    ref = evaluate(p, q)
    got = evaluate_bank(p, q, chunk=16)
    assert got.dtype == np.float32 and got.shape == (40, 300)
    near = ref > -3.5
    np.testing.assert_allclose(got[near], ref[near], atol=1e-4)
    np.testing.assert_array_equal(got >= 0, ref >= 0)


def test_evaluate_bank_does_not_depend_on_the_chunk_size():
    from reach_drake.field import evaluate_bank
    from reach_drake.population import generate

    params = generate(70, seed=3).params
    q = SPACE.sample_sobol(200, seed=1)
    a = evaluate_bank(params, q, chunk=64)
    b = evaluate_bank(params, q, chunk=1024)
    c = evaluate_bank(params, q, chunk=7)
    assert a.shape == (70, 200) and a.dtype == np.float32
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(a, c)


def test_bench_field_prints_and_writes_the_timings(tmp_path, capsys):
    import json

    from reach_drake.cli import main

    out = tmp_path / "field"
    assert main(["bench", "field", "--n", "4", "--batch", "3", "--repeats", "1",
                 "--pool", "16", "--out", str(out)]) == 0
    res = json.loads((out / "results.json").read_text())
    assert res["grid_points"] == 256 and res["batch"] == 3
    assert res["bank_pool"] == 16 and res["bank_embeddings"] > 0 and res["bank_s"] > 0
    assert "bank precomputation" in capsys.readouterr().out
