"""The active-calibration benchmark's quick mode and its helpers."""

import json
from pathlib import Path

import numpy as np

from reach_drake.cli import main
from reach_drake.studies.bench_active import iou_packed, pack, posterior_occupancy

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "learning_rom"


def test_packed_iou_and_posterior_vote():
    a = np.zeros((3, 64), bool)
    a[0, :10] = True
    a[1, 5:15] = True
    a[2, 30:40] = True
    truth = pack(a[0])
    np.testing.assert_allclose(iou_packed(pack(a), truth), [1.0, 5 / 15, 0.0])
    # weighted vote: embeddings 0 and 1 carry 0.7 -> cells 5..9 (both) and 0..4 (0 only, 0.4)
    w = np.array([0.4, 0.3, 0.3])
    occ = posterior_occupancy(w, pack(a), 64)
    assert occ[5:10].all() and not occ[0:5].any() and not occ[30:40].any()


def test_quick_benchmark_writes_curves(tmp_path):
    out = tmp_path / "bench"
    assert main(["bench", "active", "--quick", "--out", str(out), "--data-dir", str(DATA)]) == 0
    res = json.loads((out / "results.json").read_text())
    assert res["queries"][0] == 0
    for setting in ("in_distribution", "out_of_distribution", "real"):
        for method in ("ours", "space_filling", "bald", "raw_parameter", "nearest_generated",
                       "nearest_real", "oracle", "ours_references", "oracle_references"):
            curve = res[setting][method]
            assert len(curve) == len(res["queries"])
            assert all(0.0 <= v <= 1.0 for v in curve)
        # the oracle is an upper bound on any single embedding's IoU
        assert max(res[setting]["nearest_generated"]) <= res[setting]["oracle"][0] + 1e-9
        # the bank with references contains the latent bank
        assert res[setting]["oracle_references"][0] >= res[setting]["oracle"][0] - 1e-9
    refs = res["settings"]["references"]
    assert refs["leave_subject_out"] and refs["per_reference"] == 50 and len(refs["names"]) == 4
    assert len(refs["banks"]["generated users"]) == 4  # generated users: every reference
    for subject, sources in refs["banks"].items():  # real users: never their own subject
        if subject != "generated users":
            assert sources and not any(f"_{subject}_" in name for name in sources)
    assert (out / "active.csv").exists() and (out / "active.png").stat().st_size > 1000


def test_bad_belief_setting_is_a_clear_error(tmp_path):
    import pytest

    from reach_drake.cli import main

    with pytest.raises(SystemExit, match="eta"):
        main(["bench", "active", "--out", str(tmp_path / "a"), "--quick", "--eta", "1.5"])


def test_references_of_only_the_users_own_subject_are_a_recorded_failure(tmp_path):
    from reach_drake.references import load_references, save_references

    data = tmp_path / "data"
    data.mkdir()
    for f in DATA.glob("ROM_Subject0_*.mat"):
        (data / f.name).symlink_to(f)
    refs = tmp_path / "refs.npz"
    save_references([r for r in load_references() if r.subject == "Subject0"], refs)
    out = tmp_path / "bench"
    assert main(["bench", "active", "--quick", "--out", str(out), "--data-dir", str(data),
                 "--settings", "real", "--methods", "ours,ours_references,oracle_references",
                 "--references", str(refs)]) == 0
    res = json.loads((out / "results.json").read_text())
    assert len(res["real"]["ours"]) == len(res["queries"])  # the other methods ran
    failed = {(f["method"], f["user"]) for f in res["failures"]}
    assert {m for m, _ in failed} == {"ours_references", "oracle_references"}
    assert all("every reference is excluded" in f["error"] for f in res["failures"])
