"""The 4-DoF right-arm joint space, in the paper's order. One place only.

Joints (paper Sec. IV, order used everywhere in the package):

====  ==========================  =====================================================
 idx  name                        sign convention (right arm, anatomical neutral = 0)
====  ==========================  =====================================================
 0    ``shoulder_abduction``      + abduction (arm away from the body in the frontal
                                  plane), - adduction across the body
 1    ``shoulder_flexion``        + flexion (arm forward and up), - extension (back)
 2    ``shoulder_rotation``       + internal rotation, - external rotation, about the
                                  humerus long axis
 3    ``elbow_flexion``           + flexion, 0 = fully extended, - hyperextension
====  ==========================  =====================================================

The angles are a chain, not independent rotations: abduction about a torso-fixed axis,
then flexion about the abducted arm's axis, then rotation about the humerus, then the
elbow, all zero with the arm hanging, elbow straight, palm facing the thigh
(:mod:`reach_drake.body` gives every axis and sign). Recordings in another convention
must be converted to this chain; the learning-rom angles, read as they are, are not in
it (README, "The recordings' angles are not this package's chain").

Library APIs take radians (Drake's convention); :data:`BOUNDS_DEG` is the clinical view.

The global box Q covers healthy adult active ROM. Normative values from Norkin & White,
*Measurement of Joint Motion*, Table A.1 (AAOS, AMA and Boone & Azen columns):
shoulder flexion 180 / extension 60 (AAOS), abduction 180 (AAOS) to 184 (Boone & Azen),
external rotation 90 (AAOS) to 104 (Boone & Azen), internal rotation 70 (AAOS) to >= 80
(AMA), elbow flexion 150 (AAOS), extension 0. Adduction beyond neutral is limited by the
trunk; we allow 30 deg across the body. The box is widened where the public learning-rom
motion capture (Keyvanian et al., Humanoids 2023) of healthy arms reaches beyond normative
values (shoulder rotation up to about +117 deg, elbow hyperextension to about -10 deg):
Euler decompositions at high elevation inflate the rotation angle.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

JOINT_NAMES: tuple[str, ...] = (
    "shoulder_abduction",
    "shoulder_flexion",
    "shoulder_rotation",
    "elbow_flexion",
)
"""Joint names in the paper's order."""

NUM_JOINTS = 4

#: Global box Q in degrees, rows in :data:`JOINT_NAMES` order, columns (lower, upper).
BOUNDS_DEG = np.array(
    [
        [-30.0, 185.0],  # abduction 180 AAOS / 184 Boone & Azen; 30 adduction
        [-60.0, 180.0],  # extension 60, flexion 180 (AAOS)
        [-105.0, 120.0],  # ER 104 (Boone & Azen); IR 70-80, widened to the data's +117
        [-10.0, 150.0],  # elbow hyperextension 10, flexion 150 (AAOS)
    ]
)

#: Joint pairs on which primitives act, in canonical order (i < j).
JOINT_PAIRS: tuple[tuple[int, int], ...] = ((0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3))

DEFAULT_GRID_N = 16


@dataclass(frozen=True)
class JointSpace:
    """The configuration space Q: an axis-aligned box in radians.

    Attributes:
        lower: (4,) lower bounds [rad].
        upper: (4,) upper bounds [rad].
        names: joint names in order.
    """

    lower: np.ndarray
    upper: np.ndarray
    names: tuple[str, ...] = JOINT_NAMES

    @classmethod
    def default(cls) -> "JointSpace":
        """The global box covering healthy adult ROM (see module docstring)."""
        b = np.deg2rad(BOUNDS_DEG)
        return cls(lower=b[:, 0].copy(), upper=b[:, 1].copy())

    @property
    def span(self) -> np.ndarray:
        return self.upper - self.lower

    @property
    def dim(self) -> int:
        return len(self.names)

    def index(self, name: str) -> int:
        """Index of a joint by name; ``ValueError`` naming the unknown joint."""
        try:
            return self.names.index(name)
        except ValueError:
            raise ValueError(
                f"unknown joint {name!r}; joints are {list(self.names)}"
            ) from None

    def contains(self, q, *, atol: float = 1e-9) -> np.ndarray:
        """Boolean mask (...,) of configurations inside the box."""
        q = np.asarray(q, dtype=float)
        return np.all((q >= self.lower - atol) & (q <= self.upper + atol), axis=-1)

    def validate(self, q, *, what: str = "q") -> np.ndarray:
        """Return ``q`` as a float array (..., 4) or raise ``ValueError``.

        Checks shape, finiteness and that every configuration lies in Q; the message
        names the first offending value, its joint and the bound it violates.
        """
        q = np.asarray(q, dtype=float)
        if q.ndim == 0 or q.shape[-1] != self.dim:
            raise ValueError(f"{what} must have shape (..., {self.dim}); got {q.shape}")
        if not np.all(np.isfinite(q)):
            bad = np.argwhere(~np.isfinite(q))[0]
            raise ValueError(f"{what} has a non-finite value at index {tuple(bad)}")
        inside = self.contains(q)
        if not np.all(inside):
            flat = q.reshape(-1, self.dim)
            row = int(np.argmin(inside.reshape(-1)))
            for j in range(self.dim):
                v = flat[row, j]
                if v < self.lower[j] - 1e-9 or v > self.upper[j] + 1e-9:
                    raise ValueError(
                        f"{what}[{row}] is outside the joint space: {self.names[j]} = "
                        f"{v:.4f} rad ({np.rad2deg(v):.1f} deg) not in "
                        f"[{self.lower[j]:.4f}, {self.upper[j]:.4f}] rad"
                    )
        return q

    # ---------------------------------------------------------------- grids
    def grid_axes(self, n: int = DEFAULT_GRID_N) -> list[np.ndarray]:
        """Per-joint cell centres of an n-per-joint grid (each (n,), radians)."""
        if int(n) != n or n < 1:
            raise ValueError(f"grid size n must be a positive integer; got {n!r}")
        n = int(n)
        k = (np.arange(n) + 0.5) / n
        return [self.lower[j] + k * self.span[j] for j in range(self.dim)]

    def grid(self, n: int = DEFAULT_GRID_N) -> np.ndarray:
        """All n^4 grid points, shape (n^4, 4), C order (last joint fastest)."""
        axes = self.grid_axes(n)
        mesh = np.meshgrid(*axes, indexing="ij")
        return np.stack([m.reshape(-1) for m in mesh], axis=-1)

    def grid_index(self, q, n: int = DEFAULT_GRID_N) -> np.ndarray:
        """Integer cell indices (..., 4) of configurations, clipped into the grid."""
        q = np.asarray(q, dtype=float)
        idx = np.floor((q - self.lower) / self.span * n).astype(int)
        return np.clip(idx, 0, n - 1)

    def sample_uniform(self, rng: np.random.Generator, m: int) -> np.ndarray:
        """m configurations drawn uniformly from Q, shape (m, 4)."""
        return self.lower + rng.random((int(m), self.dim)) * self.span

    def sample_sobol(self, m: int, *, seed: int = 0) -> np.ndarray:
        """m scrambled-Sobol (quasi-random, space-filling) configurations in Q."""
        from scipy.stats import qmc

        m = int(m)
        # draw the next power of two (Sobol's balance properties need it) and keep m
        u = qmc.Sobol(d=self.dim, scramble=True, seed=seed).random_base2(max(0, (m - 1).bit_length()))[:m]
        return self.lower + u * self.span

    def normalize(self, q) -> np.ndarray:
        """Map configurations to [0, 1]^4 (for distances that treat joints alike)."""
        return (np.asarray(q, dtype=float) - self.lower) / self.span


SPACE = JointSpace.default()
"""The package-wide default joint space."""
