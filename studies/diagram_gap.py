"""Why the Diagram's calibration IoU on real arms is below ``bench active``'s: the same
belief and the same estimate, one protocol difference at a time, without simulation.

The README's Diagram sessions on the shared arms (``studies/diagram_real.py``) end far
below ``bench active``'s real setting at 20 queries, with the same model, belief, truth
(checked: the Diagram's ground truth, envelope and strength, equals the envelope's
occupancy on every shared arm) and estimate (the posterior vote of the bank's members on
the 16^4 grid, top 0.999 of the mass). What differs is the protocol. This script runs
the belief's sessions with each combination of

* pool: ``uniform`` (bench active: 4,096 configurations drawn uniformly, seed 0),
  ``grid`` (the Diagram's candidates before the Panda: the 8^4 cell centres) or
  ``presentable`` (the Diagram's default pool: the grid cells whose hand position the
  Panda presents from its default base and whose straight path from rest keeps the arm
  clear of the table, ``scenario.pool_mask``);
* outcomes: ``likelihood`` (bench active's real setting: y = 1 iff u_j < sigmoid(f(q_j)
  / gamma), one uniform per candidate and seed) or ``membership`` (y = 1 iff q_j is in
  the envelope: the Diagram's judged reach, whose sensor noise never flips an outcome);
* bank: ``latent`` (the shipped model's 10,000 embeddings) or ``references`` (plus the
  shipped references of every other subject; perturbation seed 0, and with
  ``membership`` outcomes also seeds 1 .. ``--ref-seeds`` - 1, as the Diagram sessions of
  ``diagram_real.py`` use ``references.seed`` = the session's seed),

on every learning-rom arm in DATA_DIR, and writes the mean IoU after 5, 10 and 20 queries
per combination (``likelihood`` over ``--seeds`` outcome seeds; ``membership`` is
deterministic, so one session per arm and reference seed) to OUT/results.json::

    {"cells": {"POOL/OUTCOMES/BANK": {"iou": {"5": m, "10": m, "20": m},
                                      "per_arm": {ARM: [iou@20 per seed]}}}, ...}

    .venv/bin/python studies/diagram_gap.py --out OUT [--data-dir DIR] [--seeds 5]
        [--queries 20] [--ref-seeds 5] [--lapse L] [--acquisition entropy|bald] [--lapse-mode coin|miss]
        [--arms NAME,NAME] [--resume]

The belief is the Diagram's: ``--lapse`` defaults to diagrams/calibration.yaml's lapse for
a real participant, ``belief.lapse_real`` (0 gives the runs made before the Diagram had a
lapse rate).
Every session is a row of OUT/rows.jsonl, appended as it finishes
(:class:`reach_drake.results.ResultsRun`, key ``POOL/OUTCOMES/BANK/ARM/rREF_SEED/sSEED``);
results.json is rewritten atomically from the rows after each pool and bank with
``"complete": false`` and ``"progress"`` (the means of the sessions so far) and, at the
end, with ``"complete": true``. ``--resume`` continues a killed run from its rows (a run
of other arguments is refused); the whole replay is 7-11 minutes.

Nothing here is fitted; it only measures.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

POOLS = ("uniform", "grid", "presentable")
OUTCOMES = ("likelihood", "membership")
BANKS = ("latent", "references")
COUNTS = (5, 10, 20)


def presentable(q: np.ndarray) -> np.ndarray:
    """The Diagram's default pool filter (diagrams/calibration.yaml's ``pool``, default base)."""
    from reach_drake.scenario import PoolConfig, pool_mask
    from reach_drake.systems.panda import panda_shoulder_position

    return pool_mask(q, config=PoolConfig(), p_WShoulder=panda_shoulder_position())


def replay_pools() -> dict[str, np.ndarray]:
    """The candidate pools of :data:`POOLS` by name (module docstring)."""
    from reach_drake.belief import CandidatePool
    from reach_drake.space import SPACE

    grid = SPACE.grid(8)
    return {"uniform": CandidatePool.sample_configs(4096, 0), "grid": grid, "presentable": grid[presentable(grid)]}


def open_run(ap: argparse.ArgumentParser, out: Path, command: str, config: dict, resume: bool):
    """The run's :class:`~reach_drake.results.ResultsRun` in ``out`` (``resume``: continue
    its rows; rows of another configuration are refused through ``ap``)."""
    from reach_drake.results import ResultsRun, UserError

    try:
        run = ResultsRun(out, command=command, config=config, resume="always" if resume else "never")
    except UserError as e:
        ap.error(str(e))
    if run.resumed:
        print(f"resuming: {run.resumed} sessions already in {run.rows_path}", flush=True)
    return run


def diagram_lapse(ap: argparse.ArgumentParser, lapse: float | None, real: bool) -> float:
    """``--lapse`` resolved: None gives the Diagram's for a real (``real``) or a generated
    participant (diagrams/calibration.yaml ``belief.lapse_real`` / ``belief.lapse``); a
    value outside [0, 1) is refused through ``ap``."""
    if lapse is None:
        from reach_drake.scenario import DEFAULT_SCENARIO_FILE, load_scenario

        lapse = float(load_scenario(filename=DEFAULT_SCENARIO_FILE).belief.to_config(real=real).lapse)
    if not 0.0 <= lapse < 1.0:
        ap.error(f"--lapse must be in [0, 1); got {lapse}")
    return float(lapse)


def replay_session(belief, ys: np.ndarray, queries: int, bank_bits: np.ndarray, truth_bits: np.ndarray,
                   counts=COUNTS) -> dict[str, float]:
    """One session of ``belief`` from a reset: ``queries`` picks, each answered by the
    pre-drawn outcome ``ys`` (M,) at the picked candidate; the IoU of the posterior vote
    (members carrying 0.999 of the mass, 16^4 grid) with the packed truth after each of
    ``counts`` queries, keyed by the count as a string."""
    from reach_drake.studies.bench_active import iou_packed, pack, posterior_vote

    belief.reset()
    curve = {}
    for t in range(1, queries + 1):
        j = belief.next_query()[0]
        belief.update(int(j), int(ys[j]))
        if t in counts:
            vote = posterior_vote(belief.weights, bank_bits, 16**4)
            curve[str(t)] = float(iou_packed(pack(vote >= 0.5)[None], truth_bits)[0])
    return curve


def session_plan(subjects: list[str], seeds: int, ref_seeds: int) -> dict:
    """Every session of the replay, by (pool, bank), in the order they run: tuples
    (outcomes, arm index, reference seed, outcome seed). ``subjects``: each arm's subject
    (the reference bank's sessions are grouped by the left-out subject and seed, so each
    bank is built once)."""
    plan = {}
    for pname in POOLS:
        for bank in BANKS:
            runs = [(i, 0) for i in range(len(subjects))]
            if bank == "references":
                runs = sorted(((i, r) for i in range(len(subjects)) for r in range(ref_seeds)),
                              key=lambda x: (subjects[x[0]], x[1], x[0]))
            plan[pname, bank] = [(outcome, i, ref_seed, seed) for i, ref_seed in runs
                                 for outcome in (OUTCOMES if ref_seed == 0 else ("membership",))
                                 for seed in range(seeds if outcome == "likelihood" else 1)]
    return plan


def session_key(pname: str, outcome: str, bank: str, arm: str, ref_seed: int, seed: int) -> str:
    """A session's row key in OUT/rows.jsonl."""
    return f"{pname}/{outcome}/{bank}/{arm}/r{ref_seed}/s{seed}"


def run_config(arms: list[str], data_dir, seeds: int, ref_seeds: int, queries: int, lapse: float,
               acquisition: str = "entropy", lapse_mode: str = "coin") -> dict:
    """What decides the rows' values (a resume with anything else is refused; the arms'
    order does not matter). The acquisition and the lapse mode are recorded only when they
    are not the defaults (the paper's entropy, the coin lapse), so runs made before the
    options existed still resume."""
    config = {"arms": sorted(arms), "data_dir": str(data_dir), "seeds": seeds, "ref_seeds": ref_seeds,
              "queries": queries, "lapse": lapse, "model": "shipped", "references": "shipped"}
    if acquisition != "entropy":
        config["acquisition"] = acquisition
    if lapse_mode != "coin":
        config["lapse_mode"] = lapse_mode
    return config


def summarise(rows: dict, arms: list[str]) -> dict:
    """Per protocol cell (``POOL/OUTCOMES/BANK``) from the session rows: the mean IoU after
    each of :data:`COUNTS` queries, every arm's IoU at the last count per session, and its
    mean per arm (arms in the order given)."""
    cells: dict[str, dict] = {}
    for key, row in rows.items():
        pname, outcome, bank, arm = key.split("/")[:4]
        cell = cells.setdefault(f"{pname}/{outcome}/{bank}", {"curves": [], "per_arm": {a: [] for a in arms}})
        cell["curves"].append(row["curve"])
        cell["per_arm"][arm].append(row["curve"][str(max(COUNTS))])
    for cell in cells.values():
        cell["iou"] = {str(c): float(np.mean([cv[str(c)] for cv in cell["curves"]])) for c in COUNTS}
        cell["per_arm"] = {k: v for k, v in cell["per_arm"].items() if v}
        cell["per_arm_mean"] = {k: float(np.mean(v)) for k, v in cell["per_arm"].items()}
        cell["sessions"] = len(cell.pop("curves"))
    return cells


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--data-dir", type=Path, default=Path("../shared/data/learning_rom"))
    ap.add_argument("--seeds", type=int, default=5, help="outcome seeds of the likelihood draws")
    ap.add_argument("--queries", type=int, default=20)
    ap.add_argument("--ref-seeds", type=int, default=5,
                    help="perturbation seeds of the reference bank with membership outcomes")
    ap.add_argument("--arms", default=None,
                    help="comma-separated recordings to replay (default: every one in --data-dir); "
                         "the references still leave out each replayed arm's subject")
    ap.add_argument("--resume", action="store_true",
                    help="continue the run in --out from its rows.jsonl (same arguments)")
    ap.add_argument("--lapse", type=float, default=None,
                    help="the belief's lapse rate (default: the Diagram's for a real participant, "
                         "diagrams/calibration.yaml belief.lapse_real; 0 reproduces the runs "
                         "before the Diagram had one)")
    ap.add_argument("--acquisition", choices=("entropy", "bald"), default="entropy",
                    help="the belief's acquisition in every cell (default: the paper's entropy; "
                         "calibrate uses BALD while the references are in the bank)")
    ap.add_argument("--lapse-mode", choices=("coin", "miss"), default="coin",
                    help="the outcomes a lapse produces in every cell (default: coin, the runs "
                         "before the option; calibrate uses miss for a real participant)")
    a = ap.parse_args(argv)
    a.lapse = diagram_lapse(ap, a.lapse, real=True)
    if a.seeds < 1 or a.ref_seeds < 1 or a.queries < max(COUNTS):
        ap.error(f"need --seeds >= 1, --ref-seeds >= 1 and --queries >= {max(COUNTS)}; "
                 f"got {a.seeds}, {a.ref_seeds}, {a.queries}")

    from scipy.special import expit
    from tqdm import tqdm

    from reach_drake.belief import Belief, BeliefConfig, CandidatePool
    from reach_drake.body import SignedDistanceEnvelope
    from reach_drake.envelopes import fit_envelope, load_learning_rom_dir
    from reach_drake.field import evaluate_bank, occupancy_grid
    from reach_drake.latent import load_model
    from reach_drake.references import (DEFAULT_PER_REFERENCE, load_references, own_subjects_in_folder,
                                        reference_bank)
    from reach_drake.studies.bench_active import pack

    t0 = time.time()
    recs = load_learning_rom_dir(a.data_dir)
    # an arm's outcome draws are seeded by its place among all of DATA_DIR's recordings, so
    # a replay of some arms (--arms) repeats the full replay's sessions of those arms
    draw_id = {r.name: k for k, r in enumerate(recs)}
    if a.arms:
        wanted = [x for x in a.arms.split(",") if x]
        unknown = sorted(set(wanted) - {r.name for r in recs})
        if unknown:
            ap.error(f"--arms: no recording {', '.join(unknown)} in {a.data_dir} "
                     f"(there: {', '.join(r.name for r in recs)})")
        recs = [r for r in recs if r.name in wanted]
    config = run_config([r.name for r in recs], a.data_dir, a.seeds, a.ref_seeds, a.queries, a.lapse,
                        a.acquisition, a.lapse_mode)
    run = open_run(ap, a.out, "studies/diagram_gap.py", config, a.resume)
    arms = [r.name for r in recs]
    subjects = [r.subject for r in recs]
    pools = replay_pools()
    cfg = BeliefConfig(lapse=a.lapse, acquisition=a.acquisition, lapse_mode=a.lapse_mode)
    out = {"pools": {k: int(len(v)) for k, v in pools.items()}, "arms": arms,
           "seeds": a.seeds, "ref_seeds": a.ref_seeds, "queries": a.queries, "belief": vars(cfg),
           "command": " ".join(["studies/diagram_gap.py"] + (argv or sys.argv[1:]))}
    plan = session_plan(subjects, a.seeds, a.ref_seeds)
    total = sum(len(v) for v in plan.values())

    def key_of(pname, bank, outcome, i, ref_seed, seed):
        return session_key(pname, outcome, bank, arms[i], ref_seed, seed)

    todo = {pb: [x for x in v if not run.done(key_of(*pb, *x))] for pb, v in plan.items()}
    n_todo = sum(len(v) for v in todo.values())
    if n_todo:  # the bank, references and truths (a resumed complete run needs none of it)
        envs = [fit_envelope(r.q, name=r.name) for r in recs]
        truth_bits = [pack(e.occupancy(16)) for e in envs]
        model = load_model(None)
        bits = pack(occupancy_grid(model.decode()))
        refs = load_references(None)
        ref_sets = {}
        for s in sorted({subjects[i] for (_, b), v in todo.items() if b == "references" for _, i, _, _ in v}):
            for r in range(a.ref_seeds):
                params, _ = reference_bank(refs, DEFAULT_PER_REFERENCE, seed=r,
                                           exclude_subjects=own_subjects_in_folder(refs, recs, s))
                ref_sets[s, r] = (params, pack(occupancy_grid(params)))

    def write(complete):
        out["cells"] = summarise(run.rows, arms)
        out["wall_s"] = time.time() - t0
        run.write(out, complete=complete, total=total)

    write(False)
    bar = tqdm(total=total, initial=total - n_todo, desc="sessions")
    for pname, q in pools.items():
        F_latent = None
        for bank in BANKS:
            if not todo[pname, bank]:
                continue
            if F_latent is None:
                F_latent = model.field_values(q)
            beliefs = {}  # one per bank (and left-out subject): tables and policy tree once
            for outcome, i, ref_seed, seed in todo[pname, bank]:
                env = envs[i]
                key = None if bank == "latent" else (subjects[i], ref_seed)
                if key not in beliefs:
                    beliefs.clear()  # free the previous bank's tables first
                    if bank == "latent":
                        F, bank_bits = F_latent, bits
                    else:
                        params, rbits = ref_sets[key]
                        F = np.concatenate([F_latent, evaluate_bank(params, q).astype(F_latent.dtype)])
                        bank_bits = np.concatenate([bits, rbits])
                    beliefs[key] = (Belief(CandidatePool(q, F), cfg), bank_bits)
                belief, bank_bits = beliefs[key]
                if outcome == "likelihood":
                    f_true = SignedDistanceEnvelope(env).f(q)
                    u = np.random.default_rng([seed, draw_id[arms[i]], 0xD1]).random(len(q))
                    ys = (u < expit(f_true / cfg.gamma)).astype(int)
                else:
                    ys = (env.decision(q) >= 0).astype(int)
                curve = replay_session(belief, ys, a.queries, bank_bits, truth_bits[i])
                run.add(key_of(pname, bank, outcome, i, ref_seed, seed), {"curve": curve})
                bar.update()
            beliefs.clear()
            write(False)
    bar.close()
    write(True)
    cells = out["cells"]
    print(f"pools: {out['pools']}; mean IoU over {len(arms)} arms "
          f"(likelihood: x {a.seeds} seeds) after {', '.join(map(str, COUNTS))} queries")
    for key, cell in cells.items():
        print(f"  {key:38s} " + " ".join(f"{cell['iou'][str(c)]:.3f}" for c in COUNTS))
    print(f"wrote {a.out / 'results.json'} ({out['wall_s']:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
