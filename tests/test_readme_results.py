"""The README's Fig. 5 table is the committed run's: every row that
``studies/active_table.py studies/results/active.json`` prints is in the README, so the
table cannot drift from the results file it names (it had: the references' rows stayed at
level 0 after the level shift became the default)."""

import contextlib
import importlib.util
import io
import json
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "studies" / "results" / "active.json"


def _active_table():
    spec = importlib.util.spec_from_file_location("active_table", ROOT / "studies" / "active_table.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_fig5_table_in_readme_is_the_committed_run():
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert _active_table().main([str(RESULTS)]) == 0
    rows = [r for r in out.getvalue().splitlines() if r.startswith("| ") and not r.startswith("| setting:")]
    results = json.loads(RESULTS.read_text())
    methods = {m for s in ("in_distribution", "out_of_distribution", "real", "real_misspecified")
               for m in results.get(s, {})}
    assert "calibrate" in methods and len(rows) == 4 * len(methods)  # every setting x method
    readme = (ROOT / "README.md").read_text()
    missing = [r for r in rows if r not in readme]
    assert not missing, f"{len(missing)} rows of active.json's table are not in the README, e.g. {missing[0]}"


def test_committed_run_is_complete_at_the_default_reference_level():
    results = json.loads(RESULTS.read_text())
    assert results["complete"] and results["progress"]["done"] == results["progress"]["total"]
    config = results["settings"]["config"]
    from reach_drake.references import DEFAULT_LEVEL_DEG

    assert config.get("reference_level_deg", 0) == DEFAULT_LEVEL_DEG
