"""The training fast paths give the plain paths' results: blocked sum tree, channels-last."""

from __future__ import annotations

import math

from hypothesis import given, settings
from hypothesis import strategies as st
import numpy as np
import pytest
import torch

from bilinear_aod.agents import DQNAgent, DQNConfig, PrioritizedReplayBuffer, SumTree
from bilinear_aod.nets import QNetConfig


def _reference_find(values: np.ndarray, prefix: np.ndarray) -> np.ndarray:
    """The plain definition: the first leaf whose prefix sum exceeds u, never an empty one."""
    cum = np.cumsum(values)
    found = np.minimum(np.searchsorted(cum, prefix, side='right'), len(values) - 1)
    positive = np.flatnonzero(values > 0)
    return np.array([positive[positive <= e].max() for e in found])


@settings(max_examples=60, deadline=None)
@given(
    leaves=st.lists(st.one_of(st.just(0.0), st.floats(1e-6, 1e3)), min_size=1, max_size=90),
    updates=st.lists(st.tuples(st.integers(0, 89), st.floats(0.0, 1e3)), max_size=30),
    fractions=st.lists(st.floats(0.0, 1.0), min_size=1, max_size=16),
    block=st.sampled_from([1, 2, 4, 8]),
)
def test_a_blocked_tree_is_the_plain_prefix_sum(leaves, updates, fractions, block):
    values = np.array(leaves)
    tree = SumTree(len(values), block_size=block)
    tree.update(np.arange(len(values)), values)
    if updates:
        idx = np.array([i % len(values) for i, _ in updates])
        val = np.array([v for _, v in updates])
        tree.update(idx, val)
        for i, v in zip(idx, val):
            values[i] = v
    np.testing.assert_array_equal(tree.leaves, values)
    assert tree.total == pytest.approx(math.fsum(values), rel=1e-12, abs=1e-300)
    positive = values[values > 0]
    assert tree.min_positive == (positive.min() if positive.size else math.inf)
    if not positive.size:
        return
    prefix = np.array(fractions) * tree.total
    found = tree.find(prefix)
    assert np.all(values[found] > 0)
    expected = _reference_find(values, prefix)
    cum = np.cumsum(values)
    inside = np.abs(cum[found] - prefix) > 1e-9 * tree.total  # not on an interval border
    inside &= np.abs(np.concatenate([[0.0], cum])[found] - prefix) > 1e-9 * tree.total
    np.testing.assert_array_equal(found[inside], expected[inside])


def test_blocked_and_flat_trees_sample_the_same_leaves():
    rng = np.random.default_rng(0)
    values = rng.random(5000) ** 3
    values[rng.random(5000) < 0.1] = 0.0
    flat, blocked = SumTree(5000), SumTree(5000, block_size=64)
    for tree in (flat, blocked):
        tree.update(np.arange(5000), values)
    for _ in range(20):  # the training loop: sample, then new priorities for what was drawn
        prefix = (np.arange(64) + rng.random(64)) * (flat.total / 64)
        a, b = flat.find(prefix), blocked.find(prefix)
        assert np.mean(a == b) > 0.95  # different rounding may move a border sample
        new = rng.random(64)
        flat.update(a, new)
        blocked.update(a, new)
        np.testing.assert_array_equal(flat.leaves, blocked.leaves)
        assert flat.total == pytest.approx(blocked.total, rel=1e-12)
        assert flat.min_positive == blocked.min_positive


def test_a_large_buffer_uses_blocks_and_samples_by_priority():
    buf = PrioritizedReplayBuffer(40_000, (1,), alpha=1.0, eps=1e-9, seed=0)
    assert not buf.tree._flat
    for k in range(300):
        buf.add(np.array([k % 256], np.uint8), k, 0.0, np.array([(k + 1) % 256], np.uint8), False)
    priorities = np.where(np.arange(300) % 3 == 0, 10.0, 0.1)
    buf.update_priorities(np.arange(300), priorities)
    counts = np.bincount(
        np.concatenate([buf.sample(64, 0.5).indices for _ in range(200)]), minlength=300
    )
    assert counts.size == 300  # never an empty slot
    heavy = counts[::3].sum() / counts.sum()
    assert heavy == pytest.approx(10.0 * 100 / (10.0 * 100 + 0.1 * 200), abs=0.02)
    batch = buf.sample(8, 1.0)
    expected = priorities[batch.indices] / priorities.min()
    np.testing.assert_allclose(batch.weights, expected**-1.0, rtol=1e-6)


def _transitions(n: int) -> list[tuple[np.ndarray, int, float, np.ndarray, bool]]:
    rng = np.random.default_rng(0)
    frames = rng.integers(0, 256, (n + 1, 3, 16, 16), dtype=np.uint8)
    return [(frames[k], k % 4, float(k % 3) - 1.0, frames[k + 1], k % 7 == 6) for k in range(n)]


@pytest.mark.parametrize('kind', ['linear', 'bilinear'])
def test_channels_last_training_gives_the_plain_layouts_updates(kind):
    cfg = DQNConfig(batch_size=8, buffer_size=64, learning_starts=0, seed=2, double_dqn=True)
    net = QNetConfig(kind=kind, channels=(4, 4, 6, 6, 6))
    fast = DQNAgent(cfg, net, (3, 16, 16), 4)
    plain = DQNAgent(cfg, net, (3, 16, 16), 4, channels_last=False)
    conv = next(m for m in fast.online.modules() if isinstance(m, torch.nn.Conv2d))
    assert conv.weight.is_contiguous(memory_format=torch.channels_last)
    for agent in (fast, plain):
        for t in _transitions(40):
            agent.replay.add(*t)
    for _ in range(5):
        a, b = fast.update(), plain.update()
        assert a['losses/td_loss'] == pytest.approx(b['losses/td_loss'], rel=1e-4, abs=1e-7)
    for p, q in zip(fast.online.parameters(), plain.online.parameters()):
        torch.testing.assert_close(p, q, rtol=1e-4, atol=1e-6)
    obs = _transitions(1)[0][0]
    np.testing.assert_allclose(fast.q_values(obs), plain.q_values(obs), rtol=1e-4, atol=1e-6)
