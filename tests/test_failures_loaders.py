"""Loader checks: every bad input file or folder raises a UserError naming it (issue 11,
items 3 and 8), before any expensive work."""

import numpy as np
import pytest
import scipy.io

from reach_drake.envelopes import check_data_dir, load_learning_rom, read_learning_rom_dir
from reach_drake.results import InputFileError, MissingInputError, UserError

NAME = "ROM_Subject0_healthyR_Active"


def _mat(folder, name, matrix):
    path = folder / f"{name}.mat"
    scipy.io.savemat(path, {name: matrix})
    return path


def test_check_data_dir_names_the_folder(tmp_path):
    with pytest.raises(MissingInputError, match=str(tmp_path / "absent")):
        check_data_dir(tmp_path / "absent")
    with pytest.raises(InputFileError, match=rf"--data-dir {tmp_path}: no \.mat files"):
        check_data_dir(tmp_path)
    f = tmp_path / "f.txt"
    f.write_text("x")
    with pytest.raises(InputFileError, match="is a file"):
        check_data_dir(f, option="--real-dir")
    good = _mat(tmp_path, NAME, np.ones((20, 7)))
    assert check_data_dir(tmp_path, validate=True) == [good]


@pytest.mark.parametrize("kind", ["three_columns", "all_nan", "text"])
def test_bad_mat_files_are_user_errors_naming_the_file(tmp_path, kind):
    _mat(tmp_path, "ROM_Subject1_healthyL_Active", np.ones((20, 7)))
    bad = tmp_path / f"{NAME}.mat"
    if kind == "three_columns":
        scipy.io.savemat(bad, {NAME: np.ones((20, 3))})
        message = "3 columns; expected 7"
    elif kind == "all_nan":
        scipy.io.savemat(bad, {NAME: np.full((20, 7), np.nan)})
        message = "all 20 frames are NaN"
    else:
        bad.write_text("just some text\n")
        message = "not a readable MATLAB"
    with pytest.raises(UserError, match=message) as err:
        load_learning_rom(bad)
    assert str(bad) in str(err.value) and "\n" not in str(err.value)
    assert isinstance(err.value, ValueError)  # library callers catching ValueError still do
    # the folder check finds it up front, without validate it only lists the files
    assert len(check_data_dir(tmp_path)) == 2
    with pytest.raises(InputFileError, match=str(bad)):
        check_data_dir(tmp_path, validate=True)
    # a study's reading of the folder leaves the bad file out, with its error
    recs, skipped = read_learning_rom_dir(tmp_path)
    assert [r.name for r in recs] == ["ROM_Subject1_healthyL_Active"]
    assert list(skipped) == [NAME] and str(bad) in skipped[NAME] and message.split(";")[0] in skipped[NAME]


def test_a_folder_of_only_bad_files_is_one_error_naming_them(tmp_path):
    (tmp_path / f"{NAME}.mat").write_text("text\n")
    scipy.io.savemat(tmp_path / "ROM_P07_impairedL_Active.mat", {"ROM_P07_impairedL_Active": np.ones((9, 8))})
    with pytest.raises(InputFileError) as err:
        read_learning_rom_dir(tmp_path, option="--real-dir")
    msg = str(err.value)
    assert msg.startswith(f"--real-dir {tmp_path}: no readable recording (") and "\n" not in msg
    assert f"{NAME}.mat: not a readable MATLAB" in msg and "8 columns; expected 7" in msg


def test_train_checkpoint_save_is_atomic(tmp_path):
    from pathlib import Path

    from reach_drake.latent.train import save_checkpoint

    class Model:
        def __init__(self, text, fail=False):
            self.text, self.fail = text, fail

        def save(self, path):
            path = Path(path)
            path.write_text(self.text)
            if self.fail:  # e.g. the disk filled up before the .json
                raise OSError(28, "No space left on device")
            path.with_suffix(".json").write_text(self.text)
            return path

    out = tmp_path / "model.pt"
    assert save_checkpoint(Model("one"), out) == out
    with pytest.raises(OSError):
        save_checkpoint(Model("two", fail=True), out)
    assert out.read_text() == "one" and out.with_suffix(".json").read_text() == "one"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["model.json", "model.pt"]
