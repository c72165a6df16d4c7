"""Why BALD loses to the paper's entropy in the Diagram's generated sessions but not in
``bench active``: the same participants and belief, one protocol difference at a time,
without simulation.

The Diagram's calibration of generated participants (``reach-drake calibrate
--participant population:I``, I = 0..9, latent bank only, lapse 0.05) ends lower with
BALD than with entropy (0.700 -> 0.678 at 20 queries, paired -0.022 [-0.042, -0.004];
``studies/results/diagram_bald_generated.json``), while ``bench active`` with the same
lapse puts BALD at or above entropy on generated users (in distribution 0.688 -> 0.695,
out of distribution 0.466 -> 0.505; ``studies/results/active_lapse_bald.json``). This
script runs both acquisitions on the same participants with each combination of

* pool: ``uniform`` (bench active: 4,096 configurations drawn uniformly, seed 0), ``grid``
  (the Diagram's candidates before the Panda: the 8^4 cell centres) or ``presentable``
  (the Diagram's default pool, ``diagram_gap.presentable``; the three are
  ``diagram_gap.replay_pools``);
* outcomes: ``likelihood`` (bench active: y = 1 iff u_j < sigmoid(f(q_j) / gamma), one
  uniform per participant, candidate and seed, the same for both acquisitions) or
  ``membership`` (y = 1 iff f(q_j) >= 0: the Diagram's judged reach, whose sensor noise
  never flips an outcome; deterministic, one session per participant) or ``shell``
  (y = 1 iff some configuration within the coordinator's judging tolerance of q_j on every
  joint, ``CoordinatorConfig.tolerance_deg``, is in the envelope, checked on the 3^4
  lattice of that box: the shell beyond the boundary that the Diagram judges reached;
  an approximation of where a reaching arm stops, also deterministic);

and reports the mean IoU after 5, 10 and 20 queries (posterior vote of the members
carrying 0.999 of the mass on the 16^4 grid, as the Diagram and ``bench active``), and
BALD minus entropy per cell with a 95% bootstrap interval over participants
(``bench_active.bootstrap_ci``)::

    {"cells": {"POOL/OUTCOMES": {"entropy": {"5": m, "10": m, "20": m}, "bald": {...},
                                 "bald_minus_entropy": {"5": [mean, lo, hi], ...},
                                 "better": n, "worse": n, "sessions": n}},
     "cells_diagram_participants": {...the same for participants 0 .. 9...}, ...}

    .venv/bin/python studies/bald_gap.py --out OUT [--users 20] [--seeds 3]
        [--queries 20] [--lapse L] [--population in_distribution|ood]
        [--pools uniform,grid,presentable] [--outcomes likelihood,membership,shell] [--resume]

Participants are users 0 .. ``--users`` - 1 of the test population that ``calibrate``'s
``population:I`` draws (``ParticipantConfig.seed``), so the first ten are the Diagram
sessions' participants. Every session is a row of OUT/rows.jsonl as it finishes
(:class:`reach_drake.results.ResultsRun`, key ``POOL/OUTCOMES/ACQUISITION/uU/sSEED``);
results.json is rewritten atomically after each pool with ``"complete": false``;
``--resume`` continues a killed run (a run of other arguments is refused).

Nothing here is fitted; it only measures.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from diagram_gap import diagram_lapse, open_run, replay_pools, replay_session  # noqa: E402  (one definition of each)

POOLS = ("uniform", "grid", "presentable")
OUTCOMES = ("likelihood", "membership", "shell")
ACQUISITIONS = ("entropy", "bald")
COUNTS = (5, 10, 20)
DIAGRAM_PARTICIPANTS = 10  # population:0 .. 9, the Diagram sessions of the README


def session_key(pname: str, outcome: str, acquisition: str, user: int, seed: int) -> str:
    """A session's row key in OUT/rows.jsonl."""
    return f"{pname}/{outcome}/{acquisition}/u{user}/s{seed}"


def plan(users: int, seeds: int, pools=POOLS, outcomes=OUTCOMES) -> list[tuple[str, str, str, int, int]]:
    """Every session in the order it runs: (pool, acquisition, outcomes, user, seed);
    grouped by pool and acquisition so each belief is built once."""
    return [(p, a, o, u, s) for p in pools for a in ACQUISITIONS for u in range(users)
            for o in outcomes for s in range(seeds if o == "likelihood" else 1)]


def shell_outcomes(params, q: np.ndarray, tolerance_rad: float) -> np.ndarray:
    """1 where some configuration of the 3^4 lattice of the box of half-width
    ``tolerance_rad`` around q (M, 4) is in the envelope of ``params`` (f >= 0), else 0."""
    import itertools

    from reach_drake.field import evaluate

    offs = np.array(list(itertools.product((-1.0, 0.0, 1.0), repeat=4))) * tolerance_rad
    f = evaluate(params, (q[:, None, :] + offs[None]).reshape(-1, 4)).reshape(len(q), len(offs))
    return (f >= 0).any(axis=1).astype(int)


def summarise(rows: dict, seed: int = 0) -> dict:
    """Per ``POOL/OUTCOMES`` cell: each acquisition's mean IoU after each of :data:`COUNTS`
    queries, and BALD minus entropy (mean and 95% interval, participants resampled; a
    participant's seeds are averaged first) with the participants BALD does better and
    worse at the last count (paired sessions only)."""
    from reach_drake.studies.bench_active import bootstrap_ci

    by_cell: dict[str, dict[str, dict[int, list]]] = {}
    for key, row in rows.items():
        pname, outcome, acq, u, _ = key.split("/")
        curve = [row["curve"][str(c)] for c in COUNTS]
        by_cell.setdefault(f"{pname}/{outcome}", {}).setdefault(acq, {}).setdefault(int(u[1:]), []).append(curve)
    cells = {}
    for name, acqs in sorted(by_cell.items()):
        means = {a: {u: np.mean(v, axis=0) for u, v in acqs.get(a, {}).items()} for a in ACQUISITIONS}
        cell = {a: {str(c): float(np.mean([m[k] for m in means[a].values()]))
                    for k, c in enumerate(COUNTS)} for a in ACQUISITIONS if means[a]}
        cell["sessions"] = sum(len(v) for a in acqs.values() for v in a.values())
        both = sorted(set(means["entropy"]) & set(means["bald"]))
        if both:
            curves = {"ours": {u: means["entropy"][u] for u in both}, "bald": {u: means["bald"][u] for u in both}}
            clusters = {u: u for u in both}
            _, diff = bootstrap_ci(curves, clusters, seed)
            d = np.array([means["bald"][u] - means["entropy"][u] for u in both])
            cell["bald_minus_entropy"] = {str(c): [float(d[:, k].mean()), *diff["bald"][k]]
                                          for k, c in enumerate(COUNTS)}
            cell["better"] = int((d[:, -1] > 1e-12).sum())
            cell["worse"] = int((d[:, -1] < -1e-12).sum())
            cell["participants"] = len(both)
        cells[name] = cell
    return cells


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--users", type=int, default=20, help="participants 0 .. N-1 (default: %(default)s)")
    ap.add_argument("--seeds", type=int, default=3, help="outcome seeds of the likelihood draws (default: %(default)s)")
    ap.add_argument("--queries", type=int, default=max(COUNTS))
    ap.add_argument("--population", choices=("in_distribution", "ood"), default="in_distribution",
                    help="calibrate's population:I (in_distribution) or ood:I participants")
    ap.add_argument("--lapse", type=float, default=None,
                    help="the belief's lapse rate (default: the Diagram's for a generated participant, "
                         "diagrams/calibration.yaml belief.lapse: 0 since the lapse became a real "
                         "participant's only; the committed run used 0.05)")
    ap.add_argument("--pools", default=",".join(POOLS), help="comma-separated subset of %(default)s")
    ap.add_argument("--outcomes", default=",".join(OUTCOMES), help="comma-separated subset of %(default)s")
    ap.add_argument("--resume", action="store_true",
                    help="continue the run in --out from its rows.jsonl (same arguments)")
    a = ap.parse_args(argv)
    pools_wanted = [x for x in a.pools.split(",") if x]
    outcomes_wanted = [x for x in a.outcomes.split(",") if x]
    bad = sorted(set(pools_wanted) - set(POOLS)) + sorted(set(outcomes_wanted) - set(OUTCOMES))
    if bad or not pools_wanted or not outcomes_wanted:
        ap.error(f"--pools must name some of {', '.join(POOLS)} and --outcomes some of "
                 f"{', '.join(OUTCOMES)}; got {a.pools!r} and {a.outcomes!r}")
    a.lapse = diagram_lapse(ap, a.lapse, real=False)
    if a.users < 2 or a.seeds < 1 or a.queries < max(COUNTS):
        ap.error(f"need --users >= 2, --seeds >= 1 and --queries >= {max(COUNTS)}; "
                 f"got {a.users}, {a.seeds}, {a.queries}")

    from scipy.special import expit
    from threadpoolctl import threadpool_limits
    from tqdm import tqdm

    from reach_drake.belief import Belief, BeliefConfig, CandidatePool
    from reach_drake.field import evaluate, occupancy_grid
    from reach_drake.latent import load_model
    from reach_drake.population import generate, generate_ood
    from reach_drake.scenario import ParticipantConfig
    from reach_drake.studies.bench_active import pack
    from reach_drake.systems.coordinator import CoordinatorConfig

    threadpool_limits(1)
    t0 = time.time()
    pop_seed = ParticipantConfig().seed  # the test population of calibrate's population:I
    tolerance = float(np.deg2rad(CoordinatorConfig().tolerance_deg))
    config = {"users": a.users, "seeds": a.seeds, "queries": a.queries, "lapse": a.lapse,
              "population": a.population, "population_seed": pop_seed, "model": "shipped",
              "pools": pools_wanted, "outcomes": outcomes_wanted, "shell_tolerance_rad": tolerance}
    run = open_run(ap, a.out, "studies/bald_gap.py", config, a.resume)
    pools = {k: v for k, v in replay_pools().items() if k in pools_wanted}
    cfg = BeliefConfig(lapse=a.lapse)
    users = (generate if a.population == "in_distribution" else generate_ood)(a.users, seed=pop_seed)
    out = {"pools": {k: int(len(v)) for k, v in pools.items()}, "config": config,
           "belief": vars(cfg), "conditions": list(users.conditions),
           "command": " ".join(["studies/bald_gap.py"] + (argv if argv is not None else sys.argv[1:]))}
    sessions = plan(a.users, a.seeds, list(pools), [o for o in OUTCOMES if o in outcomes_wanted])
    todo = [s for s in sessions if not run.done(session_key(s[0], s[2], s[1], s[3], s[4]))]

    def write(complete):
        out["cells"] = summarise(run.rows)
        if a.users > DIAGRAM_PARTICIPANTS:  # the Diagram sessions' participants alone
            out["cells_diagram_participants"] = summarise(
                {k: v for k, v in run.rows.items() if int(k.split("/")[3][1:]) < DIAGRAM_PARTICIPANTS})
        out["wall_s"] = time.time() - t0
        run.write(out, complete=complete, total=len(sessions))

    write(False)
    if todo:
        model = load_model(None)
        bits = pack(occupancy_grid(model.decode()))
        truth_bits = [pack(occupancy_grid(users.params[u])) for u in range(a.users)]
    bar = tqdm(total=len(sessions), initial=len(sessions) - len(todo), desc="sessions")
    for pname, q in pools.items():
        mine = [s for s in todo if s[0] == pname]
        if not mine:
            continue
        F = model.field_values(q)
        f_true = [evaluate(users.params[u], q) for u in range(a.users)]
        shell: dict[int, np.ndarray] = {}  # shell outcomes per participant, computed once per pool
        for acq in ACQUISITIONS:
            batch = [s for s in mine if s[1] == acq]
            if not batch:
                continue
            belief = Belief(CandidatePool(q, F), replace(cfg, acquisition=acq))
            for _, _, outcome, u, seed in batch:
                if outcome == "likelihood":
                    draw = np.random.default_rng([seed, u, 0xBA1D]).random(len(q))
                    ys = (draw < expit(f_true[u] / cfg.gamma)).astype(int)
                elif outcome == "membership":
                    ys = (f_true[u] >= 0).astype(int)
                else:
                    if u not in shell:
                        shell[u] = shell_outcomes(users.params[u], q, tolerance)
                    ys = shell[u]
                curve = replay_session(belief, ys, a.queries, bits, truth_bits[u], COUNTS)
                run.add(session_key(pname, outcome, acq, u, seed), {"curve": curve})
                bar.update()
            del belief
        write(False)
    bar.close()
    write(True)
    print(f"pools: {out['pools']}; {a.users} participants ({a.population}), lapse {a.lapse}; "
          f"mean IoU after {', '.join(map(str, COUNTS))} queries")
    for name, cell in out["cells"].items():
        d = cell.get("bald_minus_entropy", {}).get(str(max(COUNTS)))
        print(f"  {name:24s} entropy " + " ".join(f"{cell['entropy'][str(c)]:.3f}" for c in COUNTS)
              + "  bald " + " ".join(f"{cell['bald'][str(c)]:.3f}" for c in COUNTS)
              + (f"  bald-entropy @{max(COUNTS)} {d[0]:+.3f} [{d[1]:+.3f}, {d[2]:+.3f}] "
                 f"({cell['better']} better / {cell['worse']} worse)" if d else ""))
    print(f"wrote {a.out / 'results.json'} ({out['wall_s']:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
