"""``reach-drake bench active``: IoU against the number of queries (the paper's Fig. 5).

For each setting -- held-out in-distribution generated users, out-of-distribution users,
real users (one-class-SVM envelopes of the learning-rom arms in ``--data-dir``) and the
same real users with a misspecified outcome model -- and each method, a simulated
calibration of up to 100 queries is run per test user and the IoU of the estimated
envelope with the user's true envelope on the 16^4 grid is recorded at fixed query counts.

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
  in ``--data-dir``; every arm of a real test user's own *subject* is left out, as for
  ``ours_references``; queries of ``ours``; when ``--data-dir`` holds no other subject,
  the user's row is a recorded failure, not an IoU of 0);
* ``oracle`` -- the best IoU any single training embedding reaches (constant).
* ``ours_references`` -- ``ours`` with the bank extended by reference users
  (:func:`reach_drake.references.reference_bank`: compositional fits of real envelopes,
  ``--references``, and ``--per-reference`` members of each), prior uniform over all
  members. A real test user's own person is left out of the references
  (:func:`reach_drake.references.own_subjects`: the reference fitted from the user's
  recording, and that subject's other arms when ``--data-dir`` is the references'
  dataset; another lab's ``Subject0`` keeps the shipped Subject0's arms), so on the real
  setting this measures how far other people's envelopes carry.
* ``oracle_references`` -- the best IoU any single member of that extended bank reaches.
* ``bald_references`` -- ``ours_references`` with BALD acquisition, the acquisition
  ``calibrate`` uses while the references are in the bank (with ``--lapse 0.05
  --lapse-mode miss``, its configuration for a real participant); not in the default run (README "BALD with the
  references").
* ``calibrate`` -- the method ``reach-drake calibrate`` runs, with the default scenario's
  settings (:func:`calibrate_setup`, read from :class:`reach_drake.scenario.Scenario`, so
  it follows the defaults when they change): its belief settings (whatever ``--gamma`` /
  ``--eta`` / ``--delta`` / ``--lapse`` / ``--lapse-mode`` say), and for a real user the
  bank with the references (as ``ours_references``: ``--references``,
  ``--per-reference``, ``--reference-share``), the references' acquisition (BALD) and
  ``belief.lapse_real`` / ``belief.lapse_mode_real`` (0.05, miss); for a generated user
  the latent bank, ``belief.acquisition`` (entropy) and ``belief.lapse`` (0). On the real
  setting this is ``bald_references --lapse 0.05 --lapse-mode miss``, on the generated
  ones ``ours``. What the issue's targets for "the
  default method" are measured on; only the pool is bench active's (uniform over Q, not
  the Panda's presentable one).
* ``gp_classifier`` -- the generic tool a researcher would reach for instead (issue 15):
  scikit-learn's ``GaussianProcessClassifier`` (Laplace approximation, logistic link) on
  normalised joint angles, kernel ``C * RBF`` with both hyper-parameters fixed
  (:data:`GP_FIXED`) from a sweep on generated *training* users only (fitting them by
  marginal likelihood, even within bounds, sent the length scale to its bound and
  predicted nothing reachable). Acquisition: maximum predictive entropy over the same pool
  with the same minimum distance; until both outcomes have been seen (a GP classifier
  needs two classes) the first query is the candidate nearest the centre of Q and the next
  ones the eligible
  candidate farthest from every earlier query. Estimate: predictive p >= 0.5 on the grid.
* ``ours_residual`` / ``ours_references_residual`` -- the queries and outcomes of ``ours``
  / ``ours_references`` (the same session), another estimate from them: the bank's
  posterior vote as the prior mean of a GP classifier on the residual
  (:mod:`reach_drake.residual`), so outcomes can overrule the bank where no member
  explains them. Hyper-parameters fixed from generated users only
  (:data:`reach_drake.residual.DEFAULT_RESIDUAL`).
* ``ours_eiou`` / ``ours_references_eiou`` -- the same sessions as ``ours`` /
  ``ours_references``, another decision from the same posterior: the level set of the
  posterior vote whose expected IoU under the posterior is largest
  (:func:`reach_drake.envelopes.expected_iou_estimate`) instead of the vote >= 1/2. No
  constant to tune: the threshold is the posterior's own decision at every estimate.
* ``ours_bma`` / ``ours_references_bma`` -- the same sessions again, the bank and the GP
  classifier (the ``gp_classifier`` baseline's kernel, zero mean) averaged by their
  prequential evidence on the session's outcomes (:mod:`reach_drake.model_choice`):
  the outcomes decide how far the estimate leaves the bank for the GP.
* ``ours_hybrid`` / ``ours_references_hybrid`` -- a session of its own: ``ours`` /
  ``ours_references`` until the GP classifier (that kernel, zero mean) forecasts the
  session's held-out outcomes better than the bank (mean leave-one-out log score,
  :func:`reach_drake.model_choice.gp_forecasts_better`, tested from query
  :data:`HYBRID_FIRST_CHECK` on, every :data:`HYBRID_CHECK_EVERY`), then the GP's:
  maximum-entropy queries over the same pool and minimum distance, and its estimate
  (latent mean >= 0). Rows record ``switched_at`` (None: never handed over).

Outcomes (common random numbers). One uniform u_j is drawn per (setting, user, candidate
j), seeded by (``--seed``, setting, user) only; every method's attempt at candidate j
succeeds iff u_j < P(y = 1 | q_j), so two methods that query the same candidate see the
same outcome and differences between methods are not outcome noise. P(y = 1 | q) is

* ``in_distribution``, ``out_of_distribution``, ``real`` -- the model-matched Eq. (2):
  sigmoid(f_true(q) / gamma) with BeliefConfig's default gamma (whatever ``--gamma``
  gives the belief). A generated user's f_true is its field; a real user's is the
  first-order signed distance of its SVM, d(q) = decision(q) / |grad decision(q)|
  (radians), so both speak the same units;
* ``real_misspecified`` -- the envelope's own membership (SVM decision >= 0) flipped with
  probability ``0.5 exp(-|d(q)| / MISSPEC_WIDTH)`` (:data:`MISSPEC_WIDTH` = 0.1 rad): a
  coin toss on the boundary, as the sigmoid, but a Laplace-shaped noise band twice the
  belief's gamma wide whose tail decays as exp(-|d| / 0.1) instead of the sigmoid's
  exp(-|d| / 0.05) -- at 0.2 rad from the boundary 6.8% of attempts flip where the belief
  expects 1.8%. The belief is not told; it keeps assuming Eq. (2).

Confidence intervals. ``"ci95"`` holds, for every setting, method and entry of
``"queries"``, a 95% percentile bootstrap interval of the mean IoU (2,000 resamples):
users are resampled in the generated settings, *subjects* (all arms and repeats of a
person together) in the real ones, since repeats of one arm differ only in outcome draws.
The same resamples serve every method (paired), and ``"ci95_diff_vs_ours"`` holds the
paired interval of (method - ``ours``).

Estimates. A belief's envelope estimate on the grid is the posterior probability of
occupancy, ``sum_i w_i 1[f_i >= 0] >= 0.5`` over the embeddings carrying 99.9% of the
posterior mass (occupancies are precomputed as bit arrays, so an evaluation costs
O(k n^4 / 8) bytes, not a field evaluation).

Records. Results are written with :class:`reach_drake.results.ResultsRun`: one row per
(setting, method, user) in ``OUT/rows.jsonl`` as it finishes, ``OUT/results.json``
rewritten atomically with ``"complete": false`` and progress counts until the last row,
and ``--resume`` continues a killed run (rows depend only on their key, so a resumed run
equals an uninterrupted one). ``--settings`` and ``--methods`` are not part of the
configuration hash: a resume may add methods or settings to the same folder, and then
``results.json``, ``active.csv`` and ``active.png`` cover every row the folder holds (the
methods and settings asked for first), while ``"complete"`` and the progress counts are
about what was asked for.
"""

from __future__ import annotations

import argparse
import csv
from collections import Counter
import time
from dataclasses import replace

from . import add_belief_arguments, belief_config, real_envelopes, real_recordings
from pathlib import Path

import numpy as np

# Test populations never share a seed with training (one home: population.py).
from ..population import TEST_POPULATION_SEED as TEST_SEED_OFFSET

QUERY_COUNTS = [0, 5, 10, 15, 20, 30, 40, 50, 60, 70, 80, 90, 100]
QUICK_COUNTS = [0, 5, 10]
# new methods and settings go last. With common random numbers a method's index no longer
# seeds its outcomes (they depend on setting, user and candidate only); it still orders the
# rows and the plot.
METHODS = ["ours", "bald", "space_filling", "raw_parameter", "nearest_generated", "nearest_real", "oracle",
           "ours_references", "oracle_references", "gp_classifier", "ours_residual", "ours_references_residual",
           "ours_eiou", "ours_references_eiou", "ours_bma", "ours_references_bma", "ours_hybrid",
           "ours_references_hybrid", "bald_references", "calibrate"]
# methods outside the default run, which --methods still runs: the two model-choice pairs
# (measured, not adopted: README "Letting the outcomes choose between the bank and a GP")
# and BALD over the bank with references (README "BALD with the references": what
# calibrate asks for a real participant; with --lapse 0.05 --lapse-mode miss its configuration)
EXPERIMENTS = [m for m in METHODS if m.endswith(("_bma", "_hybrid"))] + ["bald_references"]
# what a run without --methods computes; the committed studies/results/active.json is this
# set, then the experiments added by --resume --methods, at the default settings
DEFAULT_METHODS = [m for m in METHODS if m not in EXPERIMENTS]
SETTINGS = ["in_distribution", "out_of_distribution", "real", "real_misspecified"]
REAL_SETTINGS = ("real", "real_misspecified")
MISSPEC_WIDTH = 0.1  # [rad] decay length of real_misspecified's flip rate 0.5 exp(-|d| / w)
GP_LENGTH_BOUNDS = (0.05, 1.0)  # RBF length scale, normalised units: a grid cell .. the whole joint range
GP_AMPLITUDE_BOUNDS = (0.1, 100.0)  # constant kernel (latent variance)
GP_INITIAL = (1.0, 0.3)  # (variance, length scale) where each fit starts
# (variance, length scale), fixed from a sweep on 6 generated TRAINING users (population seed 0,
# the training population's; no test or real user): the best mean IoU at 20 and 40 queries over
# variance {1, 10, 100} x length {0.1, 0.2, 0.25, 0.35, 0.5} (ties broken at 40). Fitting both by
# marginal likelihood within GP_*_BOUNDS instead drove the length scale to its upper bound and
# predicted nothing reachable (IoU 0.00 at 20 and 40 queries on the same users). None: fit them.
GP_FIXED = (10.0, 0.35)
BOOTSTRAP = 2000
_ACTIVE_LOOP = ("ours", "bald", "space_filling", "raw_parameter", "ours_references", "bald_references",
                "calibrate")
# methods whose belief is over the latent bank extended by the reference users
_REFERENCE_BELIEFS = ("ours_references", "bald_references")
# Estimates that ride on another method's session (same queries and outcomes, another
# estimate from them): derived method -> the method whose session it reads.
_DERIVED = {"nearest_generated": "ours", "nearest_real": "ours",
            "ours_residual": "ours", "ours_references_residual": "ours_references",
            "ours_eiou": "ours", "ours_references_eiou": "ours_references",
            "ours_bma": "ours", "ours_references_bma": "ours_references"}
# Sessions that start as another method's and may hand over to the GP classifier:
# method -> the method whose belief it starts with.
_HYBRID = {"ours_hybrid": "ours", "ours_references_hybrid": "ours_references"}
# the hybrid's hand-over test runs from this query on, every HYBRID_CHECK_EVERY queries
# (a computational schedule fixed before any run, not tuned)
HYBRID_FIRST_CHECK, HYBRID_CHECK_EVERY = 10, 5
# methods that need the reference users: the references' own and every estimate on their sessions
_NEED_REFERENCES = {*_REFERENCE_BELIEFS, "oracle_references", "calibrate"} | {
    m for m, base in {**_DERIVED, **_HYBRID}.items() if base == "ours_references"}


def calibrate_setup(cfg, real: bool):
    """(belief configuration, whether the bank holds the references) of ``calibrate`` for a
    real or a generated participant under the default scenario: ``cfg`` (bench active's
    configuration: threads, engine tuning) with the scenario's belief settings, and the
    references' acquisition when the references are in the bank (``add_calibration``'s
    rule)."""
    from ..scenario import Scenario, refs_in_bank

    sc = Scenario()
    if real:
        sc = replace(sc, participant=replace(sc.participant, source="real"))
    with_refs = refs_in_bank(sc)
    out = replace(cfg, **sc.belief.config_fields(real))  # the scenario's fields; cfg keeps the engine's
    if with_refs and sc.references.acquisition is not None:
        out = replace(out, acquisition=sc.references.acquisition)
    return out, with_refs


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", type=Path, required=True, help="output folder")
    p.add_argument("--threads", type=int, default=2, choices=(1, 2),
                   help="torch threads (default: %(default)s; 1 when other jobs share a 2-core "
                        "machine: two threads that wait for each other slow down many times "
                        "when a core is taken). Not part of the run's configuration")
    from ..envelopes import DEFAULT_DATA_DIR

    p.add_argument("--data-dir", type=Path, default=DEFAULT_DATA_DIR,
                   help="folder of learning-rom .mat files for the real users (default: %(default)s); "
                        "files that cannot be read, or give no envelope, are left out with their reason")
    p.add_argument("--model", type=Path, default=None, help="latent checkpoint (default: shipped model)")
    p.add_argument("--users", type=int, default=20,
                   help="test users per setting (default: %(default)s); a real setting takes every "
                        "recorded arm the same number of times, at least this many users in all")
    p.add_argument("--max-queries", type=int, default=100, help="default: %(default)s")
    p.add_argument("--pool", type=int, default=4096, help="candidate pool size (default: %(default)s)")
    p.add_argument("--seed", type=int, default=0,
                   help="seed of the candidate pool, test users, references and outcomes "
                        "(default: %(default)s)")
    p.add_argument("--settings", default=",".join(SETTINGS), help="comma list (default: all)")
    p.add_argument("--methods", default=",".join(DEFAULT_METHODS),
                   help=f"comma list of {', '.join(METHODS)} (default: all but {', '.join(EXPERIMENTS)})")
    p.add_argument("--quick", action="store_true",
                   help="smoke run: 2 users, 10 queries, 512 candidates, 1,000 embeddings")
    p.add_argument("--references", type=Path, default=None, metavar="FILE",
                   help="reference users for ours_references (default: the shipped "
                        "reach_drake/data/references.npz; see reach-drake references)")
    p.add_argument("--per-reference", type=int, default=None, metavar="N",
                   help="bank members per reference (default: 500; --quick: 50)")
    p.add_argument("--reference-share", type=float, default=None, metavar="P",
                   help="prior probability of the reference members in ours_references, "
                        "in (0, 1) (default: every member equally likely)")
    p.add_argument("--reference-level", type=float, default=None, metavar="DEG",
                   help="spread of the references' whole-boundary level shift (references.perturb "
                        "level_deg) [deg] (default: references.DEFAULT_LEVEL_DEG)")
    p.add_argument("--resume", action="store_true",
                   help="continue the run recorded in --out (rows.jsonl) instead of starting afresh; "
                        "other --methods / --settings add to the folder, whose results then cover every row")
    add_belief_arguments(p, ("gamma", "eta", "delta", "lapse", "lapse_mode", "tail_table"), notes={
        "gamma": "the simulated outcomes keep BeliefConfig's default",
        "lapse": "the simulated outcomes keep their own model"})


# --------------------------------------------------------------------- helpers
def pack(occ: np.ndarray) -> np.ndarray:
    return np.packbits(occ.astype(bool), axis=-1)


def iou_packed(bits: np.ndarray, truth_bits: np.ndarray) -> np.ndarray:
    """IoU of each packed row (K, B) with one packed truth (B,)."""
    inter = np.bitwise_count(bits & truth_bits).sum(-1)
    union = np.bitwise_count(bits | truth_bits).sum(-1)
    return np.where(union > 0, inter / np.maximum(union, 1), 1.0)


def iou_of(occ: np.ndarray, truth_bits: np.ndarray) -> float:
    """IoU of one boolean occupancy (n_cells,) with one packed truth."""
    return float(iou_packed(pack(occ)[None], truth_bits)[0])


def posterior_occupancy(w: np.ndarray, bits: np.ndarray, n_cells: int, mass: float = 0.999) -> np.ndarray:
    """sum_i w_i occ_i >= 0.5 over the top embeddings carrying ``mass`` of the posterior."""
    return posterior_vote(w, bits, n_cells, mass) >= 0.5


def posterior_vote(w: np.ndarray, bits: np.ndarray, n_cells: int, mass: float = 0.999) -> np.ndarray:
    """sum_i w_i occ_i (weights normalised) over the top embeddings carrying ``mass``."""
    from ..envelopes import top_mass, weighted_fraction

    top = top_mass(w, mass)
    return weighted_fraction(w[top], bits[top], n_cells)


from ..body import SignedDistanceEnvelope as RealTruth  # noqa: E402  (one truth with the Diagram's)


def success_probability(setting: str, f_pool: np.ndarray, member: np.ndarray | None, gamma: float) -> np.ndarray:
    """P(y = 1) at each pool candidate for a user of ``setting`` (module docstring).

    f_pool: (M,) the user's field / signed distance [rad]; member: (M,) its envelope's
    own membership (real users; used by ``real_misspecified`` only)."""
    from scipy.special import expit

    if setting == "real_misspecified":
        flip = 0.5 * np.exp(-np.abs(f_pool) / MISSPEC_WIDTH)
        return np.where(member, 1.0 - flip, flip)
    return expit(f_pool / gamma)


def outcome_uniforms(seed: int, setting: str, user: int, m: int) -> np.ndarray:
    """The common random numbers of one (setting, user): one uniform per candidate."""
    return np.random.default_rng([seed, SETTINGS.index(setting), user, 0xC7]).random(m)


class CalibrateRealSessions:
    """bench active's real sessions as ``calibrate`` runs them, for diagnosis scripts that
    replay or vary them (``studies/refine_member.py``, ``studies/lapse_split.py``): every
    recorded arm of ``data_dir`` x ``seeds`` outcome seeds, the same pool (4,096
    candidates of ``seed``), common random numbers, and per subject the shipped latent
    bank plus the shipped references at the default level with that subject's own left
    out (leave-one-subject-out, as ``calibrate`` for a new person).

    Attributes: ``cfg`` (calibrate's real-participant BeliefConfig, one BLAS thread),
    ``users`` (:func:`_users`' tuples), ``pool_q`` (M, 4), ``latent`` (the decoded
    latent members' FieldParams), ``references`` (the shipped fits), ``recordings``.
    """

    @staticmethod
    def belief_config():
        """``calibrate``'s BeliefConfig for a real participant, with one BLAS thread (cheap:
        scripts record it before the setup's minute of work)."""
        from ..belief import BeliefConfig

        cfg, with_refs = calibrate_setup(replace(BeliefConfig(), blas_threads=1), True)
        assert with_refs, "calibrate's real-participant bank holds the references"
        return cfg

    def __init__(self, data_dir, setting: str = "real", seeds: int = 5, seed: int = 0):
        from ..belief import CandidatePool
        from ..envelopes import fit_envelope, load_learning_rom_dir
        from ..field import occupancy_grid
        from ..latent import load_model
        from ..references import load_references

        if setting not in REAL_SETTINGS:
            raise ValueError(f"setting must be one of {', '.join(REAL_SETTINGS)}; got {setting!r}")
        self.setting, self.seed = setting, seed
        self.recordings = load_learning_rom_dir(data_dir)
        self.references = load_references(None)
        self.cfg = self.belief_config()
        model = load_model(None)
        self.pool_q = CandidatePool.sample_configs(4096, seed=seed)
        self._F = model.field_values(self.pool_q)
        self.latent = model.decode()
        self._latent_bits = pack(occupancy_grid(self.latent))
        envs = [fit_envelope(r.q, name=r.name) for r in self.recordings]
        subject_of = {r.name: r.subject for r in self.recordings}
        self.users = _users(setting, len(envs) * seeds, seed, envs, subject_of)
        self._banks: dict = {}

    def bank(self, subject):
        """(CandidatePool, packed occupancy bits of every member, the reference members'
        FieldParams, prior log-weights) of the bank for a user of ``subject`` (cached)."""
        if subject not in self._banks:
            from ..belief import CandidatePool
            from ..field import evaluate_bank, occupancy_grid
            from ..references import (DEFAULT_LEVEL_DEG, DEFAULT_PER_REFERENCE, own_subjects_in_folder,
                                      prior_logits, reference_bank)

            rp, _ = reference_bank(self.references, DEFAULT_PER_REFERENCE, seed=self.seed, level_deg=DEFAULT_LEVEL_DEG,
                                   exclude_subjects=own_subjects_in_folder(self.references, self.recordings, subject))
            F = np.concatenate([self._F, evaluate_bank(rp, self.pool_q).astype(self._F.dtype)])
            self._banks[subject] = (CandidatePool(self.pool_q, F),
                                    np.concatenate([self._latent_bits, pack(occupancy_grid(rp))]), rp,
                                    prior_logits(len(self.latent), len(rp)))
        return self._banks[subject]

    def outcomes(self, ui: int):
        """(success probability (M,), common uniforms (M,)) of user ``ui``: the outcome at
        candidate j is ``u[j] < p[j]`` for every method."""
        from ..belief import BeliefConfig

        name, f_true, occ, env, subject = self.users[ui]
        p = success_probability(self.setting, np.asarray(f_true(self.pool_q), float),
                                env.decision(self.pool_q) >= 0, BeliefConfig().gamma)
        return p, outcome_uniforms(self.seed, self.setting, ui, len(self.pool_q))


def nearest_real_index(log_lik: np.ndarray, subjects: list, subject) -> int:
    """Index of the most consistent real envelope, every envelope of ``subject`` (the test
    user's own person; None for a generated user) left out; -1 if none is left."""
    keep = np.array([s != subject for s in subjects]) if subject is not None else np.ones(len(subjects), bool)
    if not keep.any():
        return -1
    ll = np.where(keep, log_lik, -np.inf)
    return int(np.argmax(ll))


def real_user_count(n_users: int, n_arms: int) -> int:
    """Users of a real setting for ``--users`` = n_users and n_arms recorded arms: every
    arm with the same number of outcome seeds, at least n_users users in all (n_arms x
    ceil(n_users / n_arms)), so no arm is left out and none weighs more in the mean."""
    if n_arms < 1:
        return n_users
    return n_arms * -(-n_users // n_arms)


def _users(setting, n_users, seed, real_envs, real_subject):
    """[(name, f(q) callable, occupancy (n^4,), real envelope or None, subject or None)]."""
    from ..field import evaluate, occupancy_grid
    from ..population import generate, generate_ood

    if setting in REAL_SETTINGS:
        out = []
        for k in range(n_users):
            env = real_envs[k % len(real_envs)]
            t = RealTruth(env)
            out.append((f"{env.name}#{k // len(real_envs)}", t.f, env.occupancy(16), env,
                        real_subject[env.name]))
        return out
    gen = generate if setting == "in_distribution" else generate_ood
    pop = gen(n_users, seed=TEST_SEED_OFFSET + seed + (0 if setting == "in_distribution" else 7))
    occ = occupancy_grid(pop.params)
    return [(f"{pop.conditions[i]}#{i}", (lambda q, p=pop.params[i]: evaluate(p, np.atleast_2d(q))),
             occ[i], None, None) for i in range(n_users)]


def _raw_parameter_bank(model, rng):
    """Decoded parameter vectors with every coordinate shuffled independently."""
    import torch

    with torch.no_grad():
        y = model.decoder(model.codes).double().numpy()
    shuffled = np.stack([rng.permutation(y[:, j]) for j in range(y.shape[1])], axis=1)
    return model.codec.decode(shuffled)


# ------------------------------------------------------------ the GP baseline
def gp_kernel(fixed: tuple[float, float] | None = None):
    """C * RBF: fitted within the bounds, or ``fixed`` = (variance, length scale)."""
    from sklearn.gaussian_process.kernels import RBF, ConstantKernel

    if fixed is not None:
        return ConstantKernel(fixed[0], "fixed") * RBF(fixed[1], "fixed")
    return (ConstantKernel(GP_INITIAL[0], GP_AMPLITUDE_BOUNDS)
            * RBF(GP_INITIAL[1], GP_LENGTH_BOUNDS))


def gp_config() -> dict:
    """The GP baseline's settings, recorded in each of its rows."""
    if GP_FIXED is not None:
        return {"kernel": "C * RBF (isotropic)", "fixed_variance_length": list(GP_FIXED)}
    return {"kernel": "C * RBF (isotropic)", "length_scale_bounds": list(GP_LENGTH_BOUNDS),
            "amplitude_bounds": list(GP_AMPLITUDE_BOUNDS), "initial": list(GP_INITIAL)}


def gp_session(pool_norm: np.ndarray, p_success: np.ndarray, u: np.ndarray, neighbors, counts,
               grid_norm: np.ndarray, truth_bits: np.ndarray, *, acquisition: str = "entropy",
               rng: np.random.Generator | None = None, fixed: tuple[float, float] | None = GP_FIXED):
    """One simulated calibration with the GP classifier.

    pool_norm (M, 4) normalised candidates; p_success (M,) and u (M,) the user's success
    probabilities and common random numbers (outcome = u < p); neighbors[j] the
    candidates within the minimum distance of j; grid_norm (n^4, 4) the normalised grid.
    ``acquisition`` is ``"entropy"`` (the method) or ``"random"`` (uniform over eligible
    candidates, with ``rng``; for tests). Returns (IoU per count, queried indices,
    outcomes, CPU seconds per query of fit + acquisition, fitted hyper-parameters).
    """
    import warnings

    from sklearn.exceptions import ConvergenceWarning
    from sklearn.gaussian_process import GaussianProcessClassifier

    m = len(pool_norm)
    eligible = np.ones(m, bool)
    queried, ys, curve, cpu, theta = [], [], [], [], []
    model = None

    def estimate():
        if model is None:  # one class seen (or none): the constant prediction
            occ = np.full(len(grid_norm), bool(ys) and ys[0] == 1)
        else:
            occ = model.predict_proba(grid_norm)[:, 1] >= 0.5
        return iou_of(occ, truth_bits)

    max_q = max(counts) if counts else 0
    if 0 in counts:
        curve.append(estimate())
    for t in range(1, max_q + 1):
        c0 = time.process_time()
        elig = eligible if eligible.any() else np.ones(m, bool)  # constraint dropped when all excluded
        if acquisition == "random":
            j = int(rng.choice(np.flatnonzero(elig)))
        elif model is not None:
            p = model.predict_proba(pool_norm)[:, 1]
            h = -(p * np.log(np.maximum(p, 1e-300)) + (1 - p) * np.log(np.maximum(1 - p, 1e-300)))
            h[~elig] = -np.inf
            j = int(np.argmax(h))
        elif not queried:
            d = np.linalg.norm(pool_norm - 0.5, axis=1)
            d[~elig] = np.inf
            j = int(np.argmin(d))
        else:  # one class so far: the eligible candidate farthest from every query
            dmin = np.min(np.linalg.norm(pool_norm[:, None, :] - pool_norm[queried][None], axis=2), axis=1)
            dmin[~elig] = -np.inf
            j = int(np.argmax(dmin))
        y = int(u[j] < p_success[j])
        queried.append(j)
        ys.append(y)
        eligible[neighbors[j]] = False
        eligible[j] = False
        if len(set(ys)) == 2:
            model = GaussianProcessClassifier(kernel=gp_kernel(fixed), random_state=0,
                                              optimizer=None if fixed is not None else "fmin_l_bfgs_b")
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", ConvergenceWarning)
                model.fit(pool_norm[queried], np.asarray(ys))
        cpu.append(time.process_time() - c0)
        if t in counts:
            curve.append(estimate())
        if model is not None:
            theta.append(np.exp(model.kernel_.theta).tolist())
    return curve, queried, ys, cpu, (theta[-1] if theta else None)


# ------------------------------------------------------------ aggregation
def bootstrap_ci(curves_by_method: dict, clusters: list, seed: int, n_boot: int = BOOTSTRAP):
    """Paired percentile-bootstrap 95% intervals of the mean curve.

    curves_by_method: method -> {user index: curve}; clusters: cluster label per user
    index (subject in the real settings, the user itself otherwise). The same cluster
    resamples serve every method. Returns (ci, ci_diff_vs_ours): method -> [[lo, hi], ...]."""
    present = {ui for c in curves_by_method.values() for ui in c}
    labels = sorted({clusters[ui] for ui in present}, key=str)
    lab_of = {l: i for i, l in enumerate(labels)}
    rng = np.random.default_rng([seed, 0xB007])
    R = rng.integers(0, len(labels), size=(n_boot, len(labels)))
    counts = np.zeros((n_boot, len(labels)))
    np.add.at(counts, (np.repeat(np.arange(n_boot), len(labels)), R.ravel()), 1.0)

    def sums(curves, users):
        n_q = len(next(iter(curves.values())))
        S = np.zeros((len(labels), n_q))
        N = np.zeros(len(labels))
        for ui in users:
            c = lab_of[clusters[ui]]
            S[c] += curves[ui]
            N[c] += 1
        return S, N

    def interval(S, N):
        tot = counts @ N
        with np.errstate(invalid="ignore", divide="ignore"):
            means = (counts @ S) / tot[:, None]
        means = means[tot > 0]
        lo, hi = np.percentile(means, [2.5, 97.5], axis=0)
        return np.round(np.stack([lo, hi], axis=1), 5).tolist()

    ci, diff = {}, {}
    base = curves_by_method.get("ours", {})
    for method, curves in curves_by_method.items():
        if not curves:
            continue
        ci[method] = interval(*sums(curves, curves.keys()))
        if method != "ours" and base:
            both = [ui for ui in curves if ui in base]
            if both:
                d = {ui: np.asarray(curves[ui]) - np.asarray(base[ui]) for ui in both}
                diff[method] = interval(*sums(d, both))
    return ci, diff


def summarize(rows: dict, settings, methods, n_users: int, seed: int) -> dict:
    """Means, paired CIs, failures and per-query cost from the recorded rows (keys
    ``SETTING/METHOD/USER``); users without a row are left out. A setting's users are
    0 .. n_users - 1 and any higher index its rows hold (the real settings may have more:
    :func:`real_user_count`)."""
    out = {"failures": [dict(setting=r["setting"], user=r["name"], method=r["method"], error=r["error"])
                        for r in rows.values() if r.get("error")],
           "ci95": {}, "ci95_diff_vs_ours": {}}
    cost = {}
    n_of = {s: max([n_users] + [int(r["user"]) + 1 for r in rows.values() if r.get("setting") == s])
            for s in settings}
    for s in settings:
        by_m = {m: {} for m in methods}
        clusters = {}
        for m in methods:
            for ui in range(n_of[s]):
                r = rows.get(f"{s}/{m}/{ui}")
                if r and not r.get("error"):
                    by_m[m][ui] = r["curve"]
                    clusters[ui] = r["subject"] if s in REAL_SETTINGS else ui
                if r and r.get("query_cpu_ms") is not None:
                    cost.setdefault(m, []).append(r["query_cpu_ms"])
        by_m = {m: c for m, c in by_m.items() if c}
        if by_m:
            out[s] = {m: np.mean([c[ui] for ui in sorted(c)], axis=0).round(5).tolist() for m, c in by_m.items()}
            out["ci95"][s], out["ci95_diff_vs_ours"][s] = bootstrap_ci(
                by_m, [clusters.get(ui) for ui in range(n_of[s])], seed=seed + SETTINGS.index(s))
    out["cost_per_query_cpu_ms"] = {m: round(float(np.mean(v)), 4) for m, v in cost.items()}
    out["users_done"] = {s: {m: sum(1 for ui in range(n_of[s]) if f"{s}/{m}/{ui}" in rows) for m in methods}
                         for s in settings}
    return out


def _reference_level(args) -> float:
    from ..references import DEFAULT_LEVEL_DEG

    level = getattr(args, "reference_level", None)
    return float(DEFAULT_LEVEL_DEG if level is None else level)


def _default_per_reference() -> int:
    from ..references import DEFAULT_PER_REFERENCE

    return DEFAULT_PER_REFERENCE


# ------------------------------------------------------------------------ run
def _check_inputs(args, settings, methods):
    """Every cheap check, before the bank is decoded. Returns the readable real recordings
    and {file stem: error} of the unreadable ones (left out, printed)."""
    from ..results import UserError

    for s in settings:
        if s not in SETTINGS:
            raise UserError(f"--settings: unknown setting {s!r}; choose from {', '.join(SETTINGS)}")
    for m in methods:
        if m not in METHODS:
            raise UserError(f"--methods: unknown method {m!r}; choose from {', '.join(METHODS)}")
    if not settings or not methods:
        raise UserError(f"--settings and --methods need at least one entry; got {args.settings!r}, {args.methods!r}")
    if args.users < 1 or args.max_queries < 0 or args.pool < 16:
        raise UserError(f"need --users >= 1, --max-queries >= 0, --pool >= 16; got "
                        f"{args.users}, {args.max_queries}, {args.pool}")
    if args.model is not None and not Path(args.model).is_file():
        raise UserError(f"--model {args.model}: no such file")
    recs, unreadable = [], {}
    if set(settings) & set(REAL_SETTINGS) or "nearest_real" in methods:
        recs, unreadable = real_recordings(args.data_dir)
    return recs, unreadable


def run(args) -> int:
    import torch
    from tqdm.auto import tqdm

    from ..belief import Belief, BeliefConfig, CandidatePool, binary_entropy
    from ..envelopes import expected_iou_estimate
    from ..field import evaluate_bank, occupancy_grid
    from ..latent import load_model
    from ..model_choice import DEFAULT_GP, averaged_occupancy, bank_log_predictive, gp_forecasts_better
    from ..residual import DEFAULT_RESIDUAL, ResidualGP, corrected_occupancy, vote_at
    from ..references import prior_logits as reference_prior
    from ..results import ResultsRun, UserError, prepare_out_dir
    from ..space import SPACE

    t_start = time.time()
    prepare_out_dir(args.out)  # an unwritable --out fails before any work
    torch.set_num_threads(args.threads)
    settings = [s for s in args.settings.split(",") if s]
    methods = [m for m in args.methods.split(",") if m]
    cfg = belief_config(args)
    recs, unreadable = _check_inputs(args, settings, methods)
    methods = [m for m in METHODS if m in methods]  # canonical order
    settings = [s for s in SETTINGS if s in settings]
    n_users, max_q, m_pool = args.users, args.max_queries, args.pool
    counts = [c for c in QUERY_COUNTS if c <= max_q]
    if args.quick:
        n_users, max_q, m_pool = min(n_users, 2), min(max_q, 10), min(m_pool, 512)
        counts = [c for c in QUICK_COUNTS if c <= max_q]
    outcome_gamma = BeliefConfig().gamma  # the simulated person's outcome noise, fixed

    level = _reference_level(args)  # the references' level-shift spread [deg]
    if not level >= 0:
        raise UserError(f"--reference-level must be >= 0 degrees; got {level}")
    # ref_banks: the reference subjects left out -> (pool, bits); one per distinct set, so
    # the many people of a folder whose references are all kept share one bank and belief
    refs, per_ref, ref_banks = None, None, {}
    if _NEED_REFERENCES & set(methods):
        from ..references import DEFAULT_PER_REFERENCE, load_references
        try:
            refs = load_references(args.references)
        except (FileNotFoundError, ValueError) as e:
            raise UserError(f"--references {args.references or 'shipped'}: {e}") from None
        per_ref = args.per_reference or (50 if args.quick else DEFAULT_PER_REFERENCE)
        if per_ref < 1:
            raise UserError(f"--per-reference must be >= 1; got {per_ref}")
        if args.reference_share is not None and not 0.0 < args.reference_share < 1.0:
            raise UserError(f"--reference-share must be in (0, 1); got {args.reference_share}")

    # after the cheap option checks, before the model: an arm without an envelope is left out
    folder_recs = recs  # every readable recording of the folder (who the references' people are)
    real_envs, recs, skipped = real_envelopes(recs, args.data_dir, unreadable)
    try:
        model = load_model(args.model)
    except (FileNotFoundError, ValueError) as e:
        raise UserError(f"--model {args.model or 'shipped'}: {e}") from None
    if args.quick and model.num_embeddings > 1000:
        model.codes = model.codes[:1000]
    config = {"users": n_users, "max_queries": max_q, "pool": m_pool, "counts": counts,
              "embeddings": model.num_embeddings, "model": str(args.model or "shipped"),
              "belief": vars(cfg), "outcome_gamma": outcome_gamma, "misspec_width": MISSPEC_WIDTH,
              "quick": bool(args.quick), "seed": args.seed,
              # the same for any --settings / --methods, so runs of subsets share one hash
              "data": sorted(f.stem for f in Path(args.data_dir).glob("*.mat")) if Path(args.data_dir).is_dir() else [],
              "data_dir": str(args.data_dir),
              "references": [str(args.references or "shipped"),
                             per_ref or args.per_reference or (50 if args.quick else _default_per_reference())]}
    if getattr(args, "reference_share", None) is not None:  # absent: the hash of earlier runs
        config["reference_share"] = args.reference_share
    if level:  # absent when 0: the hash of runs before the level shift existed
        config["reference_level_deg"] = level
    rr = ResultsRun(args.out, command="bench active", config=config, resume=bool(args.resume))
    if rr.resumed:
        print(f"resuming: {rr.resumed} rows already in {rr.rows_path}", flush=True)

    results = {"queries": counts, "settings": {"users": n_users, "max_queries": max_q, "pool": m_pool,
                                               "embeddings": model.num_embeddings, "belief": vars(cfg),
                                               "outcome_gamma": outcome_gamma,
                                               "outcomes": "common random numbers: one uniform per "
                                                           "(setting, user, candidate), the same for every method",
                                               "real_misspecified": {"flip_probability": "0.5 exp(-|d| / w)",
                                                                     "w_rad": MISSPEC_WIDTH},
                                               "gp_classifier": gp_config(),
                                               "ci": f"95% percentile bootstrap, {BOOTSTRAP} resamples, "
                                                     "users (generated) / subjects (real) resampled, paired",
                                               "quick": bool(args.quick), "seed": args.seed,
                                               "settings": settings, "methods": methods}}
    if skipped:  # unreadable files, and recordings whose frames give no envelope (e.g. fewer than 10)
        results["skipped_recordings"] = skipped
    # a real setting's users: every arm x the same number of outcome seeds (--quick: 2)
    n_real = n_users if args.quick else real_user_count(n_users, len(recs))
    n_of = {s: n_real if s in REAL_SETTINGS else n_users for s in settings}
    more_real = n_real != n_users and bool(set(settings) & set(REAL_SETTINGS))
    if more_real:
        print(f"real settings: {n_real} users ({len(recs)} arms x {n_real // len(recs)} outcome seeds; "
              f"--users {n_users})", flush=True)
    results["settings"]["users_per_setting"] = n_of
    keys = [(s, m, ui) for s in settings for m in methods for ui in range(n_of[s])]
    key = lambda s, m, ui: f"{s}/{m}/{ui}"  # noqa: E731

    def shown():
        """The settings and methods results.json, active.csv and active.png cover: those
        asked for, then (a resume that adds methods or settings to a folder) those the
        folder's earlier rows hold, so one folder has one summary of all its rows.
        "complete" and the progress counts are about what was asked for."""
        held = [k.split("/")[:2] for k in rr.rows]
        ss = list(settings) + [x for x in SETTINGS if x not in settings and any(h[0] == x for h in held)]
        ms = list(methods) + [x for x in METHODS if x not in methods and any(h[1] == x for h in held)]
        return ss, ms

    def write(complete=False):
        results.update(summarize(rr.rows, *shown(), n_users, args.seed))
        if not results.get("failures"):
            results.pop("failures", None)
        results["wall_time_s"] = time.time() - t_start
        n_done = sum(rr.done(key(*k)) for k in keys)
        rr.write(results, complete=complete, done=n_done, total=len(keys),
                 failed=len(results.get("failures", [])))

    write()
    print(f"model: {model.num_embeddings} embeddings; pool {m_pool}; {n_users} users per setting; "
          f"{max_q} queries", flush=True)
    todo = [k for k in keys if not rr.done(key(*k))]
    pool_q = CandidatePool.sample_configs(m_pool, seed=args.seed)
    todo_methods = {m for _, m, _ in todo}
    need_bank = bool(todo_methods - {"gp_classifier"})  # the GP needs the pool only
    rng = np.random.default_rng(args.seed)
    pool = bits = None
    if need_bank:
        t0 = time.time()
        F = model.field_values(pool_q)
        params = model.decode()
        bits = pack(occupancy_grid(params))
        print(f"decoded and evaluated the bank in {time.time() - t0:.1f} s", flush=True)
        pool = CandidatePool(pool_q, F)
    else:
        pool = CandidatePool(pool_q, np.zeros((1, m_pool), np.float32))
    raw_pool = raw_bits = None
    if "raw_parameter" in todo_methods:
        raw_params = _raw_parameter_bank(model, rng)
        raw_pool = CandidatePool(pool_q, evaluate_bank(raw_params, pool_q))
        raw_bits = pack(occupancy_grid(raw_params))

    real_subject = {r.name: r.subject for r in recs}
    env_subjects = [real_subject[e.name] for e in real_envs]
    real_F = np.stack([RealTruth(e).f(pool_q) for e in real_envs]) if real_envs else None
    real_bits = pack(np.stack([e.occupancy(16) for e in real_envs])) if real_envs else None
    sobol = SPACE.normalize(SPACE.sample_sobol(max(max_q, 1), seed=args.seed))
    need_grid = bool({"gp_classifier", "ours_residual", "ours_references_residual", "ours_bma",
                      "ours_references_bma", *_HYBRID} & todo_methods)
    grid_norm = SPACE.normalize(SPACE.grid(16)) if need_grid else None
    n_cells = 16**4

    gone_of = {}

    def left_out(subject):
        """The reference subjects that are ``subject``'s person (references.own_subjects:
        by the recordings' fingerprints, and by name within the references' dataset)."""
        from ..references import own_subjects_in_folder

        if subject not in gone_of:
            gone_of[subject] = own_subjects_in_folder(refs, folder_recs, subject)
        return gone_of[subject]

    def bank_key(subject):
        """What ``subject``'s reference bank depends on: the references' subjects it leaves out."""
        from ..references import subjects_left_out

        return tuple(subjects_left_out(refs, left_out(subject)))

    if refs is not None:
        results["settings"]["references"] = {
            "file": str(args.references or "shipped"), "per_reference": per_ref,
            "names": [r.name for r in refs], "subjects": [r.subject for r in refs],
            "leave_subject_out": True, "prior_share": args.reference_share, "level_deg": level,
            "banks": {}, "left_out": {}}  # test subject -> references used / reference subjects left out
        for s in settings:  # which references each test subject's bank holds (cheap: names only)
            subs = sorted({real_subject[e.name] for e in real_envs}) if s in REAL_SETTINGS else [None]
            for sub in subs:
                gone = left_out(sub)
                names = sorted({r.name for r in refs if r.subject not in gone})
                if names:
                    results["settings"]["references"]["banks"][sub or "generated users"] = names
                if sub is not None:
                    results["settings"]["references"]["left_out"][sub] = sorted(gone)

    def reference_pool(subject):
        """The latent bank plus the references of everyone but ``subject``'s person."""
        from ..references import reference_bank

        k = bank_key(subject)
        if k not in ref_banks:
            ref_params, names = reference_bank(refs, per_ref, seed=args.seed,
                                               exclude_subjects=k, level_deg=level)
            F_ref = evaluate_bank(ref_params, pool_q).astype(F.dtype)
            ref_banks[k] = (CandidatePool(pool_q, np.concatenate([F, F_ref])),
                            np.concatenate([bits, pack(occupancy_grid(ref_params))]))
        return ref_banks[k]

    def observed(belief):
        """The session's queried pool indices and outcomes."""
        return (np.array([ob.index for ob in belief.history], dtype=int),
                np.array([ob.y for ob in belief.history], dtype=float))

    def residual_occupancy(belief, vote):
        """The bank's posterior vote ``vote`` on the grid corrected by the residual GP on
        the session's outcomes."""
        idx, ys = observed(belief)
        return corrected_occupancy(vote, grid_norm, pool.normalized[idx],
                                   vote_at(belief.weights, belief.pool.F, idx), ys)

    def bma_occupancy(belief, vote):
        """The bank and the GP classifier averaged by their prequential evidence on the
        session's outcomes (:mod:`reach_drake.model_choice`)."""
        idx, ys = observed(belief)
        occ, _ = averaged_occupancy(vote, grid_norm, pool.normalized[idx], ys,
                                    float(bank_log_predictive(belief).sum()))
        return occ

    # another estimate from a base method's session, by the derived method's suffix:
    # (belief, the bank's packed occupancies, the posterior vote) -> boolean occupancy
    derived_estimates = {
        "_residual": lambda b, bank, vote: residual_occupancy(b, vote),
        "_eiou": lambda b, bank, vote: expected_iou_estimate(b.weights, bank, n_cells, vote),
        "_bma": lambda b, bank, vote: bma_occupancy(b, vote)}

    def hybrid_session(belief, p_success, u, truth_bits, bank_bits):
        """The belief's session until the GP classifier forecasts its held-out outcomes
        better, then the GP's queries and estimate (module docstring, ``ours_hybrid``)."""
        nb = pool.neighbors(cfg.min_distance)  # cached by the pool
        curve, hist, ys, cpu = [], [], [], []
        eligible = np.ones(pool.size, dtype=bool)
        zeros_pool, zeros_grid = np.zeros(pool.size), np.zeros(len(grid_norm))
        gp, switched = None, None

        def estimate():
            if gp is None:
                occ = posterior_vote(belief.weights, bank_bits, n_cells) >= 0.5
            else:
                occ = gp.latent(grid_norm, zeros_grid) >= 0.0
            return iou_of(occ, truth_bits)
        if 0 in counts:
            curve.append(estimate())
        for t in range(1, max_q + 1):
            c0 = time.process_time()
            if gp is None:
                j = int(belief.next_query()[0])
            else:  # the GP's maximum-entropy query (the constraint dropped once all are excluded)
                elig = eligible if eligible.any() else np.ones(pool.size, dtype=bool)
                h = binary_entropy(gp.predictive(pool.normalized, zeros_pool))
                h[~elig] = -np.inf
                j = int(np.argmax(h))
            y = int(u[j] < p_success[j])  # common random numbers
            belief.update(j, y)
            hist.append(j)
            ys.append(y)
            eligible[nb[j]] = False
            eligible[j] = False
            x = pool.normalized[hist]
            if (switched is None and t >= HYBRID_FIRST_CHECK and (t - HYBRID_FIRST_CHECK) % HYBRID_CHECK_EVERY == 0
                    and gp_forecasts_better(belief, x)):
                switched = t
            if switched is not None:
                gp = ResidualGP(DEFAULT_GP).fit(x, ys, np.zeros(len(ys)))
            cpu.append(time.process_time() - c0)
            if t in counts:
                curve.append(estimate())
        return curve, hist, ys, cpu, switched

    def simulate(belief, p_success, u, truth_bits, bank_bits, chooser, retrieval=None):
        curve, extra = [], {k: [] for k in (retrieval or {})}
        history, outcomes, cpu = [], [], []

        def record():
            vote = posterior_vote(belief.weights, bank_bits, n_cells)  # once: the residual reads it too
            curve.append(iou_of(vote >= 0.5, truth_bits))
            for name, fn in (retrieval or {}).items():
                extra[name].append(fn(belief, bank_bits, vote))
        if 0 in counts:
            record()
        used = np.zeros(pool.size, dtype=bool)
        for t in range(1, max_q + 1):
            c0 = time.process_time()
            j = chooser(belief, t, used)
            used[j] = True
            y = int(u[j] < p_success[j])  # common random numbers
            belief.update(int(j), y)
            cpu.append(time.process_time() - c0)
            history.append(int(j))
            outcomes.append(y)
            if t in counts:
                record()
        return curve, extra, history, outcomes, cpu

    beliefs = {}  # one per bank and configuration, reset per user: the tables and the
    # fast engine's policy tree (a few seconds at N = 10,000) are built once

    calibrate_as = {real: calibrate_setup(cfg, real) for real in (False, True)}  # real -> (config, refs?)

    def with_refs(method, real):
        return method in _REFERENCE_BELIEFS or (method == "calibrate" and calibrate_as[real][1])

    def belief_for(method, subject=None, real=False):
        k = {"bald": "bald", "raw_parameter": "raw"}.get(method, "latent")
        if method == "calibrate":  # beliefs on the same bank are shared (reset per user)
            k = (method, bank_key(subject) if with_refs(method, real) else None, real)
        elif method in _REFERENCE_BELIEFS:
            k = (method, bank_key(subject))
        if k not in beliefs:
            mcfg = replace(cfg, acquisition="bald") if method in ("bald", "bald_references") else cfg
            if method == "calibrate":
                mcfg = calibrate_as[real][0]
            prior = None
            if with_refs(method, real):
                rpool = reference_pool(subject)[0]
                prior = reference_prior(pool.n_fields, rpool.n_fields - pool.n_fields, args.reference_share)
                beliefs[k] = (Belief(rpool, mcfg, prior), prior)
            else:
                beliefs[k] = (Belief(raw_pool if k == "raw" else pool, mcfg), prior)
        belief, prior = beliefs[k]
        belief.reset(prior)
        return belief

    def active(belief, t, used):
        return belief.next_query()[0]

    def space_filling(belief, t, used):
        d = np.linalg.norm(pool.normalized - sobol[t - 1], axis=1)
        d[used] = np.inf
        return int(np.argmin(d))

    def ms(cpu):
        return 1e3 * float(np.mean(cpu)) if cpu else None

    for setting in settings:
        todo_s = [k for k in todo if k[0] == setting]
        if not todo_s:
            continue
        users = _users(setting, n_of[setting], args.seed, real_envs, real_subject)
        bar = tqdm(sorted({ui for _, _, ui in todo_s}), desc=setting, unit="user")
        for ui in bar:
            uname, f_true, occ, env, subject = users[ui]
            need = [m for m in methods if not rr.done(key(setting, m, ui))]
            truth_bits = pack(occ)
            f_pool = np.asarray(f_true(pool_q), dtype=float)
            member = env.decision(pool_q) >= 0 if env is not None else None
            p_success = success_probability(setting, f_pool, member, outcome_gamma)
            u = outcome_uniforms(args.seed, setting, ui, m_pool)
            base = {"setting": setting, "user": ui, "name": uname, "subject": subject}

            def add(method, curve=None, error=None, **extra):
                row = dict(base, method=method)
                if error is not None:
                    row["error"] = error
                else:
                    row["curve"] = curve
                row.update(extra)
                rr.add(key(setting, method, ui), row)
                write()

            if "oracle" in need:
                add("oracle", [float(iou_packed(bits, truth_bits).max())] * len(counts))
            if "oracle_references" in need:
                try:  # e.g. every reference is of this user's own subject
                    ref_bits = reference_pool(subject)[1]
                    add("oracle_references", [float(iou_packed(ref_bits, truth_bits).max())] * len(counts))
                except Exception as e:  # recorded; the benchmark goes on
                    add("oracle_references", error=f"{type(e).__name__}: {e}")
            derived, retrieved = {base: {} for base in _ACTIVE_LOOP}, []
            if "nearest_generated" in need:
                derived[_DERIVED["nearest_generated"]]["nearest_generated"] = lambda b, bank, vote: float(
                    iou_packed(bank[int(np.argmax(b.logits))][None], truth_bits)[0])
            if "nearest_real" in need and real_envs and set(env_subjects) == {subject}:
                # every loaded envelope is the user's own person: nothing to retrieve (a
                # failed row, not an IoU of 0 that would pull the method's mean down)
                add("nearest_real", error=f"no real envelope of a subject other than {subject} "
                                          "in --data-dir (nearest_real leaves out the user's own subject)")
            elif "nearest_real" in need and real_envs:
                def nearest_real(b, bank, vote, truth_bits=truth_bits, subject=subject):
                    ll = np.zeros(len(real_envs))
                    for ob in b.history:
                        ll += b.log_likelihood(real_F[:, ob.index], ob.y)
                    i = nearest_real_index(ll, env_subjects, subject)
                    retrieved.append(real_envs[i].name if i >= 0 else None)
                    return float(iou_packed(real_bits[i][None], truth_bits)[0]) if i >= 0 else 0.0
                derived[_DERIVED["nearest_real"]]["nearest_real"] = nearest_real
            for name in need:
                est = derived_estimates.get(name[name.rfind("_"):]) if name in _DERIVED else None
                if est is not None:
                    derived[_DERIVED[name]][name] = lambda b, bank, vote, est=est, truth_bits=truth_bits: iou_of(
                        est(b, bank, vote), truth_bits)
            for method in [m for m in _ACTIVE_LOOP if m in need or derived[m]]:
                extras = derived[method]
                try:
                    real = setting in REAL_SETTINGS
                    b = belief_for(method, subject, real)
                    chooser = space_filling if method == "space_filling" else active
                    bank = raw_bits if method == "raw_parameter" else bits
                    if with_refs(method, real):
                        bank = reference_pool(subject)[1]
                    curve, extra, hist, ys, cpu = simulate(b, p_success, u, truth_bits, bank, chooser, extras)
                    if method in need:
                        add(method, curve, history=hist, outcomes=ys, query_cpu_ms=ms(cpu))
                    for k2, v in extra.items():
                        add(k2, v, history=hist, outcomes=ys,
                            **({"retrieved": retrieved} if k2 == "nearest_real" else {}),
                            **({"residual": vars(DEFAULT_RESIDUAL)} if k2.endswith("_residual") else {}))
                except Exception as e:  # a failed run is recorded and the benchmark goes on
                    msg = f"{type(e).__name__}: {e}"
                    for m2 in [method] + list(extras):
                        if m2 in need and not rr.done(key(setting, m2, ui)):
                            add(m2, error=msg)
            for method, base_method in _HYBRID.items():
                if method not in need:
                    continue
                try:
                    b = belief_for(base_method, subject)
                    bank = reference_pool(subject)[1] if base_method == "ours_references" else bits
                    curve, hist, ys, cpu, switched = hybrid_session(b, p_success, u, truth_bits, bank)
                    add(method, curve, history=hist, outcomes=ys, query_cpu_ms=ms(cpu), switched_at=switched)
                except Exception as e:  # recorded; the benchmark goes on
                    add(method, error=f"{type(e).__name__}: {e}")
            if "gp_classifier" in need:
                try:
                    nb = pool.neighbors(cfg.min_distance)
                    curve, hist, ys, cpu, theta = gp_session(pool.normalized, p_success, u, nb, counts,
                                                             grid_norm, truth_bits)
                    add("gp_classifier", curve, history=hist, outcomes=ys, query_cpu_ms=ms(cpu),
                        kernel_variance_length=theta, gp_config=gp_config())
                except Exception as e:
                    add("gp_classifier", error=f"{type(e).__name__}: {e}")
            for m in need:  # e.g. nearest_real without any real envelope
                if not rr.done(key(setting, m, ui)):
                    add(m, error="not run (no real envelopes loaded)")
            cur = {m: results.get(setting, {}).get(m) for m in ("ours", "oracle")}
            bar.set_postfix({m: f"{c[-1]:.3f}" for m, c in cur.items() if c})

    rows = rr.rows
    with open(args.out / "active.csv", "w", newline="") as fh:
        wtr = csv.writer(fh)
        wtr.writerow(["setting", "user", "method"] + [f"iou@{c}" for c in counts])
        shown_settings, shown_methods = shown()
        for s in shown_settings:
            n_s = max([n_of.get(s, n_users)] + [int(k.split("/")[2]) + 1 for k in rows if k.startswith(s + "/")])
            for m in shown_methods:
                for ui in range(n_s):
                    r = rows.get(key(s, m, ui))
                    if r and not r.get("error"):
                        wtr.writerow([s, r["name"], m] + list(r["curve"]))
    write(complete=True)
    _plot(results, [s for s in shown_settings if s in results], args.out / "active.png")
    real_note = f", {n_real} in the real ones" if more_real else ""
    print(f"\nIoU by number of queries ({n_users} users per setting{real_note}), "
          f"wall time {time.time() - t_start:.0f} s")
    for setting in settings:
        print(f"  {setting}:")
        for m, c in results.get(setting, {}).items():
            print(f"    {m:18s} " + " ".join(f"{v:.3f}" for v in c))
    failures = results.get("failures", [])
    if failures:  # one line per (setting, method, error), so a failed method is not silent
        groups = Counter((f["setting"], f["method"], f["error"]) for f in failures)
        print(f"{len(failures)} rows failed (results.json \"failures\"; not in the means):")
        for (setting, method, error), n in groups.items():
            print(f"  {setting} / {method}: {n} users: {error}")
    print(f"wrote {args.out / 'results.json'}, rows.jsonl, active.csv, active.png")
    return 0


def plot_styles() -> dict:
    """method -> (colour, line style) of ``active.png``: one colour per method with a
    colour of its own (tab10, then Dark2: there are more than ten; black for ``calibrate``,
    the default), dashed for an oracle;
    another estimate from a method's sessions (residual, expected IoU, model averaging) or
    a session that starts as another's (hybrid) takes its base method's colour and a line
    style of its kind."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    styles = {"_residual": ":", "_eiou": "-.", "_bma": (0, (3, 1, 1, 1, 1, 1)), "_hybrid": (0, (5, 1))}
    base_of = {**_DERIVED, **_HYBRID}
    variant = {m: styles.get(m[m.rfind("_"):]) if m in base_of else None for m in METHODS}
    palette = [plt.cm.tab10(i) for i in range(10)] + [plt.cm.Dark2(i) for i in range(8)]
    own = [m for m in METHODS if variant[m] is None]
    color = {m: palette[i % len(palette)] for i, m in enumerate(own)}
    # the default method in black (drawn thicker by _plot): Dark2's orange, next in line,
    # was hard to tell from BALD's tab10 orange
    color["calibrate"] = (0.0, 0.0, 0.0, 1.0)
    return {m: (color[base_of[m]], variant[m]) if variant[m] else
            (color[m], "--" if m.startswith("oracle") else "-") for m in METHODS}


def _plot(results, settings, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(settings), figsize=(5 * len(settings), 4), squeeze=False)
    x = results["queries"]
    colors = plot_styles()
    for ax, setting in zip(axes[0], settings):
        for m, c in results.get(setting, {}).items():
            color, ls = colors.get(m, (None, "-"))
            (line,) = ax.plot(x, c, label=m, color=color, ls=ls, lw=2.2 if m == "calibrate" else 1.5)
            ci = results.get("ci95", {}).get(setting, {}).get(m)
            if ci is not None and not m.startswith("oracle"):
                lo, hi = np.asarray(ci, dtype=float).T
                ax.fill_between(x, lo, hi, color=line.get_color(), alpha=0.12, lw=0)
        ax.set_title(setting.replace("_", " "))
        ax.set_xlabel("queries")
        ax.set_ylabel("IoU (bands: 95% CI)")
        ax.set_ylim(0, 1)
        ax.grid(alpha=0.3)
    handles = {}
    for ax in axes[0]:
        for h, lab in zip(*ax.get_legend_handles_labels()):
            handles.setdefault(lab, h)
    fig.tight_layout()
    # beside the panels, not over the last one's curves
    fig.legend(handles.values(), handles.keys(), fontsize=7, loc="center left", bbox_to_anchor=(1.0, 0.5))
    from ..results import atomic_write_figure

    atomic_write_figure(path, fig, dpi=120, bbox_inches="tight")
    plt.close(fig)
