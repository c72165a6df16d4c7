"""Print the README's Fig. 5 table from a ``reach-drake bench active`` results.json.

    .venv/bin/python studies/active_table.py out/active/results.json [--at 0,10,20,50,100] [--paired-at 20] [--methods A,B]

One row per setting and method: mean IoU [95% CI] at each query count (an oracle, the
best bank member, only at 0: it asks nothing), users done, and the paired 95% CI of
(method - ours) at ``--paired-at`` queries.
"""
import argparse
import json
import sys


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("results")
    ap.add_argument("--at", default="0,10,20,50,100", help="query counts (default: %(default)s)")
    ap.add_argument("--paired-at", type=int, default=20, help="default: %(default)s")
    ap.add_argument("--methods", default="", help="comma list: only these methods' rows (default: every method)")
    a = ap.parse_args(argv)
    only = {m for m in a.methods.split(",") if m}
    d = json.load(open(a.results))
    qs = d["queries"]
    at = [int(x) for x in a.at.split(",") if int(x) in qs]
    head = "| setting: method (users) | " + " | ".join(f"@{q}" for q in at) + f" | paired CI of (method - ours) @{a.paired_at} |"
    print(head)
    print("|" + "---|" * (len(at) + 2))
    settings = [k for k in ("in_distribution", "out_of_distribution", "real", "real_misspecified") if k in d]
    for setting in settings:
        for method, curve in d.get(setting, {}).items():
            if only and method not in only:
                continue
            ci = d.get("ci95", {}).get(setting, {}).get(method)
            n = d.get("users_done", {}).get(setting, {}).get(method, "?")
            cells = []
            for q in at:
                i = qs.index(q)
                if i >= len(curve) or curve[i] is None or (method.startswith("oracle") and q > 0):
                    cells.append("")
                    continue
                lo, hi = ci[i] if ci and i < len(ci) and ci[i] else (float("nan"), float("nan"))
                cells.append(f"{curve[i]:.3f} [{lo:.2f}, {hi:.2f}]")
            diff = d.get("ci95_diff_vs_ours", {}).get(setting, {}).get(method)
            j = qs.index(a.paired_at) if a.paired_at in qs else None
            pd = f"[{diff[j][0]:+.2f}, {diff[j][1]:+.2f}]" if diff and j is not None and j < len(diff) and diff[j] else ""
            print(f"| {setting}: {method} ({n}) | " + " | ".join(cells) + f" | {pd} |")
    if not d.get("complete", True):
        print(f"\n(incomplete run: progress {d.get('progress')})", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
