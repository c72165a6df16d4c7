"""Sensors of the study scene.

:class:`PoseSensor` stands in for the camera body-pose estimator of the paper's study
(three RealSense cameras and SAM 3D Body): joint-angle estimates at a camera rate, with
Gaussian noise and a processing latency.
"""

from __future__ import annotations

import functools

import numpy as np

from pydrake.systems.framework import BasicVector, LeafSystem

from ..space import NUM_JOINTS


class PoseSensor(LeafSystem):
    """Noisy, rate-limited, delayed joint-angle estimates of the human arm.

    Every ``period`` seconds the sensor takes a sample s_k = q(k period) + n_k with
    n_k ~ N(0, noise_std^2 I) and publishes the sample taken ``latency`` earlier:
    between samples k and k+1 the output is s_{k-d}, d = round(latency / period) (the
    latency is rounded to whole periods; :attr:`latency` is the value used). Before d
    samples exist it repeats the first one (taken by an initialization event at
    Simulator.Initialize()).

    The noise is counter-based and reproducible: n_k is row k of a sequence drawn from a
    Philox generator keyed by the context's ``seed`` parameter (in blocks of 256 rows,
    block b keyed by (b, seed)), so equal seeds give equal noise bit for bit, whatever else
    happened before, and each context can have its own seed (:meth:`set_seed`). State is
    small numpy vectors only: the count k with the last d samples, and the published one.

    .. pydrake_system::

        name: PoseSensor
        input_ports:
        - state
        output_ports:
        - measured_q

    ``state`` is a state vector holding the human's joint angles at ``position_indices``
    (default: the human model instance's (q, v), 8 entries); ``measured_q`` (4,) [rad,
    space order] is discrete state (no direct feedthrough). Estimates are not clipped to
    the joint space, like a real estimator's.

    Attributes:
        period, noise_std, latency: sample period [s], noise standard deviation [rad],
            latency used [s].
        state_input, measured_q_output: the ports.
    """

    def __init__(
        self,
        *,
        period: float = 1.0 / 30.0,
        noise_std_deg: float = 2.5,
        latency: float = 0.1,
        seed: int = 0,
        state_size: int = 2 * NUM_JOINTS,
        position_indices=tuple(range(NUM_JOINTS)),
    ):
        super().__init__()
        if not (np.isfinite(period) and period > 0):
            raise ValueError(f"period must be a positive number of seconds; got {period!r}")
        if not (np.isfinite(noise_std_deg) and noise_std_deg >= 0):
            raise ValueError(f"noise_std_deg must be a finite number >= 0; got {noise_std_deg!r}")
        if not (np.isfinite(latency) and latency >= 0):
            raise ValueError(f"latency must be a finite number of seconds >= 0; got {latency!r}")
        indices = np.asarray(position_indices)
        if indices.shape != (NUM_JOINTS,) or not np.issubdtype(indices.dtype, np.integer):
            raise ValueError(f"position_indices must be {NUM_JOINTS} integers; got {position_indices!r}")
        if np.any(indices < 0) or np.any(indices >= state_size):
            raise ValueError(
                f"position_indices {indices.tolist()} must lie in [0, state_size={state_size})"
            )
        self._check_seed(seed)
        self.period = float(period)
        self.noise_std = float(np.deg2rad(noise_std_deg))
        self._delay = int(round(latency / self.period))
        self.latency = self._delay * self.period
        self._indices = indices.copy()

        self.state_input = self.DeclareVectorInputPort("state", state_size)
        self._seed = self.DeclareNumericParameter(BasicVector([float(seed)]))
        # memory = (samples taken k, the last d samples oldest first)
        self._memory = self.DeclareDiscreteState(1 + self._delay * NUM_JOINTS)
        self._measured = self.DeclareDiscreteState(NUM_JOINTS)
        self.measured_q_output = self.DeclareStateOutputPort("measured_q", self._measured)
        self.DeclareInitializationDiscreteUpdateEvent(self._first_sample)
        self.DeclarePeriodicDiscreteUpdateEvent(self.period, self.period, self._sample)

    @staticmethod
    def _check_seed(seed):
        if int(seed) != seed or not 0 <= seed < 2**53:
            raise ValueError(f"seed must be an integer in [0, 2**53); got {seed!r}")

    def set_seed(self, context, seed: int) -> None:
        """Use ``seed`` for the noise in ``context`` (this system's context)."""
        self._check_seed(seed)
        context.get_mutable_numeric_parameter(self._seed).SetAtIndex(0, float(seed))

    def _measure(self, context, k: int) -> np.ndarray:
        q = self.state_input.Eval(context)[self._indices]
        if self.noise_std == 0.0:
            return q
        seed = int(context.get_numeric_parameter(self._seed).GetAtIndex(0))
        block, row = divmod(k, _NOISE_BLOCK)
        return q + self.noise_std * _standard_normal_block(seed, block)[row]

    def _first_sample(self, context, discrete_state):
        s0 = self._measure(context, 0)
        discrete_state.set_value(self._memory, np.concatenate([[1.0], np.tile(s0, self._delay)]))
        discrete_state.set_value(self._measured, s0)

    def _sample(self, context, discrete_state):
        memory = context.get_discrete_state(self._memory).get_value()
        k = int(memory[0])
        s_k = self._measure(context, k)
        if self._delay == 0:
            discrete_state.set_value(self._measured, s_k)
            discrete_state.set_value(self._memory, [k + 1.0])
        else:
            discrete_state.set_value(self._measured, memory[1 : 1 + NUM_JOINTS])
            discrete_state.set_value(self._memory, np.concatenate([[k + 1.0], memory[1 + NUM_JOINTS :], s_k]))


_NOISE_BLOCK = 256


@functools.lru_cache(maxsize=8)
def _standard_normal_block(seed: int, block: int) -> np.ndarray:
    """Rows block*256 .. block*256+255 of the sensor's N(0, I) noise sequence for ``seed``.

    A pure function of (seed, block): Philox keyed by the 128-bit key (block, seed), an
    independent stream per block; memoised so a sample costs an array lookup instead of
    building a generator.
    """
    rng = np.random.Generator(np.random.Philox(key=seed + (block << 64)))
    out = rng.standard_normal((_NOISE_BLOCK, NUM_JOINTS))
    out.setflags(write=False)
    return out
