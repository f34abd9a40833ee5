"""The vision probe: its training set, labels, inputs, training and policy, on tiny data."""

from __future__ import annotations

from dataclasses import replace
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from bilinear_aod.envs import make_aod_env
from bilinear_aod.envs.aod import AODEnv
from bilinear_aod.envs.observation import make_observation
from bilinear_aod.evaluate import evaluate
from bilinear_aod.probe import (
    ProbeConfig,
    ProbeNet,
    ProbePolicy,
    ProbeSamples,
    TrainedProbe,
    optimal_actions,
    probe_accuracy,
    probe_samples,
    run_probe,
    train_probe,
)
from bilinear_aod.scenes.dataset import load_dataset
from bilinear_aod.task import UNREACHABLE, SceneTask

FAST = ProbeConfig(threads=1, max_seconds=60.0)
"""The default architecture; tests set the epochs."""
SMALL = ProbeConfig(channels=(8, 16), hidden=32, threads=1, max_seconds=60.0)
"""A smaller network, for the tests that do not need a good fit."""


@pytest.fixture(autouse=True)
def _one_torch_thread() -> Any:
    """Greedy batch-1 inference on one thread: two threads crawl when the cores are shared."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope='module')
def envs(synth_root: Path) -> dict[str, AODEnv]:
    """Seen-split envs of the tiny dataset at the probe's image size, per variant."""
    return {
        v: make_aod_env(synth_root, split='seen', variant=v, image_size=FAST.image_size)
        for v in ('map', 'mop1')
    }


@pytest.fixture(scope='module')
def samples(envs: dict[str, AODEnv]) -> dict[str, ProbeSamples]:
    """The probe's training sets, per variant."""
    return {v: probe_samples(env) for v, env in envs.items()}


@pytest.fixture(scope='module')
def mop_probe(samples: dict[str, ProbeSamples]) -> TrainedProbe:
    """A MOP1 probe trained briefly on the tiny seen split."""
    return train_probe(samples['mop1'], replace(FAST, epochs=8))


def _oracle_path_states(task: SceneTask) -> tuple[set[tuple[int, int]], set[tuple[int, int]]]:
    """The non-terminal states of the oracle's episodes from every start view.

    :return: the start states, and the states the oracle moves into.
    """
    starts, moved_into = set(), set()
    for start in task.start_views():
        v, b = int(start), task.found_at(int(start))
        starts.add((v, b))
        while True:
            v = task.move(v, task.oracle_action(v, b))
            b = task.found_at(v, b)
            if b == task.all_found:
                break
            moved_into.add((v, b))
    return starts, moved_into


@pytest.mark.parametrize('variant', ['map', 'mop1'])
def test_training_set_has_off_path_and_only_non_terminal_states(
    variant: str, envs: dict[str, AODEnv], samples: dict[str, ProbeSamples]
) -> None:
    env, data = envs[variant], samples[variant]
    assert len(data) > 0
    assert data.images.dtype == np.uint8
    assert data.images.shape[1:] == (3, FAST.image_size, FAST.image_size)
    for sid in env.scene_ids:
        task = env.task(sid)
        rows = [i for i, s in enumerate(data.scene_ids) if s == sid]
        states = {(int(data.views[i]), int(data.found[i])) for i in rows}
        assert len(states) == len(rows), 'a state appears twice'
        for v, b in states:
            assert b != task.all_found
            assert task.distance[v, b] < UNREACHABLE
            bits = int(task.view_bits[v])
            assert b & bits == bits
            if variant == 'map':
                assert b == task.found_at(v)
        if variant == 'map':
            assert {v for v, _ in states} == set(task.start_views().tolist())
        else:
            # Every view with a mask that is not the start's: states only reached by moving.
            assert any(b != task.found_at(v) for v, b in states)
        starts, moved_into = _oracle_path_states(task)
        assert starts | moved_into <= states
        # States the oracle never moves through (for MAP every state is a start state).
        assert len(states - moved_into) > 0
        if variant != 'map':
            # States no oracle episode visits at all: reached only after a detour.
            assert len(states - starts - moved_into) > 0
        for i in rows[:: max(1, len(rows) // 20)]:
            image = task.scene.image(int(data.views[i]))
            np.testing.assert_array_equal(data.obs(i), make_observation(image, FAST.image_size))


@pytest.mark.parametrize('variant', ['map', 'mop1'])
def test_labels_put_all_mass_on_optimal_actions(
    variant: str, envs: dict[str, AODEnv], samples: dict[str, ProbeSamples]
) -> None:
    env, data = envs[variant], samples[variant]
    assert data.n_actions == env.config.n_actions
    np.testing.assert_allclose(data.targets.sum(axis=1), 1.0, rtol=1e-6)
    for i in range(len(data)):
        task = env.task(data.scene_ids[i])
        v, b = int(data.views[i]), int(data.found[i])
        here = task.distance[v, b]
        best = [
            a
            for a in range(env.config.n_actions)
            if 1 + task.distance[task.move(v, a), task.found_at(task.move(v, a), b)] == here
        ]
        label = data.targets[i]
        assert best, 'a non-terminal reachable state has an optimal action'
        assert set(np.flatnonzero(label > 0).tolist()) == set(best)
        np.testing.assert_allclose(label[best], 1.0 / len(best), rtol=1e-6)
        assert task.oracle_action(v, b) in best
        assert optimal_actions(task, v, b).tolist() == [a in best for a in range(len(label))]


def test_mop_probe_input_includes_the_found_flags(
    envs: dict[str, AODEnv], samples: dict[str, ProbeSamples], mop_probe: TrainedProbe
) -> None:
    data = samples['mop1']
    assert data.n_flags == envs['mop1'].config.n_targets == 3
    for i in range(len(data)):
        assert data.flags[i].tolist() == [float(data.found[i] >> k & 1) for k in range(3)]
    assert samples['map'].n_flags == 0
    net = mop_probe.net
    assert net.n_flags == 3
    assert net.head[0].in_features == net.n_features + 3
    # The same image with other found flags gets another action somewhere.
    policy = ProbePolicy(net)
    changed = 0
    for img in data.images:
        acts = {
            policy.act(img, {'identified': [bool(b >> k & 1) for k in range(3)]}) for b in range(7)
        }
        changed += len(acts) > 1
    assert changed > 0


def test_trained_probe_fits_the_tiny_training_set(samples: dict[str, ProbeSamples]) -> None:
    data = samples['map']
    cfg = replace(FAST, epochs=30, lr=3e-3)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(cfg.seed)
        untrained = ProbeNet(data.images.shape[1:], 0, data.n_actions, cfg)
    before = probe_accuracy(untrained, data)
    trained = train_probe(data, cfg)
    assert trained.stop_reason == 'epochs'
    assert trained.epochs_completed == len(trained.epoch_losses) == 30
    assert trained.epoch_losses[-1] < trained.epoch_losses[0]
    # Measured with seeds 0-4: untrained 0.00-0.25, trained 0.90-0.99 (seed 0: 0.99).
    assert before < 0.5
    assert trained.train_accuracy > 0.85


class StrictInfo(dict[str, Any]):
    """An info dict that raises on every key but ``identified``."""

    def _check(self, key: object) -> None:
        if key != 'identified':
            raise AssertionError(f'the probe read info[{key!r}]')

    def __getitem__(self, key: str) -> Any:
        self._check(key)
        return super().__getitem__(key)

    def get(self, key: str, default: Any = None) -> Any:  # type: ignore[override]
        self._check(key)
        return super().get(key, default)

    def __contains__(self, key: object) -> bool:
        self._check(key)
        return super().__contains__(key)

    def __iter__(self) -> Any:
        raise AssertionError('the probe iterated over info')

    def keys(self) -> Any:  # type: ignore[override]
        raise AssertionError('the probe listed info')

    def items(self) -> Any:  # type: ignore[override]
        raise AssertionError('the probe listed info')

    def values(self) -> Any:  # type: ignore[override]
        raise AssertionError('the probe listed info')


class _StrictWrapper:
    name = 'strict'

    def __init__(self, policy: ProbePolicy) -> None:
        self.policy = policy
        self.calls = 0

    def reset(self, seed: int | None = None) -> None:
        self.policy.reset(seed)

    def act(self, obs: np.ndarray, info: dict[str, Any]) -> int:
        self.calls += 1
        return self.policy.act(obs, StrictInfo(info))


@pytest.mark.parametrize('variant', ['map', 'mop1'])
def test_policy_reads_nothing_but_identified(variant: str, synth_root: Path) -> None:
    env = make_aod_env(synth_root, split='unseen', variant=variant, image_size=32)
    n_flags = 3 if variant == 'mop1' else 0
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(0)
        net = ProbeNet((3, 32, 32), n_flags, env.config.n_actions, SMALL)
    policy = ProbePolicy(net)
    assert policy.name == 'vision-probe'
    strict = _StrictWrapper(policy)
    result = evaluate(env, strict, split='unseen', start_stride=4)
    assert result.n > 0
    assert strict.calls > 0
    # The wrapper changes nothing: the same episodes as the policy itself.
    plain = evaluate(env, policy, split='unseen', start_stride=4)
    assert [e.actions for e in plain.episodes] == [e.actions for e in result.episodes]


def test_training_is_deterministic(samples: dict[str, ProbeSamples]) -> None:
    data = samples['mop1']
    # Dropout and the brightness jitter draw from the seeded generators too.
    cfg = replace(SMALL, epochs=1, seed=3, dropout=0.2, brightness_jitter=0.2)
    a = train_probe(data, cfg)
    b = train_probe(data, cfg)
    other = train_probe(data, replace(cfg, seed=4))
    plain = train_probe(data, replace(cfg, dropout=0.0, brightness_jitter=0.0))
    assert np.isclose(a.epoch_losses[0], b.epoch_losses[0], rtol=1e-4, atol=0.0)
    assert not np.isclose(a.epoch_losses[0], other.epoch_losses[0], rtol=1e-4, atol=0.0)
    assert not np.isclose(a.epoch_losses[0], plain.epoch_losses[0], rtol=1e-4, atol=0.0)
    for pa, pb in zip(a.net.parameters(), b.net.parameters(), strict=True):
        torch.testing.assert_close(pa, pb, rtol=1e-4, atol=1e-6)


def test_training_leaves_global_torch_state_alone(samples: dict[str, ProbeSamples]) -> None:
    threads = torch.get_num_threads()
    torch.manual_seed(123)
    expected = torch.rand(3)
    torch.manual_seed(123)
    train_probe(samples['map'], replace(SMALL, epochs=1, threads=2))
    torch.testing.assert_close(torch.rand(3), expected)
    assert torch.get_num_threads() == threads


def test_time_budget_stops_training(samples: dict[str, ProbeSamples]) -> None:
    trained = train_probe(samples['mop1'], replace(SMALL, epochs=50, max_seconds=1e-6))
    assert trained.stopped_early
    assert trained.stop_reason == 'max_seconds'
    assert trained.steps == 1
    assert trained.epochs_completed == 0
    assert len(trained.epoch_losses) == 1
    assert 0.0 <= trained.train_accuracy <= 1.0


def test_step_limit_stops_training(samples: dict[str, ProbeSamples]) -> None:
    data = samples['map']
    per_epoch = -(-len(data) // SMALL.batch_size)
    trained = train_probe(data, replace(SMALL, epochs=50, max_steps=per_epoch + 1))
    assert trained.stop_reason == 'max_steps'
    assert not trained.stopped_early
    assert trained.steps == per_epoch + 1
    assert trained.epochs_completed == 1
    assert len(trained.epoch_losses) == 2
    full = train_probe(data, replace(SMALL, epochs=2, max_steps=None))
    assert full.stop_reason == 'epochs'
    assert full.steps == 2 * per_epoch
    assert full.epochs_completed == 2


def test_image_size_must_match(samples: dict[str, ProbeSamples]) -> None:
    with pytest.raises(ValueError, match='image_size'):
        train_probe(samples['map'], replace(SMALL, image_size=16, epochs=1))


def test_run_probe_end_to_end(synth_root: Path) -> None:
    result = run_probe(load_dataset(synth_root), 'map', replace(SMALL, epochs=2))
    assert result.variant == 'map'
    assert result.n_train_scenes == 2
    assert result.n_train_samples > 0
    assert result.seen.split == 'seen' and result.unseen.split == 'unseen'
    assert result.seen.policy == 'vision-probe'
    assert result.seen.n > 0 and result.unseen.n > 0
    assert 0.0 <= result.sr_seen <= 1.0 and 0.0 <= result.sr_unseen <= 1.0
    d = result.as_dict()
    assert d['config']['image_size'] == 32
    assert d['steps'] == result.steps > 0
    assert d['stop_reason'] == 'epochs'
    assert d['seen']['episodes'] == result.seen.n
    assert d['privileged_found_flags'] is False
    json.dumps(d)
    # scored on a subset of the episodes, as reproduce scores the networks: the same training
    ds = load_dataset(synth_root)
    unseen_id = ds.splits['unseen'][0]
    subset = run_probe(
        ds,
        'map',
        replace(SMALL, epochs=2),
        scene_ids={'seen': ds.splits['seen'][:1]},
        start_stride=4,
    )
    assert subset.steps == result.steps
    assert {e.scene_id for e in subset.seen.episodes} == {ds.splits['seen'][0]}
    n_unseen = len([e for e in result.unseen.episodes if e.scene_id == unseen_id])
    assert subset.unseen.n == len(range(0, n_unseen, 4))


@pytest.mark.parametrize(
    'kwargs',
    [
        {'image_size': 4},
        {'image_size': 8, 'channels': (8, 8, 8, 8)},
        {'channels': ()},
        {'channels': (8, 0)},
        {'hidden': 0},
        {'dropout': 1.0},
        {'dropout': -0.1},
        {'epochs': 0},
        {'max_steps': 0},
        {'batch_size': 0},
        {'lr': 0.0},
        {'lr': float('nan')},
        {'weight_decay': -1.0},
        {'threads': 0},
        {'max_seconds': 0.0},
        {'max_seconds': float('nan')},
        {'brightness_jitter': 1.0},
        {'brightness_jitter': -0.1},
    ],
)
def test_config_rejects_impossible_settings(kwargs: dict[str, Any]) -> None:
    with pytest.raises(ValueError):
        ProbeConfig(**kwargs)


def test_run_probe_rejects_bad_variant_and_missing_splits(
    synth_root: Path, tmp_path: Path
) -> None:
    with pytest.raises(ValueError, match='variant'):
        run_probe(load_dataset(synth_root), 'mop2', replace(SMALL, epochs=1))
    scenes = sorted(p.name for p in (synth_root / 'test_primesense').iterdir() if p.is_dir())
    for split in ('seen', 'unseen'):
        root = tmp_path / split
        root.mkdir()
        (root / 'test_primesense').symlink_to(synth_root / 'test_primesense')
        other = 'unseen' if split == 'seen' else 'seen'
        (root / 'splits.json').write_text(json.dumps({split: [], other: scenes}))
        with pytest.raises(ValueError, match=f'no {split} scenes'):
            run_probe(load_dataset(root), 'map', replace(SMALL, epochs=1))


def test_mirrored_actions_swap_left_and_right_only():
    from bilinear_aod.probe import mirrored_actions
    from bilinear_aod.task import TaskConfig

    for variant in ('map', 'mop1'):
        actions = TaskConfig(variant=variant).actions
        perm = mirrored_actions(len(actions))
        assert sorted(perm) == list(range(len(actions)))
        assert (perm[perm] == np.arange(len(actions))).all()  # an involution
        for a, b in zip(actions, (actions[i] for i in perm)):
            assert a.step_size == b.step_size
            swapped = {'left': 'right', 'right': 'left'}.get(a.direction, a.direction)
            assert b.direction == swapped
