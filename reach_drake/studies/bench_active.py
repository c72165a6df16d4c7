"""``reach-drake bench active``: IoU against the number of queries (the paper's Fig. 5).

For each setting -- held-out in-distribution generated users, out-of-distribution users,
and real users (one-class-SVM envelopes of the learning-rom arms in ``--data-dir``) --
and each method, a simulated calibration of up to 100 queries is run per test user and
the IoU of the estimated envelope with the user's true envelope on the 16^4 grid is
recorded at fixed query counts.

Methods (keys of ``results.json``):

* ``ours`` -- categorical belief over the latent model's training embeddings, gated
  binary-entropy acquisition with min-distance (Sec. V);
* ``bald`` -- the same belief with BALD acquisition;
* ``space_filling`` -- the same belief, queries from a scrambled Sobol sequence (each
  snapped to the nearest unused pool candidate);
* ``raw_parameter`` -- the same active loop with the belief over *raw* field parameters:
  N parameter vectors whose every coordinate is drawn independently from the training
  embeddings' marginal (a column-wise shuffle of the decoded parameters), so each
  parameter has realistic values but the joint structure of the manifold is gone;
* ``nearest_generated`` -- retrieval of the single most consistent training embedding
  (maximum likelihood of the outcomes so far; queries of ``ours``);
* ``nearest_real`` -- retrieval of the most consistent real envelope (learning-rom arms
  in ``--data-dir``; a real test user's own envelope is left out; queries of ``ours``);
* ``oracle`` -- the best IoU any single training embedding reaches (constant).
* ``ours_references`` -- ``ours`` with the bank extended by reference users
  (:func:`reach_drake.references.reference_bank`: compositional fits of real envelopes,
  ``--references``, and ``--per-reference`` members of each), prior uniform over all
  members. A real test user's own subject is left out of the references, so on the real
  setting this measures how far other people's envelopes carry.
* ``oracle_references`` -- the best IoU any single member of that extended bank reaches.

Estimates. A belief's envelope estimate on the grid is the posterior probability of
occupancy, ``sum_i w_i 1[f_i >= 0] >= 0.5`` over the embeddings carrying 99.9% of the
posterior mass (occupancies are precomputed as bit arrays, so an evaluation costs
O(k n^4 / 8) bytes, not a field evaluation).

Outcomes. A simulated attempt at q succeeds with probability sigmoid(f_true(q) / gamma)
(Eq. 2 with BeliefConfig's default gamma, whatever ``--gamma`` gives the belief), seeded
per (setting, user, method). A generated user's
f_true is its field; a real user's is the first-order signed distance of its SVM,
decision(q) / |grad decision(q)| (radians), so both speak the same units.
"""

from __future__ import annotations

import argparse
import csv
import json
import time
from dataclasses import replace

from . import add_belief_arguments, belief_config
from pathlib import Path

import numpy as np

QUERY_COUNTS = [0, 5, 10, 15, 20, 30, 40, 50, 60, 70, 80, 90, 100]
QUICK_COUNTS = [0, 5, 10]
METHODS = ["ours", "bald", "space_filling", "raw_parameter", "nearest_generated", "nearest_real", "oracle",
           "ours_references", "oracle_references"]  # new methods go last: a method's outcome seed is its index
SETTINGS = ["in_distribution", "out_of_distribution", "real"]
TEST_SEED_OFFSET = 1_000_003  # test populations never share a seed with training


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", type=Path, required=True, help="output folder")
    from ..envelopes import DEFAULT_DATA_DIR

    p.add_argument("--data-dir", type=Path, default=DEFAULT_DATA_DIR,
                   help="folder of learning-rom .mat files for the real users (default: %(default)s)")
    p.add_argument("--model", type=Path, default=None, help="latent checkpoint (default: shipped model)")
    p.add_argument("--users", type=int, default=20, help="test users per setting (default: %(default)s)")
    p.add_argument("--max-queries", type=int, default=100, help="default: %(default)s")
    p.add_argument("--pool", type=int, default=4096, help="candidate pool size (default: %(default)s)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--settings", default=",".join(SETTINGS), help="comma list (default: all)")
    p.add_argument("--methods", default=",".join(METHODS), help="comma list (default: all)")
    p.add_argument("--quick", action="store_true",
                   help="smoke run: 2 users, 10 queries, 512 candidates, 1,000 embeddings")
    p.add_argument("--references", type=Path, default=None, metavar="FILE",
                   help="reference users for ours_references (default: the shipped "
                        "reach_drake/data/references.npz; see reach-drake references)")
    p.add_argument("--per-reference", type=int, default=None, metavar="N",
                   help="bank members per reference (default: 500; --quick: 50)")
    add_belief_arguments(p, ("gamma", "eta", "delta"), notes={
        "gamma": "the simulated outcomes keep BeliefConfig's default"})


# --------------------------------------------------------------------- helpers
def pack(occ: np.ndarray) -> np.ndarray:
    return np.packbits(occ.astype(bool), axis=-1)


def iou_packed(bits: np.ndarray, truth_bits: np.ndarray) -> np.ndarray:
    """IoU of each packed row (K, B) with one packed truth (B,)."""
    inter = np.bitwise_count(bits & truth_bits).sum(-1)
    union = np.bitwise_count(bits | truth_bits).sum(-1)
    return np.where(union > 0, inter / np.maximum(union, 1), 1.0)


def posterior_occupancy(w: np.ndarray, bits: np.ndarray, n_cells: int, mass: float = 0.999) -> np.ndarray:
    """sum_i w_i occ_i >= 0.5 over the top embeddings carrying ``mass`` of the posterior."""
    from ..envelopes import top_mass, weighted_vote

    top = top_mass(w, mass)
    return weighted_vote(w[top], bits[top], n_cells)


from ..body import SignedDistanceEnvelope as RealTruth  # noqa: E402  (one truth with the Diagram's)


def _users(setting, n_users, seed, real_envs):
    """[(name, f(q) callable, occupancy (n^4,))] for a setting."""
    from ..field import evaluate, occupancy_grid
    from ..population import generate, generate_ood

    if setting == "real":
        out = []
        for k in range(n_users):
            env = real_envs[k % len(real_envs)]
            t = RealTruth(env)
            out.append((f"{env.name}#{k // len(real_envs)}", t.f, env.occupancy(16), env.name))
        return out
    gen = generate if setting == "in_distribution" else generate_ood
    pop = gen(n_users, seed=TEST_SEED_OFFSET + seed + (0 if setting == "in_distribution" else 7))
    occ = occupancy_grid(pop.params)
    return [(f"{pop.conditions[i]}#{i}", (lambda q, p=pop.params[i]: evaluate(p, np.atleast_2d(q))),
             occ[i], None) for i in range(n_users)]


def _raw_parameter_bank(model, rng):
    """Decoded parameter vectors with every coordinate shuffled independently."""
    import torch

    with torch.no_grad():
        y = model.decoder(model.codes).double().numpy()
    shuffled = np.stack([rng.permutation(y[:, j]) for j in range(y.shape[1])], axis=1)
    return model.codec.decode(shuffled)


# ------------------------------------------------------------------------ run
def run(args) -> int:
    import torch
    from scipy.special import expit
    from tqdm.auto import tqdm

    from ..belief import Belief, BeliefConfig, CandidatePool
    from ..envelopes import fit_envelope, load_learning_rom_dir
    from ..field import evaluate_bank, occupancy_grid
    from ..latent import load_model
    from ..space import SPACE

    t_start = time.time()
    torch.set_num_threads(2)
    settings = [s for s in args.settings.split(",") if s]
    methods = [m for m in args.methods.split(",") if m]
    for s in settings:
        if s not in SETTINGS:
            raise SystemExit(f"unknown setting {s!r}; choose from {SETTINGS}")
    for m in methods:
        if m not in METHODS:
            raise SystemExit(f"unknown method {m!r}; choose from {METHODS}")
    n_users, max_q, m_pool = args.users, args.max_queries, args.pool
    counts = [c for c in QUERY_COUNTS if c <= max_q]
    if args.quick:
        n_users, max_q, m_pool = min(n_users, 2), min(max_q, 10), min(m_pool, 512)
        counts = [c for c in QUICK_COUNTS if c <= max_q]
    if n_users < 1 or max_q < 0 or m_pool < 16:
        raise SystemExit(f"need --users >= 1, --max-queries >= 0, --pool >= 16; got {n_users}, {max_q}, {m_pool}")
    args.out.mkdir(parents=True, exist_ok=True)

    model = load_model(args.model)
    if args.quick and model.num_embeddings > 1000:
        model.codes = model.codes[:1000]
    rng = np.random.default_rng(args.seed)
    cfg = belief_config(args)
    outcome_gamma = BeliefConfig().gamma  # the simulated person's outcome noise, fixed
    n_cells = 16**4
    print(f"model: {model.num_embeddings} embeddings; pool {m_pool}; {n_users} users per setting; "
          f"{max_q} queries", flush=True)
    pool_q = CandidatePool.sample_configs(m_pool, seed=args.seed)
    t0 = time.time()
    F = model.field_values(pool_q)
    params = model.decode()
    bits = pack(occupancy_grid(params))
    print(f"decoded and evaluated the bank in {time.time() - t0:.1f} s", flush=True)
    pool = CandidatePool(pool_q, F)
    raw_pool = raw_bits = None
    if {"raw_parameter"} & set(methods):
        raw_params = _raw_parameter_bank(model, rng)
        raw_pool = CandidatePool(pool_q, evaluate_bank(raw_params, pool_q))
        raw_bits = pack(occupancy_grid(raw_params))

    real_envs, real_subject = [], {}
    if "real" in settings or "nearest_real" in methods:
        if not args.data_dir.is_dir():
            raise SystemExit(f"--data-dir {args.data_dir} is not a folder (learning-rom .mat files)")
        recs = load_learning_rom_dir(args.data_dir)
        real_envs = [fit_envelope(r.q, name=r.name) for r in recs]
        real_subject = {r.name: r.subject for r in recs}
        if not real_envs:
            raise SystemExit(f"no learning-rom recordings in {args.data_dir}")
    real_truth = [RealTruth(e) for e in real_envs]
    real_F = np.stack([t.f(pool_q) for t in real_truth]) if real_envs else None
    real_bits = pack(np.stack([e.occupancy(16) for e in real_envs])) if real_envs else None
    sobol = SPACE.normalize(SPACE.sample_sobol(max(max_q, 1), seed=args.seed))

    refs, per_ref, ref_banks = None, None, {}  # ref_banks: excluded subject -> (pool, bits)
    if {"ours_references", "oracle_references"} & set(methods):
        from ..references import DEFAULT_PER_REFERENCE, load_references
        refs = load_references(args.references)
        per_ref = args.per_reference or (50 if args.quick else DEFAULT_PER_REFERENCE)
        if per_ref < 1:
            raise SystemExit(f"--per-reference must be >= 1; got {per_ref}")

    def reference_pool(subject):
        """The latent bank plus the references of everyone but ``subject``."""
        from ..references import reference_bank

        if subject not in ref_banks:
            ref_params, names = reference_bank(refs, per_ref, seed=args.seed,
                                               exclude_subjects={subject} if subject else ())
            results["settings"]["references"]["banks"][subject or "generated users"] = sorted(set(names))
            F_ref = evaluate_bank(ref_params, pool_q).astype(F.dtype)
            ref_banks[subject] = (CandidatePool(pool_q, np.concatenate([F, F_ref])),
                                  np.concatenate([bits, pack(occupancy_grid(ref_params))]))
        return ref_banks[subject]

    results = {"queries": counts, "settings": {"users": n_users, "max_queries": max_q, "pool": m_pool,
                                               "embeddings": model.num_embeddings, "belief": vars(cfg),
                                               "outcome_gamma": outcome_gamma,
                                               "quick": bool(args.quick), "seed": args.seed}}
    if refs is not None:
        results["settings"]["references"] = {
            "file": str(args.references or "shipped"), "per_reference": per_ref,
            "names": [r.name for r in refs], "subjects": [r.subject for r in refs],
            "leave_subject_out": True, "banks": {}}  # test subject -> references used
    per_user_rows = []

    def write():
        results["wall_time_s"] = time.time() - t_start
        (args.out / "results.json").write_text(json.dumps(results, indent=2) + "\n")

    def simulate(belief, truth_f, truth_bits, user_rng, bank_bits, chooser, retrieval=None):
        curve, extra = [], {k: [] for k in (retrieval or {})}
        def record():
            curve.append(float(iou_packed(pack(posterior_occupancy(belief.weights, bank_bits, n_cells))[None],
                                          truth_bits)[0]))
            for name, fn in (retrieval or {}).items():
                extra[name].append(fn(belief))
        if 0 in counts:
            record()
        used = np.zeros(pool.size, dtype=bool)
        for t in range(1, max_q + 1):
            j = chooser(belief, t, used)
            used[j] = True
            q = pool_q[j]
            y = int(user_rng.random() < expit(float(truth_f(q[None])[0]) / outcome_gamma))
            belief.update(int(j), y)
            if t in counts:
                record()
        return curve, extra

    beliefs = {}  # one per bank and configuration, reset per user: the tables and the
    # fast engine's policy tree (a few seconds at N = 10,000) are built once

    def belief_for(method, subject=None):
        key = {"bald": "bald", "raw_parameter": "raw"}.get(method, "latent")
        if method == "ours_references":
            key = ("references", subject)
        if key not in beliefs:
            if method == "ours_references":
                beliefs[key] = Belief(reference_pool(subject)[0], cfg)
            else:
                beliefs[key] = Belief(raw_pool if key == "raw" else pool,
                                      replace(cfg, acquisition="bald") if key == "bald" else cfg)
        beliefs[key].reset()
        return beliefs[key]

    def active(belief, t, used):
        return belief.next_query()[0]

    def space_filling(belief, t, used):
        d = np.linalg.norm(pool.normalized - sobol[t - 1], axis=1)
        d[used] = np.inf
        return int(np.argmin(d))

    for setting in settings:
        users = _users(setting, n_users, args.seed, real_envs)
        curves = {m: [] for m in methods}
        bar = tqdm(users, desc=setting, unit="user")
        for ui, (uname, f_true, occ, real_name) in enumerate(bar):
            truth_bits = pack(occ)
            seed_u = [args.seed, SETTINGS.index(setting), ui]
            if "oracle" in methods:
                curves["oracle"].append([float(iou_packed(bits, truth_bits).max())] * len(counts))
            if "oracle_references" in methods:
                try:  # e.g. every reference is of this user's own subject
                    ref_bits = reference_pool(real_subject.get(real_name))[1]
                    curves["oracle_references"].append(
                        [float(iou_packed(ref_bits, truth_bits).max())] * len(counts))
                except Exception as e:  # recorded; the benchmark goes on
                    results.setdefault("failures", []).append(
                        {"setting": setting, "user": uname, "method": "oracle_references",
                         "error": f"{type(e).__name__}: {e}"})
            retrieval = {}
            if "nearest_generated" in methods:
                retrieval["nearest_generated"] = lambda b: float(
                    iou_packed(bits[int(np.argmax(b.logits))][None], truth_bits)[0])
            if "nearest_real" in methods and real_envs:
                keep = np.array([e.name != real_name for e in real_envs])

                def nearest_real(b, keep=keep, truth_bits=truth_bits):
                    ll = np.zeros(len(real_envs))
                    for ob in b.history:
                        ll += b.log_likelihood(real_F[:, ob.index], ob.y)
                    ll[~keep] = -np.inf
                    return float(iou_packed(real_bits[int(np.argmax(ll))][None], truth_bits)[0])
                retrieval["nearest_real"] = nearest_real
            subject = real_subject.get(real_name)  # None for generated users
            for method in [m for m in methods
                           if m in ("ours", "bald", "space_filling", "raw_parameter", "ours_references")]:
                user_rng = np.random.default_rng(seed_u + [METHODS.index(method)])
                try:
                    b = belief_for(method, subject)
                    chooser = space_filling if method == "space_filling" else active
                    bank = raw_bits if method == "raw_parameter" else bits
                    if method == "ours_references":
                        bank = reference_pool(subject)[1]
                    curve, extra = simulate(b, f_true, truth_bits, user_rng, bank, chooser,
                                            retrieval if method == "ours" else None)
                    curves[method].append(curve)
                    for k, v in extra.items():
                        curves[k].append(v)
                except Exception as e:  # a failed run is recorded and the benchmark goes on
                    results.setdefault("failures", []).append(
                        {"setting": setting, "user": uname, "method": method, "error": f"{type(e).__name__}: {e}"})
            for m in methods:
                if len(curves[m]) > 0 and len(curves[m]) == ui + 1:
                    per_user_rows.append([setting, uname, m] + curves[m][-1])
            results[setting] = {m: np.mean(np.asarray(c), axis=0).round(5).tolist()
                                for m, c in curves.items() if c}
            write()
            bar.set_postfix({m: f"{np.mean([c[-1] for c in curves[m]]):.3f}" for m in ("ours", "oracle")
                             if curves.get(m)})

    with open(args.out / "active.csv", "w", newline="") as fh:
        wtr = csv.writer(fh)
        wtr.writerow(["setting", "user", "method"] + [f"iou@{c}" for c in counts])
        wtr.writerows(per_user_rows)
    write()
    _plot(results, settings, args.out / "active.png")
    print(f"\nIoU by number of queries ({n_users} users per setting), wall time {time.time() - t_start:.0f} s")
    for setting in settings:
        print(f"  {setting}:")
        for m, c in results.get(setting, {}).items():
            print(f"    {m:18s} " + " ".join(f"{v:.3f}" for v in c))
    print(f"wrote {args.out / 'results.json'}, active.csv, active.png")
    return 0


def _plot(results, settings, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(settings), figsize=(5 * len(settings), 4), squeeze=False)
    x = results["queries"]
    for ax, setting in zip(axes[0], settings):
        for m, c in results.get(setting, {}).items():
            ax.plot(x, c, label=m, ls="--" if m.startswith("oracle") else "-")
        ax.set_title(setting.replace("_", " "))
        ax.set_xlabel("queries")
        ax.set_ylabel("IoU")
        ax.set_ylim(0, 1)
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
