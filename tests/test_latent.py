"""Latent model: decoder validity, loss terms on tiny batches, checkpoints."""

import json

import numpy as np
import pytest
import torch

from reach_drake.field import FieldParams, evaluate
from reach_drake.latent import Decoder, LatentModel, ParamCodec
from reach_drake.latent import losses as L
from reach_drake.population import generate
from reach_drake.space import SPACE


def test_codec_round_trip_and_validity():
    pop = generate(40, seed=2)
    c = ParamCodec()
    y = c.encode(pop.params)
    assert y.shape == (40, c.dim) == (40, 192)
    back = c.decode(y)
    q = SPACE.sample_uniform(np.random.default_rng(0), 300)
    # exact but for absent primitives (a = 0 is encoded as a = 1e-6)
    np.testing.assert_allclose(evaluate(back, q), evaluate(pop.params, q), atol=1e-4)
    # any finite output decodes to valid parameters (FieldParams validates on construction)
    wild = np.random.default_rng(1).normal(0, 5, (50, c.dim))
    p = c.decode(wild)
    assert np.all(p.lower < p.upper) and np.all(p.scales > 0) and np.all(p.amplitudes >= 0)
    with pytest.raises(ValueError, match="non-finite"):
        c.decode(np.full(c.dim, np.nan))


def test_decoder_outputs_valid_fields():
    torch.manual_seed(0)
    dec = Decoder(ParamCodec().dim)
    m = LatentModel(decoder=dec, codes=torch.randn(8, 16) * 3)
    p = m.decode()
    assert isinstance(p, FieldParams) and len(p) == 8
    f = m.field_values(SPACE.sample_uniform(np.random.default_rng(0), 64))
    assert f.shape == (8, 64) and np.all(np.isfinite(f))
    ref = evaluate(p, SPACE.sample_uniform(np.random.default_rng(0), 64))
    near = ref > -3.5  # the float32 bank floors f at about -80 / alpha = -4 rad
    np.testing.assert_allclose(f[near], ref[near], atol=1e-4)
    assert np.all(f[~near] <= -3.5 + 1e-4)


def _descend(loss_fn, z, steps=50, lr=0.05):
    z = torch.nn.Parameter(z.clone())
    opt = torch.optim.Adam([z], lr=lr)
    first = float(loss_fn(z).detach())
    for _ in range(steps):
        opt.zero_grad()
        loss_fn(z).backward()
        opt.step()
    return first, float(loss_fn(z).detach()), z.detach()


def test_recon_loss_moves_prediction_to_target():
    y_true = torch.randn(4, 192)
    box = slice(0, 12)
    first, last, y = _descend(lambda y: sum(L.recon_loss(y, y_true, box)), torch.zeros(4, 192), steps=100, lr=0.1)
    assert last < 0.2 * first
    b, p = L.recon_loss(y_true, y_true, box)
    assert float(b) == 0 and float(p) == 0


def test_geometric_loss_aligns_latent_with_hamming():
    sig = torch.tensor([[1, 1, 0, 0, 0, 0], [1, 1, 1, 0, 0, 0], [0, 0, 0, 1, 1, 1], [0, 0, 0, 0, 1, 1]], dtype=torch.float32)
    d = L.hamming(sig)
    assert d[0, 1] == 1 and d[0, 2] == 5 and d[2, 3] == 1
    first, last, z = _descend(lambda z: L.geometric_loss(z, d), torch.randn(4, 2, generator=torch.Generator().manual_seed(0)), steps=300, lr=0.1)
    assert last < first and last < 0.1
    dz = torch.cdist(z, z)
    assert dz[0, 1] < dz[0, 2] and dz[2, 3] < dz[1, 3]


def test_covariance_loss_penalises_collapse():
    collapsed = torch.randn(64, 1).repeat(1, 4) * torch.tensor([1.0, 1.0, 0.01, 0.01])
    spread = torch.randn(64, 4, generator=torch.Generator().manual_seed(1))
    assert L.covariance_loss(collapsed) > L.covariance_loss(spread)
    first, last, _ = _descend(L.covariance_loss, collapsed, steps=100)
    assert last < first


def test_prior_pulls_to_origin():
    first, last, _ = _descend(L.prior_loss, torch.ones(3, 4), lr=0.1)
    assert last < first


def test_soft_assignment_eq10():
    anchors = np.array([[0.0] * 8, [0.0] * 8, [50.0] * 8])
    labels = ["a", "a", "b"]
    p, names = L.soft_assignment(np.array([[1.0] * 8, [49.0] * 8, [25.0] * 8]), anchors, labels, 10.0)
    assert names == ["a", "b"]
    np.testing.assert_allclose(p.sum(1), 1.0)
    assert p[0, 0] > 0.999 and p[1, 1] > 0.999
    # the midpoint: two 'a' variants vs one 'b' -> p(a) = 2/3 (numerator aggregates variants)
    np.testing.assert_allclose(p[2], [2 / 3, 1 / 3])
    # far from every anchor: still a distribution (log-space, no underflow)
    p_far, _ = L.soft_assignment(np.array([[1e4] * 8]), anchors, labels)
    assert np.all(np.isfinite(p_far)) and abs(p_far.sum() - 1) < 1e-12


def test_triplet_loss_pulls_same_label_together():
    g = torch.Generator().manual_seed(0)
    z0 = torch.randn(8, 3, generator=g)
    labels = torch.tensor([0, 0, 0, 0, 1, 1, 1, 1])
    conf = torch.ones(8, dtype=torch.bool)
    fn = lambda z: L.triplet_loss(z, labels, conf, 0.5, generator=torch.Generator().manual_seed(1))
    first, last, z = _descend(fn, z0, steps=200, lr=0.2)
    assert last < first
    cos = torch.nn.functional.cosine_similarity(z[:, None], z[None], dim=-1)
    assert cos[:4, :4].mean() > cos[:4, 4:].mean()
    # unconfident samples are ignored
    assert float(L.triplet_loss(z0, labels, torch.zeros(8, dtype=torch.bool))) == 0.0


def _tiny_model():
    torch.manual_seed(0)
    return LatentModel(decoder=Decoder(ParamCodec().dim, hidden=32, blocks=1), codes=torch.randn(5, 16),
                       metadata={"hidden": 32, "blocks": 1, "config": {"seed": 0}})


def test_checkpoint_round_trip(tmp_path):
    m = _tiny_model()
    path = m.save(tmp_path / "m.pt")
    assert json.loads((tmp_path / "m.json").read_text())["num_embeddings"] == 5
    m2 = LatentModel.load(path)
    q = SPACE.sample_uniform(np.random.default_rng(0), 20)
    np.testing.assert_allclose(m.field_values(q), m2.field_values(q), atol=1e-6)
    assert m2.metadata["config"] == {"seed": 0}


def test_checkpoint_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.pt"):
        LatentModel.load(tmp_path / "nope.pt")
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="cannot read checkpoint"):
        LatentModel.load(bad)
    other = tmp_path / "other.pt"
    torch.save({"weights": torch.zeros(3)}, other)
    with pytest.raises(ValueError, match="not a reach_drake latent model"):
        LatentModel.load(other)
    m = _tiny_model()
    m.save(tmp_path / "m.pt")
    payload = torch.load(tmp_path / "m.pt", weights_only=True)
    meta = json.loads(payload["metadata_json"])
    meta["hidden"] = 64  # architecture mismatch
    payload["metadata_json"] = json.dumps(meta)
    torch.save(payload, tmp_path / "mismatch.pt")
    with pytest.raises(ValueError, match="does not match"):
        LatentModel.load(tmp_path / "mismatch.pt")


def test_train_quick_reduces_loss():
    from reach_drake.latent.train import TrainConfig, train

    pop = generate(300, seed=4)
    cfg = TrainConfig(epochs=4, hidden=64, geo_cells=512, batch_size=100)
    res = train(pop, cfg, progress=False)
    assert res.history[-1]["total"] < res.history[0]["total"]
    assert res.model.num_embeddings == 300
    assert res.model.metadata["config"]["epochs"] == 4
    assert res.model.metadata["anchor_sets"] == ["clinical", "biomechanical"]
    assert "triplet_biomechanical" in res.history[-1]


def test_heldout_evaluation_scores_unseen_users_against_their_truth():
    from reach_drake.envelopes import iou
    from reach_drake.field import occupancy_grid
    from reach_drake.latent import load_model
    from reach_drake.latent.train import evaluate_heldout

    held = generate(6, seed=99)
    m = evaluate_heldout(load_model(), held, threads=1)
    assert m["heldout_users"] == 6 and m["heldout_seed"] == 99
    assert 0.0 < m["heldout_iou"] <= 1.0 and m["heldout_islands"] >= 1.0
    # decoded users match their own truth better than another user's truth matches them
    occ = occupancy_grid(held.params)
    shuffled = float(np.mean([iou(occ[i], occ[(i + 1) % 6]) for i in range(6)]))
    assert m["heldout_iou"] > shuffled + 0.1


def test_nearest_codes_finds_each_embedding_and_infer_codes_rejects_a_bad_start():
    import torch

    from reach_drake.latent import load_model
    from reach_drake.latent.train import infer_codes, nearest_codes

    m = load_model()
    idx = torch.tensor([3, 9_999, 42, 3])
    with torch.no_grad():
        y = m.decoder.eval()(m.codes[idx])
    # a target equal to an embedding's own decoded parameters is nearest to that embedding
    # (a chunk smaller than the bank checks that indices carry across chunks)
    np.testing.assert_array_equal(nearest_codes(m, y, chunk=1_000).numpy(), idx.numpy())
    with pytest.raises(ValueError, match="'middle'"):
        infer_codes(m, generate(1, seed=3).params, start="middle", steps=1, threads=1)


def test_nearest_start_fits_held_out_users_better_than_the_mean_start():
    # Both starts get the same steps; the objective is not convex in z, and from the mean
    # code some users settle in the wrong basin (README "Latent model").
    from reach_drake.envelopes import iou
    from reach_drake.field import occupancy_grid
    from reach_drake.latent import load_model
    from reach_drake.latent.train import infer_codes

    m = load_model()
    held = generate(24, seed=77)
    truth = occupancy_grid(held.params)

    def score(start):
        z = infer_codes(m, held.params, steps=60, start=start, threads=1)
        return float(np.mean([iou(a, b) for a, b in zip(occupancy_grid(m.decode(z)), truth)]))

    assert score("nearest") > score("mean") + 0.01


def test_chunked_argmin_equals_the_whole_matrix_argmin():
    import torch

    from reach_drake.latent.losses import chunked_argmin

    loss = torch.rand(5, 23, generator=torch.Generator().manual_seed(0))
    loss[2, 7] = loss[2, 19] = -1.0  # a tie across blocks goes to the lower index
    for chunk in (1, 4, 23, 100):
        got = chunked_argmin(23, chunk, lambda s, e: loss[:, s:e])
        torch.testing.assert_close(got, loss.argmin(1))
    assert chunked_argmin(23, 4, lambda s, e: loss[:, s:e])[2] == 7
