"""Biomechanical anchors from the Drake arm: ROM bounds under muscle-group weakness.

The paper simulates single-degree-of-freedom movements from anatomical neutral in SCONe
under muscle-weakness conditions to get ROM bounds per muscle-group deficiency, and uses
them as a second anchor set of the latent model's triplet loss (Sec. IV-C, "Biomechanical
anchors"). This module does the same with this package's Drake human arm
(:func:`reach_drake.systems.human.make_human_control_plant`), its joint strength model
(:class:`~reach_drake.systems.human.Strength`, maximum voluntary torques per joint and
direction) and the resistance band (:class:`~reach_drake.systems.human.Band`):

* a **deficiency** scales the torque capacity of the directions its muscle group drives
  (:data:`MUSCLE_GROUPS`; e.g. ``deltoid`` -> abduction and flexion, ``triceps`` -> elbow
  extension) by ``1 - severity``;
* for each joint, the other joints stay at anatomical neutral (q = 0: arm at the side,
  elbow straight) and the joint is swept quasi-statically across the joint space; at each
  angle Drake's ``CalcGravityGeneralizedForces`` gives the gravity torque, and the posture
  can be held iff the muscles can cancel gravity and the band:
  ``strength.lower <= -(tau_g + tau_band) <= strength.upper`` on that joint (the
  criterion of :func:`~reach_drake.systems.human.reachable_ground_truth`);
* the ROM bounds are the ends of the holdable run of angles that contains the holdable
  angle nearest to neutral -- how far the single-DoF movement gets from neutral before
  the weakened muscles can no longer hold the arm against gravity and the band.

Quasi-static (no inertia, no velocity-dependent band damping): a slow movement. Bounds
are monotone in severity by construction (a smaller capacity can only cut the holdable
run shorter), which the tests check on the simulated values.

:func:`biomechanical_anchor_set` returns the anchors as a
:class:`reach_drake.latent.train.AnchorSet` of kind ``"biomechanical"``. Training reads
them from the shipped ``reach_drake/data/biomech_anchors.json``
(:func:`reach_drake.anchors.biomechanical_anchor_vectors`, no Drake needed), which
``python -m reach_drake.biomech_anchors --write`` rewrites from this module (a test
checks the file equals a fresh simulation); ``latent.train.default_anchor_sets`` gives
``train`` both kinds, the biomechanical triplet weighed by ``TrainConfig.w_biomech``.

Imports pydrake (through systems.human): not a pure module.
"""

from __future__ import annotations

import numpy as np

from .space import JOINT_NAMES, NUM_JOINTS, SPACE

#: muscle group -> {(joint index, direction): share of that direction's capacity the group
#: provides}; direction +1 is the joint's + direction (abduction, flexion, internal
#: rotation, elbow flexion), -1 the opposite. Shares are estimates of the main actions
#: (deltoid: prime abductor and, with its anterior part, flexor; supraspinatus and
#: infraspinatus of the cuff: abduction initiation and external rotation; biceps: elbow
#: flexion; triceps: elbow extension).
MUSCLE_GROUPS: dict[str, dict[tuple[int, int], float]] = {
    "deltoid": {(0, +1): 0.9, (1, +1): 0.7},
    "rotator_cuff": {(0, +1): 0.3, (2, -1): 0.9},
    "biceps": {(3, +1): 0.9, (1, +1): 0.1},
    "triceps": {(3, -1): 1.0},
}
#: Fractions of the group's capacity lost. The default strengths are 5-15 times the arm's
#: own gravity torques, so movements from neutral only shorten near paralysis (an MRC
#: grade 2 muscle cannot lift the segment against gravity): the levels crowd toward 1.
SEVERITIES = (0.5, 0.8, 0.9, 0.95, 1.0)
SWEEP_STEPS = 433  # 0.5 deg steps over the widest joint (215 deg)


def weakened_strength(group: str, severity: float, base=None):
    """The :class:`Strength` with ``group``'s share of each direction's capacity reduced by
    ``severity`` in [0, 1]."""
    from .systems.human import Strength

    if group not in MUSCLE_GROUPS:
        raise ValueError(f"unknown muscle group {group!r}; choose from {sorted(MUSCLE_GROUPS)}")
    if not (np.isfinite(severity) and 0 <= severity <= 1):
        raise ValueError(f"severity must be in [0, 1]; got {severity!r}")
    base = base or Strength()
    pos, neg = base.positive.copy(), base.negative.copy()
    for (j, d), share in MUSCLE_GROUPS[group].items():
        if d > 0:
            pos[j] *= 1 - share * severity
        else:
            neg[j] *= 1 - share * severity
    return Strength(positive=pos, negative=neg, scale=base.scale)


class ArmStatics:
    """Gravity torques of the Drake human arm along single-joint sweeps from neutral."""

    def __init__(self, body=None, steps: int = SWEEP_STEPS):
        from .systems.human import DEFAULT_BODY, make_human_control_plant

        self.body = body or DEFAULT_BODY
        self.plant = make_human_control_plant(self.body)
        self.context = self.plant.CreateDefaultContext()
        self.angles = [np.linspace(SPACE.lower[j], SPACE.upper[j], steps) for j in range(NUM_JOINTS)]
        self.q = []
        self.tau_g = []
        for j in range(NUM_JOINTS):
            q = np.zeros((steps, NUM_JOINTS))
            q[:, j] = self.angles[j]
            tg = np.empty(steps)
            for i, qi in enumerate(q):
                self.plant.SetPositions(self.context, qi)
                tg[i] = self.plant.CalcGravityGeneralizedForces(self.context)[j]
            self.q.append(q)
            self.tau_g.append(tg)

    def bounds_deg(self, strength, band=None, tension: float = 1.0) -> np.ndarray:
        """(4, 2) ROM bounds [deg] of single-DoF movements from neutral (module docstring).
        ``band=None`` uses the default band; ``tension=0`` removes it."""
        from .systems.human import Band

        band = band or Band()
        out = np.empty((NUM_JOINTS, 2))
        for j in range(NUM_JOINTS):
            tau_band = band.torques(self.q[j], tension=tension)[:, j]
            hold = -(self.tau_g[j] + tau_band)
            ok = (hold >= strength.lower[j]) & (hold <= strength.upper[j])
            a = self.angles[j]
            i0 = int(np.argmin(np.abs(a)))
            if not ok.any():
                out[j] = np.rad2deg(a[i0])
                continue
            cand = np.flatnonzero(ok)
            start = int(cand[np.argmin(np.abs(cand - i0))])
            lo = start
            while lo > 0 and ok[lo - 1]:
                lo -= 1
            hi = start
            while hi < len(a) - 1 and ok[hi + 1]:
                hi += 1
            out[j] = np.rad2deg([a[lo], a[hi]])
        return out


def biomechanical_anchors(severities=SEVERITIES, *, tension: float = 1.0, statics: ArmStatics | None = None):
    """(K, 8) anchor vectors (degrees, lower bounds then upper bounds) and labels
    (``"<group>"``), one row per muscle group and severity, plus the healthy arm's bounds."""
    from .systems.human import Strength

    statics = statics or ArmStatics()
    rows, labels = [], []
    for group in MUSCLE_GROUPS:
        for s in severities:
            b = statics.bounds_deg(weakened_strength(group, s), tension=tension)
            rows.append(np.concatenate([b[:, 0], b[:, 1]]))
            labels.append(group)
    healthy = statics.bounds_deg(Strength(), tension=tension)
    return np.asarray(rows), labels, healthy


def biomechanical_anchor_set(**kwargs):
    """The anchors as an AnchorSet(kind="biomechanical") for ``latent.train.train``."""
    from .latent.train import AnchorSet

    vectors, labels, _ = biomechanical_anchors(**kwargs)
    return AnchorSet(vectors=vectors, labels=labels, kind="biomechanical")


def table(severities=SEVERITIES, *, tension: float = 1.0) -> str:
    """A printable table of the anchors (for the README)."""
    vectors, labels, healthy = biomechanical_anchors(severities, tension=tension)
    head = "group / severity      " + "  ".join(f"{j[:14]:>15}" for j in JOINT_NAMES)
    lines = [head, "healthy               " + "  ".join(f"{lo:6.0f}..{hi:<6.0f}" for lo, hi in healthy)]
    k = 0
    for group in MUSCLE_GROUPS:
        for s in severities:
            v = vectors[k]
            lines.append(f"{group:<14} {s:<6.2f} " + "  ".join(f"{v[j]:6.0f}..{v[4 + j]:<6.0f}" for j in range(4)))
            k += 1
    return "\n".join(lines)


def write_anchor_file(path=None, severities=SEVERITIES, *, tension: float = 1.0):
    """Simulate the anchors and write them where training reads them
    (``reach_drake.anchors.BIOMECH_ANCHORS_FILE`` by default), atomically."""
    from .anchors import BIOMECH_ANCHORS_FILE
    from .results import atomic_write_json

    vectors, labels, healthy = biomechanical_anchors(severities, tension=tension)
    data = {
        "description": "ROM bounds [deg] of single-DoF movements from anatomical neutral of the "
                       "Drake human arm under muscle-group weakness (reach_drake.biomech_anchors); "
                       "rows: lower bounds then upper bounds in reach_drake.space.JOINT_NAMES order",
        "joints": list(JOINT_NAMES),
        "severities": [float(s) for s in severities],
        "muscle_groups": {g: {f"{j},{d}": share for (j, d), share in m.items()} for g, m in MUSCLE_GROUPS.items()},
        "tension": float(tension),
        "sweep_steps": SWEEP_STEPS,
        "healthy": np.asarray(healthy).tolist(),
        "labels": list(labels),
        "vectors": np.round(np.asarray(vectors), 6).tolist(),
    }
    path = BIOMECH_ANCHORS_FILE if path is None else path
    atomic_write_json(path, data)
    return path


def main(argv=None) -> int:
    import argparse

    p = argparse.ArgumentParser(prog="python -m reach_drake.biomech_anchors",
                                description="Print the biomechanical anchors simulated with the Drake arm; "
                                            "--write also rewrites the shipped file training reads.")
    p.add_argument("--write", action="store_true", help="rewrite reach_drake/data/biomech_anchors.json")
    p.add_argument("--tension", type=float, default=1.0, help="band tension (default: %(default)s)")
    args = p.parse_args(argv)
    print(table(tension=args.tension))
    if args.write:
        print(f"wrote {write_anchor_file(tension=args.tension)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
