"""studies/compare_diagram_gap.py pairs sessions by key and reports B - A per cell."""

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "studies"))
import compare_diagram_gap as cdg  # noqa: E402


def _row(v5, v20):
    return {"curve": {"5": v5, "20": v20}}


def test_sessions_pair_by_key_and_the_difference_is_b_minus_a():
    a = {"grid/membership/latent/ROM_Subject0_healthyR_Active/r0/s0": _row(0.1, 0.5),
         "grid/membership/latent/ROM_Subject1_healthyL_Active/r0/s0": _row(0.2, 0.4),
         "grid/membership/latent/ROM_Subject1_impairedR_Active/r0/s0": _row(0.3, 0.3),  # only in a
         "uniform/likelihood/references/ROM_Subject0_healthyR_Active/r0/s1": _row(0.0, 0.2)}
    b = {"grid/membership/latent/ROM_Subject0_healthyR_Active/r0/s0": _row(0.1, 0.6),
         "grid/membership/latent/ROM_Subject1_healthyL_Active/r0/s0": _row(0.2, 0.3),
         "uniform/likelihood/references/ROM_Subject0_healthyR_Active/r0/s1": _row(0.0, 0.2)}
    res = cdg.compare(a, b)
    g = res["grid/membership/latent"]
    assert g["sessions"] == 2
    assert g["20"]["a"] == pytest.approx(0.45) and g["20"]["b"] == pytest.approx(0.45)
    assert g["20"]["diff"] == pytest.approx(0.0)
    assert g["20"]["ci95_sessions"][0] == pytest.approx(-0.1) and g["20"]["ci95_sessions"][1] == pytest.approx(0.1)
    assert (g["better"], g["worse"]) == (1, 1)
    u = res["uniform/likelihood/references"]
    assert u["20"]["diff"] == 0.0 and (u["better"], u["worse"]) == (0, 0)
    assert cdg._subject("ROM_Subject1_healthyL_Active") == "Subject1"
