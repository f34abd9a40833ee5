"""DQN agent, schedules and checkpoints."""

from __future__ import annotations

import io
import json

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from bilinear_aod.agents import (
    CheckpointCorruptError,
    CheckpointError,
    CheckpointMismatchError,
    CheckpointNotFoundError,
    CheckpointVersionError,
    DQNAgent,
    DQNConfig,
    GreedyPolicy,
    LinearSchedule,
    load_agent,
    load_policy,
    read_run_config,
    save_checkpoint,
)
from bilinear_aod.agents.checkpoint import CHECKPOINT_FILE, CONFIG_FILE, REPLAY_FILE
from bilinear_aod.errors import BilinearAodError
from bilinear_aod.nets import QNetConfig

SHAPE = (3, 16, 16)
NET = QNetConfig(kind='bilinear', channels=(4, 4, 6, 6, 6))


def _cfg(**overrides) -> DQNConfig:
    values = {'batch_size': 4, 'buffer_size': 32, 'learning_starts': 4, 'seed': 3}
    values.update(overrides)
    return DQNConfig(**values)


def _agent(net: QNetConfig = NET, **overrides) -> DQNAgent:
    return DQNAgent(_cfg(**overrides), net, SHAPE, 4)


def _obs(seed: int) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, SHAPE, dtype=np.uint8)


def _feed(agent: DQNAgent, n: int, start: int = 0) -> list[dict[str, float]]:
    out = []
    for k in range(start, start + n):
        out.append(
            agent.observe(_obs(k), k % 4, float(k % 3 == 0), _obs(k + 1), k % 5 == 4, False)
        )
    return out


def test_defaults_are_the_papers():
    cfg = DQNConfig()
    assert (cfg.gamma, cfg.lr, cfg.batch_size, cfg.buffer_size) == (0.99, 1e-3, 64, 10_000)
    assert cfg.prioritized and cfg.loss == 'mse' and not cfg.double_dqn
    assert cfg.train_every == 1 and cfg.grad_clip_norm is None
    assert not cfg.bootstrap_on_truncation
    assert DQNConfig.for_task('aod').target_update_episodes == 400
    assert DQNConfig.for_task('gridworld').target_update_episodes == 100
    assert DQNConfig.for_task('gridworld', target_update_episodes=7).target_update_episodes == 7
    with pytest.raises(ValueError, match='unknown task'):
        DQNConfig.for_task('atari')


@pytest.mark.parametrize(
    'bad',
    [
        {'gamma': 1.5},
        {'lr': 0.0},
        {'batch_size': 0},
        {'batch_size': 128, 'buffer_size': 64},
        {'loss': 'l1'},
        {'per_alpha': -0.1},
        {'grad_clip_norm': 0.0},
        {'train_every': 0},
    ],
)
def test_impossible_settings_are_value_errors(bad):
    with pytest.raises(ValueError):
        DQNConfig(**bad)


def test_config_round_trip():
    cfg = _cfg(double_dqn=True, grad_clip_norm=10.0, loss='huber')
    assert DQNConfig.from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg
    with pytest.raises(ValueError, match='unknown'):
        DQNConfig.from_dict({'learning_rate': 0.1})


def test_linear_schedule():
    s = LinearSchedule(1.0, 0.1, 10)
    assert s(0) == 1.0 and s(5) == pytest.approx(0.55) and s(10) == 0.1 and s(1000) == 0.1
    assert LinearSchedule(1.0, 0.1, 0)(0) == 0.1
    with pytest.raises(ValueError):
        LinearSchedule(1.0, 0.0, -1)


def test_epsilon_and_beta_follow_the_episode_count():
    agent = _agent(epsilon_decay_episodes=4, per_beta0=0.4, per_beta_anneal_episodes=2)
    assert agent.epsilon == 1.0 and agent.beta == 0.4
    for _ in range(2):
        agent.end_episode()
    assert agent.epsilon == pytest.approx(1.0 - 0.5 * 0.95) and agent.beta == 1.0
    assert _agent().beta == _agent().config.per_beta0  # None: constant when used directly


def test_greedy_and_random_actions():
    agent = _agent()
    obs = _obs(0)
    assert agent.act(obs, epsilon=0.0) == int(np.argmax(agent.q_values(obs)))
    actions = {agent.act(obs, epsilon=1.0) for _ in range(100)}
    assert actions == {0, 1, 2, 3}
    with pytest.raises(ValueError, match='uint8'):
        agent.act(obs.astype(np.float32))


@pytest.mark.parametrize(
    ('bootstrap', 'terminated', 'truncated', 'done'),
    [
        (False, False, True, 1.0),  # the paper: the step limit ends the episode
        (True, False, True, 0.0),
        (True, True, False, 1.0),
        (False, False, False, 0.0),
    ],
)
def test_truncation_is_terminal_unless_asked(bootstrap, terminated, truncated, done):
    agent = _agent(bootstrap_on_truncation=bootstrap)
    agent.observe(_obs(0), 1, -1.0, _obs(1), terminated, truncated)
    assert agent.replay.sample(1, 1.0).dones.tolist() == [done]


def test_updates_start_at_learning_starts_and_run_every_train_every_steps():
    agent = _agent(learning_starts=10, train_every=3)
    metrics = _feed(agent, 20)
    ran = [i + 1 for i, m in enumerate(metrics) if m]  # steps after which an update ran
    assert ran == [12, 15, 18]
    assert agent.updates == 3
    assert set(metrics[11]) >= {'losses/td_loss', 'losses/q_values', 'losses/grad_norm'}


@pytest.mark.parametrize('double_dqn', [False, True])
@pytest.mark.parametrize('loss', ['mse', 'huber'])
@pytest.mark.parametrize('done', [False, True])
def test_update_loss_is_the_td_error_of_eq8(double_dqn, loss, done):
    agent = _agent(double_dqn=double_dqn, loss=loss, gamma=0.9, learning_starts=10**6)
    agent.target.heads.advantage.bias.data += torch.arange(4.0)  # target differs from online
    obs, nxt = _obs(0), _obs(1)
    agent.observe(obs, 2, 0.5, nxt, done, False)  # one transition: every sample is it
    with torch.no_grad():
        x, xn = torch.from_numpy(obs)[None], torch.from_numpy(nxt)[None]
        q = agent.online(x)[0, 2]
        a_next = agent.online(xn).argmax() if double_dqn else agent.target(xn).argmax()
        y = 0.5 + (torch.tensor(0.0) if done else 0.9 * agent.target(xn)[0, a_next])
        expected = (q - y) ** 2 if loss == 'mse' else F.huber_loss(q, y)
    before = [p.clone() for p in agent.target.parameters()]
    metrics = agent.update()
    assert metrics['losses/td_loss'] == pytest.approx(float(expected), rel=1e-5, abs=1e-7)
    assert metrics['losses/q_values'] == pytest.approx(float(q), rel=1e-5, abs=1e-7)
    assert metrics['losses/td_abs'] == pytest.approx(float((q - y).abs()), rel=1e-5, abs=1e-7)
    for p, b in zip(agent.target.parameters(), before):  # the target does not learn
        assert torch.equal(p, b)
    # the new priority is that TD error
    assert agent.replay.priorities()[0] == pytest.approx(
        (abs(float(q - y)) + agent.config.per_eps) ** agent.config.per_alpha, rel=1e-5
    )


def test_target_syncs_every_target_update_episodes():
    agent = _agent(target_update_episodes=3)
    _feed(agent, 8)
    assert agent.updates > 0
    assert not _same_weights(agent.online, agent.target)
    assert [agent.end_episode() for _ in range(3)] == [False, False, True]
    assert _same_weights(agent.online, agent.target)
    assert agent.target_syncs == 1


def test_target_syncs_every_target_update_steps_and_never_by_episodes():
    agent = _agent(target_update_steps=7, target_update_episodes=1)
    _feed(agent, 6)
    assert agent.updates > 0 and agent.target_syncs == 0
    assert not _same_weights(agent.online, agent.target)
    assert agent.end_episode() is False  # episodes no longer sync
    assert agent.target_syncs == 0
    _feed(agent, 1, start=6)  # step 7: the update runs, then the sync copies its weights
    assert agent.target_syncs == 1 and _same_weights(agent.online, agent.target)
    _feed(agent, 7, start=7)
    assert agent.target_syncs == 2


def test_target_update_steps_must_be_positive():
    with pytest.raises(ValueError, match='target_update_steps'):
        DQNConfig(target_update_steps=0)


def test_grad_clip_norm_bounds_the_gradient():
    agent = _agent(grad_clip_norm=1e-3)
    metrics = _feed(agent, 6)[-1]
    grads = torch.cat([p.grad.flatten() for p in agent.online.parameters() if p.grad is not None])
    assert float(grads.norm()) <= 1e-3 * 1.0001
    assert metrics['losses/grad_norm'] > 1e-3  # reported before clipping


def _same_weights(a: torch.nn.Module, b: torch.nn.Module) -> bool:
    sa, sb = a.state_dict(), b.state_dict()
    return sa.keys() == sb.keys() and all(torch.equal(sa[k], sb[k]) for k in sa)


def test_same_seed_same_agent_and_the_global_generator_is_untouched():
    state = torch.random.get_rng_state()
    a, b = _agent(seed=11), _agent(seed=11)
    assert torch.equal(state, torch.random.get_rng_state())
    assert _same_weights(a.online, b.online)
    assert not _same_weights(a.online, _agent(seed=12).online)
    _feed(a, 12)
    _feed(b, 12)
    assert _same_weights(a.online, b.online)
    obs = _obs(5)
    assert [a.act(obs) for _ in range(20)] == [b.act(obs) for _ in range(20)]


def test_state_dict_round_trip_through_weights_only_torch_load():
    a = _agent()
    _feed(a, 10)
    a.end_episode()
    buf = io.BytesIO()
    torch.save(a.state_dict(), buf)
    buf.seek(0)
    b = _agent(seed=999)
    b.load_state_dict(torch.load(buf, weights_only=True))
    assert (b.steps, b.episodes, b.updates) == (a.steps, a.episodes, a.updates)
    assert _same_weights(a.online, b.online) and _same_weights(a.target, b.target)
    assert [a.act(_obs(1)) for _ in range(10)] == [b.act(_obs(1)) for _ in range(10)]


def test_greedy_policy_is_batch_one_argmax():
    agent = _agent()
    policy = agent.greedy_policy()
    obs = _obs(2)
    np.testing.assert_array_equal(policy.q_values(obs), agent.q_values(obs))
    assert policy.act(obs) == int(np.argmax(agent.q_values(obs)))
    with pytest.raises(ValueError, match='shape'):
        policy.act(obs[:, :8])


# --- checkpoints -----------------------------------------------------------------------------


def _saved(tmp_path, **kwargs):
    agent = _agent()
    _feed(agent, 10)
    agent.end_episode()
    save_checkpoint(tmp_path, agent, task='fake-task', **kwargs)
    return agent


def test_checkpoint_round_trip_and_policy(tmp_path):
    agent = _saved(tmp_path, extra={'note': 'x'})
    cfg = read_run_config(tmp_path)
    assert (cfg.task, cfg.net, cfg.obs_shape, cfg.n_actions) == ('fake-task', NET, SHAPE, 4)
    assert cfg.dqn == agent.config and cfg.extra == {'note': 'x'}
    on_disk = json.loads((tmp_path / CONFIG_FILE).read_text())
    assert on_disk['format_version'] == 1 and on_disk['net']['kind'] == 'bilinear'
    assert not (tmp_path / REPLAY_FILE).exists()
    policy = load_policy(
        tmp_path / CHECKPOINT_FILE, task='fake-task', kind='bilinear', backend='eager'
    )
    assert isinstance(policy, GreedyPolicy)
    obs = _obs(4)
    # Two code paths (the loaded net, the agent's): float32 sums may differ in order.
    np.testing.assert_allclose(policy.q_values(obs), agent.q_values(obs), rtol=1e-5, atol=1e-6)
    restored, _ = load_agent(tmp_path)
    assert (restored.steps, restored.episodes, restored.updates) == (10, 1, agent.updates)
    assert len(restored.replay) == 0  # replay not saved by default
    assert _same_weights(restored.target, agent.target)


def test_checkpoint_with_replay(tmp_path):
    agent = _saved(tmp_path, include_replay=True)
    restored, _ = load_agent(tmp_path)
    assert len(restored.replay) == len(agent.replay) == 10
    np.testing.assert_array_equal(restored.replay.priorities(), agent.replay.priorities())
    _feed(agent, 1, start=50)
    save_checkpoint(tmp_path, agent, task='fake-task')  # a later checkpoint, replay not saved
    with pytest.warns(UserWarning, match='not loaded'):
        restored, _ = load_agent(tmp_path)
    assert len(restored.replay) == 0


def test_checkpoint_errors_share_one_hierarchy():
    assert issubclass(CheckpointError, BilinearAodError)
    for cls in (CheckpointNotFoundError, CheckpointCorruptError, CheckpointMismatchError):
        assert issubclass(cls, CheckpointError)


def test_missing_checkpoint(tmp_path):
    with pytest.raises(CheckpointNotFoundError, match=str(tmp_path / CHECKPOINT_FILE)):
        load_policy(tmp_path)
    with pytest.raises(CheckpointNotFoundError):
        load_policy(tmp_path / 'nowhere.pt')


@pytest.mark.parametrize('damage', ['garbage', 'truncated', 'not-ours'])
def test_corrupt_checkpoint(tmp_path, damage):
    _saved(tmp_path)
    path = tmp_path / CHECKPOINT_FILE
    if damage == 'garbage':
        path.write_bytes(b'not a checkpoint at all')
    elif damage == 'truncated':
        path.write_bytes(path.read_bytes()[:200])
    else:
        torch.save({'weights': torch.zeros(3)}, path)
    with pytest.raises(CheckpointCorruptError, match=CHECKPOINT_FILE):
        load_policy(tmp_path)


def test_corrupt_config_json(tmp_path):
    _saved(tmp_path)
    (tmp_path / CONFIG_FILE).write_text('{"format": ')
    with pytest.raises(CheckpointCorruptError, match=CONFIG_FILE):
        load_policy(tmp_path)


def test_newer_format_is_refused(tmp_path):
    _saved(tmp_path)
    data = json.loads((tmp_path / CONFIG_FILE).read_text())
    data['format_version'] = 99
    (tmp_path / CONFIG_FILE).write_text(json.dumps(data))
    with pytest.raises(CheckpointVersionError, match='upgrade'):
        load_policy(tmp_path)


@pytest.mark.parametrize(
    ('expect', 'what'),
    [
        ({'task': 'other-task'}, 'task'),
        ({'kind': 'linear'}, 'kind'),
        ({'obs_shape': (4, 16, 16)}, 'obs_shape'),
        ({'n_actions': 16}, 'n_actions'),
    ],
)
def test_checkpoint_for_something_else(tmp_path, expect, what):
    _saved(tmp_path)
    with pytest.raises(CheckpointMismatchError, match=what) as info:
        load_policy(tmp_path, **expect)
    assert info.value.what == what
    assert str(tmp_path / CHECKPOINT_FILE) in str(info.value)


def test_config_json_of_another_run(tmp_path):
    _saved(tmp_path / 'a')
    other = DQNAgent(_cfg(), QNetConfig(kind='linear', channels=(4, 4, 6, 6, 6)), SHAPE, 4)
    save_checkpoint(tmp_path / 'b', other, task='fake-task')
    (tmp_path / 'a' / CONFIG_FILE).write_bytes((tmp_path / 'b' / CONFIG_FILE).read_bytes())
    with pytest.raises(CheckpointMismatchError, match='describe different runs'):
        load_policy(tmp_path / 'a')


def test_weights_of_another_architecture(tmp_path):
    _saved(tmp_path)
    path = tmp_path / CHECKPOINT_FILE
    payload = torch.load(path, weights_only=True)
    config = json.loads(payload['config'])
    config['net']['channels'] = [4, 4, 6, 6, 8]  # claims a wider last layer than the weights
    payload['config'] = json.dumps(config)
    torch.save(payload, path)
    (tmp_path / CONFIG_FILE).unlink()
    with pytest.raises(CheckpointMismatchError, match='architecture'):
        load_policy(tmp_path)
    with pytest.raises(CheckpointMismatchError, match='architecture'):
        load_agent(tmp_path)


class _AlwaysFlip:
    def random(self, n: int) -> np.ndarray:
        return np.zeros(n)


def test_mirror_augment_learns_the_mirrored_transition():
    from bilinear_aod.scenes.grid import mirrored_actions

    net = QNetConfig(kind='bilinear', channels=(4, 4, 6, 6, 6))
    base = {'batch_size': 1, 'buffer_size': 4, 'learning_starts': 1, 'prioritized': False}
    rng = np.random.default_rng(5)
    obs = rng.integers(0, 255, (3, 16, 16), dtype=np.uint8)
    nxt = rng.integers(0, 255, (3, 16, 16), dtype=np.uint8)
    action = 1  # a 'left' move; its mirror is a 'right' move of the same size
    perm = mirrored_actions(16)
    assert perm[action] != action and perm[perm[action]] == action
    mirrored = DQNAgent(DQNConfig(**base, mirror_augment=True), net, (3, 16, 16), 16)
    mirrored.aug_rng = _AlwaysFlip()
    mirrored.replay.add(obs, action, 1.0, nxt, False)
    plain = DQNAgent(DQNConfig(**base), net, (3, 16, 16), 16)
    plain.replay.add(obs[:, :, ::-1].copy(), int(perm[action]), 1.0, nxt[:, :, ::-1].copy(), False)
    mirrored.update()
    plain.update()
    for a, b in zip(mirrored.online.parameters(), plain.online.parameters(), strict=True):
        torch.testing.assert_close(a, b)


def test_mirror_augment_off_draws_nothing_and_needs_view_grid_actions():
    net = QNetConfig(kind='linear', channels=(4, 4, 6, 6, 6))
    agent = DQNAgent(
        DQNConfig(batch_size=2, buffer_size=4, learning_starts=2), net, (3, 16, 16), 16
    )
    before = agent.aug_rng.bit_generator.state
    for i in range(2):
        agent.replay.add(
            np.zeros((3, 16, 16), np.uint8), i, 0.0, np.zeros((3, 16, 16), np.uint8), True
        )
    agent.update()
    assert agent.aug_rng.bit_generator.state == before
    with pytest.raises(ValueError, match='mirror_augment'):
        DQNAgent(DQNConfig(mirror_augment=True), net, (1, 10, 10), 4)
    with pytest.raises(ValueError, match='mirror_augment'):
        DQNAgent(DQNConfig(mirror_augment=True), net, (3, 16, 16), 6)
