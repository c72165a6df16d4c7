"""Bad inputs and outputs on the command line (issue 11, items 4 and 8): each command,
run as a user would in a subprocess, exits with status 2 and one line
``reach-drake CMD: error: ...`` naming the bad value or file -- no traceback, and no work
done first. Tests run as root, where chmod does not stop writes, so the unwritable
paths are under /proc or below a file."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from reach_drake.references import load_references, output_file
from reach_drake.results import InputFileError, UserError

UNWRITABLE = "/proc/reach_drake_test"  # not creatable even by root


def _run(*args, cwd=None) -> tuple[int, str]:
    proc = subprocess.run([sys.executable, "-m", "reach_drake.cli", *map(str, args)],
                          capture_output=True, text=True, timeout=300, cwd=cwd)
    return proc.returncode, proc.stderr


def _one_line_error(code: int, stderr: str, command: str, *names) -> str:
    assert "Traceback" not in stderr, stderr
    # Drake's own log lines (e.g. a deprecation warning while the Diagram is built) aside
    lines = [x for x in stderr.splitlines() if x.strip() and not x.startswith("WARNING:drake:")]
    assert len(lines) == 1, stderr
    assert code == 2, stderr
    assert lines[0].startswith(f"reach-drake {command}: error: "), lines[0]
    for name in names:
        assert str(name) in lines[0], (name, lines[0])
    return lines[0]


@pytest.fixture
def a_file(tmp_path) -> Path:
    f = tmp_path / "existing.txt"
    f.write_text("not a folder\n")
    return f


@pytest.fixture
def text_mat_dir(tmp_path) -> Path:
    d = tmp_path / "textmat"
    d.mkdir()
    (d / "ROM_Subject0_healthyR_Active.mat").write_text("a text file named .mat\n")
    return d


def test_study_capacity_bad_outputs_and_inputs(tmp_path, a_file, data_dir):
    _one_line_error(*_run("study", "capacity", "--quick", "--data-dir", data_dir, "--out", a_file),
                    "study capacity", a_file, "existing file")
    _one_line_error(*_run("study", "capacity", "--quick", "--data-dir", data_dir, "--out",
                          f"{UNWRITABLE}/out"), "study capacity", UNWRITABLE)
    _one_line_error(*_run("study", "capacity", "--quick", "--data-dir", a_file / "below", "--out",
                          tmp_path / "o"), "study capacity", a_file / "below")
    empty = tmp_path / "empty"
    empty.mkdir()
    msg = _one_line_error(*_run("study", "capacity", "--quick", "--data-dir", empty, "--out",
                                tmp_path / "o"), "study capacity", empty)
    assert "no .mat files" in msg
    # a resume of a run with other settings is refused, naming the log
    out = tmp_path / "r"
    (out).mkdir()
    (out / "rows.jsonl").write_text('{"header": true, "command": "study capacity", "config_hash": "x"}\n')
    _one_line_error(*_run("study", "capacity", "--quick", "--data-dir", data_dir, "--out", out,
                          "--resume"), "study capacity", out / "rows.jsonl", "another configuration")


def test_references_checks_outputs_and_inputs_before_fitting(tmp_path, a_file, text_mat_dir, data_dir):
    # no fitting starts (its progress bar would be on stderr: one line only is allowed)
    _one_line_error(*_run("references", "--data-dir", data_dir, "--out", f"{UNWRITABLE}/refs.npz"),
                    "references", f"{UNWRITABLE}/refs.npz", "cannot be written")
    _one_line_error(*_run("references", "--data-dir", data_dir, "--out", a_file / "refs.npz"),
                    "references", a_file / "refs.npz")
    _one_line_error(*_run("references", "--data-dir", data_dir, "--out", tmp_path / "refs.txt"),
                    "references", tmp_path / "refs.txt", ".npz")
    _one_line_error(*_run("references", "--data-dir", text_mat_dir, "--out", tmp_path / "r.npz"),
                    "references", text_mat_dir / "ROM_Subject0_healthyR_Active.mat",
                    "not a readable MATLAB")
    assert not (tmp_path / "r.npz").exists()


def test_references_out_rule(tmp_path):
    # an existing folder gets FOLDER/references.npz; an .npz name is written exactly
    assert output_file(tmp_path) == tmp_path / "references.npz"
    assert output_file(tmp_path / "sub" / "mine.npz") == tmp_path / "sub" / "mine.npz"
    assert not (tmp_path / "sub" / "mine.npz").exists()  # the probe is removed again
    with pytest.raises(UserError, match="ending in .npz"):
        output_file(tmp_path / "mine")


def test_references_file_with_object_arrays_names_the_file(tmp_path):
    bad = tmp_path / "pickled.npz"
    np.savez(bad, meta=np.array([{"version": "1.0"}], dtype=object))
    with pytest.raises(InputFileError, match=f"{bad}.*allow_pickle=False"):
        load_references(bad)
    text = tmp_path / "text.npz"
    text.write_text("not a zip")
    with pytest.raises(InputFileError, match=str(text)):
        load_references(text)


def test_calibrate_bad_outputs_and_inputs(tmp_path, a_file):
    _one_line_error(*_run("calibrate", "--out", a_file), "calibrate", a_file, "existing file")
    out = tmp_path / "c"
    _one_line_error(*_run("calibrate", "--out", out, "--record", f"{UNWRITABLE}/s.html"),
                    "calibrate", f"{UNWRITABLE}/s.html", "--record")
    assert not (out / "results.json").exists()  # refused before the session
    bad_model = tmp_path / "model.pt"
    bad_model.write_text("not a checkpoint")
    _one_line_error(*_run("calibrate", "--out", out, "--model", bad_model, "--queries", "1"),
                    "calibrate", bad_model)


@pytest.mark.slow  # builds the Diagram and loads the shipped model first (~20 s)
def test_calibrate_bad_references_file_names_it(tmp_path):
    bad = tmp_path / "refs.npz"
    np.savez(bad, meta=np.array([None], dtype=object))
    scenario = tmp_path / "s.yaml"
    scenario.write_text(f"references: {{enabled: true, file: {bad}}}\n")
    _one_line_error(*_run("calibrate", "--scenario", scenario, "--queries", "1",
                          "--out", tmp_path / "c", "--no-progress"),
                    "calibrate", bad, "allow_pickle")


def test_train_representation_and_bench_field_outputs(tmp_path, a_file):
    _one_line_error(*_run("train", "--quick", "--out", f"{UNWRITABLE}/m.pt"), "train",
                    f"{UNWRITABLE}/m.pt")
    _one_line_error(*_run("train", "--quick", "--out", tmp_path), "train", tmp_path, "is a folder")
    _one_line_error(*_run("study", "representation", "--quick", "--out", a_file),
                    "study representation", a_file)
    _one_line_error(*_run("study", "representation", "--quick", "--out", tmp_path / "x",
                          "--users", "1"), "study representation", "--users")
    _one_line_error(*_run("bench", "field", "--out", a_file), "bench field", a_file)
    bad_model = tmp_path / "m.pt"
    bad_model.write_text("text")
    _one_line_error(*_run("bench", "field", "--model", bad_model, "--n", "2", "--batch", "1"),
                    "bench field", bad_model)
