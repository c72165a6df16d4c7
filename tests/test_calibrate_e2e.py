"""End to end: calibration sessions in the full study Diagram (reach-drake calibrate).

The latent "model" here is a bank of 300 generated users behind a nearest-code lookup
decoder, so the test is about the Diagram (does the belief move toward the participant
through presented targets, physical attempts and camera judgements?), not about the
quality of a trained decoder, and needs no training. The participants are held-out
generated users (another seed). A session with the shipped model runs when that model
exists (marked slow).

DRAKE_ALLOW_NETWORK is unset: Drake 1.51's Parser cannot be built under ``none`` and
Meshcat needs ``meshcat``; the models name no remote package (see tests/test_panda.py).
"""

import base64
import json
import re

import numpy as np
import pytest
import torch

from reach_drake.cli import main as cli_main
from reach_drake.latent import LatentModel, ParamCodec
from reach_drake.latent.model import DEFAULT_CHECKPOINT
from reach_drake.population import generate
from reach_drake.scenario import Scenario, load_scenario
from reach_drake.studies.calibrate import run_session

QUERIES = 8
PARTICIPANTS = (0, 1, 2)  # the first three held-out users, not a selection


@pytest.fixture(autouse=True)
def network_unrestricted(monkeypatch):
    monkeypatch.delenv("DRAKE_ALLOW_NETWORK", raising=False)


class LookupDecoder(torch.nn.Module):
    """Maps a code to the encoded parameters of the nearest bank code."""

    def __init__(self, codes: torch.Tensor, y: torch.Tensor):
        super().__init__()
        self.register_buffer("codes", codes)
        self.register_buffer("y", y)

    def forward(self, z):
        return self.y[torch.cdist(z, self.codes).argmin(dim=1)]


@pytest.fixture(scope="module")
def bank_model():
    population = generate(300, seed=0)
    codec = ParamCodec(alpha=population.params.alpha)
    y = torch.as_tensor(codec.encode(population.params), dtype=torch.float32)
    codes = torch.randn(len(population), 16, generator=torch.Generator().manual_seed(0))
    return LatentModel(decoder=LookupDecoder(codes, y), codes=codes, codec=codec)


def quiet(*args):
    pass


def check_results_shape(results: dict, path):
    on_disk = json.loads(path.read_text())
    assert on_disk["final_iou"] == results["final_iou"]
    trials = on_disk["trials"]
    assert sum(t["observed"] for t in trials) == on_disk["observed"]
    assert len(on_disk["iou"]) == len(trials) + 1
    assert on_disk["final_iou"] == on_disk["iou"][-1]
    assert all(0.0 <= v <= 1.0 for v in on_disk["iou"])
    for t in trials:
        assert len(t["query"]) == 4 and all(isinstance(v, float) for v in t["query"])
        assert t["outcome"] in (0, 1)
        assert isinstance(t["entropy"], float) and 0.0 <= t["entropy"] <= np.log(2) + 1e-9
        assert t["status"] in ("reached", "missed", "not_presented", "present_timeout")
        assert t["outcome"] == int(t["status"] == "reached")
    assert on_disk["real_time_factor"] > 0 and on_disk["done"]
    assert on_disk["complete"] is True and on_disk["progress"]["done"] == on_disk["observed"]
    # where each reach started (measured posture against rest; None: never attempted)
    for t in trials:
        assert (t["start_from_rest_rad"] is None) == (t["t_attempt"] is None)
    sc = on_disk["start_check"]
    assert sc["threshold_rad"] == 0.2 and sc["attempts"] == sum(t["t_attempt"] is not None for t in trials)
    assert sc["off_rest"] == sum(t["start_from_rest_rad"] is not None and t["start_from_rest_rad"] > 0.2
                                 for t in trials)
    return on_disk


def test_sessions_move_the_belief_toward_the_participant(bank_model, tmp_path):
    initial, final = [], []
    for index in PARTICIPANTS:
        scenario = load_scenario(data=f"session: {{num_queries: {QUERIES}}}\nparticipant: {{index: {index}}}")
        out = tmp_path / f"p{index}"
        results = run_session(scenario, out=out, model=bank_model, progress=False, log=quiet)
        on_disk = check_results_shape(results, out / "results.json")
        assert on_disk["observed"] == QUERIES
        assert on_disk["participant"]["index"] == index
        overhead = on_disk["belief_overhead"]
        assert overhead["same_posterior"] and overhead["observations"] == QUERIES
        # every reach started from rest (within the sensor's noise)
        assert on_disk["start_check"]["off_rest"] == 0, on_disk["start_check"]
        initial.append(on_disk["iou"][0])
        final.append(on_disk["final_iou"])
    print(f"\nIoU before -> after {QUERIES} queries: "
          + ", ".join(f"{a:.3f} -> {b:.3f}" for a, b in zip(initial, final)))
    assert np.mean(final) > np.mean(initial) + 0.05


def test_targets_the_panda_cannot_present_are_failed_trials_and_the_session_ends(bank_model, tmp_path):
    # A keep-out cylinder around the person wider than the Panda's reach: every IK fails.
    scenario = load_scenario(data="session: {num_queries: 3, max_unpresented: 2}\n"
                                  "panda: {person_radius: 1.5}")
    results = run_session(scenario, out=tmp_path, model=bank_model, progress=False, log=quiet)
    trials = check_results_shape(results, tmp_path / "results.json")["trials"]
    assert [t["status"] for t in trials] == ["not_presented"] * 3
    assert all(not t["observed"] and t["outcome"] == 0 and "IK" in t["reason"] for t in trials)
    assert results["observed"] == 0 and results["iou"] == [results["iou"][0]] * 4
    queries = np.array([t["query"] for t in trials])
    assert len({tuple(q) for q in queries}) == 3  # a failed query is not proposed again


def _scene_commands(html: str) -> bytes:
    """The scene and animation that StaticHtml embeds as base64 msgpack blobs."""
    blobs = re.findall(r"data:application/octet-binary;base64,([A-Za-z0-9+/=]+)", html)
    return b"".join(base64.b64decode(blob) for blob in blobs)


def test_recorded_session_holds_the_scene_and_the_reachability_markers(bank_model, tmp_path):
    scenario = load_scenario(data="session: {num_queries: 2}")
    record = tmp_path / "session.html"
    results = run_session(scenario, out=tmp_path / "rec", model=bank_model, record=record,
                          progress=False, log=quiet)
    assert results["recording"] == str(record)
    html = record.read_text(encoding="utf-8")
    commands = _scene_commands(html)
    for path in (b"/drake/illustration/human_arm/", b"/drake/illustration/table/",
                 b"/drake/illustration/panda/panda_link7", b"/drake/illustration/panda_target/",
                 b"/drake/reachability/query", b"/drake/reachability/outcomes/000/reached",
                 b"/drake/reachability/outcomes/001/missed", b"/drake/reachability/envelope/000"):
        assert path in commands, path
    assert b"set_animation" in commands
    assert not re.search(r"<script[^>]*\bsrc\s*=", html, re.IGNORECASE)  # offline


def test_cli_runs_a_session_from_a_scenario_file(bank_model, tmp_path, monkeypatch, capsys):
    # The CLI loads checkpoints; hand it the bank model instead of a file.
    import reach_drake.latent as latent

    monkeypatch.setattr(latent, "load_model", lambda path=None: bank_model)
    scenario_file = tmp_path / "s.yaml"
    scenario_file.write_text("session: {num_queries: 5}\n")
    out = tmp_path / "cli"
    assert cli_main(["calibrate", "--scenario", str(scenario_file), "--participant", "ood:1",
                     "--queries", "2", "--out", str(out), "--no-progress"]) == 0
    results = json.loads((out / "results.json").read_text())
    assert results["observed"] == 2 and results["participant"]["source"] == "ood"
    assert results["belief"]["lapse"] == 0.0  # a generated participant has no lapse
    assert "belief: entropy queries, lapse 0\n" in capsys.readouterr().out  # says what it runs
    # a bad value is one line naming it, exit status 2 (reach_drake.cli)
    assert cli_main(["calibrate", "--participant", "robot:1", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("reach-drake calibrate: error: --participant 'robot:1'") and "\n" not in err


def test_cli_takes_a_real_recording_from_any_folder(bank_model, tmp_path, monkeypatch, data_dir):
    """real:PATH.mat names a recording file anywhere, --data-dir the folder for real:NAME;
    either way the session runs on that recording, and a missing one is one line."""
    import shutil

    import reach_drake.latent as latent

    monkeypatch.setattr(latent, "load_model", lambda path=None: bank_model)
    lab = tmp_path / "lab"
    lab.mkdir()
    shutil.copy(data_dir / "ROM_Subject1_impairedR_Active.mat", lab / "ROM_P07_impairedR_Active.mat")
    monkeypatch.chdir(tmp_path)
    for i, argv in enumerate((["--participant", "real:lab/ROM_P07_impairedR_Active.mat"],
                              ["--data-dir", "lab", "--participant", "real:ROM_P07_impairedR_Active"])):
        out = tmp_path / f"out{i}"
        assert cli_main(["calibrate", *argv, "--queries", "2", "--no-references", "--out", str(out),
                         "--no-progress"]) == 0
        about = json.loads((out / "results.json").read_text())["participant"]
        assert about["source"] == "real" and about["envelope"] == "ROM_P07_impairedR_Active"
        assert about["file"] == str(lab / "ROM_P07_impairedR_Active.mat") and about["subject"] == "P07"
    assert cli_main(["calibrate", "--participant", "real:lab/ROM_Nobody_healthyR_Active.mat",
                     "--out", str(tmp_path / "o")]) == 2


@pytest.mark.slow
@pytest.mark.skipif(not DEFAULT_CHECKPOINT.is_file(), reason="the shipped model is not built yet")
def test_twenty_query_session_with_the_shipped_model(tmp_path):
    scenario = Scenario()
    results = run_session(scenario, out=tmp_path, progress=False)
    check_results_shape(results, tmp_path / "results.json")
    assert results["observed"] == 20
    assert results["final_iou"] > results["iou"][0]


def test_a_failed_recording_is_never_marked_done(bank_model, tmp_path, monkeypatch):
    import reach_drake.systems.visualization as vis
    from reach_drake.results import UserError

    scenario = load_scenario(data="session: {num_queries: 2}\nparticipant: {index: 0}")
    # an unwritable --record is refused before anything is built or simulated
    with pytest.raises(UserError, match="--record /proc/"):
        run_session(scenario, out=tmp_path / "ro", model=bank_model,
                    record="/proc/reach_drake_test/session.html", progress=False, log=quiet)
    assert not (tmp_path / "ro" / "results.json").exists()

    def disk_full(*args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(vis, "save_recording", disk_full)
    out = tmp_path / "full"
    with pytest.raises(UserError, match="No space left on device"):
        run_session(scenario, out=out, model=bank_model, record=tmp_path / "s.html",
                    progress=False, log=quiet)
    on_disk = json.loads((out / "results.json").read_text())
    assert on_disk["done"] is False and on_disk["complete"] is False
    assert on_disk["recording"] is None and "No space left" in on_disk["error"]
    assert on_disk["observed"] == 2  # the session's trials are kept
