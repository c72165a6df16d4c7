"""``reach-drake bench speed``: calibration-cycle rate of the belief, fast vs dense engine.

A cycle is what the robot does between two reach attempts: the tempered update with the
last outcome (Eq. 13-14) and the choice of the next query (Eq. 11-12, gate, minimum
distance), i.e. ``Belief.update`` + ``Belief.select_queries(1)``.

The bank is N embeddings' fields on M pool configurations: by default N random
compositional fields (:func:`synthetic_bank`); with ``--model`` the decoded training
embeddings of a trained latent model (:func:`model_bank`). Simulated participants are
held-out fields (:func:`ground_truth_fields`) whose outcomes are drawn from the
observation model, y ~ Bernoulli(sigmoid(f_true(q) / gamma)), with a seeded generator.

The fast and the dense engine run in lockstep on the same history (the dense engine's
pick is executed, both are updated with the same outcome), so every cycle compares the
two picks. Each engine's own work is timed; ``OUT/results.json`` holds ``fast_hz``,
``dense_hz`` and ``same_choice_fraction`` plus the run's details.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import numpy as np


@dataclass
class Bank:
    """Field values of a bank of embeddings on a candidate pool.

    Attributes:
        configs: (M, 4) pool configurations [rad].
        F: (N, M) float32 field values [rad].
        source: where the fields come from (for the results record).
    """

    configs: np.ndarray
    F: np.ndarray
    source: str


def random_fields(n: int, seed: int):
    """n random compositional fields (a FieldParams batch): boxes inside the joint space
    (each bound moved inward by up to 40% of the joint's range), asymmetric weights in
    [0.5, 1.5], and the default primitive layout (3 subtractive, 2 additive per joint
    pair) with uniform centres, scales in [0.15, 0.65] rad, any rotation, amplitudes in
    [0, 0.6]."""
    import numpy as np

    from ..field import FieldParams, default_structure
    from ..space import SPACE

    rng = np.random.default_rng(seed)
    pairs, signs = default_structure()
    k = len(signs)
    return FieldParams(
        lower=SPACE.lower + rng.random((n, 4)) * 0.4 * SPACE.span,
        upper=SPACE.upper - rng.random((n, 4)) * 0.4 * SPACE.span,
        weights=0.5 + rng.random((n, 4)),
        centers=SPACE.lower[pairs] + rng.random((n, k, 2)) * SPACE.span[pairs],
        scales=0.15 + 0.5 * rng.random((n, k, 2)),
        rotations=rng.uniform(-np.pi, np.pi, (n, k)),
        amplitudes=0.6 * rng.random((n, k)),
        signs=signs, pairs=pairs)


def _evaluate_bank(params, configs, desc: str, progress: bool):
    """(B, M) float32 values of a FieldParams batch at configs, in blocks with a progress bar."""
    import numpy as np
    from tqdm import tqdm

    from ..field import evaluate

    b = len(params)
    out = np.empty((b, len(configs)), np.float32)
    block = 64
    with tqdm(total=b, desc=desc, unit="field", disable=not progress) as bar:
        for s in range(0, b, block):
            out[s:s + block] = evaluate(params[s:s + block], configs, chunk=1)
            bar.update(min(block, b - s))
    return out


def synthetic_bank(n: int, m: int, seed: int, *, progress: bool = True) -> Bank:
    """N = n random fields (:func:`random_fields`) on m uniform pool configurations."""
    from ..belief import CandidatePool

    configs = CandidatePool.sample_configs(m, seed)
    F = _evaluate_bank(random_fields(n, seed), configs, "synthetic bank", progress)
    return Bank(configs=configs, F=F, source=f"synthetic (random fields, seed {seed})")


def model_bank(path: str | Path, m: int, seed: int) -> Bank:
    """All training embeddings of the latent model at ``path`` decoded on m pool configurations."""
    from ..belief import CandidatePool
    from ..latent.model import load_model

    model = load_model(path)
    configs = CandidatePool.sample_configs(m, seed)
    return Bank(configs=configs, F=model.field_values(configs),
                source=f"latent model {path} ({model.num_embeddings} embeddings)")


def ground_truth_fields(k: int, configs, seed: int, *, population: bool, progress: bool = True):
    """(k, M) held-out participants' true fields on the pool: random fields like the
    synthetic bank's, or (``population=True``, for a trained model's bank) synthetic users
    from :func:`reach_drake.population.generate`; ``seed`` differs from the bank's."""
    if population:
        from ..population import generate

        params = generate(k, seed=seed).params
    else:
        params = random_fields(k, seed)
    return _evaluate_bank(params, configs, "participants", progress)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", type=Path, required=True, help="folder for results.json")
    p.add_argument("--n", type=int, default=10_000, help="embeddings in the synthetic bank (default: %(default)s)")
    p.add_argument("--m", type=int, default=4096, help="candidate configurations (default: %(default)s)")
    p.add_argument("--cycles", type=int, default=1000, help="calibration cycles in total (default: %(default)s)")
    p.add_argument("--session", type=int, default=100,
                   help="queries per simulated session, the paper's Fig. 5 budget (default: %(default)s)")
    p.add_argument("--seed", type=int, default=0, help="seed of pool, bank, participants and outcomes")
    p.add_argument("--model", type=Path, default=None,
                   help="latent-model checkpoint: use its decoded training embeddings as the bank "
                        "instead of synthetic fields (--n is then ignored)")
    p.add_argument("--threads", type=int, default=2,
                   help="BLAS/torch threads for the process and the dense engine (default: %(default)s)")
    p.add_argument("--gamma", type=float, default=None, help="boundary softness [rad] (default: BeliefConfig)")
    p.add_argument("--eta", type=float, default=None, help="likelihood tempering (default: BeliefConfig)")
    p.add_argument("--delta", type=float, default=None, help="entropy gate [rad] (default: BeliefConfig)")
    p.add_argument("--min-distance", type=float, default=None,
                   help="minimum query distance, normalised units (default: BeliefConfig)")
    p.add_argument("--acquisition", choices=("entropy", "bald"), default="entropy")
    p.add_argument("--tree-depth", type=int, default=None,
                   help="fast engine's policy-tree depth (default: BeliefConfig)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")


def run(args) -> int:
    import os
    import platform
    import sys
    import time
    from dataclasses import asdict, replace

    import numpy as np
    from scipy.special import expit
    from threadpoolctl import threadpool_limits
    from tqdm import tqdm

    from ..belief import Belief, BeliefConfig, CandidatePool

    for name in ("n", "m", "cycles", "session", "threads"):
        if getattr(args, name) < 1:
            raise SystemExit(f"--{name} must be >= 1; got {getattr(args, name)}")
    overrides = {k: v for k, v in {"gamma": args.gamma, "eta": args.eta, "delta": args.delta,
                                   "min_distance": args.min_distance,
                                   "tree_depth": args.tree_depth}.items() if v is not None}
    try:
        fast_cfg = BeliefConfig(acquisition=args.acquisition, **overrides)
    except ValueError as e:
        raise SystemExit(f"bad belief setting: {e}") from None
    # the dense reference runs at the process's thread count (its products are large)
    dense_cfg = replace(fast_cfg, method="dense", blas_threads=None)
    progress = not args.quiet
    wall0 = time.perf_counter()
    with threadpool_limits(limits=args.threads):
        try:
            import torch

            torch.set_num_threads(args.threads)
        except ImportError:  # pragma: no cover - torch is a dependency
            pass
        t0 = time.perf_counter()
        if args.model is not None:
            try:
                bank = model_bank(args.model, args.m, args.seed)
            except (FileNotFoundError, ValueError) as e:
                raise SystemExit(f"--model: {e}") from None
        else:
            bank = synthetic_bank(args.n, args.m, args.seed, progress=progress)
        sessions = -(-args.cycles // args.session)
        truth = ground_truth_fields(min(sessions, 32), bank.configs, args.seed + 1,
                                    population=args.model is not None, progress=progress)
        bank_s = time.perf_counter() - t0

        pool = CandidatePool(bank.configs, bank.F)
        n, m = pool.n_fields, pool.size
        del bank
        t0 = time.perf_counter()
        fast = Belief(pool, fast_cfg)  # tables and the policy tree for the uniform prior
        fast_setup_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        dense = Belief(pool, dense_cfg)
        dense_setup_s = time.perf_counter() - t0

        rng = np.random.default_rng(args.seed + 2)
        t_fast = np.zeros(args.cycles)
        t_dense = np.zeros(args.cycles)
        same = np.zeros(args.cycles, dtype=bool)
        tree = np.zeros(args.cycles, dtype=bool)
        err = bound = 0.0
        c = 0
        bar = tqdm(total=args.cycles, desc="cycles", disable=not progress)
        for s in range(sessions):
            f_true = truth[s % len(truth)]
            fast.reset()
            dense.reset()
            for _ in range(min(args.session, args.cycles - c)):
                t = time.perf_counter()
                jf = int(fast.select_queries(1)[0])
                t_fast[c] += time.perf_counter() - t
                t = time.perf_counter()
                jd = int(dense.select_queries(1)[0])
                t_dense[c] += time.perf_counter() - t
                same[c] = jf == jd
                tree[c] = fast.last_selection.from_tree
                if not tree[c]:
                    p_fast, b = fast.predictive_estimate()
                    err = max(err, float(np.max(np.abs(p_fast - dense.predictive_estimate()[0]))))
                    bound = max(bound, b)
                y = int(rng.random() < expit(float(f_true[jd]) / fast_cfg.gamma))
                t = time.perf_counter()
                fast.update(jd, y)
                t_fast[c] += time.perf_counter() - t
                t = time.perf_counter()
                dense.update(jd, y)
                t_dense[c] += time.perf_counter() - t
                c += 1
                bar.update()
        bar.close()

    off_tree = ~tree
    res = {
        "fast_hz": float(args.cycles / t_fast.sum()),
        "dense_hz": float(args.cycles / t_dense.sum()),
        "same_choice_fraction": float(same.mean()),
        "n": int(n), "m": int(m), "cycles": int(args.cycles), "sessions": int(sessions),
        "session_length": int(args.session),
        "max_pbar_error": err,
        "max_pbar_bound": bound,
        "fast_cycle_ms": {q: float(1e3 * np.percentile(t_fast, v))
                          for q, v in (("p50", 50), ("p90", 90), ("p99", 99), ("max", 100))},
        "fast_hz_tree_cycles": float(tree.sum() / t_fast[tree].sum()) if tree.any() else None,
        "fast_hz_other_cycles": float(off_tree.sum() / t_fast[off_tree].sum()) if off_tree.any() else None,
        "tree_cycle_fraction": float(tree.mean()),
        "bank_s": bank_s, "fast_setup_s": fast_setup_s, "dense_setup_s": dense_setup_s,
        "wall_s": time.perf_counter() - wall0,
        "bank": "model" if args.model is not None else "synthetic",
        "model": None if args.model is None else str(args.model),
        "seed": int(args.seed),
        "threads": int(args.threads),
        "belief_config": asdict(fast_cfg),
        "load_average_1min": os.getloadavg()[0] if hasattr(os, "getloadavg") else None,
        "python": platform.python_version(), "numpy": np.__version__,
        "platform": platform.platform(), "argv": sys.argv[1:],
    }
    print(f"N={n} embeddings, M={m} candidates, {args.cycles} cycles in {sessions} sessions "
          f"of <= {args.session}")
    print(f"fast  engine: {res['fast_hz']:10.1f} cycles/s  (setup {fast_setup_s:.1f} s, "
          f"median cycle {res['fast_cycle_ms']['p50']:.3f} ms, p99 {res['fast_cycle_ms']['p99']:.2f} ms)")
    print(f"dense engine: {res['dense_hz']:10.1f} cycles/s  (setup {dense_setup_s:.1f} s)")
    print(f"same_choice_fraction = {res['same_choice_fraction']:.4f}; max |p_bar_fast - p_bar_dense| "
          f"= {err:.2e} (bound {bound:.2e}); target fast >= 2000 cycles/s")
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "results.json").write_text(json.dumps(res, indent=2) + "\n")
    return 0
