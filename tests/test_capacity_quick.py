"""End-to-end smoke run of ``reach-drake study capacity --quick``."""

import json
import shutil

import pytest

from reach_drake.cli import main


def test_quick_capacity_study(data_dir, tmp_path):
    out = tmp_path / "capacity"
    assert main(["study", "capacity", "--data-dir", str(data_dir), "--out", str(out), "--quick"]) == 0
    results = json.loads((out / "results.json").read_text())
    names = sorted(p.stem for p in data_dir.glob("*.mat"))
    assert sorted(results["envelopes"]) == names
    assert results["failed"] == {}
    for entry in list(results["envelopes"].values()) + [results["mean"]]:
        assert set(entry) == {"both", "subtractive"}
        for variant in ("both", "subtractive"):
            assert set(entry[variant]) == {"0", "2"}
            assert all(0.0 <= v <= 1.0 for v in entry[variant].values())
        # box only is the same structure for both variants; primitives help
        assert entry["both"]["0"] == entry["subtractive"]["0"]
        assert entry["both"]["2"] > entry["both"]["0"]
    means = results["mean"]["both"]
    expected = sum(e["both"]["2"] for e in results["envelopes"].values()) / len(names)
    assert means["2"] == pytest.approx(expected)
    assert results["settings"]["negative_per_pair"]["both"] == {"0": 0, "2": 1}
    csv_lines = (out / "capacity.csv").read_text().splitlines()
    assert csv_lines[0] == "envelope,variant,per_pair,negative_per_pair,iou"
    assert len(csv_lines) == 1 + (len(names) + 1) * 2 * 2
    assert (out / "capacity.png").stat().st_size > 1000


def test_missing_data_dir_is_a_clear_error(tmp_path, capsys):
    code = main(["study", "capacity", "--data-dir", str(tmp_path / "nowhere"),
                 "--out", str(tmp_path / "out"), "--quick"])
    assert code == 2
    assert "nowhere" in capsys.readouterr().err


def test_a_bad_file_is_recorded_and_the_study_goes_on(data_dir, tmp_path):
    folder = tmp_path / "data"
    folder.mkdir()
    good = "ROM_Subject1_impairedR_Active"
    shutil.copy(data_dir / f"{good}.mat", folder)
    (folder / "ROM_Subject5_healthyR_Active.mat").write_text("not a MATLAB file")
    out = tmp_path / "out"
    code = main(["study", "capacity", "--data-dir", str(folder), "--out", str(out), "--quick",
                 "--max-per-pair", "0"])
    assert code == 0
    results = json.loads((out / "results.json").read_text())
    assert list(results["envelopes"]) == [good]
    assert "not a readable MATLAB" in results["failed"]["ROM_Subject5_healthyR_Active"]["envelope"]
    assert set(results["mean"]["both"]) == {"0"}
