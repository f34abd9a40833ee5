"""Replay buffers: uniform and prioritized, the sum tree, frame sharing."""

from __future__ import annotations

import math

from hypothesis import given, settings
from hypothesis import strategies as st
import numpy as np
import pytest
import torch

from bilinear_aod.agents.replay import (
    PrioritizedReplayBuffer,
    ReplayBatch,
    ReplayBuffer,
    SumTree,
    make_replay,
)

SHAPE = (1, 2, 2)


def _frame(value: int) -> np.ndarray:
    return np.full(SHAPE, value % 256, dtype=np.uint8)


def _fill(buf: ReplayBuffer, n: int, start: int = 0) -> None:
    """``n`` transitions of one long episode: obs k, action k, next obs k + 1."""
    for k in range(start, start + n):
        buf.add(_frame(k), k, float(k), _frame(k + 1), False)


def _chi_square_p_value(observed: np.ndarray, expected: np.ndarray) -> float:
    stat = float(((observed - expected) ** 2 / expected).sum())
    dof = len(observed) - 1
    # upper tail of the chi-square distribution: Q(dof / 2, stat / 2)
    return float(torch.special.gammaincc(torch.tensor(dof / 2.0), torch.tensor(stat / 2.0)))


@pytest.mark.parametrize(
    ('capacity', 'priorities'),
    [
        (7, [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0]),  # capacity not a power of two
        (10, [0.1, 5.0, 0.1, 1.0, 2.5, 0.7]),  # partly filled
        (3, [1.0, 1.0, 8.0]),
    ],
)
def test_sampling_frequencies_follow_priorities(capacity, priorities):
    buf = PrioritizedReplayBuffer(capacity, SHAPE, alpha=1.0, eps=1e-12, seed=1234)
    _fill(buf, len(priorities))
    buf.update_priorities(np.arange(len(priorities)), np.array(priorities))
    counts = np.zeros(len(priorities))
    draws = 0
    for _ in range(400):
        idx = buf.sample(32, beta=0.5).indices
        np.add.at(counts, idx, 1)
        draws += idx.size
    p = np.array(priorities) / sum(priorities)
    assert _chi_square_p_value(counts, draws * p) > 1e-3
    # and it is not uniform sampling that passes: uniform frequencies would be rejected
    if len(set(priorities)) > 1:
        uniform = np.full(len(priorities), draws / len(priorities))
        assert _chi_square_p_value(counts, uniform) < 1e-6


@settings(max_examples=40, deadline=None)
@given(
    priorities=st.lists(st.floats(0.01, 100.0), min_size=1, max_size=12),
    beta=st.floats(0.0, 1.0),
    alpha=st.sampled_from([0.0, 0.6, 1.0]),
)
def test_weights_are_normalised_importance_weights(priorities, beta, alpha):
    n = len(priorities)
    buf = PrioritizedReplayBuffer(16, SHAPE, alpha=alpha, eps=1e-6, seed=0)
    _fill(buf, n)
    buf.update_priorities(np.arange(n), np.array(priorities))
    batch = buf.sample(8, beta)
    p = (np.array(priorities) + 1e-6) ** alpha
    prob = p / p.sum()
    w_all = (n * prob) ** -beta
    expected = w_all[batch.indices] / w_all.max()
    np.testing.assert_allclose(batch.weights, expected, rtol=1e-5)
    assert batch.weights.max() <= 1.0 + 1e-6


@pytest.mark.parametrize('prioritized', [False, True])
def test_one_item(prioritized):
    buf = make_replay(prioritized, 1, SHAPE, seed=0)
    buf.add(_frame(3), 2, 1.5, _frame(4), True)
    batch = buf.sample(5, beta=0.4)
    assert isinstance(batch, ReplayBatch)
    assert batch.indices.tolist() == [0] * 5
    assert batch.actions.tolist() == [2] * 5
    np.testing.assert_array_equal(batch.next_obs, np.stack([_frame(4)] * 5))
    np.testing.assert_array_equal(batch.weights, np.ones(5, dtype=np.float32))
    assert batch.dones.tolist() == [1.0] * 5


@pytest.mark.parametrize('prioritized', [False, True])
def test_full_buffer_wraps_around_and_overwrites_the_oldest(prioritized):
    buf = make_replay(prioritized, 5, SHAPE, seed=0)
    _fill(buf, 8)
    assert len(buf) == 5
    seen = set()
    for _ in range(50):
        batch = buf.sample(10, beta=1.0)
        seen.update(batch.actions.tolist())
        np.testing.assert_array_equal(batch.obs[:, 0, 0, 0], batch.actions)  # obs k has action k
        np.testing.assert_array_equal(batch.next_obs[:, 0, 0, 0], batch.actions + 1)
    assert seen == {3, 4, 5, 6, 7}


def test_overwritten_slots_get_the_max_priority_not_the_old_one():
    buf = PrioritizedReplayBuffer(4, SHAPE, alpha=1.0, eps=1e-9, seed=0)
    _fill(buf, 4)
    buf.update_priorities(np.arange(4), np.array([1e-6, 3.0, 5.0, 2.0]))
    assert buf.max_priority == pytest.approx(5.0)
    slot = buf.add(_frame(50), 50, 0.0, _frame(51), False)  # overwrites slot 0, the oldest
    assert slot == 0
    assert buf.priorities()[0] == pytest.approx(5.0)
    np.testing.assert_allclose(buf.priorities()[1:], [3.0, 5.0, 2.0])


def test_new_transitions_arrive_at_the_max_priority_and_the_newest_is_sampled():
    buf = PrioritizedReplayBuffer(10, SHAPE, alpha=1.0, eps=1e-9, seed=0)
    _fill(buf, 5)
    buf.update_priorities(np.arange(5), np.full(5, 1e-4))
    buf.update_priorities(np.array([2]), np.array([10.0]))
    buf.update_priorities(np.array([2]), np.array([1e-4]))  # the max is a running max
    newest = buf.add(_frame(99), 99, 0.0, _frame(100), False)
    assert buf.priorities()[newest] == pytest.approx(10.0)
    batch = buf.sample(16, beta=0.4)
    assert np.mean(batch.indices == newest) > 0.9


def test_uniform_replay_samples_the_newest_transition():
    buf = ReplayBuffer(100, SHAPE, seed=3)
    _fill(buf, 20)
    newest = buf.add(_frame(7), 77, 0.0, _frame(8), False)
    counts = np.bincount(
        np.concatenate([buf.sample(64, 0.0).indices for _ in range(50)]), minlength=21
    )
    assert counts[newest] > 0
    assert counts.min() > 0  # every slot, the last one included


@pytest.mark.parametrize('prioritized', [False, True])
def test_sampling_changes_nothing_stored(prioritized):
    buf = make_replay(prioritized, 8, SHAPE, seed=0)
    _fill(buf, 6)
    buf.update_priorities(np.arange(6), np.linspace(0.1, 2.0, 6))
    before = {k: np.copy(v) for k, v in buf.state_dict().items() if k != 'rng'}
    for beta in (0.0, 0.4, 1.0):
        batch = buf.sample(4, beta)
        batch.obs[...] = 0  # the batch is a copy
        batch.weights[...] = 0
    after = buf.state_dict()
    for key, value in before.items():
        np.testing.assert_array_equal(after[key], value, err_msg=key)


@settings(max_examples=60, deadline=None)
@given(
    capacity=st.integers(1, 70),
    updates=st.lists(
        st.lists(st.tuples(st.integers(0, 69), st.floats(0.0, 1e6)), min_size=1, max_size=20),
        min_size=1,
        max_size=10,
    ),
)
def test_sum_tree_total_is_the_sum_of_the_leaves(capacity, updates):
    tree = SumTree(capacity)
    reference = np.zeros(capacity)
    for batch in updates:
        idx = np.array([i % capacity for i, _ in batch])
        val = np.array([v for _, v in batch])
        tree.update(idx, val)
        for i, v in zip(idx, val):  # last value wins for repeated indices
            reference[i] = v
    np.testing.assert_array_equal(tree.leaves, reference)
    assert tree.total == pytest.approx(math.fsum(reference), rel=1e-12, abs=1e-300)


@settings(max_examples=60, deadline=None)
@given(
    leaves=st.lists(st.one_of(st.just(0.0), st.floats(1e-6, 1e3)), min_size=1, max_size=40),
    fractions=st.lists(st.floats(0.0, 1.0), min_size=1, max_size=16),
)
def test_sum_tree_find_returns_the_leaf_of_each_prefix(leaves, fractions):
    values = np.array(leaves)
    if values.sum() == 0:
        values[0] = 1.0
    tree = SumTree(len(values))
    tree.update(np.arange(len(values)), values)
    prefix = np.array(fractions) * tree.total  # 1.0 * total is clamped below the total
    found = tree.find(prefix)
    assert np.all(values[found] > 0)  # never an empty leaf, never a padding leaf
    cum = np.cumsum(values)
    expected = np.minimum(np.searchsorted(cum, prefix, side='right'), len(values) - 1)
    positive = np.flatnonzero(values > 0)
    expected = np.array([positive[positive <= e].max() for e in expected])
    inside = np.abs(cum[found] - prefix) > 1e-9 * tree.total  # not on an interval border
    np.testing.assert_array_equal(found[inside], expected[inside])


@settings(max_examples=40, deadline=None)
@given(
    capacity=st.integers(1, 9),
    episodes=st.lists(st.integers(1, 6), min_size=1, max_size=8),
    repeat_frames=st.booleans(),
)
def test_stored_observations_match_what_was_added(capacity, episodes, repeat_frames):
    buf = ReplayBuffer(capacity, SHAPE, seed=0)
    reference: list[tuple[np.ndarray, np.ndarray]] = []
    value = 0
    for length in episodes:
        obs = _frame(value)
        for t in range(length):
            # a frame may repeat (bumping into a wall): next_obs == obs
            value += 0 if repeat_frames and t % 2 else 1
            next_obs = _frame(value)
            buf.add(obs, len(reference), 0.0, next_obs, t == length - 1)
            reference.append((obs, next_obs))
            obs = next_obs
        value += 1  # the next episode starts from a new frame
    live = reference[-capacity:]
    assert len(buf) == len(live)
    assert buf.frames_in_use <= 2 * len(live)
    batch = buf.sample(200, 0.0)
    for i in range(200):
        obs, next_obs = reference[batch.actions[i]]
        np.testing.assert_array_equal(batch.obs[i], obs)
        np.testing.assert_array_equal(batch.next_obs[i], next_obs)
        assert batch.obs.dtype == np.uint8


def test_one_episode_stores_each_frame_once():
    buf = ReplayBuffer(100, SHAPE)
    _fill(buf, 30)
    assert buf.frames_in_use == 31  # not 60: next_obs shares the next transition's obs


def test_bad_observations_are_refused_and_nothing_is_stored():
    buf = PrioritizedReplayBuffer(4, SHAPE)
    with pytest.raises(ValueError, match='uint8'):
        buf.add(np.zeros(SHAPE, dtype=np.float32), 0, 0.0, _frame(0), False)
    with pytest.raises(ValueError, match='shape'):
        buf.add(_frame(0), 0, 0.0, np.zeros((3, 2, 2), dtype=np.uint8), False)
    assert len(buf) == 0 and buf.frames_in_use == 0


def test_invalid_sampling_and_updates_are_refused():
    buf = PrioritizedReplayBuffer(4, SHAPE)
    with pytest.raises(ValueError, match='empty'):
        buf.sample(2, 0.4)
    _fill(buf, 2)
    with pytest.raises(ValueError, match='beta'):
        buf.sample(2, 1.5)
    with pytest.raises(ValueError, match='finite'):
        buf.update_priorities(np.array([0]), np.array([np.nan]))
    with pytest.raises(ValueError, match='indices'):
        buf.update_priorities(np.array([3]), np.array([1.0]))


@pytest.mark.parametrize('prioritized', [False, True])
def test_state_dict_round_trip_continues_identically(prioritized):
    a = make_replay(prioritized, 6, SHAPE, seed=5)
    _fill(a, 9)
    a.update_priorities(np.arange(6), np.arange(1.0, 7.0))
    b = make_replay(prioritized, 6, SHAPE, seed=99)
    b.load_state_dict(a.state_dict())
    for _ in range(3):
        x, y = a.sample(4, 0.7), b.sample(4, 0.7)
        for field_x, field_y in zip(x, y):
            np.testing.assert_array_equal(field_x, field_y)
    _fill(a, 2, start=40)
    _fill(b, 2, start=40)
    np.testing.assert_array_equal(a.sample(8, 0.3).obs, b.sample(8, 0.3).obs)


def test_uniform_replay_has_unit_weights_and_ignores_priorities():
    buf = ReplayBuffer(8, SHAPE, seed=0)
    _fill(buf, 8)
    buf.update_priorities(np.arange(8), np.arange(8.0))
    batch = buf.sample(16, beta=0.4)
    np.testing.assert_array_equal(batch.weights, np.ones(16, dtype=np.float32))
