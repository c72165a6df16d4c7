"""bench speed: the extra banks' rates and the atomic, marked results file."""

import json
import subprocess
import sys

from reach_drake.cli import main


def test_speed_results_are_marked_complete_and_hold_cpu_rates(tmp_path):
    out = tmp_path / "speed"
    assert main(["bench", "speed", "--out", str(out), "--n", "300", "--m", "128", "--cycles", "30",
                 "--session", "10", "--tree-depth", "2", "--quiet", "--extra-banks", ""]) == 0
    res = json.loads((out / "results.json").read_text())
    assert res["complete"] is True and res["progress"] == {"done": 1, "total": 1}
    assert res["n"] == 300 and res["banks"] == {}
    for k in ("fast_hz", "dense_hz", "fast_hz_cpu", "dense_hz_cpu"):
        assert res[k] > 0
    assert not list(out.glob(".results.json.*"))  # no temporary file left behind


def test_speed_times_the_shipped_bank_with_references(tmp_path):
    from reach_drake.latent import load_model

    out = tmp_path / "speed"
    assert main(["bench", "speed", "--out", str(out), "--n", "200", "--m", "64", "--cycles", "20",
                 "--session", "10", "--tree-depth", "2", "--quiet",
                 "--extra-banks", "model,model_references", "--per-reference", "3"]) == 0
    res = json.loads((out / "results.json").read_text())
    assert res["complete"] is True and res["progress"] == {"done": 3, "total": 3}
    n_model = load_model().num_embeddings
    assert res["banks"]["model"]["n"] == n_model
    # the references were appended: four arms in two readings, 3 members each
    assert res["banks"]["model_references"]["n"] == n_model + 8 * 3
    for b in res["banks"].values():
        assert b["m"] == 64 and b["fast_hz"] > 0 and b["fast_hz_cpu"] > 0


def test_speed_times_calibrates_real_participant_belief_whatever_the_options(tmp_path):
    """calibrate_real: the bank with the references and the belief calibrate runs for a real
    participant (the default scenario's), not the command's own belief options."""
    from reach_drake.belief import BeliefConfig
    from reach_drake.scenario import Scenario

    out = tmp_path / "speed"
    assert main(["bench", "speed", "--out", str(out), "--n", "200", "--m", "64", "--cycles", "20",
                 "--session", "10", "--tree-depth", "2", "--quiet", "--acquisition", "entropy",
                 "--lapse", "0", "--extra-banks", "model_references,calibrate_real", "--per-reference", "3"]) == 0
    res = json.loads((out / "results.json").read_text())
    assert res["progress"] == {"done": 3, "total": 3}
    plain, real = res["banks"]["model_references"], res["banks"]["calibrate_real"]
    assert real["n"] == plain["n"] and real["per_reference"] == 3 and real["fast_hz"] > 0
    sc = Scenario()
    assert plain["belief_config"]["acquisition"] == "entropy" and plain["belief_config"]["lapse"] == 0
    assert real["belief_config"]["acquisition"] == sc.references.acquisition == "bald"
    assert real["belief_config"]["lapse"] == sc.belief.lapse_real > 0
    assert real["belief_config"]["lapse_mode"] == sc.belief.lapse_mode_real == "miss"
    assert real["belief_config"]["gamma"] == BeliefConfig().gamma


def test_speed_bad_input_is_one_line(tmp_path):
    (tmp_path / "file").write_text("x")
    for argv, word in ((["--out", str(tmp_path / "file")], "file"),
                       (["--out", str(tmp_path / "o"), "--extra-banks", "modle"], "modle"),
                       (["--out", str(tmp_path / "o"), "--cycles", "0"], "--cycles")):
        p = subprocess.run([sys.executable, "-m", "reach_drake.cli", "bench", "speed", *argv],
                           capture_output=True, text=True, timeout=120)
        assert p.returncode == 2, p.stderr
        lines = p.stderr.strip().splitlines()
        assert len(lines) == 1 and word in lines[0] and "Traceback" not in p.stderr
