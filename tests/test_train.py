"""The online trainer on tiny fake environments: learning, determinism, resume, logs."""

from __future__ import annotations

import csv
import shutil

import gymnasium as gym
import numpy as np
import pytest
import torch

from _fake_envs import CorridorEnv, CueEnv
from bilinear_aod.agents import CheckpointMismatchError, DQNAgent, DQNConfig, load_policy
from bilinear_aod.agents.checkpoint import CHECKPOINT_FILE, CONFIG_FILE
from bilinear_aod.nets import QNetConfig
from bilinear_aod.train import (
    EPISODE_METRICS,
    EPISODES_CSV,
    EVAL_CSV,
    TrainConfig,
    greedy_rollouts,
    make_greedy_eval,
    train,
)

TINY_NET = QNetConfig(kind='bilinear', channels=(4, 4, 6, 6, 6))


def _dqn(**overrides) -> DQNConfig:
    values = {
        'batch_size': 8,
        'buffer_size': 200,
        'learning_starts': 16,
        'epsilon_decay_episodes': 10,
        'target_update_episodes': 4,
        'per_beta_anneal_episodes': 16,
        'seed': 7,
    }
    values.update(overrides)
    return DQNConfig(**values)


def _run(tmp_path, episodes=12, env=CorridorEnv, **kwargs):
    config = kwargs.pop(
        'config', TrainConfig(episodes=episodes, progress=False, tensorboard=False)
    )
    return train(
        env,
        tmp_path,
        task='corridor',
        dqn=kwargs.pop('dqn', _dqn()),
        net=kwargs.pop('net', TINY_NET),
        config=config,
        **kwargs,
    )


def _same_weights(a: DQNAgent, b: DQNAgent) -> bool:
    pairs = [(a.online, b.online), (a.target, b.target)]
    return all(
        torch.equal(x.state_dict()[k], y.state_dict()[k]) for x, y in pairs for k in x.state_dict()
    )


def _rows(path) -> list[dict[str, str]]:
    with open(path, newline='') as f:
        return list(csv.DictReader(f))


def _without_sps(rows):
    return [{k: v for k, v in r.items() if k != 'charts/sps'} for r in rows]


def _untrained(env_cls, net: QNetConfig, seed: int) -> DQNAgent:
    env = env_cls()
    return DQNAgent(DQNConfig(seed=seed), net, env.observation_space.shape, env.action_space.n)


@pytest.mark.slow
def test_bilinear_agent_learns_which_colour_means_which_action(tmp_path):
    net = QNetConfig(kind='bilinear', channels=(8, 8, 8, 8, 8))
    dqn = DQNConfig(
        batch_size=32,
        buffer_size=2000,
        learning_starts=64,
        epsilon_decay_episodes=150,
        target_update_episodes=20,
        seed=0,
    )
    config = TrainConfig(episodes=300, progress=False, tensorboard=False, checkpoint_every=None)
    result = train(CueEnv, tmp_path, task='cue', dqn=dqn, net=net, config=config)
    trained = greedy_rollouts(load_policy(tmp_path).act, CueEnv(), 100, seed=99)
    untrained = greedy_rollouts(_untrained(CueEnv, net, 0).greedy_policy().act, CueEnv(), 100, 99)
    rng = np.random.default_rng(0)
    random = greedy_rollouts(lambda obs: int(rng.integers(4)), CueEnv(), 100, seed=99)
    assert trained.success_rate >= 0.95
    assert untrained.success_rate <= 0.5 and random.success_rate <= 0.5
    assert result.agent.updates == 300 - 64 + 1


@pytest.mark.slow
def test_linear_agent_learns_the_shortest_path_from_both_sides(tmp_path):
    net = QNetConfig(kind='linear', channels=(8, 8, 8, 8, 8))
    dqn = DQNConfig(
        batch_size=32,
        buffer_size=2000,
        learning_starts=64,
        epsilon_decay_episodes=150,
        target_update_episodes=10,
        seed=0,
    )
    config = TrainConfig(episodes=300, progress=False, tensorboard=False, checkpoint_every=None)
    train(CorridorEnv, tmp_path, task='corridor', dqn=dqn, net=net, config=config)

    def path_lengths(act) -> list[int | None]:
        env, out = CorridorEnv(), []
        for start in env.starts:
            obs, _ = env.reset(seed=0, options={'start': start})
            steps, terminated, truncated = 0, False, False
            while not (terminated or truncated):
                obs, _, terminated, truncated, _ = env.step(act(obs))
                steps += 1
            out.append(steps if terminated else None)
        return out

    env = CorridorEnv()
    optimal = [env.optimal_length(s) for s in env.starts]
    assert path_lengths(load_policy(tmp_path).act) == optimal
    assert path_lengths(_untrained(CorridorEnv, net, 0).greedy_policy().act) != optimal


def test_two_runs_with_the_same_seed_are_identical(tmp_path):
    a = _run(tmp_path / 'a')
    b = _run(tmp_path / 'b')
    assert a.agent.updates > 0
    assert _same_weights(a.agent, b.agent)
    rows_a, rows_b = _rows(tmp_path / 'a' / EPISODES_CSV), _rows(tmp_path / 'b' / EPISODES_CSV)
    assert _without_sps(rows_a) == _without_sps(rows_b)
    c = _run(tmp_path / 'c', dqn=_dqn(seed=8))
    assert not _same_weights(a.agent, c.agent)


def test_logs_name_every_metric(tmp_path):
    config = TrainConfig(episodes=6, progress=False, tensorboard=True)
    result = _run(tmp_path, config=config)
    rows = _rows(tmp_path / EPISODES_CSV)
    assert [int(r['episode']) for r in rows] == [1, 2, 3, 4, 5, 6]
    assert list(rows[0]) == ['episode', *EPISODE_METRICS]
    assert rows[0]['losses/td_loss'] == ''  # no update yet in the first episode
    assert float(rows[-1]['charts/global_step']) == result.agent.steps
    assert {float(r['charts/success']) for r in rows} <= {0.0, 1.0}
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(tmp_path / 'tb'))
    events.Reload()
    tags = set(events.Tags()['scalars'])
    assert {'charts/episodic_return', 'charts/epsilon', 'losses/td_loss'} <= tags
    assert [e.step for e in events.Scalars('charts/episodic_length')] == [1, 2, 3, 4, 5, 6]
    saved = (tmp_path / CONFIG_FILE).read_text()
    assert '"episodes": 6' in saved  # the TrainConfig is recorded beside the checkpoint


def test_resume_with_replay_continues_exactly(tmp_path):
    config = TrainConfig(episodes=16, progress=False, tensorboard=False, save_replay=True)
    straight = _run(tmp_path / 'straight', config=config)
    half = TrainConfig(episodes=8, progress=False, tensorboard=False, save_replay=True)
    first = _run(tmp_path / 'resumed', config=half)
    assert first.episodes == 8
    resumed = _run(tmp_path / 'resumed', config=config, resume=True)
    assert resumed.resumed and resumed.episodes == 16
    assert resumed.agent.steps == straight.agent.steps
    assert resumed.agent.updates == straight.agent.updates
    assert _same_weights(straight.agent, resumed.agent)
    rows = _rows(tmp_path / 'resumed' / EPISODES_CSV)
    assert _without_sps(rows) == _without_sps(_rows(tmp_path / 'straight' / EPISODES_CSV))


def test_resume_without_replay_continues_counters_and_schedules(tmp_path):
    _run(tmp_path, episodes=6)
    dqn = _dqn()
    config = TrainConfig(episodes=9, progress=False, tensorboard=False)
    # no dqn or net given: the saved settings are used
    resumed = train(CorridorEnv, tmp_path, task='corridor', config=config, resume=True)
    assert resumed.agent.config == dqn and resumed.agent.net_config == TINY_NET
    rows = _rows(tmp_path / EPISODES_CSV)
    assert [int(r['episode']) for r in rows] == list(range(1, 10))
    assert float(rows[6]['charts/epsilon']) == pytest.approx(
        dqn.epsilon_start + 6 / dqn.epsilon_decay_episodes * (dqn.epsilon_end - dqn.epsilon_start)
    )
    assert resumed.agent.episodes == 9
    assert resumed.agent.target_syncs == 2  # at episodes 4 and 8, across the resume


def test_resume_drops_rows_logged_after_the_checkpoint(tmp_path):
    _run(tmp_path, episodes=4)
    shutil.copy(tmp_path / CHECKPOINT_FILE, tmp_path / 'at4.pt')
    _run(tmp_path, episodes=7, resume=True)
    shutil.copy(tmp_path / 'at4.pt', tmp_path / CHECKPOINT_FILE)  # as if it crashed after 4
    with pytest.warns(UserWarning, match='dropping 3 rows'):
        _run(tmp_path, episodes=7, resume=True)
    assert [int(r['episode']) for r in _rows(tmp_path / EPISODES_CSV)] == list(range(1, 8))


def test_a_new_run_never_overwrites_an_old_one(tmp_path):
    _run(tmp_path, episodes=2)
    with pytest.raises(ValueError, match='resume=True'):
        _run(tmp_path, episodes=2)


@pytest.mark.parametrize(
    ('change', 'what'),
    [
        ({'task': 'other'}, 'task'),
        ({'env': lambda: CorridorEnv(image_size=18)}, 'obs_shape'),
        ({'net': QNetConfig(kind='linear', channels=(4, 4, 6, 6, 6))}, 'net'),
        ({'dqn': _dqn(lr=0.1)}, 'dqn.lr'),
    ],
)
def test_resume_refuses_another_task_env_or_settings(tmp_path, change, what):
    _run(tmp_path, episodes=2)
    kwargs = {
        'env': CorridorEnv,
        'task': 'corridor',
        'dqn': _dqn(),
        'net': TINY_NET,
        'config': TrainConfig(episodes=4, progress=False, tensorboard=False),
    }
    kwargs.update(change)
    env = kwargs.pop('env')
    with pytest.raises(CheckpointMismatchError) as info:
        train(env, tmp_path, resume=True, **kwargs)
    assert info.value.what == what
    assert str(tmp_path) in str(info.value)


def test_eval_callback_runs_periodically_and_does_not_change_training(tmp_path):
    calls = []
    greedy = make_greedy_eval(CorridorEnv, episodes=3)

    def callback(agent, episodes_done):
        calls.append((agent.episodes, episodes_done))
        return greedy(agent, episodes_done)

    config = TrainConfig(episodes=8, eval_every=4, progress=False, tensorboard=False)
    with_eval = _run(tmp_path / 'eval', config=config, eval_callback=callback)
    without = _run(tmp_path / 'plain', episodes=8)
    assert calls == [(4, 4), (8, 8)]
    rows = _rows(tmp_path / 'eval' / EVAL_CSV)
    assert [int(r['episode']) for r in rows] == [4, 8]
    assert 0.0 <= float(rows[0]['eval/success_rate']) <= 1.0
    assert _same_weights(with_eval.agent, without.agent)


def test_environment_contract_is_checked(tmp_path):
    class FloatEnv(CorridorEnv):
        def __init__(self):
            super().__init__()
            self.observation_space = gym.spaces.Box(0.0, 1.0, (3, 16, 16), np.float32)

    with pytest.raises(ValueError, match='uint8'):
        _run(tmp_path, env=FloatEnv)
    assert not (tmp_path / CHECKPOINT_FILE).exists()


@pytest.mark.parametrize('env_cls', [CueEnv, CorridorEnv])
def test_fake_envs_follow_the_gymnasium_api(env_cls):
    from gymnasium.utils.env_checker import check_env

    check_env(env_cls(), skip_render_check=True)
