"""The shared results writer: atomic files, partial markers, resume without duplicates."""

import json
import os

import pytest

from reach_drake.results import (
    ResultsRun,
    UserError,
    atomic_write_json,
    check_writable_file,
    finish_json,
    resume_json,
    prepare_out_dir,
)


def test_rows_are_durable_and_resume_skips_them(tmp_path):
    run = ResultsRun(tmp_path / "o", command="t", config={"seed": 1})
    run.add("a", {"x": 1.0})
    run.add("b", {"x": float("nan")})
    run.write({"mean": 1.0}, complete=False, total=3)
    data = json.loads((tmp_path / "o" / "results.json").read_text())
    assert data["complete"] is False and data["progress"] == {"done": 2, "total": 3}
    again = ResultsRun(tmp_path / "o", command="t", config={"seed": 1}, resume=True)
    assert again.resumed == 2 and again.done("a") and not again.done("c")
    assert again.get("b") == {"x": None}
    with pytest.raises(ValueError, match="already recorded"):
        again.add("a", {"x": 2.0})
    again.add("c", {"x": 3.0})
    assert list(ResultsRun(tmp_path / "o", command="t", config={"seed": 1}, resume="auto").rows) == ["a", "b", "c"]


def test_torn_last_line_is_dropped(tmp_path):
    run = ResultsRun(tmp_path, command="t", config={})
    run.add("a", {"x": 1})
    with open(run.rows_path, "a") as fh:
        fh.write('{"key": "b", "row": {"x"')  # killed mid-write
    again = ResultsRun(tmp_path, command="t", config={}, resume=True)
    assert list(again.rows) == ["a"]
    again.add("b", {"x": 2})
    assert list(ResultsRun(tmp_path, command="t", config={}, resume=True).rows) == ["a", "b"]


def test_resume_refuses_another_configuration(tmp_path):
    ResultsRun(tmp_path, command="t", config={"seed": 1}).add("a", {})
    with pytest.raises(UserError, match="another configuration"):
        ResultsRun(tmp_path, command="t", config={"seed": 2}, resume=True)
    # auto starts afresh instead; never always does
    assert ResultsRun(tmp_path, command="t", config={"seed": 2}, resume="auto").rows == {}


def test_out_checks_name_the_path(tmp_path):
    f = tmp_path / "file"
    f.write_text("x")
    with pytest.raises(UserError, match=str(f)):
        prepare_out_dir(f)
    with pytest.raises(UserError, match="is a folder"):
        check_writable_file(tmp_path)
    if os.geteuid() != 0:  # root writes anywhere
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o500)
        with pytest.raises(UserError, match=str(ro)):
            prepare_out_dir(ro / "sub")


def test_atomic_json_leaves_no_temporaries(tmp_path):
    atomic_write_json(tmp_path / "r.json", {"a": float("inf"), "b": [1, 2]})
    assert json.loads((tmp_path / "r.json").read_text()) == {"a": None, "b": [1, 2]}
    assert [p.name for p in tmp_path.iterdir()] == ["r.json"]


def test_atomic_files_get_the_mode_open_would_give(tmp_path):
    path = atomic_write_json(tmp_path / "r.json", {})
    mask = os.umask(0)
    os.umask(mask)
    assert path.stat().st_mode & 0o777 == 0o666 & ~mask


def test_finish_json_marks_complete_with_the_wall_time_and_writes_once_more(tmp_path, capsys):
    import time

    out = {"rows": [1], "complete": False}
    atomic_write_json(tmp_path / "r.json", out)  # the partial file a killed run leaves
    finish_json(tmp_path / "r.json", out, time.time() - 2.0)
    data = json.loads((tmp_path / "r.json").read_text())
    assert data["complete"] is True and data["rows"] == [1] and 2.0 <= data["wall_s"] < 60
    assert f"wrote {tmp_path / 'r.json'}" in capsys.readouterr().out
    quiet = {"complete": False}
    finish_json(None, quiet, time.time())  # no file: only the fields
    assert quiet["complete"] is True and "wall_s" in quiet and capsys.readouterr().out == ""


def test_resume_json_takes_only_a_run_of_the_same_settings(tmp_path):
    f = tmp_path / "r.json"
    assert resume_json(f, {"seeds": 5}) is None  # nothing to resume
    atomic_write_json(f, {"settings": {"seeds": 5, "gamma": 0.05}, "users": [{"name": "a"}], "complete": False})
    assert resume_json(f, {"gamma": 0.05, "seeds": 5})["users"] == [{"name": "a"}]
    with pytest.raises(UserError, match=r"written with seeds = 5, not 2"):
        resume_json(f, {"gamma": 0.05, "seeds": 2})
    atomic_write_json(f, {"users": []})
    with pytest.raises(UserError, match="no \"settings\" recorded"):
        resume_json(f, {"seeds": 5})
    f.write_text("{torn")
    with pytest.raises(UserError, match="cannot resume"):
        resume_json(f, {"seeds": 5})


def test_atomic_write_figure_writes_the_suffix_format_and_leaves_no_temporary(tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from reach_drake.results import atomic_write_figure

    fig, ax = plt.subplots()
    ax.plot([0, 1], [1, 0])
    png, svg = tmp_path / "f.png", tmp_path / "f.svg"
    assert atomic_write_figure(png, fig, dpi=50) == png
    atomic_write_figure(svg, fig)
    plt.close(fig)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert b"<svg" in svg.read_bytes()[:2000]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f.png", "f.svg"]
