"""What a bank with the references costs: memory of the bank and of a belief on it, and the
time to draw it.

    .venv/bin/python studies/bank_costs.py

At full size (the shipped latent model's 10,000 embeddings, the shipped references at 500
members each, bench active's 4,096-candidate pool): the resident-memory growth of the
pool's field table with the references, then of a belief on it with the paper's entropy,
with BALD and with BALD and the lapse 0.05 (after its first pick); then the wall time of
``references.with_references`` the first time and a second time with the same bank (drawn
once per process). A diagnosis for the README's sizes; about half a minute.
"""

from __future__ import annotations

import os
import sys
import time


def rss_gb() -> float:
    """The process's resident memory [GiB] (Linux /proc)."""
    with open(f"/proc/{os.getpid()}/statm") as fh:
        return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**30


def main(argv=None) -> int:
    import argparse

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.parse_args(argv)

    import numpy as np

    from reach_drake.belief import Belief, BeliefConfig, CandidatePool
    from reach_drake.field import evaluate_bank
    from reach_drake.latent import load_model
    from reach_drake.references import load_references, prior_logits, reference_bank, with_references

    model = load_model(None)
    pool_q = CandidatePool.sample_configs(4096, seed=0)
    F = model.field_values(pool_q)
    extra, _ = reference_bank(load_references(), seed=0)
    r0 = rss_gb()
    pool = CandidatePool(pool_q, np.concatenate([F, evaluate_bank(extra, pool_q).astype(F.dtype)]))
    print(f"pool with the references (N = {pool.n_fields}): +{rss_gb() - r0:.2f} GiB")
    prior = prior_logits(len(F), pool.n_fields - len(F))
    beliefs = []  # kept alive, so each growth is that belief's own
    for name, cfg in (("entropy", BeliefConfig()), ("BALD", BeliefConfig(acquisition="bald")),
                      ("BALD, lapse 0.05", BeliefConfig(acquisition="bald", lapse=0.05))):
        r0 = rss_gb()
        beliefs.append(Belief(pool, cfg, prior))
        beliefs[-1].next_query()
        print(f"belief, {name}: +{rss_gb() - r0:.2f} GiB")
    for label in ("first", "second (same bank)"):
        t0 = time.perf_counter()
        with_references(model, exclude_subjects=["Subject0"])
        print(f"with_references, {label}: {time.perf_counter() - t0:.2f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
