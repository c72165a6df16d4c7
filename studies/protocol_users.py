"""Generated users recorded the way a range-of-motion test records a person.

    .venv/bin/python studies/protocol_users.py [DATA_DIR] [--users 500] [--seed 11] [--workers 2] [--out OUT.json]

A diagnosis (nothing here is fitted to the shared arms or shipped). The real envelopes are
not a person's whole reachable set: each is a one-class SVM around the frames of one
recording, and the toolbox's ``solve_raw2ROM.m`` builds an "Active" recording by
concatenating the arm's individual-joint tests with one free-exploration take (README,
"The recordings' angles are not this package's chain"). Earlier diagnoses found that the
generated users' anatomical envelopes, and random thinner cuts of them, stay near a best
single IoU of 0.3 with the shared arms, and asked which joint combinations people visit.
This script answers with the measurement process itself: it records every generated user
with a simulated protocol and fits the same envelope the loader fits to a real arm
(``envelopes.fit_envelope``: nu 0.02, median-heuristic gamma), then asks whether those
*recorded* envelopes come closer to the real ones than the users' anatomical envelopes.

*The simulated protocol* (:func:`record_user`; every constant below was fixed before any IoU
with a real arm was computed, and no variant was tried against them):

- Postures in degrees in the package's chain (abduction, flexion, rotation, elbow).
  A test's start posture is its base posture if the user's field holds it, else the
  inside cell centre of the user's 16^4 occupancy nearest to it (in units of Q's box).
- Individual-joint tests (the standard goniometric set, Norkin & White; rotation also at
  90 deg abduction as in Vairo et al. 2012): abduction from (0, 0, 0, 10); flexion from
  (0, 0, 0, 10); axial rotation from (0, 0, 0, 90) and from (90, 0, 0, 90); elbow flexion
  from (0, 0, 0, 10). Each moves its joint from the start to the low end of the inside
  interval through the start (the field sampled at 1 deg along the joint, across Q),
  then to its high end and back: an active test goes to the person's limit.
- While a test moves one joint the others sway: each gets a sinusoid of amplitude
  U(0, SWAY_DEG) and one to two periods over the test, random phase.
- One free-exploration take: from the rest posture through FREE_WAYPOINTS waypoints drawn
  uniformly from the user's inside cells (uniform within the cell), in straight lines.
- Frames every STEP_DEG of the largest joint's motion; frames outside the user's field are
  dropped (the person cannot be there).

*The measurement*: for ``--users`` users of the default population (seed 11, as
``real_shape.py``), four envelopes each -- anatomical (the field's own occupancy),
recorded (tests and free take), tests only, free take only -- and for each kind the best
single IoU over the users with each shared arm on the 16^4 grid, read by name (the
loader's reading, bench active's truths) and through the toolbox's convention
(:mod:`reach_drake.conventions`), plus the envelopes' fill of the grid. The users are the same
for every kind (paired). A few minutes on two workers for 500 users.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

STEP_DEG = 1.0
SWAY_DEG = 6.0
FREE_WAYPOINTS = 8
REST_DEG = (0.0, 0.0, 0.0, 10.0)
#: (joint moved, base posture in degrees)
TESTS_DEG: tuple[tuple[int, tuple[float, float, float, float]], ...] = (
    (0, (0.0, 0.0, 0.0, 10.0)),
    (1, (0.0, 0.0, 0.0, 10.0)),
    (2, (0.0, 0.0, 0.0, 90.0)),
    (2, (90.0, 0.0, 0.0, 90.0)),
    (3, (0.0, 0.0, 0.0, 10.0)),
)
KINDS = ("anatomical", "recorded", "tests_only", "free_only")


def _segment(a: np.ndarray, b: np.ndarray, step: float) -> np.ndarray:
    """Postures from a to b (rad, (4,)) every ``step`` rad of the largest joint's motion."""
    n = max(int(np.ceil(np.abs(b - a).max() / step)), 1)
    return a + (b - a) * np.linspace(0.0, 1.0, n + 1)[:, None]


def _start(params, base: np.ndarray, inside_q: np.ndarray, span: np.ndarray) -> np.ndarray:
    """``base`` if the field holds it, else the inside cell centre nearest to it."""
    from reach_drake.field import evaluate

    if evaluate(params, base[None])[0] >= 0:
        return base
    return inside_q[np.argmin((((inside_q - base) / span) ** 2).sum(1))]


def joint_test(params, joint: int, base: np.ndarray, inside_q: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """The postures (M, 4) [rad] of one individual-joint test: ``joint`` moved from its start
    (``base`` or the inside cell centre ``inside_q`` nearest to it) to the low end of the
    inside interval through the start, to the high end and back, the other joints swaying
    (module docstring). Postures are not yet clipped to Q or to the field."""
    from reach_drake.field import evaluate
    from reach_drake.space import SPACE

    lo, hi = SPACE.lower, SPACE.upper
    span = hi - lo
    step = np.deg2rad(STEP_DEG)
    s = _start(params, base, inside_q, span)
    line = np.repeat(s[None], int(np.ceil(span[joint] / step)) + 1, axis=0)
    line[:, joint] = np.linspace(lo[joint], hi[joint], line.shape[0])
    ok = evaluate(params, line) >= 0
    k = int(np.argmin(np.abs(line[:, joint] - s[joint])))
    ok[k] = True  # the start may be a cell centre just outside along this line
    a = k
    while a > 0 and ok[a - 1]:
        a -= 1
    b = k
    while b < len(ok) - 1 and ok[b + 1]:
        b += 1
    path = np.concatenate([_segment(s, line[a], step), _segment(line[a], line[b], step), _segment(line[b], s, step)])
    t = np.linspace(0.0, 1.0, path.shape[0])[:, None]
    amp = np.deg2rad(rng.uniform(0.0, SWAY_DEG, 4))
    freq = rng.uniform(1.0, 2.0, 4)
    phase = rng.uniform(0.0, 2 * np.pi, 4)
    sway = amp * np.sin(2 * np.pi * freq * t + phase)
    sway[:, joint] = 0.0
    return path + sway


def record_user(params, occ: np.ndarray, rng: np.random.Generator, *, tests: bool = True,
                free: bool = True) -> np.ndarray:
    """Frames (M, 4) [rad] of one generated user (``params``, one field; ``occ`` its 16^4
    occupancy) recorded by the simulated protocol of the module docstring."""
    from reach_drake.field import evaluate
    from reach_drake.space import SPACE

    if not (tests or free):
        raise ValueError("record_user needs tests or free (or both)")
    occ = np.asarray(occ, bool).ravel()
    if not occ.any():
        raise ValueError("record_user: the user's envelope is empty")
    grid = SPACE.grid(16)
    inside_q = grid[occ]
    lo, hi = SPACE.lower, SPACE.upper
    span = hi - lo
    step = np.deg2rad(STEP_DEG)
    cell = span / 16
    paths = []
    if tests:
        paths += [joint_test(params, joint, np.deg2rad(base_deg), inside_q, rng) for joint, base_deg in TESTS_DEG]
    if free:
        pts = [np.deg2rad(np.array(REST_DEG))]
        pick = rng.integers(0, inside_q.shape[0], FREE_WAYPOINTS)
        pts += list(inside_q[pick] + rng.uniform(-0.5, 0.5, (FREE_WAYPOINTS, 4)) * cell)
        paths += [_segment(a, b, step) for a, b in zip(pts[:-1], pts[1:])]
    q = np.concatenate(paths)
    q = np.clip(q, lo, hi)
    return q[evaluate(params, q) >= 0]


def _envelopes_of(args) -> dict:
    """The four kinds of 16^4 envelope of one user (a worker's task)."""
    params, occ, seed = args
    from reach_drake.envelopes import fit_envelope

    rng = np.random.default_rng(seed)
    out = {"anatomical": np.asarray(occ, bool)}
    for kind, kw in (("recorded", {}), ("tests_only", {"free": False}), ("free_only", {"tests": False})):
        q = record_user(params, occ, rng, **kw)
        try:
            out[kind] = fit_envelope(q, name=kind).occupancy(16)
        except ValueError:  # too few frames inside: no envelope
            out[kind] = np.zeros_like(out["anatomical"])
        out[f"{kind}_frames"] = int(q.shape[0])
    return out


def real_envelopes(data_dir: Path) -> tuple[list[str], dict[str, np.ndarray]]:
    """Each shared arm's 16^4 envelope read by name and through the toolbox's convention."""
    from reach_drake.conventions import recording_in_chain
    from reach_drake.envelopes import fit_envelope, load_learning_rom_dir

    names, by_name, conv = [], [], []
    for rec in load_learning_rom_dir(data_dir):
        names.append(rec.name)
        by_name.append(fit_envelope(rec.q, name=rec.name).occupancy(16))
        conv.append(fit_envelope(recording_in_chain(rec)[0], name=rec.name).occupancy(16))
    return names, {"by_name": np.stack(by_name), "converted": np.stack(conv)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("data_dir", nargs="?", type=Path, default=Path("../shared/data/learning_rom"),
                    help="folder of learning-rom .mat files (default: %(default)s)")
    ap.add_argument("--users", type=int, default=500, help="generated users (default: %(default)s)")
    ap.add_argument("--seed", type=int, default=11, help="population seed (default: %(default)s)")
    ap.add_argument("--workers", type=int, default=2, help="processes (default: %(default)s)")
    ap.add_argument("--out", type=Path, default=None, help="write the results to this JSON file")
    a = ap.parse_args(argv)
    if not a.data_dir.is_dir():
        raise SystemExit(f"protocol_users: error: {a.data_dir} is not a folder of learning-rom .mat files")
    if a.users < 1:
        raise SystemExit(f"protocol_users: error: --users must be >= 1; got {a.users}")
    if a.workers < 1:
        raise SystemExit(f"protocol_users: error: --workers must be >= 1; got {a.workers}")
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from concurrent.futures import ProcessPoolExecutor

    from real_shape import best_iou

    from reach_drake.field import occupancy_grid
    from reach_drake.population import generate
    from reach_drake.results import atomic_write_json

    names, real = real_envelopes(a.data_dir)
    pop = generate(a.users, seed=a.seed)
    occ = occupancy_grid(pop.params).reshape(a.users, -1)
    tasks = [(pop.params[k], occ[k], a.seed * 100_003 + k) for k in range(a.users)]
    env = {k: [] for k in KINDS}
    frames = {k: [] for k in KINDS[1:]}
    with ProcessPoolExecutor(a.workers) as ex:
        for i, e in enumerate(ex.map(_envelopes_of, tasks, chunksize=4)):
            for k in KINDS:
                env[k].append(e[k])
            for k in KINDS[1:]:
                frames[k].append(e[f"{k}_frames"])
            if (i + 1) % 50 == 0 or i + 1 == a.users:
                print(f"{i + 1}/{a.users} users recorded", flush=True)
    out = {"users": a.users, "seed": a.seed, "arms": names, "constants": {
        "step_deg": STEP_DEG, "sway_deg": SWAY_DEG, "free_waypoints": FREE_WAYPOINTS, "rest_deg": REST_DEG,
        "tests_deg": [[j, list(b)] for j, b in TESTS_DEG]},
        "real_fill": {r: np.round(real[r].mean(1), 4).tolist() for r in real}, "kinds": {}}
    for k in KINDS:
        o = np.stack(env[k])
        fill = o.mean(1)
        row = {"fill_p5_p50_p95": np.percentile(fill, [5, 50, 95]).round(4).tolist(),
               "empty": int((fill == 0).sum())}
        if k in frames:
            row["frames_p5_p50_p95"] = np.percentile(frames[k], [5, 50, 95]).round(0).tolist()
        for reading, R in real.items():
            b = best_iou(o, R)
            row[reading] = {"per_arm": np.round(b, 3).tolist(), "mean": round(float(b.mean()), 3)}
        out["kinds"][k] = row
        print(f"{k}: fill p5/p50/p95 {row['fill_p5_p50_p95']}; best single IoU by name "
              f"{row['by_name']['per_arm']} (mean {row['by_name']['mean']:.3f}), converted "
              f"{row['converted']['per_arm']} (mean {row['converted']['mean']:.3f})", flush=True)
    print(f"real arms' fill: by name {out['real_fill']['by_name']}, converted {out['real_fill']['converted']}")
    if a.out is not None:
        out["complete"] = True
        atomic_write_json(a.out, out)
        print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
