"""Uniform, grid and text priors; the prior and rom-text studies in --quick mode; a
calibration session started from a description."""

import csv
import json

import numpy as np
import pytest
import torch

from reach_drake.cli import main as cli_main
from reach_drake.latent import LatentModel, ParamCodec, load_model
from reach_drake.population import generate
from reach_drake.priors import (GRID_MIN_DISTANCE, GRID_QUERIES, box_likelihood_logits, grid_queries,
                                invert_bounds, member_box_bounds_deg, text_prior, uniform_logits)
from reach_drake.space import JOINT_NAMES, SPACE

INVERSION_TOL_DEG = 4.0
"""Stated tolerance: every decoded box bound of the inverted code within 4 deg of a
representable target (the nearest training embedding is 3-7 deg off on these targets)."""


@pytest.fixture(scope="module")
def model():
    torch.set_num_threads(1)
    m = load_model()
    return LatentModel(decoder=m.decoder, codes=m.codes[:2000].clone(), codec=m.codec, metadata=m.metadata)


@pytest.fixture(scope="module")
def bounds(model):
    return member_box_bounds_deg(model)


def _decoded_bounds(model, z):
    with torch.no_grad():
        d = model.codec.decode_torch(model.decoder(z[None]))
        return np.rad2deg(torch.cat([d["lower"], d["upper"]], -1)[0].double().numpy())


def test_inversion_recovers_known_rom_bounds(model, bounds):
    g = torch.Generator().manual_seed(0)
    mu, sd = model.codes.mean(0), model.codes.std(0)
    for _ in range(2):
        target = _decoded_bounds(model, mu + 0.7 * sd * torch.randn(model.latent_dim, generator=g))
        inv = invert_bounds(model, target, 5.0, init_bounds_deg=bounds)
        start = np.abs(bounds[inv.init_index] - target).max()
        assert np.abs(inv.error_deg).max() <= INVERSION_TOL_DEG, (inv.error_deg, start)
        assert np.abs(inv.error_deg).max() < start  # better than the nearest training embedding
        np.testing.assert_allclose(inv.bounds_deg, _decoded_bounds(model, torch.as_tensor(inv.z)), atol=1e-4)
    with pytest.raises(ValueError, match="8 finite degrees"):
        invert_bounds(model, [0, 1, 2])


def test_text_prior_weights_members_whose_bounds_match_the_description(model, bounds):
    tp = text_prior(model, "severe frozen shoulder", member_bounds_deg=bounds)
    assert tp.logits.shape == (model.num_embeddings,) and tp.logits.max() == 0 and not tp.uniform
    w = np.exp(tp.logits)
    w /= w.sum()
    target = tp.inversion.bounds_deg
    dist = np.abs(bounds - target).mean(axis=1)
    assert np.sum(w * dist) < 0.5 * dist.mean()  # the prior's mass sits near the text's bounds
    # abduction upper bound of a frozen shoulder (~75 deg) is far below the bank's average
    assert np.sum(w * bounds[:, 4]) < bounds[:, 4].mean() - 30
    s = tp.summary()
    assert 1 <= s["effective_members"] < 0.5 * model.num_embeddings
    json.dumps(s)
    for text in ("", "I like pizza"):
        tu = text_prior(model, text, member_bounds_deg=bounds)
        assert tu.uniform and np.array_equal(tu.logits, uniform_logits(model.num_embeddings))
        assert tu.estimate.warnings


def test_box_likelihood_is_a_scaled_gaussian_kernel():
    B = np.array([[0.0] * 8, [10.0] * 8, [20.0] * 8])
    l = box_likelihood_logits(B, np.zeros(8), 10.0, temperature=1.0)
    np.testing.assert_allclose(l, [0.0, -4.0, -16.0])
    l2 = box_likelihood_logits(B, np.zeros(8), 10.0, temperature=2.0)
    np.testing.assert_allclose(l2, l / 4)


def test_grid_queries_are_six_spread_high_entropy_points(model):
    small = LatentModel(decoder=model.decoder, codes=model.codes[:300], codec=model.codec)
    q = grid_queries(small.field_values)
    assert q.shape == (GRID_QUERIES, 4) and np.all(SPACE.contains(q))
    qn = SPACE.normalize(q)
    d = np.linalg.norm(qn[:, None] - qn[None], axis=-1)[np.triu_indices(GRID_QUERIES, 1)]
    assert d.min() >= GRID_MIN_DISTANCE
    np.testing.assert_array_equal(q, grid_queries(small.field_values))  # fixed design


def test_study_prior_quick(tmp_path):
    out = tmp_path / "prior"
    assert cli_main(["study", "prior", "--quick", "--settings", "generated", "--out", str(out)]) == 0
    res = json.loads((out / "results.json").read_text())
    assert res["complete"] and res["n"] == 2 and res["queries"] == [0, 10, 20]
    for m in ("uniform", "grid", "text", "text_no_inversion"):
        assert len(res[m]) == 3 and all(0 <= v <= 1 for v in res[m])
        assert len(res["ci95"][m]) == 3
    rows = list(res["rows"].values())
    for r in rows:
        assert r["ok"] and len(r["queries"]["grid"]) == 26 and len(r["queries"]["uniform"]) == 20
        assert r["text_prior"]["conditions"]  # every generated user's description is recognised
    # paired: the outcome of a query is the same for every method
    assert res["paired_differences"]["text-uniform"]["mean"][0] == pytest.approx(
        res["text"][0] - res["uniform"][0])
    with open(out / "prior.csv") as fh:
        table = list(csv.DictReader(fh))
    assert {r["method"] for r in table} == {"uniform", "grid", "text", "text_no_inversion"}


def test_study_prior_names_a_folder_without_an_envelope(tmp_path, capsys):
    import scipy.io

    lab = tmp_path / "lab"
    lab.mkdir()
    scipy.io.savemat(lab / "ROM_B2_impairedL_Active.mat", {"ROM_B2_impairedL_Active": np.ones((5, 7))})
    assert cli_main(["study", "prior", "--quick", "--settings", "real", "--data-dir", str(lab),
                     "--out", str(tmp_path / "o")]) == 2
    assert "no recording gives an envelope (ROM_B2_impairedL_Active: need at least 10 frames" in capsys.readouterr().err
    # an unreadable file beside it is left out too, and named in the same one-line error
    (lab / "ROM_A1_healthyR_Active.mat").write_text("text\n")
    assert cli_main(["study", "prior", "--quick", "--settings", "real", "--data-dir", str(lab),
                     "--out", str(tmp_path / "o")]) == 2
    captured = capsys.readouterr()
    assert f"left out of the real users, unreadable: {lab / 'ROM_A1_healthyR_Active.mat'}" in captured.out
    err = captured.err.strip().splitlines()
    assert len(err) == 1 and "ROM_A1_healthyR_Active.mat: not a readable MATLAB" in err[0]
    assert "ROM_B2_impairedL_Active: need at least 10 frames" in err[0]
    (lab / "ROM_B2_impairedL_Active.mat").unlink()  # only the unreadable file: the folder's error
    assert cli_main(["study", "prior", "--quick", "--settings", "real", "--data-dir", str(lab),
                     "--out", str(tmp_path / "o")]) == 2
    assert f"--data-dir {lab}: no readable recording (" in capsys.readouterr().err


def test_study_rom_text_quick(tmp_path, data_dir):
    out = tmp_path / "rt"
    assert cli_main(["study", "rom-text", "--quick", "--data-dir", str(data_dir), "--out", str(out)]) == 0
    res = json.loads((out / "results.json").read_text())
    assert set(res["per_joint"]) == set(JOINT_NAMES)
    assert all(v["lower_mse"] >= 0 and v["upper_mse"] >= 0 for v in res["per_joint"].values())
    assert res["n"] == 8 + res["subsets"]["real"]["n"] and res["subsets"]["real"]["n"] >= 1
    assert res["subsets"]["kb"]["condition_accuracy"] == 1.0
    assert (out / "rom_text.csv").read_text().count("\n") == res["n"] + 1


def test_study_rom_text_errors_name_the_bad_folder(tmp_path, capsys):
    assert cli_main(["study", "rom-text", "--data-dir", str(tmp_path / "nope"), "--out", str(tmp_path / "o")]) == 2
    assert "nope" in capsys.readouterr().err
    out = tmp_path / "o2"
    assert cli_main(["study", "rom-text", "--no-real", "--out", str(out)]) == 0
    res = json.loads((out / "results.json").read_text())
    assert res["n"] >= 30 and res["subsets"]["real"]["n"] == 0


class _LookupDecoder(torch.nn.Module):
    def __init__(self, codes, y):
        super().__init__()
        self.register_buffer("codes", codes)
        self.register_buffer("y", y)

    def forward(self, z):
        return self.y[torch.cdist(z, self.codes).argmin(dim=1)]


def test_calibration_session_starts_from_a_description(tmp_path, monkeypatch):
    from reach_drake.scenario import load_scenario
    from reach_drake.studies.calibrate import run_session

    monkeypatch.delenv("DRAKE_ALLOW_NETWORK", raising=False)
    population = generate(200, seed=0)
    codec = ParamCodec(alpha=population.params.alpha)
    y = torch.as_tensor(codec.encode(population.params), dtype=torch.float32)
    codes = torch.randn(len(population), 16, generator=torch.Generator().manual_seed(0))
    bank = LatentModel(decoder=_LookupDecoder(codes, y), codes=codes, codec=codec)
    scenario = load_scenario(data="session: {num_queries: 2}\n"
                                  "participant: {description: 'severe frozen shoulder'}")
    assert scenario.participant.description == "severe frozen shoulder"
    res = run_session(scenario, out=tmp_path, model=bank, progress=False, log=lambda *a: None)
    tp = res["text_prior"]
    assert not tp["uniform"] and tp["estimate"]["conditions"][0]["condition"] == "adhesive_capsulitis"
    assert tp["effective_members"] < 0.5 * len(population)
    plain = run_session(load_scenario(data="session: {num_queries: 2}"), out=tmp_path / "u", model=bank,
                        progress=False, log=lambda *a: None)
    assert plain["text_prior"] is None


def test_calibrate_accepts_describe():
    from reach_drake.cli import build_parser

    args = build_parser().parse_args(["calibrate", "--out", "x", "--describe", "C6 spinal cord injury"])
    assert args.describe == "C6 spinal cord injury"
