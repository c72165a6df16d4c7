"""Merge the rows of several ``bench active`` runs of one configuration into one folder.

Used when one run was split into processes by ``--settings`` / ``--methods`` (the
configuration hash does not depend on them): every source folder's ``rows.jsonl`` is read,
a key present in two sources must carry the same curve and outcomes (rows depend only on
their key), and the union is written to ``DEST/rows.jsonl`` under the first source's
header. ``DEST/results.json`` is then rebuilt from the rows (means, paired CIs, costs) with
``"complete"`` true only when every (setting, method, user) of the default protocol is
present (the default run's methods and every experiment with rows), and ``active.png`` is drawn. ``reach-drake bench active --resume --out DEST``
afterwards computes whatever is missing.

    python studies/merge_active_rows.py DEST SRC [SRC ...]
"""

import json
import sys
from pathlib import Path

from reach_drake.results import ResultsRun
from reach_drake.studies import bench_active as ba


def main(dest, *sources):
    header, rows = None, {}
    for src in sources:
        lines = (Path(src) / "rows.jsonl").read_text().splitlines()
        h = json.loads(lines[0])
        header = header or h
        diff = sorted(k for k in h["config"] if h["config"][k] != header["config"].get(k))
        src_rows = [json.loads(l) for l in lines[1:] if l.strip().endswith("}")]
        uses_refs = any("references" in o["key"] for o in src_rows)
        # a run without the reference methods recorded no references file (before the hash
        # was made independent of --methods); its rows do not depend on it
        if diff and not (diff == ["references"] and h["config"]["references"] is None and not uses_refs):
            raise SystemExit(f"{src}: another configuration (differs in {diff})")
        for line in lines[1:]:
            try:
                obj = json.loads(line)
            except json.JSONDecodeError:
                break  # a torn last line
            k, r = obj["key"], obj["row"]
            if k in rows:
                a, b = rows[k], r
                if a.get("curve") != b.get("curve") or a.get("outcomes") != b.get("outcomes"):
                    raise SystemExit(f"{src}: row {k} differs from an earlier source's")
                continue
            rows[k] = r
    cfg = header["config"]
    dest = Path(dest)
    dest.mkdir(parents=True, exist_ok=True)
    lines = [json.dumps(header)] + [json.dumps({"key": k, "row": r}) for k, r in rows.items()]
    (dest / "rows.jsonl").write_text("\n".join(lines) + "\n")
    rr = ResultsRun(dest, command="bench active", config=cfg, resume="always")
    # the default run's methods, and any experiment that has rows (--methods ran it)
    present = {r["method"] for r in rr.rows.values() if r}
    settings = ba.SETTINGS
    methods = [m for m in ba.METHODS if m in ba.DEFAULT_METHODS or m in present]
    res = {"queries": cfg["counts"], "settings": {"config": cfg, "merged_from": [str(s) for s in sources]}}
    res.update(ba.summarize(rr.rows, settings, methods, cfg["users"], cfg["seed"]))
    n_real = cfg["users"] if cfg.get("quick") else ba.real_user_count(cfg["users"], len(cfg.get("data") or []))
    total = len(methods) * sum(n_real if s in ba.REAL_SETTINGS else cfg["users"] for s in settings)
    rr.write(res, complete=len(rr.rows) == total, done=len(rr.rows), total=total)
    ba._plot(res, [s for s in settings if s in res], dest / "active.png")
    print(f"{len(rows)} of {total} rows -> {dest}")


if __name__ == "__main__":
    main(*sys.argv[1:])
