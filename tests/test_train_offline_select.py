"""Model selection from the bags alone: the held-out split, the recorded views, the CLI.

Random-behaviour bags of the tiny synthetic set's seen scenes (recorded through the four node
processes by ``collect``) are the data. Where a rollout stays on the views the bags recorded,
the bag-only episode must be the live episode, view by view; where it leaves them it must be
a failure, so that the bag score bounds the live SR from below (and, counting off-data as
success, from above).
"""

from __future__ import annotations

from collections.abc import Iterator
import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from bilinear_aod.agents import DQNAgent, DQNConfig
from bilinear_aod.cli import main
from bilinear_aod.envs import make_aod_env
from bilinear_aod.envs.baselines import QPolicy, make_baseline
from bilinear_aod.episodes import iter_episodes
from bilinear_aod.episodes.synthetic import write_synthetic_bag
from bilinear_aod.evaluate import evaluate
from bilinear_aod.nets import QNetConfig
from bilinear_aod.runs.graph_runs import collect
from bilinear_aod.scenes.grid import GRID
from bilinear_aod.train_offline import (
    BAG_SR,
    BagSelection,
    EpisodeKey,
    HoldoutError,
    InconsistentBagsError,
    OfflineConfig,
    OfflineDataError,
    RecordedEnv,
    RecordedViews,
    holdout_split,
    train_offline,
)

EPISODES = 240
"""Random episodes on the tiny set's two seen scenes: enough to record every view of both
(measured: 126 of 126 each), which the equality test checks before it relies on it."""
IMAGE = 32
NET = QNetConfig(kind='bilinear', channels=(4, 8, 8, 8, 8))


@pytest.fixture(autouse=True)
def one_torch_thread() -> Iterator[None]:
    """Forward passes on one thread: two threads on a shared 2-core machine take minutes."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope='module')
def random_bag(tmp_path_factory: pytest.TempPathFactory, synth_root: Path) -> Path:
    out = tmp_path_factory.mktemp('select') / 'random'
    report = collect(
        behaviour='random', episodes=EPISODES, data=synth_root, split='seen', seed=3, out=out,
        quiet=True,
    )  # fmt: skip
    assert report['bag_ok'] and report['trainable'] == EPISODES, report
    return Path(report['bag'])


def _views(bag: Path, variant: str = 'map', limit: int | None = None) -> RecordedViews:
    views = RecordedViews(variant, IMAGE, 3)
    for i, ep in enumerate(iter_episodes(bag)):
        if limit is not None and i >= limit:
            break
        views.add(ep, bag)
    return views


def _selection(bag: Path, views: RecordedViews) -> BagSelection:
    """Every recorded episode's start as a plan (the split is tested apart)."""
    from bilinear_aod.evaluate import EpisodePlan, start_seed

    plans = {}
    for ep in iter_episodes(bag, images=False):
        start = ep.view_indices[0]
        key = (ep.scene_id, ep.target_ids, start)
        plans.setdefault(key, EpisodePlan(*key, start_seed(0, ep.scene_id, start)))
    return BagSelection(RecordedEnv(views), list(plans.values()), frozenset())


def _keys(n_random: int, n_oracle: int, n_scenes: int = 5) -> list[EpisodeKey]:
    return [
        EpisodeKey('bag', f'{policy}-{i}', f'{i % n_scenes:06d}', policy)
        for policy, n in (('random', n_random), ('oracle', n_oracle))
        for i in range(n)
    ]


def test_the_held_out_split_is_by_episode_seeded_and_independent_of_reading_order() -> None:
    keys = _keys(50, 30)
    held = holdout_split(keys, 0.2, seed=1)
    assert held == holdout_split(list(reversed(keys)), 0.2, seed=1)
    assert held != holdout_split(keys, 0.2, seed=2)
    # the fraction of each behaviour's episodes, episodes of every scene among them
    assert sum(k.policy == 'random' for k in held) == 10
    assert sum(k.policy == 'oracle' for k in held) == 6
    assert held <= set(keys)
    by_scene = holdout_split(keys, 0.4, seed=1, by='scene')
    scenes = {k.scene_id for k in by_scene}
    assert len(scenes) == 2
    assert by_scene == {k for k in keys if k.scene_id in scenes}  # whole scenes, nothing else


def test_a_held_out_split_that_holds_out_nothing_or_everything_is_refused() -> None:
    for fraction in (0.0, 1.0, -0.1, 1.5):
        with pytest.raises(ValueError, match='strictly between 0 and 1'):
            holdout_split(_keys(10, 0), fraction)
    for fraction in (1.0, -0.1, 1.5):  # 0 is the config's "no held-out split"
        with pytest.raises(ValueError, match='strictly between 0 and 1'):
            OfflineConfig(holdout=fraction)
    with pytest.raises(HoldoutError, match='holds out nothing'):
        holdout_split(_keys(3, 0), 0.1)
    with pytest.raises(HoldoutError, match='holds out everything'):
        holdout_split(_keys(1, 0), 0.9)
    with pytest.raises(HoldoutError, match='scenes holds out nothing'):
        holdout_split(_keys(10, 0, n_scenes=2), 0.2, by='scene')


@pytest.mark.slow
def test_the_bag_score_is_the_live_score_where_the_bags_record_every_view(
    random_bag: Path, synth_root: Path
) -> None:
    views = _views(random_bag)
    assert views.coverage() == {sid: GRID.n_views for sid in views.scene_ids()}
    live = make_aod_env(synth_root, split='seen', image_size=IMAGE)
    selection = _selection(random_bag, views)
    for plan in selection.plans[:20]:  # the observations are the env's, byte for byte
        obs, _ = live.reset(options={'scene_id': plan.scene_id, 'start_view': plan.start_view})
        assert np.array_equal(obs, views.observation(plan.scene_id, plan.start_view))
    untrained = DQNAgent(DQNConfig.for_task('aod', seed=0), NET, (3, IMAGE, IMAGE), 16)
    for policy in (make_baseline('random', live, 0), QPolicy(untrained.greedy_policy())):
        bag, off = selection.rollouts(policy)
        ref = evaluate(live, policy, plans=selection.plans)
        assert not any(off)
        assert [(e.views, e.actions, e.success) for e in bag.episodes] == [
            (e.views, e.actions, e.success) for e in ref.episodes
        ]
        score = selection.score(policy)
        assert score[BAG_SR] == pytest.approx(ref.sr)
        assert score['select/bag_sr_optimistic'] == pytest.approx(ref.sr)
        assert score['select/bag_coverage'] == 1.0


@pytest.mark.slow
def test_off_the_recorded_views_the_bag_score_is_counted_and_pessimistic(
    random_bag: Path, synth_root: Path
) -> None:
    views = _views(random_bag, limit=12)  # a few episodes: most of the grid unrecorded
    live = make_aod_env(synth_root, split='seen', image_size=IMAGE)
    selection = _selection(random_bag, views)
    selection.plans = [p for p in selection.plans if views.has(p.scene_id, p.start_view)]
    policy = make_baseline('random', live, 0)
    bag, off = selection.rollouts(policy)
    ref = evaluate(live, policy, plans=selection.plans)
    assert 0 < sum(off) < len(off)
    for b, r, went_off in zip(bag.episodes, ref.episodes, off):
        if went_off:  # the live episode up to the first unrecorded view, then a failure
            assert not b.success and b.views == r.views[: len(b.views)]
            assert not views.has(b.scene_id, b.views[-1])
            assert all(views.has(b.scene_id, v) for v in b.views[:-1])
        else:
            assert (b.views, b.success) == (r.views, r.success)
    score = selection.score(policy)
    assert score['select/bag_off_data'] == sum(off)
    assert score['select/bag_coverage'] == pytest.approx(1 - sum(off) / len(off))
    assert score[BAG_SR] <= ref.sr <= score['select/bag_sr_optimistic']


@pytest.mark.slow
def test_held_out_episodes_never_reach_the_replay_buffer(random_bag: Path, tmp_path: Path) -> None:
    result = train_offline(
        [random_bag],
        tmp_path / 'run',
        task='aod-map',
        net=NET,
        dqn=DQNConfig.for_task('aod', batch_size=8, seed=0),
        config=OfflineConfig(
            updates=2,
            log_every=1,
            image_size=IMAGE,
            progress=False,
            holdout=0.25,
            keep_best=BAG_SR,
        ),  # fmt: skip
        eval_every=2,
    )
    episodes = [e for e in iter_episodes(random_bag, images=False) if e.trainable]
    keys = [EpisodeKey(str(random_bag), e.episode_id, e.scene_id, e.policy) for e in episodes]
    held = holdout_split(keys, 0.25, seed=0)
    trained = [e for e, k in zip(episodes, keys) if k not in held]
    assert len(held) == EPISODES // 4 and result.holdout['episodes'] == len(held)
    assert result.episodes_by_policy == {'random': len(trained)}
    assert result.transitions == len(result.agent.replay) == sum(e.path_length for e in trained)
    starts = {(k.scene_id, e.view_indices[0]) for e, k in zip(episodes, keys) if k in held}
    assert result.holdout['starts'] == len(starts)
    assert result.best is not None and BAG_SR in result.best
    config = json.loads((tmp_path / 'run' / 'best' / 'config.json').read_text())
    assert config['extra']['best']['metric'] == BAG_SR
    assert config['extra']['offline']['selection'] == {'best': BAG_SR}


@pytest.mark.slow
def test_a_bag_that_disagrees_with_the_task_or_another_bag_is_refused(random_bag: Path) -> None:
    first = next(iter(iter_episodes(random_bag)))
    views = RecordedViews('map', IMAGE)
    views.add(first, random_bag)
    view = next(v for v in first.views if len(v.detection.object_ids))
    flipped = [not x for x in view.detection.identified]
    view.detection = dataclasses.replace(view.detection, identified=flipped)
    with pytest.raises(InconsistentBagsError, match='identifies objects'):
        views.add(first, 'other')  # the same views, another detection at one of them
    second = next(e for i, e in enumerate(iter_episodes(random_bag)) if i == 1)
    second.views[1].view_index = (second.views[1].view_index + 1) % GRID.n_views
    with pytest.raises(InconsistentBagsError, match='led to view'):
        RecordedViews('map', IMAGE).add(second, random_bag)


def test_bags_without_trainable_episodes_are_refused(tmp_path: Path) -> None:
    bag = tmp_path / 'none'
    write_synthetic_bag(bag, ['error', 'aborted'])
    with pytest.raises(OfflineDataError, match='no trainable episode'):
        train_offline(
            [bag], tmp_path / 'run', task='aod-map', net=NET,
            config=OfflineConfig(holdout=0.2, progress=False), eval_every=1,
        )  # fmt: skip


def test_the_cli_refuses_a_bag_selection_it_cannot_make(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    bag = tmp_path / 'bag'
    write_synthetic_bag(bag, ['failure'] * 3, steps=3)
    base = ['train-offline', '--bags', str(bag), '--policy', 'bilinear', '--out', str(tmp_path)]

    def refused(*args: str) -> str:
        assert main([*base, *args]) == 2
        return capsys.readouterr().err

    assert 'need --select-every' in refused('--select-from-bags')
    assert 'strictly between 0 and 1' in refused('--select-every', '5', '--select-from-bags',
                                                 '--holdout', '0')  # fmt: skip
    assert 'strictly between 0 and 1' in refused('--select-every', '5', '--select-from-bags',
                                                 '--holdout', '1')  # fmt: skip
    assert 'goes with --select-from-bags' in refused('--select-every', '5', '--select-live')


@pytest.mark.slow
def test_the_cli_keeps_the_bag_selected_and_the_live_selected_copies_labelled(
    random_bag: Path, synth_root: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    out = tmp_path / 'run'
    status = main(
        ['train-offline', '--bags', str(random_bag), '--policy', 'bilinear', '--budget', 'tiny',
         '--image-size', str(IMAGE), '--updates', '2', '--select-every', '1', '--select-stride',
         '8', '--select-from-bags', '--holdout', '0.2', '--select-live', '--data',
         str(synth_root), '--out', str(out), '--threads', '1', '--json']
    )  # fmt: skip
    assert status == 0
    report = json.loads(capsys.readouterr().out)
    assert report['selection']['best']['metric'] == BAG_SR
    assert report['selection']['best_live']['metric'] == 'select/sr_seen'
    assert report['holdout']['episodes'] == round(0.2 * EPISODES)
    names = {row['policy'] for row in report['evaluation']}
    assert {'offline-bilinear-best', 'offline-bilinear-best-live'} <= names
    for folder, metric in (('best', BAG_SR), ('best_live', 'select/sr_seen')):
        config = json.loads((out / folder / 'config.json').read_text())
        assert config['extra']['best']['metric'] == metric


@pytest.mark.slow
def test_mop2_rollouts_on_the_recorded_views_are_the_live_ones(
    tmp_path: Path, synth_root: Path
) -> None:
    report = collect(
        behaviour='random', variant='mop2', episodes=80, data=synth_root, split='seen', seed=4,
        out=tmp_path / 'mop2', quiet=True,
    )  # fmt: skip
    bag = Path(report['bag'])
    views = _views(bag, 'mop2')
    live = make_aod_env(synth_root, split='seen', variant='mop2', image_size=IMAGE)
    selection = _selection(bag, views)
    selection.plans = selection.plans[:30]
    for plan in selection.plans[:20]:  # image and box channels (targets still to find)
        obs, _ = live.reset(options={'scene_id': plan.scene_id, 'start_view': plan.start_view})
        found = views.found_at(plan.scene_id, plan.start_view, plan.targets)
        got = views.observation(plan.scene_id, plan.start_view, plan.targets, found)
        assert obs.shape == (6, IMAGE, IMAGE) and np.array_equal(obs, got)
    untrained = DQNAgent(DQNConfig.for_task('aod', seed=0), NET, (6, IMAGE, IMAGE), 4)
    for policy in (make_baseline('random', live, 0), QPolicy(untrained.greedy_policy())):
        bag_run, off = selection.rollouts(policy)
        ref = evaluate(live, policy, plans=selection.plans)
        for b, r, went_off in zip(bag_run.episodes, ref.episodes, off):
            if went_off:
                assert not b.success and b.views == r.views[: len(b.views)]
            else:
                assert (b.views, b.actions, b.success) == (r.views, r.actions, r.success)
        assert sum(off) < len(off)
