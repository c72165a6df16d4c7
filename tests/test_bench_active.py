"""The active-calibration benchmark's quick mode and its helpers."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from reach_drake.cli import main
from reach_drake.studies import bench_active as ba
from reach_drake.studies.bench_active import iou_packed, pack, posterior_occupancy

_REPO = Path(__file__).resolve().parents[1]
# ../shared beside the repository (or beside a folder of git worktrees holding it)
DATA = next((d for d in (_REPO.parent / "shared/data/learning_rom", _REPO.parents[1] / "shared/data/learning_rom")
             if d.is_dir()), _REPO.parent / "shared/data/learning_rom")
ALL_SETTINGS = ("in_distribution", "out_of_distribution", "real", "real_misspecified")


def _rows(out):
    lines = (out / "rows.jsonl").read_text().splitlines()
    return {json.loads(l)["key"]: json.loads(l)["row"] for l in lines[1:]}


def _with_base(out, suffix, base_of):
    """(row, its base method's row of the same setting and user) for every method ending
    in ``suffix``; the two share the session's queries and outcomes."""
    rows = _rows(out)
    pairs = [(r, rows[key.replace(r["method"], base_of[r["method"]], 1)])
             for key, r in rows.items() if r["method"].endswith(suffix)]
    for r, base in pairs:
        assert r["history"] == base["history"] and r["outcomes"] == base["outcomes"]
    return pairs


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench") / "quick"
    assert main(["bench", "active", "--quick", "--out", str(out), "--data-dir", str(DATA),
                 "--methods", ",".join(ba.METHODS)]) == 0  # the default set and the experiments
    return out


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


def test_quick_benchmark_writes_curves(quick):
    out = quick
    res = json.loads((out / "results.json").read_text())
    assert res["queries"][0] == 0
    assert res["complete"] is True and res["progress"]["done"] == res["progress"]["total"] == 4 * len(ba.METHODS) * 2
    for setting in ALL_SETTINGS:
        for method in ba.METHODS:
            curve = res[setting][method]
            assert len(curve) == len(res["queries"])
            assert all(0.0 <= v <= 1.0 for v in curve)
            ci = res["ci95"][setting][method]
            assert len(ci) == len(curve)
            assert all(lo - 1e-9 <= m <= hi + 1e-9 for (lo, hi), m in zip(ci, curve))
        # the oracle is an upper bound on any single embedding's IoU
        assert max(res[setting]["nearest_generated"]) <= res[setting]["oracle"][0] + 1e-9
        # the bank with references contains the latent bank
        assert res[setting]["oracle_references"][0] >= res[setting]["oracle"][0] - 1e-9
        assert res["ci95_diff_vs_ours"][setting]["bald"][0] == [0.0, 0.0]  # same prior at 0 queries
    assert res["cost_per_query_cpu_ms"]["gp_classifier"] > 0 and res["cost_per_query_cpu_ms"]["ours"] > 0
    refs = res["settings"]["references"]
    # the four shared arms, each read by name and through the toolbox's convention
    assert refs["leave_subject_out"] and refs["per_reference"] == 50 and len(refs["names"]) == 8
    assert len(refs["banks"]["generated users"]) == 8  # generated users: every reference
    for subject, sources in refs["banks"].items():  # real users: never their own subject
        if subject != "generated users":
            assert sources and not any(f"_{subject}_" in name for name in sources)
    assert (out / "active.csv").exists() and (out / "active.png").stat().st_size > 1000


def test_common_random_numbers(quick):
    """Two methods that query the same candidate see the same outcome."""
    seen, shared = {}, 0
    for r in _rows(quick).values():
        for j, y in zip(r.get("history", []), r.get("outcomes", [])):
            k = (r["setting"], r["user"], j)
            if k in seen:
                shared += 1
                assert seen[k] == y, k
            seen[k] = y
    assert shared > 10
    # the draws depend on (seed, setting, user) only, not on the method
    u = ba.outcome_uniforms(0, "real", 1, 64)
    np.testing.assert_array_equal(u, ba.outcome_uniforms(0, "real", 1, 64))
    assert not np.array_equal(u, ba.outcome_uniforms(0, "real", 0, 64))
    assert not np.array_equal(u, ba.outcome_uniforms(0, "real_misspecified", 1, 64))


def test_residual_estimates_ride_on_their_base_methods_sessions(quick):
    """ours_residual / ours_references_residual: the same queries and outcomes as ours /
    ours_references, the same estimate before the first query, another one after."""
    rows = _rows(quick)
    res = json.loads((quick / "results.json").read_text())
    differs = 0
    for key, r in rows.items():
        if not r["method"].endswith("_residual"):
            continue
        base = rows[key.replace(r["method"], ba._DERIVED[r["method"]], 1)]
        assert r["history"] == base["history"] and r["outcomes"] == base["outcomes"]
        assert r["curve"][0] == pytest.approx(base["curve"][0])  # no observation: the bank's estimate
        assert r["residual"]["length"] > 0
        differs += any(abs(a - b) > 1e-9 for a, b in zip(r["curve"], base["curve"]))
    assert differs  # the correction changes some estimate
    assert res["real"]["ours_references_residual"][0] == pytest.approx(res["real"]["ours_references"][0])


def test_expected_iou_estimates_ride_on_their_base_methods_sessions(quick):
    """ours_eiou / ours_references_eiou: the same queries and outcomes as ours /
    ours_references, another decision from the same posterior (which may differ even
    before the first query)."""
    n, differs = 0, 0
    for r, base in _with_base(quick, "_eiou", ba._DERIVED):
        assert len(r["curve"]) == len(base["curve"]) and all(0.0 <= v <= 1.0 for v in r["curve"])
        n += 1
        differs += any(abs(a - b) > 1e-9 for a, b in zip(r["curve"], base["curve"]))
    assert n == 2 * 4 * 2 and differs  # both methods, 4 settings, 2 users; another estimate


def test_model_averaged_estimates_ride_on_their_base_methods_sessions(quick):
    """ours_bma / ours_references_bma: the same queries and outcomes as ours /
    ours_references; before the first outcome the evidences are equal and the estimate
    is the bank's."""
    n = 0
    for r, base in _with_base(quick, "_bma", ba._DERIVED):
        assert r["curve"][0] == pytest.approx(base["curve"][0])
        assert len(r["curve"]) == len(base["curve"]) and all(0.0 <= v <= 1.0 for v in r["curve"])
        n += 1
    assert n == 2 * 4 * 2  # both methods, 4 settings, 2 users


def test_hybrid_sessions_are_their_base_methods_until_they_hand_over(quick):
    """ours_hybrid / ours_references_hybrid ask the base method's queries and give its
    estimate until the hand-over, which is tested first after query HYBRID_FIRST_CHECK
    (the --quick run's last); a session that never hands over is the base's. Some
    sessions of the quick run do hand over (the bank misses the real arms), and there the
    GP's estimate replaces the bank's: the last value changes in at least one of them."""
    n, changed = 0, []
    for r, base in _with_base(quick, "_hybrid", ba._HYBRID):
        assert r["switched_at"] in (None, ba.HYBRID_FIRST_CHECK)
        assert r["curve"][:-1] == base["curve"][:-1]
        if r["switched_at"] is None:
            assert r["curve"] == base["curve"]
        else:
            changed.append(r["curve"][-1] != base["curve"][-1])
        n += 1
    assert n == 2 * 4 * 2  # both methods, 4 settings, 2 users
    assert changed and any(changed), "no quick session handed over to the GP, or the hand-over changed nothing"


def test_a_real_setting_takes_every_arm_equally_often(tmp_path):
    """With 3 recorded arms and --users 4 the real setting has 6 users, every arm twice
    (not arms 0, 1, 2, 0); the generated settings keep --users. The GP classifier needs
    no latent bank, so this runs in seconds."""
    data = tmp_path / "data"
    data.mkdir()
    for f in sorted(DATA.glob("*.mat"))[:3]:
        (data / f.name).symlink_to(f)
    out = tmp_path / "out"
    assert main(["bench", "active", "--out", str(out), "--data-dir", str(data), "--settings", "real",
                 "--methods", "gp_classifier", "--users", "4", "--max-queries", "2", "--pool", "64"]) == 0
    rows = _rows(out)
    names = sorted(r["name"] for r in rows.values())
    assert len(names) == 6 and {n.split("#")[1] for n in names} == {"0", "1"}
    assert len({n.split("#")[0] for n in names}) == 3
    res = json.loads((out / "results.json").read_text())
    assert res["settings"]["users_per_setting"] == {"real": 6} and res["users_done"]["real"]["gp_classifier"] == 6
    assert ba.real_user_count(20, 4) == 20 and ba.real_user_count(20, 30) == 30 and ba.real_user_count(5, 0) == 5


def test_rows_split_by_method_merge_to_the_runs_results(quick, tmp_path):
    """studies/merge_active_rows.py: the quick run's rows split into two sources by method
    (one row in both) merge to the run's own means, intervals and completeness."""
    import runpy

    lines = (quick / "rows.jsonl").read_text().splitlines()
    header, body = lines[0], lines[1:]
    a = [l for l in body if json.loads(l)["row"]["method"] in ("ours", "bald", "oracle")]
    b = [l for l in body if l not in a] + a[:1]
    for name, part in (("a", a), ("b", b)):
        (tmp_path / name).mkdir()
        (tmp_path / name / "rows.jsonl").write_text("\n".join([header] + part) + "\n")
    merge = runpy.run_path(str(_REPO / "studies" / "merge_active_rows.py"))["main"]
    merge(str(tmp_path / "m"), str(tmp_path / "a"), str(tmp_path / "b"))
    got, want = (json.loads((d / "results.json").read_text()) for d in (tmp_path / "m", quick))
    for setting in ALL_SETTINGS:
        assert got[setting] == want[setting]
        assert got["ci95"][setting] == want["ci95"][setting]
    assert got["complete"] is True and got["progress"]["done"] == want["progress"]["total"]


def test_nearest_real_leaves_out_the_users_whole_subject(quick):
    subjects = ["Subject0", "Subject0", "Subject1", "Subject1"]
    ll = np.array([0.0, -1.0, -5.0, -6.0])
    assert ba.nearest_real_index(ll, subjects, None) == 0
    assert ba.nearest_real_index(ll, subjects, "Subject0") == 2  # not the other arm of Subject0
    assert ba.nearest_real_index(ll, ["Subject0"], "Subject0") == -1
    real_rows = [r for r in _rows(quick).values() if r["method"] == "nearest_real" and r["subject"]]
    assert real_rows
    for r in real_rows:
        assert r["retrieved"] and all(r["subject"] not in name for name in r["retrieved"])


def test_misspecified_outcomes_flip_with_boundary_distance():
    d = np.array([0.0, 0.2, -0.2, 3.0, -3.0])
    member = d >= 0
    p = ba.success_probability("real_misspecified", d, member, 0.05)
    w = ba.MISSPEC_WIDTH
    np.testing.assert_allclose(p, [0.5, 1 - 0.5 * np.exp(-0.2 / w), 0.5 * np.exp(-0.2 / w),
                                   1 - 0.5 * np.exp(-3 / w), 0.5 * np.exp(-3 / w)])
    p_model = ba.success_probability("real", d, member, 0.05)
    assert p[2] > 2 * p_model[2]  # a heavier tail than the belief's Eq. (2) assumes


def test_bootstrap_resamples_subjects_not_users():
    # subject A's 10 users all score 0.2, subject B's 0.8: resampling subjects spans both
    curves = {i: [0.2 if i < 10 else 0.8] for i in range(20)}
    ci, _ = ba.bootstrap_ci({"ours": curves}, ["A"] * 10 + ["B"] * 10, seed=0)
    lo, hi = ci["ours"][0]
    assert lo == pytest.approx(0.2) and hi == pytest.approx(0.8)
    ci_u, _ = ba.bootstrap_ci({"ours": curves}, list(range(20)), seed=0)  # users as clusters
    assert ci_u["ours"][0][0] > 0.3 and ci_u["ours"][0][1] < 0.7
    # paired differences: a method that is ours + 0.1 everywhere has a point interval
    ci, diff = ba.bootstrap_ci({"ours": curves, "b": {i: [c[0] + 0.1] for i, c in curves.items()}},
                               ["A"] * 10 + ["B"] * 10, seed=0)
    np.testing.assert_allclose(diff["b"][0], [0.1, 0.1])


def test_gp_classifier_beats_random_sampling_on_synthetic_envelopes():
    from reach_drake.belief import CandidatePool
    from reach_drake.field import evaluate, occupancy_grid
    from reach_drake.population import generate
    from reach_drake.space import SPACE

    pool_q = CandidatePool.sample_configs(1024, seed=3)
    pool = CandidatePool(pool_q, np.zeros((1, 1024), np.float32))
    nb = pool.neighbors(0.1)
    grid = SPACE.normalize(SPACE.grid(16))
    pop = generate(3, seed=5)
    occ = occupancy_grid(pop.params)
    gp, rnd = [], []
    for i in range(3):
        p = ba.success_probability("in_distribution", evaluate(pop.params[i], pool_q), None, 0.05)
        u = np.random.default_rng([7, i]).random(1024)
        args = (pool.normalized, p, u, nb, [30], grid, pack(occ[i]))
        gp.append(ba.gp_session(*args)[0][-1])
        rnd.append(ba.gp_session(*args, acquisition="random", rng=np.random.default_rng(i))[0][-1])
    assert np.mean(gp) > np.mean(rnd) + 0.05, (gp, rnd)


def _cli(*argv, timeout=300):
    return subprocess.run([sys.executable, "-m", "reach_drake.cli", "bench", "active", *argv],
                          capture_output=True, text=True, timeout=timeout)


def test_bad_inputs_are_one_line_errors_before_the_bank_is_decoded(tmp_path, capsys):
    import scipy.io

    cases = {}
    empty = tmp_path / "empty"
    empty.mkdir()
    cases["empty"] = (empty, "no .mat files")
    for name, content in (("three", np.ones((20, 3))), ("nan", np.full((20, 7), np.nan))):
        d = tmp_path / name
        d.mkdir()
        f = d / "ROM_Subject9_healthyR_Active.mat"
        scipy.io.savemat(f, {f.stem: content})
        cases[name] = (d, str(f))
    text = tmp_path / "text"
    text.mkdir()
    (text / "ROM_Subject9_healthyR_Active.mat").write_text("not a mat file\n")
    cases["text"] = (text, str(text / "ROM_Subject9_healthyR_Active.mat"))
    cases["missing"] = (tmp_path / "nowhere", str(tmp_path / "nowhere"))
    (tmp_path / "afile").write_text("x")
    for name, (folder, needle) in cases.items():  # in process: the CLI's exit code and message
        capsys.readouterr()
        assert main(["bench", "active", "--quick", "--out", str(tmp_path / f"o_{name}"),
                     "--data-dir", str(folder)]) == 2, name
        err = capsys.readouterr()
        lines = err.err.strip().splitlines()
        assert len(lines) == 1 and needle in lines[0], (name, err.err)
        assert "decoded" not in err.out  # refused before the expensive work
    for share in ("1.5", "0"):  # the references' prior mass must be a probability
        capsys.readouterr()
        assert main(["bench", "active", "--quick", "--out", str(tmp_path / "o_share"), "--data-dir", str(DATA),
                     "--reference-share", share]) == 2
        err = capsys.readouterr()
        assert f"--reference-share must be in (0, 1); got {float(share)}" in err.err and "decoded" not in err.out
    capsys.readouterr()
    assert main(["bench", "active", "--quick", "--out", str(tmp_path / "o_level"), "--data-dir", str(DATA),
                 "--reference-level", "-3"]) == 2
    err = capsys.readouterr()
    assert "--reference-level must be >= 0 degrees; got -3.0" in err.err and "decoded" not in err.out
    # as a user runs it: no traceback, exit 2, one line naming the file
    for argv, needle in ((["--data-dir", str(text)], cases["text"][1]),
                         (["--out", str(tmp_path / "afile")], str(tmp_path / "afile")),
                         (["--out", "/proc/reach_drake_out"], "/proc/reach_drake_out")):
        full = ["--quick", "--out", str(tmp_path / "o"), "--data-dir", str(DATA)] + argv
        p = _cli(*full)
        assert p.returncode == 2 and needle in p.stderr and "Traceback" not in p.stderr, p.stderr
        assert len(p.stderr.strip().splitlines()) == 1 and "decoded" not in p.stdout


def test_killed_run_is_marked_partial_and_resumes_to_the_uninterrupted_result(quick, tmp_path):
    out = tmp_path / "killed"
    argv = [sys.executable, "-m", "reach_drake.cli", "bench", "active", "--quick", "--out", str(out),
            "--data-dir", str(DATA), "--settings", "in_distribution", "--methods", "ours,space_filling,oracle"]
    proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    rows = out / "rows.jsonl"
    t0 = time.time()
    try:
        while time.time() - t0 < 300:
            if rows.exists() and len(rows.read_text().splitlines()) >= 2:  # header + first row
                break
            if proc.poll() is not None:
                break
            time.sleep(0.05)
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.wait()
    partial = json.loads((out / "results.json").read_text())
    assert partial["complete"] is False and partial["progress"]["total"] == 6
    assert partial["progress"]["done"] < 6  # (the row just logged may not be in it yet)
    assert 2 <= len(rows.read_text().splitlines()) < 7
    p = subprocess.run(argv + ["--resume"], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    final = json.loads((out / "results.json").read_text())
    assert final["complete"] is True and final["progress"]["done"] == 6
    keys = [json.loads(l)["key"] for l in rows.read_text().splitlines()[1:]]
    assert len(keys) == len(set(keys)) == 6  # nothing lost, nothing duplicated
    whole = json.loads((quick / "results.json").read_text())  # the uninterrupted run
    ref = _rows(quick)
    for k, r in _rows(out).items():
        assert r["curve"] == ref[k]["curve"] and r.get("outcomes") == ref[k].get("outcomes"), k
    for m in ("ours", "space_filling", "oracle"):
        assert final["in_distribution"][m] == whole["in_distribution"][m]
        assert final["ci95"]["in_distribution"][m] == whole["ci95"]["in_distribution"][m]
    assert os.path.exists(out / "active.png")


def test_a_resume_that_adds_methods_summarises_every_row_of_the_folder(quick, tmp_path):
    """``--resume --methods B`` into a folder of A's rows: results.json, active.csv and
    active.png cover A and B (before, results.json held B alone and one had to merge the
    rows by hand); "complete" and the progress counts are about what was asked for."""
    out = tmp_path / "two_steps"
    common = ["bench", "active", "--quick", "--out", str(out), "--data-dir", str(DATA)]
    assert main(common + ["--settings", "in_distribution", "--methods", "ours"]) == 0
    assert main(common + ["--settings", "in_distribution,real", "--methods", "space_filling", "--resume"]) == 0
    final = json.loads((out / "results.json").read_text())
    assert final["complete"] is True and final["progress"]["total"] == 4  # 2 users x 2 settings
    assert list(final["in_distribution"]) == ["space_filling", "ours"]  # asked for, then held
    assert list(final["real"]) == ["space_filling"]
    whole = json.loads((quick / "results.json").read_text())
    for m in ("ours", "space_filling"):
        assert final["in_distribution"][m] == whole["in_distribution"][m]
        assert final["ci95"]["in_distribution"][m] == whole["ci95"]["in_distribution"][m]
    assert final["ci95_diff_vs_ours"]["in_distribution"]["space_filling"] == \
        whole["ci95_diff_vs_ours"]["in_distribution"]["space_filling"]
    assert final["users_done"]["in_distribution"] == {"space_filling": 2, "ours": 2}
    csv_rows = (out / "active.csv").read_text().splitlines()[1:]
    assert sorted({(r.split(",")[0], r.split(",")[2]) for r in csv_rows}) == [
        ("in_distribution", "ours"), ("in_distribution", "space_filling"), ("real", "space_filling")]


def test_a_recording_without_an_envelope_is_left_out_and_named(tmp_path, capsys):
    """A readable recording whose frames give no envelope (here 5 frames) and a file that
    is no recording (text; a matrix of 3 columns) are left out of the real users with
    their reasons, and the run goes on with the others; a folder of only such files is
    a one-line error before the bank is decoded."""
    import scipy.io

    good = scipy.io.loadmat(DATA / "ROM_Subject0_healthyR_Active.mat")["ROM_Subject0_healthyR_Active"]
    lab = tmp_path / "lab"
    lab.mkdir()
    scipy.io.savemat(lab / "ROM_A1_healthyR_Active.mat", {"ROM_A1_healthyR_Active": good[::20]})
    scipy.io.savemat(lab / "ROM_B2_impairedL_Active.mat", {"ROM_B2_impairedL_Active": good[:5]})
    (lab / "ROM_C3_healthyL_Active.mat").write_text("not a mat file\n")
    scipy.io.savemat(lab / "ROM_D4_healthyR_Active.mat", {"ROM_D4_healthyR_Active": good[::20, :3]})
    out = tmp_path / "o"
    assert main(["bench", "active", "--quick", "--out", str(out), "--data-dir", str(lab),
                 "--settings", "real", "--methods", "ours"]) == 0
    printed = capsys.readouterr().out
    assert "left out of the real users, no envelope: ROM_B2_impairedL_Active: need at least 10 frames" in printed
    assert f"left out of the real users, unreadable: {lab / 'ROM_C3_healthyL_Active.mat'}: not a readable" in printed
    assert "ROM_D4_healthyR_Active.mat: matrix has 3 columns" in printed
    res = json.loads((out / "results.json").read_text())
    assert res["complete"] is True
    assert set(res["skipped_recordings"]) == {"ROM_B2_impairedL_Active", "ROM_C3_healthyL_Active",
                                              "ROM_D4_healthyR_Active"}
    assert "3 columns" in res["skipped_recordings"]["ROM_D4_healthyR_Active"]
    (lab / "ROM_C3_healthyL_Active.mat").unlink()
    (lab / "ROM_D4_healthyR_Active.mat").unlink()
    assert {json.loads(l)["row"]["name"].split("#")[0] for l in (out / "rows.jsonl").read_text().splitlines()[1:]} \
        == {"ROM_A1_healthyR_Active"}
    (lab / "ROM_A1_healthyR_Active.mat").unlink()
    capsys.readouterr()
    assert main(["bench", "active", "--quick", "--out", str(tmp_path / "o2"), "--data-dir", str(lab),
                 "--settings", "real", "--methods", "ours"]) == 2
    err = capsys.readouterr()
    assert "no recording gives an envelope (ROM_B2_impairedL_Active: need at least 10 frames" in err.err
    assert "decoded" not in err.out and "Traceback" not in err.err


def test_bad_belief_setting_is_a_clear_error(tmp_path):
    with pytest.raises(SystemExit, match="eta"):
        main(["bench", "active", "--out", str(tmp_path / "a"), "--quick", "--eta", "1.5"])


def test_bald_references_is_the_references_belief_with_bald_queries(quick):
    """bald_references: the bank with references (the same estimate before the first
    query as ours_references, the same reference bank) but its own BALD queries."""
    rows = _rows(quick)
    pairs = [(r, rows[k.replace("bald_references", "ours_references", 1)])
             for k, r in rows.items() if r["method"] == "bald_references"]
    assert len(pairs) == 4 * 2  # 4 settings, 2 users
    for r, base in pairs:
        assert r["curve"][0] == base["curve"][0]
        assert len(r["history"]) == len(base["history"]) == 10
    assert any(r["history"] != base["history"] for r, base in pairs)
    assert set(ba.EXPERIMENTS) & set(ba.DEFAULT_METHODS) == set() and "bald_references" in ba.EXPERIMENTS


def test_references_leave_out_the_users_person_not_everyone_called_so(quick, tmp_path):
    """On the shared folder a user's own subject's references are left out; on another
    lab's folder that reuses the name Subject0 for someone else, every reference stays."""
    import scipy.io

    refs = json.loads((quick / "results.json").read_text())["settings"]["references"]
    assert refs["left_out"] == {"Subject0": ["Subject0"], "Subject1": ["Subject1"]}
    assert all(sub not in n for sub, names in refs["banks"].items() if sub.startswith("Subject")
               for n in names)
    lab = tmp_path / "lab"
    lab.mkdir()
    raw = scipy.io.loadmat(DATA / "ROM_Subject1_healthyL_Active.mat")["ROM_Subject1_healthyL_Active"]
    scipy.io.savemat(lab / "ROM_Subject0_healthyR_Active.mat", {"x": raw[1::2]})
    out = tmp_path / "bench"
    assert main(["bench", "active", "--quick", "--out", str(out), "--data-dir", str(lab), "--settings", "real",
                 "--methods", "oracle_references", "--per-reference", "2"]) == 0
    res = json.loads((out / "results.json").read_text())
    assert res["settings"]["references"]["left_out"] == {"Subject0": []}
    assert len(res["settings"]["references"]["banks"]["Subject0"]) == 8
    assert "failures" not in res and len(res["real"]["oracle_references"]) == len(res["queries"])


def test_calibrate_is_what_calibrate_runs(quick, tmp_path):
    """The calibrate method: the default scenario's belief -- for a real user BALD over the
    bank with the references and a miss-only lapse 0.05, i.e. bald_references --lapse 0.05
    --lapse-mode miss, query for query; for a generated user the latent bank with entropy
    queries and no lapse, i.e. ours."""
    from reach_drake.belief import BeliefConfig

    real, with_refs = ba.calibrate_setup(BeliefConfig(gamma=0.2, lapse=0.0), True)
    assert with_refs and real.acquisition == "bald" and real.lapse == 0.05 and real.gamma == 0.05
    assert real.lapse_mode == "miss"
    gen, with_refs = ba.calibrate_setup(BeliefConfig(), False)
    assert not with_refs and gen.acquisition == "entropy" and gen.lapse == 0.0
    assert "calibrate" in ba.DEFAULT_METHODS
    rows = _rows(quick)
    generated = 0
    for k, r in rows.items():
        if r["method"] != "calibrate":
            continue
        # before the first query: the same bank and prior as ours_references / ours
        base = "ours_references" if r["subject"] else "ours"
        twin = rows[k.replace("calibrate", base, 1)]
        assert r["curve"][0] == twin["curve"][0]
        if not r["subject"]:  # a generated user: ours, query for query
            assert r["history"] == twin["history"] and r["curve"] == twin["curve"]
            generated += 1
    assert generated >= 2
    out = tmp_path / "bench"
    assert main(["bench", "active", "--quick", "--out", str(out), "--data-dir", str(DATA), "--settings", "real",
                 "--methods", "calibrate,bald_references", "--lapse", "0.05", "--lapse-mode", "miss"]) == 0
    rows2 = _rows(out)
    pairs = [(r, rows2[k.replace("calibrate", "bald_references", 1)]) for k, r in rows2.items()
             if r["method"] == "calibrate"]
    assert len(pairs) == 2
    for r, twin in pairs:
        assert r["history"] == twin["history"] and r["curve"] == twin["curve"]
    lapse0 = [(r, rows[k.replace("calibrate", "bald_references", 1)]) for k, r in rows.items()
              if r["method"] == "calibrate" and r["subject"]]  # the quick fixture's lapse is 0
    assert lapse0 and any(r["history"] != b["history"] for r, b in lapse0)  # so the lapse matters


def test_references_or_recordings_of_only_the_users_own_subject_are_a_recorded_failure(tmp_path, capsys):
    from reach_drake.references import load_references, save_references

    data = tmp_path / "data"
    data.mkdir()
    for f in DATA.glob("ROM_Subject0_*.mat"):
        (data / f.name).symlink_to(f)
    refs = tmp_path / "refs.npz"
    save_references([r for r in load_references() if r.subject == "Subject0"], refs)
    out = tmp_path / "bench"
    assert main(["bench", "active", "--quick", "--out", str(out), "--data-dir", str(data),
                 "--settings", "real", "--methods", "ours,ours_references,oracle_references,nearest_real",
                 "--references", str(refs)]) == 0
    res = json.loads((out / "results.json").read_text())
    assert len(res["real"]["ours"]) == len(res["queries"])  # the other methods ran
    failed = {(f["method"], f["user"]) for f in res["failures"]}
    assert {m for m, _ in failed} == {"ours_references", "oracle_references", "nearest_real"}
    assert "nearest_real" not in res["real"]  # no curve of zeros: the folder holds only Subject0
    for f in res["failures"]:
        assert ("no real envelope of a subject other than Subject0" if f["method"] == "nearest_real"
                else "every reference is excluded") in f["error"]
    assert "rows failed" in capsys.readouterr().out  # and the command says so


def test_plot_styles_tell_every_method_apart():
    """active.png: no two methods share a colour and a line style (tab10 alone repeated
    its colours past ten methods: gp_classifier and calibrate were drawn alike), and an
    estimate on another method's sessions keeps that method's colour."""
    from reach_drake.studies.bench_active import METHODS, plot_styles

    st = plot_styles()
    assert set(st) == set(METHODS)
    pairs = [(tuple(c), str(ls)) for c, ls in st.values()]
    assert len(set(pairs)) == len(METHODS)
    assert st["ours_references_residual"][0] == st["ours_references"][0]
    assert st["ours_references_residual"][1] != st["ours_references"][1]
    assert st["calibrate"][0] != st["gp_classifier"][0]
    # methods with colours of their own are far apart in RGB (calibrate was Dark2's orange,
    # 0.2 from BALD's tab10 orange, and the two curves overlap on the real arms)
    import itertools

    own = {m: np.asarray(c[:3]) for m, (c, ls) in st.items() if ls in ("-", "--")}
    gaps = {(a, b): float(np.linalg.norm(own[a] - own[b])) for a, b in itertools.combinations(own, 2)}
    assert min(gaps.values()) > 0.25, min(gaps, key=gaps.get)


def test_people_who_keep_every_reference_share_one_reference_bank(tmp_path, monkeypatch):
    """A folder of other people (none of them a reference's) builds the reference bank
    once, not once per person: at full size (studies/bank_costs.py) a bank takes about
    0.2 GiB and each belief on it 0.7 (entropy) to 1.2 GiB (BALD), so one bank per person
    held about 2 GiB per person, a 24 GiB machine's memory for a dozen people."""
    import scipy.io

    import reach_drake.references as references

    built = []
    real_bank = references.reference_bank

    def counting(*a, **k):
        built.append(sorted(k.get("exclude_subjects", ())))
        return real_bank(*a, **k)
    monkeypatch.setattr(references, "reference_bank", counting)
    lab = tmp_path / "lab"
    lab.mkdir()
    for name, src in (("ROM_Subject2_healthyR_Active", "ROM_Subject0_healthyR_Active"),
                      ("ROM_Subject3_impairedR_Active", "ROM_Subject1_impairedR_Active")):
        raw = scipy.io.loadmat(DATA / f"{src}.mat")[src]
        scipy.io.savemat(lab / f"{name}.mat", {name: raw[::2] + 0.5})  # another person's data
    out = tmp_path / "bench"
    assert main(["bench", "active", "--quick", "--out", str(out), "--data-dir", str(lab), "--settings", "real",
                 "--methods", "ours_references,calibrate", "--per-reference", "2"]) == 0
    res = json.loads((out / "results.json").read_text())
    assert res["settings"]["references"]["left_out"] == {"Subject2": [], "Subject3": []}
    assert built == [[]]  # one bank for both people
    assert "failures" not in res and len(res["real"]["calibrate"]) == len(res["queries"])
