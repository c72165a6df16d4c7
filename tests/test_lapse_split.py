"""studies/lapse_split.py: bad arguments are refused before any work (the diagnosis itself
runs for about 14 minutes and is measured in the README, not here)."""
import subprocess
import sys
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "studies" / "lapse_split.py"


@pytest.mark.parametrize("args, needle", [(["--seeds", "0"], "--seeds"),
                                          (["--setting", "in_distribution"], "invalid choice")])
def test_lapse_split_refuses_bad_arguments(args, needle, tmp_path):
    r = subprocess.run([sys.executable, str(SCRIPT), *args, "--out", str(tmp_path / "r.json")],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and needle in r.stderr
    assert not (tmp_path / "r.json").exists()


@pytest.mark.slow  # decodes the shipped bank and fits the four arms (~1 min; `pytest -m slow tests/test_lapse_split.py`)
def test_calibrate_real_sessions_are_bench_actives():
    """The diagnosis scripts' setup (bench_active.CalibrateRealSessions): every arm once per
    seed, calibrate's real-participant belief, a bank without the user's own subject, and
    bench active's outcome model and common random numbers."""
    import numpy as np

    from reach_drake.studies import bench_active as ba

    repo = Path(__file__).resolve().parents[1]
    data = next(d for d in (repo.parent / "shared/data/learning_rom", repo.parents[1] / "shared/data/learning_rom")
                if d.is_dir())
    real = ba.CalibrateRealSessions(data, "real_misspecified", seeds=2)
    assert len(real.users) == 8 and real.cfg.lapse_mode == "miss" and real.cfg.acquisition == "bald"
    name, f_true, occ, env, subject = real.users[5]
    pool, bits, rp, prior = real.bank(subject)
    assert real.bank(subject)[0] is pool  # cached per subject
    assert pool.n_fields == len(real.latent) + len(rp) == bits.shape[0] == prior.shape[0]
    others = sum(r.subject != subject for r in real.recordings)
    assert len(rp) == others * 500  # the references of the other subject's arms only
    p, u = real.outcomes(5)
    want = ba.success_probability("real_misspecified", np.asarray(f_true(real.pool_q), float),
                                  env.decision(real.pool_q) >= 0, 0.05)
    np.testing.assert_array_equal(p, want)
    np.testing.assert_array_equal(u, ba.outcome_uniforms(0, "real_misspecified", 5, 4096))
    with pytest.raises(ValueError, match="in_distribution"):
        ba.CalibrateRealSessions(data, "in_distribution")


def test_lapse_split_refuses_an_out_it_cannot_write(tmp_path):
    r = subprocess.run([sys.executable, str(SCRIPT), "--out", str(tmp_path)], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 2 and "is a folder" in r.stderr
