"""Interrupted runs (issue 11, item 6): a killed ``study capacity --quick`` leaves results
marked partial, ``--resume`` finishes it without losing or duplicating rows, and the
final results equal an uninterrupted run's; Ctrl-C ends with one line."""

import json
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from reach_drake.cli import main

# the two smallest recordings keep the three runs short
FILES = ("ROM_Subject1_healthyL_Active.mat", "ROM_Subject1_impairedR_Active.mat")


def _cli(*args) -> list[str]:
    return [sys.executable, "-m", "reach_drake.cli", *map(str, args)]


def _row_lines(out: Path) -> list[dict]:
    path = out / "rows.jsonl"
    if not path.exists():
        return []
    lines = []
    for line in path.read_text().splitlines():
        try:
            lines.append(json.loads(line))
        except json.JSONDecodeError:
            break
    return [x for x in lines if "key" in x]


def _comparable(results: dict) -> dict:
    """Everything but wall times and progress counters."""
    fits = [{k: v for k, v in f.items() if k != "wall_time_s"} for f in results["fits"]]
    keep = ("envelopes", "mean", "failed", "envelope_info", "settings")
    return {**{k: results[k] for k in keep}, "fits": fits}


def test_killed_capacity_run_is_partial_and_resumes_to_the_same_results(data_dir, tmp_path, wait_until):
    data = tmp_path / "data"
    data.mkdir()
    for name in FILES:
        shutil.copy(data_dir / name, data)
    common = ["study", "capacity", "--quick", "--data-dir", data]
    out = tmp_path / "killed"

    # 1. SIGKILL right after the first envelope is recorded: its row, then results.json
    # (the writer's order; a kill between the two left results.json one row behind, and
    # the progress assertion below failed once on a loaded machine)
    def first_row_recorded():
        try:
            return len(_row_lines(out)) >= 1 and json.loads(
                (out / "results.json").read_text())["progress"]["done"] >= 1
        except (FileNotFoundError, json.JSONDecodeError, KeyError):
            return False

    proc = subprocess.Popen(_cli(*common, "--out", out), stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    wait_until(proc, first_row_recorded, "first row in rows.jsonl and results.json")
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    partial = json.loads((out / "results.json").read_text())
    assert partial["complete"] is False
    assert partial["progress"]["done"] == 1 and partial["progress"]["total"] == 2
    assert len(partial["envelopes"]) == 1

    # 2. resume, and Ctrl-C it while it fits the second envelope: one line, exit 130
    err_path = tmp_path / "stderr.txt"
    with open(err_path, "w") as err:
        # a shell's background job starts with SIGINT ignored, and Python then installs no
        # KeyboardInterrupt handler: give the child the default disposition, as a terminal would
        proc = subprocess.Popen(_cli(*common, "--out", out, "--resume"),
                                stdout=subprocess.DEVNULL, stderr=err,
                                preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
        wait_until(proc, lambda: "resuming: 1 of 2" in err_path.read_text()
              and "k=0" in err_path.read_text(), "resume message and first fit")
        proc.send_signal(signal.SIGINT)
        code = proc.wait(timeout=60)
    stderr = err_path.read_text()
    # 130 from cli.main; CPython itself re-raises SIGINT at exit (-2) when the interrupt
    # landed inside C++ code that runs Python through PyRun_String (pybind11 imports)
    assert code in (130, -signal.SIGINT), stderr
    assert "Traceback" not in stderr and "KeyboardInterrupt" not in stderr
    assert stderr.rstrip().splitlines()[-1] == "reach-drake study capacity: interrupted"
    assert len(_row_lines(out)) == 1
    assert json.loads((out / "results.json").read_text())["complete"] is False

    # a resume with other settings is refused (rows of two configurations never mix)
    assert main([*map(str, common), "--out", str(out), "--resume", "--seed", "1"]) == 2

    # 3. resume to the end, then an uninterrupted run with the same seed
    assert main([*map(str, common), "--out", str(out), "--resume"]) == 0
    resumed = json.loads((out / "results.json").read_text())
    assert resumed["complete"] is True and resumed["progress"]["done"] == 2
    assert [r["key"] for r in _row_lines(out)] == [Path(f).stem for f in FILES]  # no duplicate
    fresh_out = tmp_path / "fresh"
    assert main([*map(str, common), "--out", str(fresh_out)]) == 0
    fresh = json.loads((fresh_out / "results.json").read_text())
    assert fresh["complete"] is True and fresh["progress"]["resumed"] == 0
    assert resumed["progress"]["resumed"] == 1
    assert _comparable(resumed) == _comparable(fresh)
    assert (out / "capacity.csv").read_text() == (fresh_out / "capacity.csv").read_text()


def test_interrupted_representation_study_resumes_to_the_same_results(tmp_path, monkeypatch):
    from reach_drake.studies import representation as rep

    args = ["study", "representation", "--quick", "--no-progress", "--users", "20",
            "--held-out", "6", "--epochs", "1", "--pairs", "10", "--train-eval", "5",
            "--methods", "no_reg,ours"]
    out = tmp_path / "interrupted"
    real = rep._parametric

    def interrupt_ours(geometric, *a, **k):
        if geometric:  # Ours: Ctrl-C while it trains
            raise KeyboardInterrupt
        return real(geometric, *a, **k)

    monkeypatch.setattr(rep, "_parametric", interrupt_ours)
    assert main([*args, "--out", str(out)]) == 130
    partial = json.loads((out / "results.json").read_text())
    assert partial["complete"] is False and partial["status"] == "running"
    assert partial["progress"] == {"done": 1, "total": 2, "unit": "methods", "resumed": 0}
    assert "no_reg" in partial and "ours" not in partial
    monkeypatch.setattr(rep, "_parametric", real)
    assert main([*args, "--out", str(out), "--resume"]) == 0
    # uninterrupted Ours in a fresh process state: same numbers (each method seeds itself)
    fresh_out = tmp_path / "fresh"
    assert main([*args[:-1], "ours", "--out", str(fresh_out)]) == 0
    resumed, fresh = (json.loads((o / "results.json").read_text()) for o in (out, fresh_out))
    assert resumed["complete"] is True and resumed["progress"]["resumed"] == 1
    assert [r["key"] for r in _row_lines(out)] == ["no_reg", "ours"]
    assert resumed["no_reg"] == partial["no_reg"]
    for key in ("ours",):
        for metric in ("iou", "islands", "rho", "train_rho", "train_iou"):
            assert resumed[key][metric] == fresh[key][metric], (key, metric)


def test_interrupted_references_run_resumes_without_refitting(data_dir, tmp_path, monkeypatch):
    """The bookkeeping of ``references --resume`` (the real fits take ~30 s an arm, so
    the SVM and the compositional fit are replaced by cheap deterministic stand-ins)."""
    from types import SimpleNamespace

    import numpy as np

    import reach_drake.envelopes as envelopes
    import reach_drake.fit as fit
    from reach_drake.population import generate
    from reach_drake.references import load_references, parts_folder

    bank = generate(4, seed=0).params
    calls = []

    def fake_envelope(q, seed=0, name=""):
        return SimpleNamespace(occupancy=lambda n: q)

    def fake_fit(q, k, neg, seed=0, settings=None):
        calls.append(q.shape[0])
        if interrupt_at is not None and len(calls) == interrupt_at:
            raise KeyboardInterrupt
        return SimpleNamespace(params=bank[q.shape[0] % 4], iou=float(np.abs(q).mean()))

    monkeypatch.setattr(envelopes, "fit_envelope", fake_envelope)
    monkeypatch.setattr(fit, "fit_occupancy", fake_fit)
    out = tmp_path / "refs.npz"
    interrupt_at = 3
    assert main(["references", "--data-dir", str(data_dir), "--out", str(out)]) == 130
    assert not out.exists()
    partial = json.loads((parts_folder(out) / "results.json").read_text())
    assert partial["complete"] is False and partial["progress"]["done"] == 2
    assert partial["progress"]["total"] == 8  # four arms, each read by name and converted
    interrupt_at, calls[:] = None, []
    assert main(["references", "--data-dir", str(data_dir), "--out", str(out), "--resume"]) == 0
    assert len(calls) == 6  # only the six fits not made before
    assert not parts_folder(out).exists()
    fresh = tmp_path / "fresh.npz"
    assert main(["references", "--data-dir", str(data_dir), "--out", str(fresh)]) == 0
    a, b = load_references(out), load_references(fresh)
    stems = sorted(p.stem for p in data_dir.glob("*.mat"))
    assert [r.name for r in a] == [r.name for r in b] == stems + [f"{n}:toolbox" for n in stems]
    # --reuse takes the fits of the same frames, name and reading from a file: only the
    # converted readings are fitted when the by-name ones are there
    calls[:] = []
    by_name = tmp_path / "by_name.npz"
    assert main(["references", "--data-dir", str(data_dir), "--out", str(by_name), "--readings", "by_name"]) == 0
    assert len(calls) == 4 and [r.name for r in load_references(by_name)] == stems
    calls[:] = []
    both = tmp_path / "both.npz"
    assert main(["references", "--data-dir", str(data_dir), "--out", str(both), "--reuse", str(by_name)]) == 0
    assert len(calls) == 4 and [r.fit_iou for r in load_references(both)] == [r.fit_iou for r in b]
    assert main(["references", "--data-dir", str(data_dir), "--out", str(both), "--readings", "by_name,sideways"]) == 2
    assert [r.fit_iou for r in a] == [r.fit_iou for r in b]
    for ra, rb in zip(a, b):
        for key in ("lower", "upper", "centers", "scales", "rotations", "amplitudes", "pairs"):
            np.testing.assert_array_equal(getattr(ra.params, key), getattr(rb.params, key))
