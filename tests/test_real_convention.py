"""studies/real_convention.py: the package chain's elevation on postures with known answers,
and the diagnosis run end to end on the shared recordings."""

import json
import runpy
from pathlib import Path

import numpy as np
import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "studies" / "real_convention.py"


def test_elevation_through_the_package_chain():
    elevation = runpy.run_path(str(SCRIPT))["elevation_deg"]
    q = np.deg2rad([[0, 0, 30, 10],  # hanging (rotation and elbow do not matter)
                    [90, 0, 0, 0],  # abducted to horizontal
                    [0, 90, 0, 0],  # flexed to horizontal
                    [0, 170, 0, 0],  # overhead through flexion
                    [140, 120, 0, 0]])  # cos(140) cos(120) = 0.383: forward and low, 67.5 deg
    assert elevation(q) == pytest.approx([0.0, 90.0, 90.0, 170.0, 67.5], abs=0.1)


def test_diagnosis_on_the_shared_recordings(data_dir, tmp_path):
    out, png = tmp_path / "rc.json", tmp_path / "rc.png"
    assert runpy.run_path(str(SCRIPT))["main"]([str(data_dir), "--users", "60", "--out", str(out),
                                                "--plot", str(png)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    r = json.loads(out.read_text())
    assert r["settings"] == {"users": 60, "seed": 11}
    assert len(r["real"]) == 4
    for row in r["real"].values():
        e = row["frame_elevation_deg_min_p1_p50_p99_max"]
        assert e == sorted(e) and 0.0 <= e[0] and e[-1] <= 180.0
        assert 0.0 <= row["frame_abduction_below_0_fraction"] <= 1.0
        assert 0.0 < row["envelope_min_elevation_deg"] <= row["envelope_max_elevation_deg"] <= 180.0
    g = r["generated"]
    assert g["normal"]["users"] + g["impaired"]["users"] == 60
    # the generator's healthy shoulders rise as Haering's union of adults (162-175 deg)
    assert g["normal"]["envelope_max_elevation_deg_p5_p50_p95"][1] > 150.0
    for label in ("normal", "impaired"):
        assert 0.0 <= g[label]["no_cell_below_15_deg_fraction"] <= 1.0


def test_a_group_without_users_is_reported_not_a_crash(data_dir, tmp_path):
    # one generated user (seed 11: a normal one): the impaired group is empty
    out, png = tmp_path / "rc.json", tmp_path / "rc.png"
    assert runpy.run_path(str(SCRIPT))["main"]([str(data_dir), "--users", "1", "--out", str(out),
                                                "--plot", str(png)]) == 0
    g = json.loads(out.read_text())["generated"]
    assert g["impaired"] == {"users": 0, "nonempty": 0}
    assert g["normal"]["users"] == 1 and png.stat().st_size > 0
