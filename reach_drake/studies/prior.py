"""``reach-drake study prior``: IoU after 0, 10 and 20 queries from uniform, grid and text priors
(the paper's Table II).

Users (held out; never in training):

* ``generated`` -- in-distribution generated users (:func:`reach_drake.population.generate`,
  a test seed) described in text from their condition and severity (:func:`describe`:
  "moderate frozen shoulder", "C6 spinal cord injury", ...; severity s in [0, 1/3),
  [1/3, 2/3), [2/3, 1] -> mild / moderate / severe);
* ``ood`` -- out-of-distribution users (:func:`reach_drake.population.generate_ood`): unseen
  conditions, mixtures of two conditions (both described, joined by "and") and extreme
  severities ("very severe ...");
* ``real`` -- the learning-rom arms in ``--data-dir`` (one-class-SVM envelopes, as in
  ``bench active``): impaired arms described as "a brace emulating hemiplegia on the
  <side> arm", healthy arms as "a healthy adult with no impairment".

Methods, each the belief over the latent model's embeddings (prior log-weights from
:mod:`reach_drake.priors`) followed by the same active loop (gated entropy,
min-distance) for 20 queries:

* ``uniform`` -- zeros;
* ``grid`` -- the uniform prior updated with the outcomes of the 6 grid queries of
  :func:`reach_drake.priors.grid_queries` (so its IoU@0 is after those 6 physical
  queries, as in the paper's Table II, and IoU@10 / @20 after 6 + 10 / 6 + 20);
* ``text`` -- :func:`reach_drake.priors.text_prior` of the user's description (reasoner ->
  decoder inversion -> box-bound likelihood), no physical query before IoU@0;
* ``text_no_inversion`` -- ablation: the same kernel centred on the reasoner's bounds
  directly, without the inversion through the decoder.

Pairing: every method sees the same users and the same outcome draws -- per user, one
uniform number u_j per pool candidate is drawn (seeded by the user's key), and an attempt
at candidate j succeeds iff u_j < sigmoid(f_true(q_j) / gamma) (BeliefConfig's gamma) --
so two methods asking the same query get the same answer. IoU is that of the posterior
occupancy vote (``bench active``'s estimate) with the user's true envelope on the 16^4
grid. 95% confidence intervals are Student-t intervals over users, for each method and
for the paired differences.

``OUT/results.json``: ``{"uniform": [iou0, iou10, iou20], "grid": [...], "text": [...],
"text_no_inversion": [...], "ci95": {method: [[lo, hi] x 3]}, "paired_differences":
{...}, "per_setting": {...}, "queries": [0, 10, 20], ...}`` plus ``OUT/prior.csv``; rows go
through :class:`reach_drake.results.ResultsRun` (``--resume``).
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

COUNTS = [0, 10, 20]
METHODS = ["uniform", "grid", "text", "text_no_inversion"]
SETTINGS = ["generated", "ood", "real"]
SETTING_SEEDS = {"generated": 101, "ood": 107}  # offsets from bench active's test seeds

_PHRASES = {
    "normal": "a healthy adult with no arm problems",
    "adhesive_capsulitis": "{sev} frozen shoulder",
    "stroke_hemiparesis": "{sev} hemiparesis after a stroke",
    "rotator_cuff_tear": "{sev} rotator cuff tear",
    "brachial_plexus_erb": "{sev} Erb's palsy",
    "elbow_flexion_contracture": "{sev} elbow flexion contracture",
    "duchenne_md": "{sev} Duchenne muscular dystrophy",
}


def _severity_word(s: float) -> str:
    return "mild" if s < 1 / 3 else ("moderate" if s < 2 / 3 else "severe")


def describe(condition: str, severity: float) -> str:
    """A plain-language description of a generated user's condition (module docstring)."""
    extreme = condition.endswith("@extreme")
    condition = condition.removesuffix("@extreme")
    if "+" in condition:
        return " and ".join(describe(c, severity) for c in condition.split("+"))
    if condition == "cervical_sci":
        level = "C7" if severity < 1 / 3 else ("C6" if severity < 2 / 3 else "C5")
        text = f"{level} spinal cord injury"
    else:
        text = _PHRASES.get(condition, "{sev} " + condition.replace("_", " ")).format(sev=_severity_word(severity))
    return ("very severe " + text.removeprefix("severe ")) if extreme else text


def add_arguments(p: argparse.ArgumentParser) -> None:
    from ..envelopes import DEFAULT_DATA_DIR
    from . import add_belief_arguments

    p.add_argument("--out", type=Path, required=True, help="output folder")
    p.add_argument("--data-dir", type=Path, default=DEFAULT_DATA_DIR,
                   help="learning-rom .mat files for the real users (default: %(default)s); files that "
                        "cannot be read, or give no envelope, are left out with their reason")
    p.add_argument("--model", type=Path, default=None, help="latent checkpoint (default: shipped model)")
    p.add_argument("--users", type=int, default=20, help="users per generated setting (default: %(default)s); "
                   "the real setting uses every arm once")
    p.add_argument("--pool", type=int, default=4096, help="candidate pool size (default: %(default)s)")
    p.add_argument("--seed", type=int, default=0,
                   help="seed of the test users, pool and outcome draws (default: %(default)s)")
    p.add_argument("--settings", default=",".join(SETTINGS), help="comma list (default: all)")
    p.add_argument("--quick", action="store_true",
                   help="smoke run: 2 generated users and 1 real arm, 512 candidates, 1,000 embeddings")
    p.add_argument("--resume", action="store_true", help="continue the rows in --out")
    p.add_argument("--temperature", type=float, default=None,
                   help="text prior kernel width tau (default: priors.TEXT_PRIOR_TEMPERATURE)")
    add_belief_arguments(p, ("gamma", "eta", "delta"), notes={
        "gamma": "the simulated outcomes keep BeliefConfig's default"})


def _ci(x: np.ndarray) -> list[float]:
    from scipy import stats

    x = np.asarray(x, float)
    if x.size < 2:
        return [float("nan"), float("nan")]
    h = stats.t.ppf(0.975, x.size - 1) * x.std(ddof=1) / np.sqrt(x.size)
    return [float(x.mean() - h), float(x.mean() + h)]


def _packed_bits(params, chunk: int = 500) -> np.ndarray:
    from ..field import occupancy_grid
    from .bench_active import pack

    n = params.batch_shape[0]
    return np.concatenate([pack(occupancy_grid(params[np.arange(s, min(s + chunk, n))]))
                           for s in range(0, n, chunk)])


def _users(setting: str, n: int, seed: int, real):
    """[(key suffix, name, description, f_true(q), truth occupancy (n^4,) bool, subject)]."""
    from ..field import evaluate, occupancy_grid
    from ..population import generate, generate_ood
    from .bench_active import TEST_SEED_OFFSET, RealTruth

    if setting == "real":
        out = []
        for env, rec in real:
            side = {"L": "left", "R": "right"}[rec.side]
            text = (f"a brace emulating hemiplegia on the {side} arm" if rec.condition == "impaired"
                    else "a healthy adult with no impairment")
            out.append((rec.name, rec.name, text, RealTruth(env).f, env.occupancy(16), rec.subject))
        return out
    gen = generate if setting == "generated" else generate_ood
    pop = gen(n, seed=TEST_SEED_OFFSET + seed + SETTING_SEEDS[setting])
    occ = occupancy_grid(pop.params)
    return [(str(i), f"{pop.conditions[i]}#{i}", describe(pop.conditions[i], float(pop.severity[i])),
             (lambda q, p=pop.params[i]: evaluate(p, np.atleast_2d(q))), occ[i], None) for i in range(n)]


def run(args) -> int:
    from ..results import UserError

    try:
        return _run(args)
    except UserError as e:
        print(f"reach-drake study prior: error: {e}", file=sys.stderr)
        return 2


def _run(args) -> int:
    import torch
    from scipy.special import expit

    from ..belief import Belief, BeliefConfig, CandidatePool
    from ..knowledge import load_knowledge_base
    from ..latent import load_model
    from ..priors import grid_queries, member_box_bounds_deg, snap_to_pool, text_prior, uniform_logits
    from ..results import ResultsRun, UserError
    from . import belief_config
    from .bench_active import iou_packed, pack, posterior_occupancy

    t_start = time.time()
    torch.set_num_threads(1)
    settings = [s for s in args.settings.split(",") if s]
    for s in settings:
        if s not in SETTINGS:
            raise UserError(f"unknown setting {s!r} in --settings; choose from {SETTINGS}")
    n_users, m_pool = args.users, args.pool
    if args.quick:
        n_users, m_pool = min(n_users, 2), min(m_pool, 512)
        settings = [s for s in settings if s != "ood"]
    if n_users < 1 or m_pool < 16:
        raise UserError(f"need --users >= 1 and --pool >= 16; got {n_users}, {m_pool}")
    try:
        model = load_model(args.model)
    except (FileNotFoundError, ValueError) as e:
        raise UserError(str(e)) from None
    if args.quick and model.num_embeddings > 1000:
        model.codes = model.codes[:1000]
    from ..priors import TEXT_PRIOR_TEMPERATURE

    tau = TEXT_PRIOR_TEMPERATURE if args.temperature is None else float(args.temperature)
    if not (np.isfinite(tau) and tau > 0):
        raise UserError(f"--temperature must be a positive number; got {args.temperature!r}")
    cfg = replace(belief_config(args), tree_depth=0)  # a new prior per user: no policy tree
    outcome_gamma = BeliefConfig().gamma

    real, skipped = [], {}
    if "real" in settings:
        from . import real_envelopes, real_recordings

        recs, unreadable = real_recordings(args.data_dir)  # one line naming the folder when bad
        if args.quick:
            recs = [r for r in recs if r.condition == "impaired"][:1] or recs[:1]
        envs, recs, skipped = real_envelopes(recs, args.data_dir, unreadable)
        real = list(zip(envs, recs))

    config = {"settings": settings, "users": n_users, "pool": m_pool, "seed": args.seed,
              "embeddings": model.num_embeddings, "latent_dim": model.latent_dim,
              "checkpoint": str(args.model or "shipped"), "belief": vars(cfg), "quick": bool(args.quick),
              "outcome_gamma": outcome_gamma, "temperature": tau, "counts": COUNTS, "methods": METHODS,
              "real": [r.name for _, r in real]}
    if skipped:  # unreadable files, recordings without an envelope: left out, with why
        config["skipped_recordings"] = skipped
    run_ = ResultsRun(args.out, command="study prior", config=config, resume=bool(args.resume))

    t0 = time.time()
    pool_q = CandidatePool.sample_configs(m_pool, seed=args.seed)
    pool = CandidatePool(pool_q, model.field_values(pool_q))
    params = model.decode()
    bits = _packed_bits(params)
    member_bounds = member_box_bounds_deg(model)
    grid_q = grid_queries(model.field_values)
    grid_idx = snap_to_pool(pool, grid_q)
    kb = load_knowledge_base()
    belief = Belief(pool, cfg)
    n_cells = 16**4
    print(f"model: {model.num_embeddings} embeddings; pool {m_pool}; bank decoded in {time.time() - t0:.1f} s; "
          f"grid queries (deg): {np.rad2deg(pool_q[grid_idx]).round(0).tolist()}", flush=True)

    def iou(truth_bits):
        return float(iou_packed(pack(posterior_occupancy(belief.weights, bits, n_cells))[None], truth_bits)[0])

    keys_all = []
    for si, setting in enumerate(settings):
        users = _users(setting, n_users, args.seed, real)
        for ui, (suffix, name, text, f_true, occ, subject) in enumerate(users):
            key = f"{setting}:{suffix}"
            keys_all.append(key)
            if run_.done(key):
                continue
            t_user = time.time()
            truth_bits = pack(occ)
            u = np.random.default_rng([args.seed, SETTINGS.index(setting), ui]).random(pool.size)
            y_all = (u < expit(np.asarray(f_true(pool_q), float) / outcome_gamma)).astype(int)
            row = {"name": name, "description": text, "subject": subject, "iou": {}, "queries": {}}
            try:
                priors = {"uniform": uniform_logits(pool.n_fields)}
                tp = text_prior(model, text, kb=kb, member_bounds_deg=member_bounds, temperature=tau)
                priors["text"] = tp.logits
                priors["text_no_inversion"] = text_prior(model, text, kb=kb, invert=False, temperature=tau,
                                                         member_bounds_deg=member_bounds).logits
                row["text_prior"] = {k: v for k, v in tp.summary().items() if k != "estimate"}
                row["text_prior"]["conditions"] = tp.estimate.conditions
                row["text_prior"]["bounds_deg"] = tp.estimate.bounds_deg.tolist()
                row["text_prior"]["warnings"] = tp.estimate.warnings
                for method in METHODS:
                    belief.reset(priors["uniform" if method == "grid" else method])
                    asked = []
                    if method == "grid":
                        for j in grid_idx:
                            belief.update(int(j), int(y_all[j]))
                            asked.append(int(j))
                    curve = [iou(truth_bits)]
                    for t in range(1, COUNTS[-1] + 1):
                        j, _ = belief.next_query()
                        belief.update(int(j), int(y_all[j]))
                        asked.append(int(j))
                        if t in COUNTS:
                            curve.append(iou(truth_bits))
                    row["iou"][method] = curve
                    row["queries"][method] = asked
                row["ok"] = True
            except Exception as e:  # a failed trial is recorded and the run goes on
                row["ok"] = False
                row["error"] = f"{type(e).__name__}: {e}"
            row["seconds"] = time.time() - t_user
            run_.add(key, row)
            msg = " ".join(f"{m} {row['iou'][m][0]:.2f}/{row['iou'][m][-1]:.2f}" for m in row["iou"])
            print(f"{key:<14} {text[:48]:<48} {msg}  ({row['seconds']:.1f} s)", flush=True)
            _write(run_, keys_all, settings, grid_q, done=False)
    res = _write(run_, keys_all, settings, grid_q, done=True)
    res_print = {m: [round(v, 3) for v in res[m]] for m in METHODS}
    print(f"IoU at {COUNTS} queries over {res['n']} users: {res_print}")
    print(f"wrote {Path(args.out) / 'results.json'} in {time.time() - t_start:.1f} s")
    return 0


def _aggregate(rows: list[dict]) -> dict:
    ok = [r for r in rows if r.get("ok")]
    out: dict = {"n": len(ok), "failed": len(rows) - len(ok)}
    if not ok:
        return out
    A = {m: np.array([r["iou"][m] for r in ok]) for m in METHODS}  # (n, 3)
    for m in METHODS:
        out[m] = A[m].mean(axis=0).tolist()
    out["ci95"] = {m: [_ci(A[m][:, c]) for c in range(len(COUNTS))] for m in METHODS}
    out["paired_differences"] = {
        f"{a}-{b}": {"mean": (A[a] - A[b]).mean(axis=0).tolist(),
                     "ci95": [_ci((A[a] - A[b])[:, c]) for c in range(len(COUNTS))]}
        for a, b in (("text", "uniform"), ("text", "grid"), ("grid", "uniform"), ("text", "text_no_inversion"))}
    return out


def _write(run_, keys, settings, grid_q, *, done: bool) -> dict:
    from ..results import atomic_write_text

    rows = {k: run_.get(k) for k in keys if run_.done(k)}
    res = _aggregate(list(rows.values()))
    res["queries"] = COUNTS
    res["per_setting"] = {s: _aggregate([r for k, r in rows.items() if k.startswith(s + ":")]) for s in settings}
    res["grid_queries_deg"] = np.rad2deg(grid_q).tolist()
    res["paper_table_ii"] = {"uniform": [0.1140, 0.5165, 0.5353], "grid": [0.5222, 0.5788, 0.6041],
                             "llm": [0.4706, 0.6756, 0.7988]}
    res["rows"] = rows
    run_.write(res, complete=done, done=len(rows), total=len(keys) if done else None)
    lines = ["scope,method," + ",".join(f"iou{c},iou{c}_lo,iou{c}_hi" for c in COUNTS) + ",n"]
    for scope, agg in [("all", res)] + list(res["per_setting"].items()):
        for m in METHODS:
            if m in agg:
                vals = [f"{agg[m][c]:.4f},{agg['ci95'][m][c][0]:.4f},{agg['ci95'][m][c][1]:.4f}"
                        for c in range(len(COUNTS))]
                lines.append(f"{scope},{m}," + ",".join(vals) + f",{agg['n']}")
    atomic_write_text(Path(run_.out) / "prior.csv", "\n".join(lines) + "\n")
    return res
