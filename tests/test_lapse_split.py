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
    # the references of the other subject's arms only, each arm in both readings
    assert sum(r.subject != subject for r in real.references) == 2 * others
    assert len(rp) == 2 * others * 500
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


def test_lapse_split_resumes_only_its_own_arguments(tmp_path):
    """--resume needs --out, and a file written with other arguments is refused before any
    work (naming the setting)."""
    import json

    r = subprocess.run([sys.executable, str(SCRIPT), "--resume"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "--resume needs --out" in r.stderr
    f = tmp_path / "r.json"
    f.write_text(json.dumps({"settings": {"seeds": 3}, "users": [], "complete": False}))
    r = subprocess.run([sys.executable, str(SCRIPT), "--resume", "--out", str(f)], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 2 and "was written with" in r.stderr


@pytest.mark.slow  # two runs of the diagnosis on four users (~6 min; `pytest -m slow tests/test_lapse_split.py`)
def test_a_resumed_lapse_split_equals_an_uninterrupted_one(tmp_path):
    import json

    full, part = tmp_path / "full.json", tmp_path / "part.json"
    run = lambda out, *extra: subprocess.run([sys.executable, str(SCRIPT), "--seeds", "1", "--out", str(out), *extra],  # noqa: E731
                                             capture_output=True, text=True, timeout=1800)
    assert run(full).returncode == 0
    data = json.loads(full.read_text())
    killed = {k: v for k, v in data.items() if k in ("settings", "setting", "belief", "counts", "command")}
    part.write_text(json.dumps(dict(killed, users=data["users"][:2], complete=False)))  # what a kill leaves
    r = run(part, "--resume")
    assert r.returncode == 0, r.stderr
    again = json.loads(part.read_text())
    assert again["complete"] is True and again["users"] == data["users"] and again["mean"] == data["mean"]
    assert again["ci95"] == data["ci95"]
