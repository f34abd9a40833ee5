"""Behaviour bags recorded through the graph train a policy offline that beats their random part.

``collect`` records uniform-random and epsilon-noisy oracle episodes (epsilon 0.4) on the seen
scenes of the tiny synthetic set of the first generator (version 1: targets seen from 6-22 %
of the views, where CI-sized runs learn; the default set's one-view patches need Table 1's
budget) through the node graph (the oracle's with three nodes composed); ``train_offline`` fits a
narrow bilinear DQN at 32 px on those bags alone, keeping the best of its periodic greedy
evaluations on the seen scenes (the training scenes; model selection as online training does
it). Measured when the test was written: the bags hold about 4,300 transitions; with uniform
replay, gamma 0.9 and batch 32 the network picks one action everywhere for the first hundred
or so updates (SR 17 % seen, 10 % unseen: the untrained figure), then the best selected policy
succeeds from 100 % of the seen start views and 100 % of the unseen scene's (after 200
updates; 97-100 % and 84-100 % in runs on other bags of the same size), the uniform random
policy from 52 % and 59 %. The margins asserted sit well inside those gaps.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from bilinear_aod.cli import main
from bilinear_aod.envs import make_aod_env
from bilinear_aod.envs.baselines import QPolicy, make_baseline
from bilinear_aod.episodes import iter_episodes
from bilinear_aod.evaluate import evaluate
from bilinear_aod.runs.graph_runs import collect

EPISODES = 300
"""Episodes per behaviour bag."""
UPDATES = 600
SELECT_EVERY = 100
MARGIN_SEEN = 0.25
"""Selected policy over the random policy, seen scenes (measured: +0.45 or more)."""
MARGIN_UNSEEN = 0.10
"""Selected policy over the random policy, the unseen scene (measured: +0.25 or more)."""


@pytest.fixture(scope='module')
def behaviour_bags(tmp_path_factory: pytest.TempPathFactory, synth_v1_root: Path) -> list[Path]:
    out = tmp_path_factory.mktemp('behaviour')
    random = collect(
        behaviour='random',
        episodes=EPISODES,
        data=synth_v1_root,
        split='seen',
        seed=1,
        out=out / 'random',
        quiet=True,
    )
    oracle = collect(  # server, detector and policy in one process, the recorder apart
        behaviour='oracle',
        epsilon=0.4,
        episodes=EPISODES,
        data=synth_v1_root,
        split='seen',
        seed=2,
        out=out / 'oracle',
        quiet=True,
        compose=True,
    )
    for report in (random, oracle):
        assert report['bag_ok'] and report['trainable'] == EPISODES, report
    return [Path(random['bag']), Path(oracle['bag'])]


@pytest.mark.slow
def test_collect_records_seeded_episodes_of_the_behaviour_on_the_split(
    behaviour_bags: list[Path], synth_v1_root: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    random_bag, oracle_bag = behaviour_bags
    seen = set(make_aod_env(synth_v1_root, split='seen').scene_ids)
    for bag, policy in ((random_bag, 'random'), (oracle_bag, 'oracle-eps0.4')):
        episodes = list(iter_episodes(bag, images=False))
        assert {e.policy for e in episodes} == {policy}
        assert {e.scene_id for e in episodes} == seen  # random draws of the seen scenes
        assert all(e.trainable for e in episodes)
    oracle = list(iter_episodes(oracle_bag, images=False))
    assert all(e.success for e in oracle)  # epsilon noise delays the oracle, never stops it
    # the same seed draws the same episodes and takes the same random actions
    first = sorted(iter_episodes(random_bag, images=False), key=lambda e: e.episode_id)[:5]
    status = main(
        ['collect', '--behaviour', 'random', '--data', str(synth_v1_root), '--split', 'seen',
         '--episodes', '5', '--seed', '1', '--out', str(tmp_path / 'again'), '--json']
    )  # fmt: skip
    assert status == 0
    report = json.loads(capsys.readouterr().out)
    assert report['trainable'] == 5 and report['policy'] == 'random'
    again = sorted(iter_episodes(tmp_path / 'again', images=False), key=lambda e: e.episode_id)
    assert [(e.scene_id, e.view_indices, e.actions) for e in again] == [
        (e.scene_id, e.view_indices, e.actions) for e in first
    ]


def test_collect_refuses_impossible_requests(
    synth_v1_root: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    def refused(*args: str) -> str:
        assert main(['collect', *args]) == 2
        return capsys.readouterr().err

    base = ['--data', str(synth_v1_root), '--episodes', '3']
    assert 'needs --checkpoint' in refused('--behaviour', 'checkpoint', *base)
    assert 'epsilon' in refused('--behaviour', 'random', '--epsilon', '1.5', *base)
    assert 'episodes' in refused('--behaviour', 'random', '--data', str(synth_v1_root),
                                 '--episodes', '0')  # fmt: skip
    assert 'no dataset' in refused('--behaviour', 'oracle', '--data', str(tmp_path / 'none'),
                                   '--episodes', '3')  # fmt: skip


@pytest.mark.slow
def test_offline_training_on_the_bags_beats_the_random_behaviour(
    behaviour_bags: list[Path], synth_v1_root: Path, tmp_path: Path
) -> None:
    import torch

    from bilinear_aod.agents import DQNAgent, DQNConfig
    from bilinear_aod.agents.checkpoint import load_policy
    from bilinear_aod.nets import QNetConfig
    from bilinear_aod.train_offline import OfflineConfig, train_offline

    torch.set_num_threads(1)
    envs = {s: make_aod_env(synth_v1_root, split=s, image_size=32) for s in ('seen', 'unseen')}
    dqn = DQNConfig.for_task(
        'aod', batch_size=32, gamma=0.9, prioritized=False, double_dqn=True, loss='huber', seed=0
    )
    net = QNetConfig(kind='bilinear', channels=(4, 8, 8, 8, 8))

    def select(agent: DQNAgent, updates: int) -> dict[str, float]:
        return {'sr_seen': evaluate(envs['seen'], QPolicy(agent.greedy_policy())).sr}

    result = train_offline(
        behaviour_bags,
        tmp_path / 'run',
        task='aod-map',
        net=net,
        dqn=dqn,
        config=OfflineConfig(
            updates=UPDATES,
            target_sync_updates=100,
            log_every=SELECT_EVERY,
            image_size=32,
            progress=False,
            keep_best='sr_seen',
        ),
        eval_callback=select,
        eval_every=SELECT_EVERY,
    )
    assert result.episodes_by_policy == {'random': EPISODES, 'oracle-eps0.4': EPISODES}
    assert result.best is not None
    best = QPolicy(load_policy(tmp_path / 'run' / 'best'))
    untrained = QPolicy(DQNAgent(dqn, net, (3, 32, 32), 16).greedy_policy())
    sr = {}
    for split, env in envs.items():
        sr[split] = {
            'learned': evaluate(env, best).sr,
            'random': evaluate(env, make_baseline('random', env, 0)).sr,
            'untrained': evaluate(env, untrained).sr,
        }
    print(f'best after {result.best["updates"]:.0f} updates: {sr}')
    assert sr['seen']['learned'] == pytest.approx(result.best['sr_seen'])
    for split, margin in (('seen', MARGIN_SEEN), ('unseen', MARGIN_UNSEEN)):
        got = sr[split]
        assert got['learned'] >= got['random'] + margin, (split, got)
        assert got['untrained'] < got['random'] + margin, (split, got)  # the bar is not free
