"""The task's oracle and exact random-policy figures against brute force."""

from __future__ import annotations

from collections import deque

import numpy as np
import pytest

from bilinear_aod.scenes import load_dataset
from bilinear_aod.task import SceneTask, TaskConfig


@pytest.fixture(scope='module')
def scene(synth_root):
    return load_dataset(synth_root).scene('000001')


def _bfs(task: SceneTask, start: int) -> int:
    start_state = (start, task.found_at(start))
    seen = {start_state: 0}
    queue = deque([start_state])
    while queue:
        v, b = queue.popleft()
        if b == task.all_found:
            return seen[(v, b)]
        for a in range(task.config.n_actions):
            nv = task.move(v, a)
            s = (nv, task.found_at(nv, b))
            if s not in seen:
                seen[s] = seen[(v, b)] + 1
                queue.append(s)
    return -1


@pytest.mark.parametrize('variant', ['map', 'mop1'])
def test_oracle_distance_is_the_shortest_path(scene, variant):
    cfg = TaskConfig(variant=variant)
    task = SceneTask(scene, cfg.episode_targets((1, 2, 3)), cfg)
    for start in task.start_views()[::5]:
        assert task.oracle_length(int(start)) == _bfs(task, int(start))


def test_oracle_action_follows_a_shortest_path(scene):
    cfg = TaskConfig(variant='mop1')
    task = SceneTask(scene, (1, 2, 3), cfg)
    for start in task.start_views()[::11]:
        v, b, n = int(start), task.found_at(int(start)), 0
        while b != task.all_found:
            v = task.move(v, task.oracle_action(v, b))
            b = task.found_at(v, b)
            n += 1
        assert n == task.oracle_length(int(start))


def test_random_success_matches_simulation(scene):
    cfg = TaskConfig(variant='map')
    task = SceneTask(scene, (1,), cfg)
    p_exact, len_exact = task.random_success()
    rng = np.random.default_rng(0)
    starts = task.start_views()
    wins, lengths = 0, []
    trials = 4000
    for _ in range(trials):
        i = int(rng.integers(starts.size))
        v, b = int(starts[i]), task.found_at(int(starts[i]))
        for k in range(1, cfg.max_actions + 1):
            v = task.move(v, int(rng.integers(cfg.n_actions)))
            b = task.found_at(v, b)
            if b == task.all_found:
                wins += 1
                lengths.append(k)
                break
    # 4000 Bernoulli trials: standard error below 0.008.
    assert wins / trials == pytest.approx(p_exact.mean(), abs=0.03)
    weights = p_exact / p_exact.sum()
    assert np.mean(lengths) == pytest.approx(np.nansum(len_exact * weights), abs=0.3)


def test_start_views_exclude_identified_views(scene):
    task = SceneTask(scene, (1,), TaskConfig())
    starts = set(task.start_views().tolist())
    assert starts == set(np.flatnonzero(~task.identifiable[0]).tolist())
    everywhere = SceneTask(scene, (1,), TaskConfig(start_views='all'))
    assert everywhere.start_views().size == 126


def test_action_table():
    cfg = TaskConfig(variant='map')
    assert cfg.n_actions == 16
    assert [(a.direction, a.step_size) for a in cfg.actions[:5]] == [
        ('left', 1),
        ('left', 2),
        ('left', 3),
        ('left', 4),
        ('right', 1),
    ]
    assert TaskConfig(variant='mop2').n_actions == 4
    assert TaskConfig(variant='mop1').episode_targets((4, 5, 6, 7)) == (4, 5, 6)
    assert TaskConfig(variant='map').episode_targets((4, 5)) == (4,)
    with pytest.raises(ValueError, match='unknown variant'):
        TaskConfig(variant='mop3')
