"""Implicit baseline (FiLM-SIREN) and the Table I representation study."""

import json
import math

import numpy as np
import pytest
import torch

from reach_drake.latent.implicit import (
    FiLMSiren,
    ImplicitConfig,
    ImplicitModel,
    infer_codes_implicit,
    normalize_q,
    train_implicit,
)
from reach_drake.population import generate
from reach_drake.space import SPACE


def test_normalize_q_maps_space_to_unit_cube():
    q = np.stack([SPACE.lower, SPACE.upper, (SPACE.lower + SPACE.upper) / 2])
    qn = normalize_q(q)
    np.testing.assert_allclose(qn.numpy(), [[-1] * 4, [1] * 4, [0] * 4], atol=1e-6)


def test_forward_shapes_and_differentiability():
    torch.manual_seed(0)
    net = FiLMSiren(hidden=32, layers=3, film_hidden=32)
    z = torch.randn(5, 16, requires_grad=True)
    qn = torch.rand(7, 4) * 2 - 1
    f = net(qn, z)
    assert f.shape == (5, 7) and torch.isfinite(f).all()
    # per-code points (B, M, 4) agree with shared points
    f2 = net(qn[None].expand(5, 7, 4), z)
    torch.testing.assert_close(f, f2)
    f.sum().backward()
    assert z.grad is not None and torch.isfinite(z.grad).all() and z.grad.abs().sum() > 0
    assert all(p.grad is not None for p in net.parameters())
    # also differentiable in q (a field, not a lookup table)
    qg = qn.clone().requires_grad_(True)
    net(qg, z.detach()).sum().backward()
    assert qg.grad.abs().sum() > 0


def test_film_conditions_on_the_code():
    torch.manual_seed(1)
    net = FiLMSiren(hidden=32, film_hidden=32)
    qn = torch.rand(200, 4) * 2 - 1
    z = torch.randn(2, 16)
    f = net(qn, z)
    assert (f[0] - f[1]).abs().max() > 1e-3  # different codes, different fields
    same = net(qn, z[:1].repeat(2, 1))
    torch.testing.assert_close(same[0], same[1])
    gamma, beta = net.modulation(z)
    assert gamma.shape == beta.shape == (2, 3, 32)
    # first layer carries omega_0 = 30 (SIREN)
    assert net.omegas[0] == 30.0


def test_tiny_fit_reduces_loss_and_codes_generalise():
    pop = generate(24, seed=5)
    train, held = pop.params[np.arange(16)], pop.params[np.arange(16, 24)]
    cfg = ImplicitConfig(hidden=48, film_hidden=48, epochs=25, batch_users=8, points=128,
                         lr_net=1e-3, infer_steps=40, infer_points=128)
    res = train_implicit(train, cfg, progress=False)
    losses = [h["field"] for h in res.history]
    assert losses[-1] < 0.7 * losses[0]
    m = res.model
    assert isinstance(m, ImplicitModel) and m.codes.shape == (16, cfg.latent_dim)
    z = infer_codes_implicit(m, held, seed=0)
    assert z.shape == (8, cfg.latent_dim) and torch.isfinite(z).all()
    # the network stays frozen during inference and trainable afterwards
    assert all(p.requires_grad for p in m.net.parameters())
    occ = m.occupancy_grid(z[:2], n=8)
    assert occ.shape == (2, 8**4) and occ.dtype == bool
    f = m.field_values(SPACE.grid(8), z[:2], chunk_users=1, chunk_points=1000)
    np.testing.assert_array_equal(f >= 0, occ)


def test_rho_helpers():
    from reach_drake.studies.representation import hamming_pairs, latent_rho, sample_pairs

    rng = np.random.default_rng(0)
    occ = rng.random((6, 50)) < 0.5
    pairs = sample_pairs(6, 1000, rng)
    assert len(pairs) == 15 and np.all(pairs[:, 0] < pairs[:, 1])
    assert len(sample_pairs(100, 40, rng)) == 40
    d = hamming_pairs(occ, pairs)
    assert d[0] == np.count_nonzero(occ[pairs[0, 0]] != occ[pairs[0, 1]])
    # codes that embed the signatures exactly give rho = 1
    assert latent_rho(occ.astype(float), occ, pairs) == pytest.approx(1.0)


def test_quick_study_writes_table(tmp_path):
    from reach_drake.cli import main

    out = tmp_path / "repr"
    rc = main(["study", "representation", "--out", str(out), "--quick", "--no-progress"])
    assert rc == 0
    res = json.loads((out / "results.json").read_text())
    assert res["status"] == "complete"
    for key in ("ours", "no_reg", "implicit"):
        r = res[key]
        assert "error" not in r, r.get("error")
        assert 0.0 <= r["iou"] <= 1.0
        assert r["islands"] >= 0 and math.isfinite(r["islands"])
        assert -1.0 <= r["rho"] <= 1.0 and -1.0 <= r["train_rho"] <= 1.0
    csv = (out / "representation.csv").read_text().splitlines()
    assert csv[0].startswith("method,label,iou,islands,rho") and len(csv) == 4


def test_failed_method_is_recorded_and_study_goes_on(tmp_path, monkeypatch):
    from reach_drake.cli import main
    from reach_drake.studies import representation as rep

    def boom(*a, **k):
        raise RuntimeError("synthetic failure")

    monkeypatch.setattr(rep, "_implicit", boom)
    out = tmp_path / "r"
    rc = main(["study", "representation", "--out", str(out), "--quick", "--no-progress",
               "--users", "20", "--held-out", "6", "--epochs", "1", "--methods", "implicit,no_reg"])
    assert rc == 1
    res = json.loads((out / "results.json").read_text())
    assert res["implicit"]["error"] == "RuntimeError: synthetic failure"
    assert res["implicit"]["iou"] is None and res["implicit"]["rho"] is None
    assert "error" not in res["no_reg"] and 0 <= res["no_reg"]["iou"] <= 1
    assert "ours" not in res  # not requested


def test_implicit_nearest_start_finds_training_users_and_rejects_a_bad_start():
    from reach_drake.latent.implicit import nearest_codes_implicit

    pop = generate(12, seed=6)
    cfg = ImplicitConfig(hidden=48, film_hidden=48, epochs=100, batch_users=12, points=256,
                         lr_net=1e-3, infer_steps=5, infer_points=64)
    m = train_implicit(pop.params, cfg, progress=False).model
    # a training user's own code fits its field best for most users (with 40 epochs instead
    # of 100 only 3 of 12 did; chunks smaller than the bank check the index offsets)
    idx = nearest_codes_implicit(m, pop.params, chunk=5).numpy()
    assert idx.shape == (12,) and (idx == np.arange(12)).mean() >= 0.75
    with pytest.raises(ValueError, match="'middle'"):
        infer_codes_implicit(m, pop.params[np.arange(2)], start="middle")
