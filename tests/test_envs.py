"""The Gymnasium envs: API compliance, the paper's rewards, observations, reproducibility."""

from __future__ import annotations

from gymnasium.utils.env_checker import check_env
import numpy as np
import pytest

from bilinear_aod.envs import make_aod_env, make_gridworld_env
from bilinear_aod.envs.gridworld import layout, layout_text, shortest_path_length
from bilinear_aod.envs.observation import FOUND_LEVEL, PENDING_LEVEL


@pytest.mark.parametrize('variant', ['map', 'mop1', 'mop2'])
def test_aod_env_passes_the_checker(synth_root, variant):
    env = make_aod_env(synth_root, variant=variant, seed=0)
    check_env(env, skip_render_check=True)
    assert env.observation_space.shape == ((6 if variant == 'mop2' else 3), 64, 64)
    assert env.action_space.n == (16 if variant == 'map' else 4)


@pytest.mark.parametrize('size', [10, 20])
def test_gridworld_passes_the_checker(size):
    check_env(make_gridworld_env(size), skip_render_check=True)


def _rollout(env, seed, actions):
    obs, info = env.reset(seed=seed)
    out = [(obs, info['scene_id'], info['view_index'])]
    for a in actions:
        obs, r, term, trunc, info = env.step(a)
        out.append((obs, r, term, trunc, info['view_index']))
        if term or trunc:
            obs, info = env.reset()
    return out


def test_aod_env_is_reproducible_under_a_seed(synth_root):
    actions = np.random.default_rng(1).integers(16, size=60)
    a = _rollout(make_aod_env(synth_root), 5, actions)
    b = _rollout(make_aod_env(synth_root), 5, actions)
    for x, y in zip(a, b):
        assert np.array_equal(x[0], y[0])
        assert x[1:] == y[1:]
    c = _rollout(make_aod_env(synth_root), 6, actions)
    assert any(x[1:] != y[1:] for x, y in zip(a, c))


def test_success_gives_plus_one_and_ends(synth_root):
    env = make_aod_env(synth_root, variant='map')
    task = env.task('000001')
    start = int(task.start_views()[0])
    env.reset(options={'scene_id': '000001', 'start_view': start})
    steps = 0
    while True:
        view, found = env.state
        obs, r, term, trunc, info = env.step(task.oracle_action(view, found))
        steps += 1
        if term or trunc:
            break
        assert r == 0.0
    assert term and not trunc and r == 1.0 and info['success']
    assert steps == task.oracle_length(start)
    assert info['identified'] == [True]


def test_failure_gives_minus_one_at_the_limit(synth_root):
    env = make_aod_env(synth_root, variant='map', max_actions=3)
    task = env.task('000001')
    # Start where the target is far, and stand still against the bottom edge.
    far = max(task.start_views(), key=lambda v: task.oracle_length(int(v)))
    env.reset(options={'scene_id': '000001', 'start_view': int(far)})
    rewards = []
    for _ in range(3):
        _, r, term, trunc, info = env.step(12)  # down 1
        rewards.append(r)
    assert rewards == [0.0, 0.0, -1.0]
    assert trunc and not term and info['success'] is False


def test_start_view_options_are_checked(synth_root):
    env = make_aod_env(synth_root)
    task = env.task('000002')
    identified = int(np.flatnonzero(task.identifiable[0])[0])
    with pytest.raises(ValueError, match='already identified'):
        env.reset(options={'scene_id': '000002', 'start_view': identified})
    with pytest.raises(IndexError):
        env.reset(options={'scene_id': '000002', 'start_view': 500})
    with pytest.raises(KeyError, match='not in this env'):
        env.reset(options={'scene_id': '999999'})
    env.reset()
    with pytest.raises(ValueError, match='outside'):
        env.step(16)


def test_mop_counts_targets_found_along_the_way(synth_root):
    env = make_aod_env(synth_root, variant='mop1')
    task = env.task('000001')
    start = int(task.start_views()[3])
    obs, info = env.reset(options={'scene_id': '000001', 'start_view': start})
    found = list(info['identified'])
    done = False
    while not done:
        view, bits = env.state
        _, r, term, trunc, info = env.step(task.oracle_action(view, bits))
        assert all(b or not a for a, b in zip(found, info['identified']))  # never forgotten
        found = info['identified']
        done = term or trunc
    assert term and all(found)


def test_mop2_box_channels(synth_root):
    env = make_aod_env(synth_root, variant='mop2')
    task = env.task('000001')
    # A view where target 1 is visible but not yet identified, and one where it is found.
    scene = task.scene
    seen_but_not_found = next(
        v
        for v in task.start_views()
        if scene.px_count_visib(int(v), 1) >= 20 and not task.identifiable[0, v]
    )
    obs, _ = env.reset(options={'scene_id': '000001', 'start_view': int(seen_but_not_found)})
    assert obs.shape[0] == 6
    assert set(np.unique(obs[3])) == {0, PENDING_LEVEL}
    box_area = (obs[3] > 0).mean()
    mask_area = scene.visible_mask(int(seen_but_not_found), 1).mean()
    assert box_area >= 0.5 * mask_area
    env2 = make_aod_env(synth_root, variant='mop2', start_views='all')
    found_view = int(np.flatnonzero(task.identifiable[0])[0])
    obs, info = env2.reset(options={'scene_id': '000001', 'start_view': found_view})
    assert info['identified'][0]
    assert FOUND_LEVEL in set(np.unique(obs[3]))


def test_observations_are_fresh_arrays(synth_root):
    env = make_aod_env(synth_root, seed=0)
    obs, _ = env.reset(options={'scene_id': '000001', 'start_view': 0})
    obs[:] = 0
    again, _ = env.reset(options={'scene_id': '000001', 'start_view': 0})
    assert again.any()


def test_gridworld_rewards():
    env = make_gridworld_env(10)
    obs, info = env.reset(seed=0)
    assert info['position'] == (0, 0)
    _, r, term, trunc, info = env.step(0)  # left into the border
    assert r == pytest.approx(-0.1) and info['bumped'] and info['position'] == (0, 0)
    walls, start, goal = layout(10)
    # Walk a shortest path with BFS to reach the goal.
    from collections import deque

    prev = {start: None}
    queue = deque([start])
    moves = {(0, -1): 0, (0, 1): 1, (-1, 0): 2, (1, 0): 3}
    while queue:
        cell = queue.popleft()
        for (dr, dc), _ in moves.items():
            n = (cell[0] + dr, cell[1] + dc)
            if 0 <= n[0] < 10 and 0 <= n[1] < 10 and not walls[n] and n not in prev:
                prev[n] = cell
                queue.append(n)
    path = [goal]
    while prev[path[-1]] is not None:
        path.append(prev[path[-1]])
    path.reverse()
    env.reset()
    for a, b in zip(path, path[1:]):
        _, r, term, trunc, _ = env.step(moves[(b[0] - a[0], b[1] - a[1])])
    assert term and r == 1.0
    assert len(path) - 1 == shortest_path_length(walls, start, goal)


def test_gridworld_starts_on_a_chosen_free_cell_and_refuses_walls_and_the_goal():
    env = make_gridworld_env(10, image_size=20)
    walls = env.unwrapped.walls
    free = next(
        c
        for c in (tuple(int(v) for v in rc) for rc in np.argwhere(~walls)[5:])
        if c != env.unwrapped.goal
    )
    obs, info = env.reset(options={'start': free})
    assert info['position'] == free
    assert tuple(obs[:, 2 * free[0], 2 * free[1]]) == env.unwrapped.agent_colour
    wall = tuple(int(v) for v in np.argwhere(walls)[0])
    with pytest.raises(ValueError, match='is a wall'):
        env.reset(options={'start': wall})
    with pytest.raises(ValueError, match='is the goal'):
        env.reset(options={'start': env.unwrapped.goal})
    with pytest.raises(ValueError, match='outside'):
        env.reset(options={'start': (10, 0)})
    with pytest.raises(ValueError, match='agent_colour'):
        make_gridworld_env(10, agent_colour=(300, 0, 0))
    assert env.reset()[1]['position'] == env.unwrapped.start  # no option: the fixed start


def test_gridworld_limit_and_pixels():
    env = make_gridworld_env(10, max_steps=4)
    obs, _ = env.reset()
    assert obs.shape == (3, 64, 64) and obs.dtype == np.uint8
    assert tuple(obs[:, 0, 0]) == (220, 30, 30)  # the agent is red, top-left
    rewards = [env.step(0)[1] for _ in range(4)]
    assert rewards[-1] == pytest.approx(-0.1)
    layout_lines = layout_text(20).splitlines()
    assert len(layout_lines) == 20 and layout_lines[0][0] == 'S' and layout_lines[-1][-1] == 'G'


def test_gymnasium_ids_are_registered_and_make_valid_envs(synth_root):
    import gymnasium
    from gymnasium.utils.env_checker import check_env

    from bilinear_aod.envs import GYM_IDS

    for gym_id, (kind, size) in GYM_IDS.items():
        assert gym_id in gymnasium.registry
        if kind == 'gridworld':
            env = gymnasium.make(gym_id, image_size=32)
            assert env.unwrapped.size == size
        else:
            env = gymnasium.make(gym_id, data=synth_root, split='seen', image_size=32)
            assert env.unwrapped.config.variant == kind
        check_env(env.unwrapped, skip_render_check=True)
        env.close()


def test_stable_baselines3_dqn_runs_on_a_registered_env():
    sb3 = pytest.importorskip('stable_baselines3', reason='the bench extra is not installed')
    import gymnasium

    env = gymnasium.make('bilinear_aod/GridWorld10-v0', image_size=40)
    model = sb3.DQN(
        'CnnPolicy', env, buffer_size=500, learning_starts=50, batch_size=8, seed=0, verbose=0
    )
    model.learn(total_timesteps=300)
    obs, _ = env.reset(seed=0)
    action, _ = model.predict(obs, deterministic=True)
    assert env.action_space.contains(int(action))
    assert model.num_timesteps >= 300


@pytest.mark.parametrize('budget', ['small', 'paper'])
@pytest.mark.parametrize('task', ['gridworld10', 'gridworld20'])
def test_the_trunk_tells_every_agent_cell_apart(budget, task):
    """A budget's render and conv trunk must keep the agent's cell, or the state is aliased.

    Rendered at one pixel per cell, the trunk's three max pools merged most cells into one
    feature map (3,026 of 3,081 pairs on 10 x 10) and no network learned the world. This checks
    the trunk's output maps, which both networks share; the bilinear network's orderless pooling
    after them may still merge cells at initialisation (it does for a few pairs of the 20 x 20
    world with some seeds), which training can undo. ``tiny`` (4-channel streams) is left out:
    it is for CI, not for results.
    """
    import torch

    from bilinear_aod.experiments import BUDGETS
    from bilinear_aod.nets import build_qnet

    b = BUDGETS[budget]
    env = make_gridworld_env(int(task.removeprefix('gridworld')), b.observation_size(task), 0)
    env = env.unwrapped
    obs = []
    for cell in zip(*np.nonzero(~env.walls)):
        if cell != env.goal:
            obs.append(env.reset(seed=0, options={'start': cell})[0])
    # the goal (an episode cannot start there): step onto it from the cell above or beside it
    row, col = env.goal
    above_free = row > 0 and not env.walls[row - 1, col]
    env.reset(seed=0, options={'start': (row - 1, col) if above_free else (row, col - 1)})
    at_goal, _, terminated, _, _ = env.step(3 if above_free else 1)  # down or right
    assert terminated
    obs.append(at_goal)
    x = torch.tensor(np.stack(obs), dtype=torch.float32) / 255.0
    torch.manual_seed(0)
    net = build_qnet(b.net_config(task, 'linear'), x.shape[1:], 4)
    with torch.no_grad():
        maps = net.trunk(x).flatten(1)
    dist = torch.cdist(maps, maps)
    dist.fill_diagonal_(float('inf'))
    assert float(dist.min()) > 1e-4 * float(maps.norm(dim=1).mean())


class _CountingGreedy:
    """Q-values that depend on the observation, and how many forward passes were made."""

    def __init__(self) -> None:
        self.calls = 0

    def q_values(self, obs: np.ndarray) -> np.ndarray:
        self.calls += 1
        return np.random.default_rng(int(obs.sum())).permutation(16).astype(np.float32)


def test_a_prepared_decision_is_used_once_and_only_for_its_observation():
    from bilinear_aod.envs.baselines import EpsilonPolicy, QPolicy

    greedy = _CountingGreedy()
    policy = QPolicy(greedy, 'q')
    a, b = np.zeros((3, 4, 4), np.uint8), np.ones((3, 4, 4), np.uint8)
    want_a = int(np.argmax(greedy.q_values(a)))
    greedy.calls = 0
    policy.prepare(a)
    assert greedy.calls == 1
    assert policy.act(a, {}) == want_a and greedy.calls == 1  # the prepared Q-values
    np.testing.assert_array_equal(policy.last_q, greedy.q_values(a))
    greedy.calls = 0
    assert policy.act(a, {}) == want_a and greedy.calls == 1  # used once only
    policy.prepare(a)
    policy.act(a.copy(), {})  # an equal array that is not the prepared one: computed
    assert greedy.calls == 3
    policy.prepare(b)
    policy.reset(0)  # a new episode forgets it
    policy.act(b, {})
    assert greedy.calls == 5
    # epsilon noise draws the same numbers with and without a prepared decision
    noisy = [EpsilonPolicy(QPolicy(_CountingGreedy()), 0.5, 16) for _ in range(2)]
    acts: list[list[int]] = [[], []]
    for i, p in enumerate(noisy):
        p.reset(7)
        for obs in [a, b] * 10:
            if i:
                p.prepare(obs)
            acts[i].append(p.act(obs, {}))
    assert acts[0] == acts[1] and len(set(acts[0])) > 2
