"""``reach-drake bench assistance``: the cost of the assistance planner's task-space search.

For each of ``--users`` generated people (the test population's seeds), a belief over the
shipped model's embeddings is calibrated by ``--queries`` active queries with outcomes
drawn from the person's field (sigmoid(f / 0.05), seeded per user); then, from that
posterior, it times

* :func:`reach_drake.body.hand_ik` for one point (``--swivel`` samples),
* :func:`reach_drake.assistance.predicted_reachable` for 20 points on the table,
* :func:`reach_drake.assistance.plan_placement` for every policy, for an item beyond reach
  (0.70, -0.10) and one near the person (0.40, -0.20), at grasp height 0.78 m,

with the posterior's top-mass members (0.999) capped at each of ``--max-members`` (0 =
no cap), and reports how far each capped placement lands from the uncapped one.
Wall times on a shared machine are noisy: the 1-minute load average is printed.
"""

import argparse
import os
import time
from pathlib import Path

import numpy as np

from ..results import UserError, atomic_write_json, prepare_out_dir

ITEMS = {"far": (0.70, -0.10, 0.78), "near": (0.40, -0.20, 0.78)}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", type=Path, required=True, help="folder for results.json")
    p.add_argument("--users", type=int, default=3, help="generated people (default: %(default)s)")
    p.add_argument("--queries", type=int, default=20,
                   help="active queries before planning, the sandwich study's calibration "
                        "(default: %(default)s)")
    p.add_argument("--max-members", type=int, nargs="+", default=None,
                   help="caps on the posterior's members to time; 0 = no cap "
                        "(default: 0 500 200; with --quick: 0)")
    p.add_argument("--swivel", type=int, default=None,
                   help="swivel samples per point (default: assistance.DEFAULT_N_SWIVEL)")
    p.add_argument("--seed", type=int, default=0, help="seed of the pool and the outcomes")
    p.add_argument("--model", type=Path, default=None, help="latent-model checkpoint (default: shipped)")
    p.add_argument("--quick", action="store_true",
                   help="1 user, 1,000 embeddings, a 512-candidate pool")


def run(args) -> int:
    import torch
    from scipy.special import expit

    from .. import assistance as A
    from ..belief import Belief, BeliefConfig, CandidatePool
    from ..body import hand_ik
    from ..envelopes import top_mass
    from ..field import evaluate
    from ..latent import load_model
    from ..population import generate
    from ..population import TEST_POPULATION_SEED

    for name in ("users", "queries"):
        if getattr(args, name) < 1:
            raise UserError(f"--{name.replace('_', '-')} must be >= 1; got {getattr(args, name)}")
    caps = list(args.max_members) if args.max_members else ([0] if args.quick else [0, 500, 200])
    if any(c < 0 for c in caps):
        raise UserError(f"--max-members must be >= 0; got {caps}")
    out = prepare_out_dir(args.out)
    n_swivel = args.swivel or A.DEFAULT_N_SWIVEL
    users = 1 if args.quick else args.users
    torch.set_num_threads(1)  # see PosteriorField.values: a 2nd thread mostly waits when shared
    wall0 = time.perf_counter()
    model = load_model(args.model)
    if args.quick and model.num_embeddings > 1000:
        model.codes = model.codes[:1000]
    bank = model.decode()
    pool_q = CandidatePool.sample_configs(512 if args.quick else 4096, seed=args.seed)
    belief = Belief(CandidatePool(pool_q, model.field_values(pool_q)), BeliefConfig(tree_depth=0))
    people = generate(users, seed=TEST_POPULATION_SEED + args.seed)
    table = np.column_stack([np.linspace(0.30, 0.75, 20), np.full(20, -0.15), np.full(20, 0.78)])

    t = time.perf_counter()
    for p in table:
        hand_ik(p, n_swivel=n_swivel)
    ik_ms = (time.perf_counter() - t) / len(table) * 1e3
    rows = []
    for u in range(users):
        belief.reset()
        rng = np.random.default_rng([args.seed, u])
        for _ in range(args.queries):
            j, q = belief.next_query()
            belief.update(j, int(rng.random() < expit(evaluate(people.params[u], q[None])[0] / 0.05)))
        w = belief.weights
        row = {"user": u, "members_0.9": int(top_mass(w, 0.9).size),
               "members_0.99": int(top_mass(w, 0.99).size),
               "members_0.999": int(top_mass(w, 0.999).size), "caps": {}}
        reference = {}
        for cap in caps:
            post = A.PosteriorField.from_weights(bank, w, max_members=cap or None)
            A.predicted_reachable(table[:2], post, n_swivel=n_swivel)  # warm-up (torch)
            t = time.perf_counter()
            A.predicted_reachable(table, post, n_swivel=n_swivel)
            pr_ms = (time.perf_counter() - t) / len(table) * 1e3
            timing, shift = {}, {}
            for policy in A.POLICIES:
                for item, p in ITEMS.items():
                    t = time.perf_counter()
                    plan = A.plan_placement(policy, p, post, n_swivel=n_swivel)
                    timing[f"{policy}/{item}"] = time.perf_counter() - t
                    key = f"{policy}/{item}"
                    if cap == caps[0]:
                        reference[key] = plan.target_p_W
                    shift[key] = float(np.linalg.norm(plan.target_p_W - reference[key]))
            row["caps"][str(cap)] = {
                "members": int(post.members.size), "dropped_mass": post.dropped_mass,
                "predicted_reachable_ms_per_point": pr_ms,
                "plan_placement_s": timing,
                "plan_placement_s_mean": float(np.mean(list(timing.values()))),
                "max_target_shift_vs_first_cap_m": float(max(shift.values())),
            }
            print(f"user {u}: cap {cap or 'none'}: {post.members.size} members "
                  f"(dropped mass {post.dropped_mass:.3f}), predicted_reachable {pr_ms:.0f} ms/point, "
                  f"plan_placement mean {row['caps'][str(cap)]['plan_placement_s_mean']:.2f} s, "
                  f"max target shift vs cap {caps[0] or 'none'} "
                  f"{row['caps'][str(cap)]['max_target_shift_vs_first_cap_m'] * 1e3:.1f} mm", flush=True)
        rows.append(row)
    res = {"users": users, "queries": args.queries, "embeddings": model.num_embeddings,
           "pool": int(pool_q.shape[0]), "n_swivel": n_swivel, "caps": caps,
           "hand_ik_ms": ik_ms, "rows": rows, "quick": bool(args.quick),
           "load_average_1min": os.getloadavg()[0], "wall_time_s": time.perf_counter() - wall0}
    print(f"hand_ik: {ik_ms:.2f} ms per point ({n_swivel} swivels); 1-min load average "
          f"{res['load_average_1min']:.1f}; wall {res['wall_time_s']:.0f} s")
    atomic_write_json(out / "results.json", res)
    return 0
