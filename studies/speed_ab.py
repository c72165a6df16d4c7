"""Paired speed comparison of two belief configurations, with a 95% CI of the rate ratio.

    .venv/bin/python studies/speed_ab.py --a lapse_mode=coin --b lapse_mode=miss \\
        [--base acquisition=bald,lapse=0.05] [--bank model_references] [--rounds 2] [--out OUT.json]

``bench speed`` times one configuration per run, and its wall-clock rate moves by 25% or
more between runs on a shared host, so two runs compared afterwards carry the host's drift
into the difference. Here both configurations run in one process on one bank (the pool's
tables are shared), session by session: each of ``--sessions`` participants (bench speed's
generated ground truths) is calibrated for ``--session`` cycles by A and by B, in the order
A B, then B A for the next participant (ABBA), and ``--rounds`` times over. The outcome of
cycle c of a session is ``u < sigmoid(f_true / gamma)`` with the same uniform u for both
configurations (common random numbers: the same participant and draws; the picks, and so
the work, may differ). Each configuration's rate is its cycles over its summed wall (and
CPU) time; the ratio B / A gets a percentile-bootstrap 95% interval, resampling
participants (their rounds together) so each resample keeps A and B paired.

``--a-belief FILE`` runs A with another version of ``reach_drake/belief.py`` (e.g. ``git show
REV:reach_drake/belief.py > /tmp/belief_rev.py``), so two versions of the engine are
compared in one process, paired the same way (each builds its own pool tables from the
same bank; B is the installed package's).

``--a`` / ``--b`` / ``--base`` take ``FIELD=VALUE`` comma lists of BeliefConfig fields
(``--base`` applies to both; numbers, true/false and strings are read as such). Banks:
``synthetic`` (bench speed's random fields, ``--n``), ``model`` (the shipped latent
model's 10,000 embeddings), ``model_references`` (plus the shipped references). The
timing covers pick + update, as bench speed's; the policy tree is built once per
configuration before the timing. ``--out`` is written atomically at the end (a few
minutes: no partial results).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np

BANKS = ("synthetic", "model", "model_references")


def parse_fields(text: str, option: str) -> dict:
    """``"a=1,b=x"`` -> {"a": 1, "b": "x"}, checked against BeliefConfig's fields."""
    from reach_drake.belief import BeliefConfig

    names = {f.name for f in dataclasses.fields(BeliefConfig)}
    out = {}
    for item in filter(None, (s.strip() for s in text.split(","))):
        key, sep, value = item.partition("=")
        if not sep or key not in names:
            raise SystemExit(f"{option}: {item!r} is not FIELD=VALUE with a BeliefConfig field "
                             f"({', '.join(sorted(names))})")
        low = value.lower()
        if low in ("true", "false"):
            out[key] = low == "true"
            continue
        try:
            out[key] = int(value)
        except ValueError:
            try:
                out[key] = float(value)
            except ValueError:
                out[key] = None if low == "none" else value
    return out


def bootstrap_ratio(ta: np.ndarray, tb: np.ndarray, seed: int, n_boot: int = 2000) -> tuple[float, float]:
    """95% percentile interval of sum(ta) / sum(tb) (A's time over B's: B's rate over
    A's for equal cycles), resampling the rows (participants) of the paired (k, r) times."""
    rng = np.random.default_rng([seed, 0xAB])
    idx = rng.integers(0, ta.shape[0], size=(n_boot, ta.shape[0]))
    ra = ta.sum(axis=1)[idx].sum(axis=1)
    rb = tb.sum(axis=1)[idx].sum(axis=1)
    lo, hi = np.percentile(ra / rb, [2.5, 97.5])
    return float(lo), float(hi)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--a", required=True, help="configuration A: FIELD=VALUE,... over --base")
    ap.add_argument("--b", required=True, help="configuration B: FIELD=VALUE,... over --base")
    ap.add_argument("--base", default="", help="fields both configurations take (default: BeliefConfig's)")
    ap.add_argument("--bank", default="model", choices=BANKS, help="default: %(default)s")
    ap.add_argument("--n", type=int, default=10_000, help="synthetic bank size (default: %(default)s)")
    ap.add_argument("--m", type=int, default=4096, help="candidates (default: %(default)s)")
    ap.add_argument("--sessions", type=int, default=10, help="participants (default: %(default)s)")
    ap.add_argument("--session", type=int, default=100, help="cycles per session (default: %(default)s)")
    ap.add_argument("--rounds", type=int, default=2, help="repetitions of every pair (default: %(default)s)")
    ap.add_argument("--seed", type=int, default=0, help="seed of pool, bank, participants, outcomes")
    ap.add_argument("--threads", type=int, default=1, help="BLAS threads (default: %(default)s)")
    ap.add_argument("--a-belief", type=Path, default=None, metavar="FILE",
                    help="run A with this version of reach_drake/belief.py (default: the installed one)")
    ap.add_argument("--out", type=Path, default=None, help="also write the results to this JSON file")
    a = ap.parse_args(argv)
    if a.a_belief is not None and not a.a_belief.is_file():
        ap.error(f"--a-belief {a.a_belief}: no such file")
    for name in ("n", "m", "sessions", "session", "rounds", "threads"):
        if getattr(a, name) < 1:
            ap.error(f"--{name} must be >= 1; got {getattr(a, name)}")

    from scipy.special import expit
    from threadpoolctl import threadpool_limits

    import reach_drake.belief as installed
    from reach_drake.results import atomic_write_json
    from reach_drake.studies import check_out_file
    from reach_drake.studies import bench_speed as bs

    modules = {"A": installed if a.a_belief is None else belief_module(a.a_belief), "B": installed}
    base = parse_fields(a.base, "--base")
    cfgs = {}
    for key, text in (("A", a.a), ("B", a.b)):
        try:
            cfgs[key] = modules[key].BeliefConfig(**{**base, **parse_fields(text, f"--{key.lower()}")})
        except (TypeError, ValueError) as e:
            raise SystemExit(f"--{key.lower()} {text!r} (with --base {a.base!r}): {e}") from None
    check_out_file(ap, a.out)
    threadpool_limits(a.threads)
    t0 = time.time()
    if a.bank == "synthetic":
        bank = bs.synthetic_bank(a.n, a.m, a.seed, progress=False)
    else:
        bank = bs.shipped_bank(a.m, a.seed, references=a.bank == "model_references")
    truth = bs.ground_truth_fields(a.sessions, bank.configs, a.seed + 1, population=True, progress=False)
    pool = installed.CandidatePool(bank.configs, bank.F)
    pools = {"A": pool if modules["A"] is installed else modules["A"].CandidatePool(bank.configs, bank.F),
             "B": pool}
    # tables and policy trees: untimed
    beliefs = {k: modules[k].Belief(pools[k], c) for k, c in cfgs.items()}
    print(f"{bank.source}: N = {pool.n_fields}, M = {pool.size}; {a.sessions} participants x {a.rounds} "
          f"rounds x {a.session} cycles, {a.threads} thread(s)", flush=True)
    wall = {k: np.zeros((a.sessions, a.rounds)) for k in cfgs}
    cpu = {k: np.zeros((a.sessions, a.rounds)) for k in cfgs}
    for r in range(a.rounds):
        for s in range(a.sessions):
            u = np.random.default_rng([a.seed + 2, s]).random(a.session)  # the same draws for A and B
            order = ("A", "B") if (s + r) % 2 == 0 else ("B", "A")
            for k in order:
                b, gamma = beliefs[k], cfgs[k].gamma
                b.reset()
                w0, c0 = time.perf_counter(), time.process_time()
                for c in range(a.session):
                    j = int(b.select_queries(1)[0])
                    b.update(j, int(u[c] < expit(float(truth[s][j]) / gamma)))
                wall[k][s, r] = time.perf_counter() - w0
                cpu[k][s, r] = time.process_time() - c0
        print(f"round {r + 1}/{a.rounds}: " + ", ".join(
            f"{k} {a.sessions * a.session / wall[k][:, r].sum():.0f} cycles/s" for k in cfgs), flush=True)
    cycles = a.sessions * a.session * a.rounds
    res = {"command": " ".join(["studies/speed_ab.py"] + (argv if argv is not None else sys.argv[1:])),
           "bank": a.bank, "source": bank.source, "n": int(pool.n_fields), "m": int(pool.size),
           "sessions": a.sessions, "session": a.session, "rounds": a.rounds, "threads": a.threads,
           "configs": {k: dataclasses.asdict(c) for k, c in cfgs.items()},
           "a_belief": None if a.a_belief is None else str(a.a_belief)}
    for k in cfgs:
        res[k] = {"hz": cycles / float(wall[k].sum()), "hz_cpu": cycles / float(cpu[k].sum()),
                  "session_wall_s": wall[k].round(5).tolist()}
    res["ratio_b_over_a"] = {"wall": res["B"]["hz"] / res["A"]["hz"], "wall_ci95": bootstrap_ratio(wall["A"], wall["B"], a.seed),
                             "cpu": res["B"]["hz_cpu"] / res["A"]["hz_cpu"], "cpu_ci95": bootstrap_ratio(cpu["A"], cpu["B"], a.seed)}
    res["wall_s"] = time.time() - t0
    for k in cfgs:
        print(f"{k} ({text_of(a, k)}): {res[k]['hz']:.0f} cycles/s, {res[k]['hz_cpu']:.0f} per CPU-second")
    q = res["ratio_b_over_a"]
    print(f"B / A rate: wall {q['wall']:.3f} [{q['wall_ci95'][0]:.3f}, {q['wall_ci95'][1]:.3f}], "
          f"CPU {q['cpu']:.3f} [{q['cpu_ci95'][0]:.3f}, {q['cpu_ci95'][1]:.3f}] (95% CI, participants resampled)")
    if a.out is not None:
        atomic_write_json(a.out, res)
        print(f"wrote {a.out}")
    return 0


def belief_module(path: Path):
    """``reach_drake/belief.py`` of another version, loaded from ``path`` as a module of the
    package (its relative imports resolve against the installed ``reach_drake``)."""
    import importlib.util

    name = "reach_drake._belief_a"
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # (dataclasses look their module up while the file runs)
    spec.loader.exec_module(module)
    return module


def text_of(a, key: str) -> str:
    return ",".join(filter(None, (a.base, a.a if key == "A" else a.b)))


if __name__ == "__main__":
    sys.exit(main())
