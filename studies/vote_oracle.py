"""Is the best single bank member the ceiling of the belief's estimate? The vote oracle.

    .venv/bin/python studies/vote_oracle.py [DATA_DIR] [--candidates 64,128,256,512] [--steps 200,400]
        [--generated 8] [--out OUT.json [--resume]]

The belief's estimate is the 1/2 level set of a weighted vote of its members' envelopes
(``bench_active.posterior_occupancy``). The README's "oracle" is the best IoU of any
*single* member with the truth; a vote of several members can carve shapes none of them
has (a majority of boxes that overlap in a thin band is that band), so the single-member
oracle is not a ceiling of the estimate. This script measures how far above it a vote
can go: for each truth it searches for weights w on the simplex that maximise the IoU of
{sum_i w_i occ_i >= 1/2} with the truth's occupancy on the 16^4 grid -- Adam on a soft
IoU (the vote through a sigmoid of temperature annealed from 0.2 to 0.01), over the k
members of best IoU together with the k of best recall, once for each k of ``--candidates``
and schedule of ``--steps`` (the search is not convex: a larger set or a longer schedule
is not always better), starting from weights
softmax(IoU / 0.02) and keeping the best hard IoU seen (the best single member counts as
seen). A search, so a lower bound of the vote's ceiling; never below the single oracle.

Truths: every learning-rom arm in DATA_DIR (the one-class SVM envelope, as ``bench
active``'s real setting), with the shipped latent bank and with that bank plus the
shipped references of the other subjects (``bench active``'s ``ours_references`` bank,
perturbation seed 0); and ``--generated`` users of the test population (calibrate's
``population:I``), latent bank only, for comparison. Writes per truth: the single
oracle, the vote oracle, how many members carry 1% of the weight or more, and the fill
ratio of the vote's set; and (unless ``--no-posterior``) the *posterior limit*: the IoU of
the estimate of calibrate's belief for a real participant (lapse 0.05) after 20, 100, 400
and all 4,096 outcomes of bench active's pool in a random order, and of its most probable
member at the end -- where more outcomes take the posterior, which concentrates on the
member of best likelihood rather than of best IoU. A diagnosis: nothing is fitted to the
arms or shipped.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np


def member_stats(bits: np.ndarray, truth: np.ndarray, n_cells: int, chunk: int = 1024):
    """Every member's (IoU, recall, size) with the truth (n_cells,) bool; ``bits``: packed
    occupancy rows (B, n_cells / 8), unpacked ``chunk`` rows at a time."""
    t = truth.astype(np.float32)
    n_t = float(t.sum())
    inter, size = np.empty(len(bits)), np.empty(len(bits))
    for s in range(0, len(bits), chunk):
        o = np.unpackbits(bits[s:s + chunk], axis=1, count=n_cells).astype(np.float32)
        inter[s:s + chunk] = o @ t
        size[s:s + chunk] = o.sum(1)
    return inter / np.maximum(size + n_t - inter, 1), inter / max(n_t, 1), size


def candidates(stats, k: int) -> np.ndarray:
    """Indices of the k members of best IoU and the k of best recall (ties: smaller first),
    from :func:`member_stats`."""
    iou, recall, size = stats
    return np.union1d(np.argsort(-iou, kind="stable")[:k], np.lexsort((size, -recall))[:k])


def vote_search(occ: np.ndarray, truth: np.ndarray, start_iou: np.ndarray, steps: int,
                seed: int = 0) -> tuple[float, np.ndarray]:
    """Best hard IoU of a vote {w @ occ >= 1/2} found by Adam on a soft IoU, and its w.

    occ (K, C) float32 in {0, 1}; truth (C,) bool; ``start_iou`` (K,): each row's own IoU.
    The weights start at softmax(IoU / 0.02) and the best single row counts as found, so
    the result is at least its IoU."""
    import torch

    g = torch.Generator().manual_seed(seed)
    O = torch.from_numpy(occ)
    t = torch.from_numpy(truth.astype(np.float32))
    # start spread over the members near the best (a vote of one member is saturated: no
    # gradient), and count the best member alone as found
    theta = (torch.from_numpy(np.asarray(start_iou, np.float32)) - float(np.max(start_iou))) / 0.02
    theta = theta + 0.01 * torch.randn(occ.shape[0], generator=g)
    theta.requires_grad_(True)
    opt = torch.optim.Adam([theta], lr=0.1)

    def hard(w):
        v = (w @ O) >= 0.5
        inter = float((v & (t > 0)).sum())
        union = float((v | (t > 0)).sum())
        return inter / max(union, 1.0)

    with torch.no_grad():
        best_w = torch.zeros(occ.shape[0])
        best_w[int(np.argmax(start_iou))] = 1.0
        best = hard(best_w)
    for step in range(steps):
        tau = 0.2 * (0.01 / 0.2) ** (step / max(steps - 1, 1))
        w = torch.softmax(theta, 0)
        s = torch.sigmoid((w @ O - 0.5) / tau)
        inter = (s * t).sum()
        loss = -inter / (s.sum() + t.sum() - inter)
        opt.zero_grad()
        loss.backward()
        opt.step()
        if step % 10 == 9 or step == steps - 1:
            with torch.no_grad():
                w = torch.softmax(theta, 0)
                h = hard(w)
                if h > best:
                    best, best_w = h, w.clone()
    return best, best_w.numpy()


POSTERIOR_COUNTS = (20, 100, 400, 4096)


def posterior_limit(pool, bits: np.ndarray, truth_bits: np.ndarray, f_pool: np.ndarray, *, seed,
                    counts=POSTERIOR_COUNTS) -> dict:
    """Where the belief goes with more outcomes: calibrate's belief for a real participant
    (``BeliefConfig(lapse=0.05)``) updated with one outcome per pool candidate (bench
    active's sigmoid draw, u < sigmoid(f / gamma)) in a random order, and its estimate's
    IoU after each of ``counts`` outcomes (the last: every candidate); the IoU of the
    member of largest posterior weight at the end, and how many members carry 1% of it.
    The posterior after all outcomes does not depend on their order."""
    from scipy.special import expit

    from reach_drake.belief import Belief, BeliefConfig
    from reach_drake.studies.bench_active import iou_packed, pack, posterior_vote

    cfg = BeliefConfig(lapse=0.05, tree_depth=0)
    belief = Belief(pool, cfg)
    rng = np.random.default_rng(seed)
    ys = (rng.random(pool.size) < expit(f_pool / cfg.gamma)).astype(int)
    order = rng.permutation(pool.size)
    iou = {}
    for k, j in enumerate(order, 1):
        belief.update(int(j), int(ys[j]))
        if k in counts or k == pool.size:
            vote = posterior_vote(belief.weights, bits, 16**4)
            iou[str(k)] = round(float(iou_packed(pack(vote >= 0.5)[None], truth_bits)[0]), 4)
    w = belief.weights
    member = iou_packed(bits[[int(np.argmax(w))]], truth_bits)[0]
    return {"iou": iou, "map_member_iou": float(member), "members_over_1pct": int((w >= 0.01).sum())}


def main(argv=None) -> int:
    from reach_drake.belief import CandidatePool
    from reach_drake.body import SignedDistanceEnvelope
    from reach_drake.envelopes import DEFAULT_DATA_DIR, fit_envelope, load_learning_rom_dir
    from reach_drake.field import evaluate, evaluate_bank, occupancy_grid
    from reach_drake.latent import load_model
    from reach_drake.population import TEST_POPULATION_SEED, fill_ratio, generate
    from reach_drake.references import (DEFAULT_PER_REFERENCE, load_references, own_subjects_in_folder,
                                        reference_bank)
    from reach_drake.results import atomic_write_json
    from reach_drake.space import SPACE
    from reach_drake.studies import resumed_json
    from reach_drake.studies.bench_active import pack

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("data_dir", nargs="?", type=Path, default=DEFAULT_DATA_DIR)
    ap.add_argument("--candidates", default="64,128,256,512",
                    help="comma-separated sizes k: one search over the k members of best IoU and the k of "
                         "best recall for each; the vote oracle is the best (default: %(default)s)")
    ap.add_argument("--steps", default="200,400",
                    help="comma-separated Adam schedules (steps of one annealing), one search each (default: %(default)s)")
    ap.add_argument("--generated", type=int, default=8, help="generated test users (default: %(default)s)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the pool and the outcome draws (default: %(default)s)")
    ap.add_argument("--no-posterior", action="store_true",
                    help="skip the posterior limit (the belief after every pool candidate's outcome)")
    ap.add_argument("--out", type=Path, default=None,
                    help="write the rows to this JSON file (rewritten atomically after each truth, "
                         '"complete": false until the last)')
    ap.add_argument("--resume", action="store_true",
                    help="keep the truths already in --out (a run of the same arguments) and do the rest")
    a = ap.parse_args(argv)
    if not a.data_dir.is_dir():
        ap.error(f"{a.data_dir} is not a folder of learning-rom .mat files")
    try:
        ks = [int(x) for x in a.candidates.split(",") if x]
        step_list = [int(x) for x in a.steps.split(",") if x]
    except ValueError:
        ks, step_list = [], []
    if not ks or min(ks) < 2 or not step_list or min(step_list) < 10 or a.generated < 0:
        ap.error(f"need --candidates of sizes >= 2, --steps >= 10 and --generated >= 0; "
                 f"got {a.candidates!r}, {a.steps!r}, {a.generated}")
    config = {"data_dir": str(a.data_dir), "candidates": ks, "steps": step_list, "generated": a.generated,
              "seed": a.seed, "posterior": not a.no_posterior}
    out = {"command": " ".join(["studies/vote_oracle.py"] + (argv if argv is not None else sys.argv[1:])),
           "config": config, "candidates": ks, "steps": step_list, "rows": [], "complete": False}
    previous = resumed_json(ap, a.out, a.resume, config, key="config")
    if previous is not None:
        out["rows"] = previous["rows"]
        print(f"resuming: {len(out['rows'])} truths already in {a.out}", flush=True)
    import torch

    torch.set_num_threads(1)
    t0 = time.time()
    n_cells = 16**4
    q = SPACE.grid(16)
    model = load_model(None)
    latent_bits = pack(occupancy_grid(model.decode()))
    pool_q = CandidatePool.sample_configs(4096, a.seed)  # bench active's pool
    latent_F = model.field_values(pool_q)
    recs = load_learning_rom_dir(a.data_dir)
    refs = load_references(None)
    truths = []  # (label, kind, truth occupancy, truth field on the pool, bank name, bits, F)
    ref_banks = {}  # left-out subjects -> (bits, F): one bank per subject, not per arm
    for r in recs:
        env = fit_envelope(r.q, name=r.name)
        truth, f_pool = env.decision(q) >= 0, SignedDistanceEnvelope(env).f(pool_q)
        gone = frozenset(own_subjects_in_folder(refs, recs, r.subject))
        if gone not in ref_banks:
            params, _ = reference_bank(refs, DEFAULT_PER_REFERENCE, seed=0, exclude_subjects=gone)
            ref_banks[gone] = (np.concatenate([latent_bits, pack(occupancy_grid(params))]),
                               np.concatenate([latent_F, evaluate_bank(params, pool_q).astype(latent_F.dtype)]))
        ref_bits, ref_F = ref_banks[gone]
        truths += [(r.name, "real", truth, f_pool, "latent", latent_bits, latent_F),
                   (r.name, "real", truth, f_pool, "latent+references", ref_bits, ref_F)]
    if a.generated:
        pop = generate(a.generated, seed=TEST_POPULATION_SEED)
        for i in range(a.generated):
            truths.append((f"population:{i}", "generated", occupancy_grid(pop.params[i]),
                           evaluate(pop.params[i], pool_q), "latent", latent_bits, latent_F))
    done = {(r["truth"], r["bank"]) for r in out["rows"]}
    for t_index, (label, kind, truth, f_pool, bank, bits, F) in enumerate(truths):
        if (label, bank) in done:
            continue
        stats = member_stats(bits, truth, n_cells)
        iou = stats[0]
        by_k, best = {}, None
        for k in ks:  # one search per candidate-set size and schedule; the vote oracle is the best
            idx = candidates(stats, k)
            occ = np.unpackbits(bits[idx], axis=1, count=n_cells).astype(np.float32)
            for steps in step_list:
                vote, w = vote_search(occ, truth, iou[idx], steps)
                by_k[f"{k}/{steps}"] = float(vote)
                if best is None or vote > best[0]:
                    best = (vote, w, occ, idx.size)
        vote, w, occ, n_idx = best
        v = (w.astype(np.float32) @ occ) >= 0.5
        row = {"truth": label, "kind": kind, "bank": bank, "truth_fill": float(fill_ratio(truth)),
               "single_oracle": float(iou.max()), "vote_oracle": float(vote), "vote_by_search": by_k,
               "members_over_1pct": int((w >= 0.01).sum()), "vote_fill": float(fill_ratio(v)) if v.any() else 0.0,
               "candidates": int(n_idx)}
        if not a.no_posterior:
            row["posterior_limit"] = posterior_limit(CandidatePool(pool_q, F), bits, pack(truth), f_pool,
                                                     seed=[a.seed, t_index])
        out["rows"].append(row)
        print(f"{label:32s} {bank:18s} single {row['single_oracle']:.3f} vote {row['vote_oracle']:.3f} "
              f"({row['members_over_1pct']} members >= 1%; fill truth {row['truth_fill']:.2f} vote {row['vote_fill']:.2f})"
              + ("" if a.no_posterior else
                 f"; posterior after {POSTERIOR_COUNTS} random outcomes {row['posterior_limit']['iou']}, "
                 f"its MAP member {row['posterior_limit']['map_member_iou']:.3f}"), flush=True)
        out["wall_s"] = time.time() - t0
        if a.out:
            atomic_write_json(a.out, out)
    summary = {}
    for kind, bank in sorted({(r["kind"], r["bank"]) for r in out["rows"]}):
        rs = [r for r in out["rows"] if r["kind"] == kind and r["bank"] == bank]
        summary[f"{kind}/{bank}"] = {"single_oracle": float(np.mean([r["single_oracle"] for r in rs])),
                                     "vote_oracle": float(np.mean([r["vote_oracle"] for r in rs])), "n": len(rs)}
        if not a.no_posterior:
            summary[f"{kind}/{bank}"]["posterior_limit"] = {
                str(c): float(np.mean([r["posterior_limit"]["iou"][str(c)] for r in rs])) for c in POSTERIOR_COUNTS}
            summary[f"{kind}/{bank}"]["map_member_iou"] = float(np.mean([r["posterior_limit"]["map_member_iou"] for r in rs]))
        m = summary[f"{kind}/{bank}"]
        print(f"mean {kind}/{bank}: single {m['single_oracle']:.3f} vote {m['vote_oracle']:.3f} ({len(rs)} truths)"
              + ("" if a.no_posterior else f"; posterior limit {m['posterior_limit']}, MAP member {m['map_member_iou']:.3f}"))
    out["summary"], out["wall_s"], out["complete"] = summary, time.time() - t0, True
    if a.out:
        atomic_write_json(a.out, out)
        print(f"wrote {a.out} ({out['wall_s']:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
