"""Experience replay: uniform, and prioritized (Schaul et al. 2016, proportional variant).

Both buffers share one interface::

    buf.add(obs, action, reward, next_obs, done)
    batch = buf.sample(batch_size, beta)      # a ReplayBatch, with indices and weights
    buf.update_priorities(batch.indices, td_errors)

Observations are stored ``uint8`` as given. A transition's ``next_obs`` is usually the next
transition's ``obs``: such frames are stored once and shared (reference-counted), so a buffer
of ``N`` transitions from episodes of length ``T`` holds about ``N (1 + 1/T)`` frames instead
of ``2 N``. Sharing is decided by content, so it is never wrong.

Prioritized replay keeps ``p_i = (|delta_i| + eps) ** alpha`` in float64 prefix sums
(:class:`SumTree`; float32 drifts until empty slots get sampled), samples by stratified prefix
sums (one uniform draw in each of ``batch_size`` equal slices of the total), gives new
transitions the largest priority seen so far, and returns importance weights
``w_i = (N P(i)) ** -beta / max_j w_j`` with the maximum over the whole buffer, which reduces
to ``(p_i / p_min) ** -beta`` (``p_min`` kept per block, not searched for). The caller anneals
``beta``; sampling never changes ``beta`` or anything stored.
"""

from __future__ import annotations

from collections.abc import Sequence
import json
import math
import os
from typing import NamedTuple
import warnings

import numpy as np

__all__ = [
    'DEFAULT_BLOCK',
    'FLAT_CAPACITY',
    'PrioritizedReplayBuffer',
    'ReplayBatch',
    'ReplayBuffer',
    'SumTree',
    'make_replay',
]


class ReplayBatch(NamedTuple):
    """A sampled mini-batch; arrays are copies, never views into the buffer."""

    obs: np.ndarray
    """``[B, C, H, W]`` ``uint8`` observations."""
    actions: np.ndarray
    """``[B]`` ``int64`` actions."""
    rewards: np.ndarray
    """``[B]`` ``float32`` rewards."""
    next_obs: np.ndarray
    """``[B, C, H, W]`` ``uint8`` next observations."""
    dones: np.ndarray
    """``[B]`` ``float32``, 1.0 where the target must not bootstrap from ``next_obs``."""
    indices: np.ndarray
    """``[B]`` ``int64`` buffer slots, for :meth:`ReplayBuffer.update_priorities`."""
    weights: np.ndarray
    """``[B]`` ``float32`` importance-sampling weights (all 1 for uniform replay)."""


def _rng(seed: int | np.random.Generator | None) -> np.random.Generator:
    return seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)


def _physical_memory() -> int | None:
    try:
        return int(os.sysconf('SC_PHYS_PAGES') * os.sysconf('SC_PAGE_SIZE'))
    except (AttributeError, OSError, ValueError):
        return None


class ReplayBuffer:
    """Uniform experience replay over a ring of ``capacity`` transitions.

    :param capacity: number of transitions kept; the oldest is overwritten first.
    :param obs_shape: ``(C, H, W)`` of one observation.
    :param seed: seed or generator for sampling.
    :raises ValueError: for a non-positive capacity or an empty observation shape.
    """

    def __init__(
        self,
        capacity: int,
        obs_shape: Sequence[int],
        seed: int | np.random.Generator | None = None,
    ) -> None:
        if capacity < 1:
            raise ValueError(f'replay capacity must be positive, got {capacity}')
        self.capacity = int(capacity)
        self.obs_shape = tuple(int(s) for s in obs_shape)
        if not self.obs_shape or min(self.obs_shape) < 1:
            raise ValueError(f'observation shape must be non-empty, got {self.obs_shape}')
        self.rng = _rng(seed)
        frame_bytes = int(np.prod(self.obs_shape))
        memory = _physical_memory()
        if memory is not None and self.capacity * frame_bytes > memory // 2:
            warnings.warn(
                f'a replay buffer of {self.capacity} observations of {self.obs_shape} needs at '
                f'least {self.capacity * frame_bytes / 2**30:.1f} GiB, over half of this '
                f"machine's {memory / 2**30:.1f} GiB",
                stacklevel=2,
            )
        # frame pool: grows on demand, at most 2 * capacity frames are ever referenced
        self._frames = np.empty((self.capacity + 2, *self.obs_shape), dtype=np.uint8)
        self._refs = np.zeros(self.capacity + 2, dtype=np.int64)
        self._free: list[int] = list(range(self.capacity + 1, -1, -1))
        self._obs_ref = np.zeros(self.capacity, dtype=np.int64)
        self._next_ref = np.zeros(self.capacity, dtype=np.int64)
        self._actions = np.zeros(self.capacity, dtype=np.int64)
        self._rewards = np.zeros(self.capacity, dtype=np.float32)
        self._dones = np.zeros(self.capacity, dtype=np.float32)
        self._pos = 0
        self._size = 0

    def __len__(self) -> int:
        """Number of transitions stored."""
        return self._size

    @property
    def frames_in_use(self) -> int:
        """Number of distinct observation frames the stored transitions reference."""
        return int(np.count_nonzero(self._refs))

    def _check_obs(self, name: str, value: np.ndarray) -> np.ndarray:
        arr = np.asarray(value)
        if arr.dtype != np.uint8 or arr.shape != self.obs_shape:
            raise ValueError(
                f'{name} must be a uint8 array of shape {self.obs_shape}, '
                f'got {arr.dtype} {arr.shape}'
            )
        return arr

    def _alloc(self, frame: np.ndarray) -> int:
        if not self._free:
            old = len(self._refs)
            new = old + max(16, self.capacity // 4)
            frames = np.empty((new, *self.obs_shape), dtype=np.uint8)
            frames[:old] = self._frames
            self._frames = frames
            self._refs = np.concatenate([self._refs, np.zeros(new - old, dtype=np.int64)])
            self._free = list(range(new - 1, old - 1, -1))
        i = self._free.pop()
        self._frames[i] = frame
        self._refs[i] = 1
        return i

    def _release(self, i: int) -> None:
        self._refs[i] -= 1
        assert self._refs[i] >= 0, 'frame reference count below zero'
        if self._refs[i] == 0:
            self._free.append(i)

    def add(
        self, obs: np.ndarray, action: int, reward: float, next_obs: np.ndarray, done: bool
    ) -> int:
        """Store one transition, overwriting the oldest when full.

        :param obs: ``uint8`` observation of shape ``obs_shape``.
        :param action: the action taken.
        :param reward: the reward received.
        :param next_obs: ``uint8`` observation after the action.
        :param done: whether the target must not bootstrap from ``next_obs`` (the caller
            decides what a truncated episode means).
        :return: the slot written.
        :raises ValueError: for observations of the wrong dtype or shape (nothing is stored).
        """
        obs = self._check_obs('obs', obs)
        next_obs = self._check_obs('next_obs', next_obs)
        slot = self._pos
        shared = -1
        if self._size:
            last = self._next_ref[(slot - 1) % self.capacity]
            if np.array_equal(self._frames[last], obs):
                shared = int(last)
                self._refs[shared] += 1  # before releasing the slot: capacity 1 reuses it
        if self._size == self.capacity:
            self._release(int(self._obs_ref[slot]))
            self._release(int(self._next_ref[slot]))
        obs_ref = shared if shared >= 0 else self._alloc(obs)
        if np.array_equal(next_obs, obs):
            self._refs[obs_ref] += 1
            next_ref = obs_ref
        else:
            next_ref = self._alloc(next_obs)
        self._obs_ref[slot] = obs_ref
        self._next_ref[slot] = next_ref
        self._actions[slot] = int(action)
        self._rewards[slot] = float(reward)
        self._dones[slot] = float(bool(done))
        self._pos = (slot + 1) % self.capacity
        self._size = min(self._size + 1, self.capacity)
        self._on_add(slot)
        return slot

    def _on_add(self, slot: int) -> None:
        """Hook for subclasses: a transition was written to ``slot``."""

    def _gather(self, indices: np.ndarray, weights: np.ndarray) -> ReplayBatch:
        return ReplayBatch(
            obs=self._frames[self._obs_ref[indices]],
            actions=self._actions[indices],
            rewards=self._rewards[indices],
            next_obs=self._frames[self._next_ref[indices]],
            dones=self._dones[indices],
            indices=indices.astype(np.int64),
            weights=weights.astype(np.float32),
        )

    def _check_sample(self, batch_size: int, beta: float) -> None:
        if self._size == 0:
            raise ValueError('cannot sample from an empty replay buffer')
        if batch_size < 1:
            raise ValueError(f'batch_size must be positive, got {batch_size}')
        if not 0.0 <= beta <= 1.0:
            raise ValueError(f'beta must be in [0, 1], got {beta}')

    def sample(self, batch_size: int, beta: float) -> ReplayBatch:
        """Draw transitions uniformly, with replacement.

        :param batch_size: number of transitions.
        :param beta: unused here (all weights are 1); accepted so both buffers are called the
            same way.
        :return: the batch.
        :raises ValueError: when the buffer is empty or the arguments are out of range.
        """
        self._check_sample(batch_size, beta)
        indices = self.rng.integers(0, self._size, size=batch_size)
        return self._gather(indices, np.ones(batch_size, dtype=np.float32))

    def update_priorities(self, indices: np.ndarray, td_errors: np.ndarray) -> None:
        """Record new TD errors of sampled transitions; uniform replay ignores them.

        :param indices: ``batch.indices`` of a sample.
        :param td_errors: one TD error per index.
        """

    def state_dict(self) -> dict[str, np.ndarray]:
        """The buffer's contents and sampling state as plain arrays (for ``np.savez``).

        :return: arrays; restore with :meth:`load_state_dict`.
        """
        return {
            'kind': np.array(type(self).__name__),
            'capacity': np.array(self.capacity),
            'obs_shape': np.array(self.obs_shape, dtype=np.int64),
            'frames': self._frames,
            'refs': self._refs,
            'free': np.array(self._free, dtype=np.int64),
            'obs_ref': self._obs_ref,
            'next_ref': self._next_ref,
            'actions': self._actions,
            'rewards': self._rewards,
            'dones': self._dones,
            'pos': np.array(self._pos),
            'size': np.array(self._size),
            'rng': np.array(json.dumps(self.rng.bit_generator.state)),
        }

    def load_state_dict(self, state: dict[str, np.ndarray]) -> None:
        """Restore :meth:`state_dict` output into a buffer of the same kind and size.

        :param state: the arrays.
        :raises ValueError: if kind, capacity or observation shape differ.
        """
        for key, mine in (
            ('kind', type(self).__name__),
            ('capacity', self.capacity),
            ('obs_shape', self.obs_shape),
        ):
            theirs = state[key].tolist()
            theirs = tuple(theirs) if isinstance(theirs, list) else theirs
            if theirs != mine:
                raise ValueError(f'replay state has {key} {theirs}, this buffer has {mine}')
        self._frames = np.array(state['frames'], dtype=np.uint8)
        self._refs = np.array(state['refs'], dtype=np.int64)
        self._free = [int(i) for i in state['free']]
        self._obs_ref = np.array(state['obs_ref'], dtype=np.int64)
        self._next_ref = np.array(state['next_ref'], dtype=np.int64)
        self._actions = np.array(state['actions'], dtype=np.int64)
        self._rewards = np.array(state['rewards'], dtype=np.float32)
        self._dones = np.array(state['dones'], dtype=np.float32)
        self._pos = int(state['pos'])
        self._size = int(state['size'])
        self.rng.bit_generator.state = json.loads(str(state['rng']))


FLAT_CAPACITY = 1 << 15
"""Largest capacity a :class:`SumTree` keeps as one block (a prefix sum per :meth:`find`)."""

DEFAULT_BLOCK = 128
"""Leaves per block of a larger :class:`SumTree`."""


class SumTree:
    """Sums (and the smallest positive value) of ``capacity`` non-negative float64 leaves.

    The name is historical: the structure is a two-level prefix sum, because with a batch of
    64 the cost is the number of numpy calls, not the arithmetic, and a binary tree needs a
    handful of calls per level (about 20 levels for a million leaves).

    - Up to :data:`FLAT_CAPACITY` leaves (the paper's 10,000), :meth:`find` searches one
      ``np.cumsum`` of the used leaves: a few calls, and :meth:`update` only writes leaves.
    - Above it, leaves form blocks of ``block_size``. Each block keeps its sum, its smallest
      positive leaf and its normalised inclusive prefix sums offset by the block number
      (``r + cumsum(row) / sum(row)``), which increase over the whole array; :meth:`find`
      picks blocks by a prefix sum of the block sums, then leaves by one ``np.searchsorted``
      over all blocks at once. :meth:`update` recomputes the blocks it touches from their
      leaves, never by adding differences, so nothing drifts.

    :meth:`find` never returns a leaf of value 0 (an empty slot). Within a block the position
    is resolved to about ``2**-52 * n_blocks`` of the block's sum.

    :param capacity: number of leaves (any positive integer).
    :param block_size: leaves per block (a power of two); ``None``: one block up to
        :data:`FLAT_CAPACITY` leaves, else :data:`DEFAULT_BLOCK`.
    :raises ValueError: for a non-positive capacity or a block size that is not a power of two.
    """

    def __init__(self, capacity: int, block_size: int | None = None) -> None:
        if capacity < 1:
            raise ValueError(f'sum tree capacity must be positive, got {capacity}')
        self.capacity = int(capacity)
        if block_size is None:
            block_size = self.capacity if self.capacity <= FLAT_CAPACITY else DEFAULT_BLOCK
        elif block_size < 1 or block_size & (block_size - 1):
            raise ValueError(f'block_size must be a power of two, got {block_size}')
        self._flat = block_size >= self.capacity
        self._block = self.capacity if self._flat else int(block_size)
        self._shift = self._block.bit_length() - 1
        self._n_blocks = -(-self.capacity // self._block)
        size = self._n_blocks * self._block
        self._leaves = np.zeros(size, dtype=np.float64)
        # the leaves with 0 read as +inf, for the smallest positive leaf
        self._positive = np.full(size, np.inf, dtype=np.float64)
        self._used = 0  # 1 + the highest leaf ever written
        if not self._flat:
            n = self._n_blocks
            self._sums = np.zeros(n, dtype=np.float64)
            self._mins = np.full(n, np.inf, dtype=np.float64)
            # _cum[0] = 0, _cum[r + 1] = sum of blocks 0..r
            self._cum = np.zeros(n + 1, dtype=np.float64)
            # block r holds r + its normalised inclusive prefix sums: r everywhere while empty
            self._keys = np.repeat(np.arange(n, dtype=np.float64), self._block)

    @property
    def total(self) -> float:
        """Sum of all leaves."""
        if self._flat:
            return float(self._leaves[: self._used].sum())
        return float(self._sums.sum())

    @property
    def min_positive(self) -> float:
        """The smallest positive leaf (``inf`` when every leaf is 0)."""
        if self._flat:
            return float(self._positive[: self._used].min()) if self._used else math.inf
        return float(self._mins.min())

    @property
    def leaves(self) -> np.ndarray:
        """Read-only view of the ``capacity`` leaves."""
        view = self._leaves[: self.capacity]
        view.flags.writeable = False
        return view

    def get(self, indices: np.ndarray) -> np.ndarray:
        """Leaf values.

        :param indices: leaf indices.
        :return: float64 values.
        """
        return self._leaves[np.asarray(indices, dtype=np.int64)]

    def update(self, indices: np.ndarray, values: np.ndarray) -> None:
        """Set leaves; for repeated indices the last value wins.

        :param indices: leaf indices in ``[0, capacity)``.
        :param values: non-negative finite values, one per index.
        :raises ValueError: for out-of-range indices or negative / non-finite values.
        """
        idx = np.asarray(indices, dtype=np.int64).reshape(-1)
        val = np.asarray(values, dtype=np.float64).reshape(-1)
        if idx.shape != val.shape:
            raise ValueError(f'{idx.size} indices but {val.size} values')
        if idx.size == 0:
            return
        lo, hi = int(idx.min()), int(idx.max())
        if lo < 0 or hi >= self.capacity:
            raise ValueError(f'leaf indices must be in [0, {self.capacity})')
        if not (np.isfinite(val).all() and val.min() >= 0):
            raise ValueError('sum tree values must be finite and non-negative')
        self._write(idx, val, hi)

    def _write(self, idx: np.ndarray, val: np.ndarray, hi: int) -> None:
        """:meth:`update` without the checks (``hi`` is ``idx.max()``)."""
        leaves = self._leaves
        leaves[idx] = val
        # numpy does not promise which of repeated indices is written last: check, and redo
        # the rare conflicting case with the last occurrence of each index only
        if not (leaves[idx] == val).all():
            order = np.argsort(idx, kind='stable')
            ordered = idx[order]
            last = order[np.append(ordered[1:] != ordered[:-1], True)]
            idx, val = idx[last], val[last]
            leaves[idx] = val
        self._positive[idx] = np.where(val > 0, val, np.inf)
        self._used = max(self._used, hi + 1)
        if self._flat:
            return
        blocks = idx >> self._shift  # repeats recompute the same block: harmless
        width = self._block
        cum = np.cumsum(leaves.reshape(-1, width)[blocks], axis=1)  # [k, block]
        sums = cum[:, -1].copy()
        self._sums[blocks] = sums
        self._mins[blocks] = np.minimum.reduce(self._positive.reshape(-1, width)[blocks], axis=1)
        # an empty block divides by 1: its keys stay r, below the next block's
        sums[sums == 0] = 1.0
        cum /= sums[:, None]
        cum += blocks[:, None]
        self._keys.reshape(-1, width)[blocks] = cum

    def find(self, prefix: np.ndarray) -> np.ndarray:
        """Leaves whose cumulative-sum interval contains each prefix value.

        :param prefix: values in ``[0, total)``; larger values are clamped.
        :return: ``int64`` leaf indices, each with a positive value (needs ``total > 0``).
        """
        u = np.asarray(prefix, dtype=np.float64)
        if self._flat:
            cum = np.cumsum(self._leaves[: self._used])
            u = np.minimum(u, np.nextafter(cum[-1], 0.0))
            # 'right': the first leaf whose prefix sum exceeds u; a 0 leaf never does
            return np.searchsorted(cum, u, side='right')
        cum = self._cum
        np.cumsum(self._sums, out=cum[1:])
        u = np.minimum(u, np.nextafter(cum[-1], 0.0))
        blocks = np.searchsorted(cum[1:], u, side='right')  # cum[blocks] <= u, exactly
        sums = self._sums[blocks]  # > 0: 'right' passes over empty blocks
        key = blocks + (u - cum[blocks]) / sums
        # strictly below r + 1, the last key of block r: the leaf is inside the block
        key = np.minimum(key, np.nextafter(blocks + 1.0, 0.0))
        return np.searchsorted(self._keys, key, side='right')


class PrioritizedReplayBuffer(ReplayBuffer):
    """Proportional prioritized experience replay (Schaul et al. 2016).

    :param capacity: number of transitions kept.
    :param obs_shape: ``(C, H, W)``.
    :param alpha: priority exponent (0: uniform); Schaul et al. use 0.6.
    :param eps: added to ``|delta|`` so that no transition gets priority 0.
    :param seed: seed or generator for sampling.
    :raises ValueError: for ``alpha`` outside ``[0, 1]`` or a non-positive ``eps``.
    """

    def __init__(
        self,
        capacity: int,
        obs_shape: Sequence[int],
        alpha: float = 0.6,
        eps: float = 1e-6,
        seed: int | np.random.Generator | None = None,
    ) -> None:
        super().__init__(capacity, obs_shape, seed)
        if not 0.0 <= alpha <= 1.0:
            raise ValueError(f'alpha must be in [0, 1], got {alpha}')
        if not eps > 0:
            raise ValueError(f'eps must be positive, got {eps}')
        self.alpha = float(alpha)
        self.eps = float(eps)
        self.tree = SumTree(self.capacity)
        self.max_priority = 1.0
        """Largest priority ``(|delta| + eps) ** alpha`` set so far (1 before any update)."""

    def _on_add(self, slot: int) -> None:
        self.tree._write(np.array([slot]), np.array([self.max_priority]), slot)

    def priorities(self) -> np.ndarray:
        """Current priorities of the stored transitions, by slot.

        :return: a float64 copy of length ``len(self)``.
        """
        return self.tree.leaves[: self._size].copy()

    def sample(self, batch_size: int, beta: float) -> ReplayBatch:
        """Draw transitions with probability proportional to priority (stratified).

        :param batch_size: number of transitions.
        :param beta: importance-sampling exponent in ``[0, 1]``, annealed by the caller.
        :return: the batch, with weights ``(p_i / p_min) ** -beta`` (max weight 1).
        :raises ValueError: when the buffer is empty or the arguments are out of range.
        """
        self._check_sample(batch_size, beta)
        total = self.tree.total
        prefix = (np.arange(batch_size) + self.rng.random(batch_size)) * (total / batch_size)
        indices = self.tree.find(prefix)
        p = self.tree.get(indices)
        # every stored priority is positive (eps > 0) and unused slots are 0
        weights = (p / self.tree.min_positive) ** (-beta)
        return self._gather(indices, weights)

    def update_priorities(self, indices: np.ndarray, td_errors: np.ndarray) -> None:
        """Set priorities ``(|delta| + eps) ** alpha`` of sampled transitions.

        :param indices: ``batch.indices`` of a sample.
        :param td_errors: one TD error per index.
        :raises ValueError: for indices outside the stored transitions or non-finite errors.
        """
        idx = np.asarray(indices, dtype=np.int64).reshape(-1)
        delta = np.asarray(td_errors, dtype=np.float64).reshape(-1)
        if idx.shape != delta.shape:
            raise ValueError(f'{idx.size} indices but {delta.size} TD errors')
        if not idx.size:
            return
        hi = int(idx.max())
        if idx.min() < 0 or hi >= self._size:
            raise ValueError(f'replay indices must be in [0, {self._size})')
        if not np.isfinite(delta).all():
            raise ValueError('TD errors must be finite (is the loss diverging?)')
        priorities = (np.abs(delta) + self.eps) ** self.alpha
        self.tree._write(idx, priorities, hi)
        self.max_priority = max(self.max_priority, float(priorities.max()))

    def state_dict(self) -> dict[str, np.ndarray]:
        """Contents, priorities and sampling state as plain arrays.

        :return: arrays; restore with :meth:`load_state_dict`.
        """
        state = super().state_dict()
        state['priorities'] = self.tree.leaves.copy()
        state['max_priority'] = np.array(self.max_priority)
        return state

    def load_state_dict(self, state: dict[str, np.ndarray]) -> None:
        """Restore :meth:`state_dict` output.

        :param state: the arrays.
        :raises ValueError: if kind, capacity or observation shape differ.
        """
        super().load_state_dict(state)
        self.tree = SumTree(self.capacity)
        self.tree.update(np.arange(self.capacity), np.asarray(state['priorities']))
        self.max_priority = float(state['max_priority'])


def make_replay(
    prioritized: bool,
    capacity: int,
    obs_shape: Sequence[int],
    *,
    alpha: float = 0.6,
    eps: float = 1e-6,
    seed: int | np.random.Generator | None = None,
) -> ReplayBuffer:
    """Build a uniform or a prioritized buffer.

    :param prioritized: prioritized (``True``) or uniform replay.
    :param capacity: number of transitions kept.
    :param obs_shape: ``(C, H, W)``.
    :param alpha: priority exponent (prioritized only).
    :param eps: priority offset (prioritized only).
    :param seed: seed or generator for sampling.
    :return: the buffer.
    """
    if prioritized:
        return PrioritizedReplayBuffer(capacity, obs_shape, alpha=alpha, eps=eps, seed=seed)
    return ReplayBuffer(capacity, obs_shape, seed=seed)
