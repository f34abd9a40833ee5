"""Episodes and transitions rebuilt from the graph's topics in a bag."""

from __future__ import annotations

import json
from pathlib import Path
import random

import numpy as np
import pytest

from bilinear_aod.episodes import (
    BagReader,
    EpisodeAssembler,
    episode_stats,
    episode_transitions,
    iter_episodes,
    iter_transitions,
)
from bilinear_aod.episodes.synthetic import fake_image, write_synthetic_bag
from bilinear_aod.interfaces import typestore
from bilinear_aod.interfaces.messages import image_array
from bilinear_aod.outcome import Outcome
from bilinear_aod.scenes.grid import DIRECTIONS, GRID

OUTCOMES = ['success', 'failure', 'error', 'success', 'aborted', 'failure', 'success']
STEPS = [3, 5, 4, 1, 4, 2, 0]


@pytest.fixture(scope='module')
def recorded(tmp_path_factory: pytest.TempPathFactory):
    """Three episodes at a time, receive times jittered by up to 3 message intervals."""
    bag = tmp_path_factory.mktemp('episodes') / 'bag'
    truth = write_synthetic_bag(
        bag,
        OUTCOMES,
        steps=STEPS,
        seed=11,
        interleave=3,
        jitter_ns=3_000_000,
        policies=('bilinear', 'random'),
        chunk_size=16 * 1024,
    )
    return bag, truth


def test_episodes_match_what_was_played(recorded) -> None:
    bag, truth = recorded
    episodes = {e.episode_id: e for e in iter_episodes(bag)}
    assert sorted(episodes) == sorted(t.result.episode_id for t in truth)
    for t in truth:
        e = episodes[t.result.episode_id]
        # scene, targets, start view, outcome, path, actions, length, id and message at once
        assert e.result == t.result
        assert (e.policy, e.rewards) == (t.policy, t.rewards)
        if e.counted:
            assert e.problems == [], e.problems
        for k, view in enumerate(e.views):
            assert view.image.dtype == np.uint8 and view.image.shape == (48, 64, 3)
            np.testing.assert_array_equal(
                view.image, fake_image(view.view_index, k, t.number, (48, 64))
            )
            assert view.detection.step == k and view.viewpoint.step == k


def test_moves_follow_the_grid(recorded) -> None:
    _, truth = recorded
    for t in truth:
        views = t.result.views
        for k, action in enumerate(t.result.actions):
            assert GRID.move(views[k], DIRECTIONS[action]) == views[k + 1]


def test_error_and_aborted_episodes_are_neither_counted_nor_trained(recorded) -> None:
    bag, _ = recorded
    episodes = list(iter_episodes(bag))
    stopped = [e for e in episodes if e.outcome in (Outcome.ERROR, Outcome.ABORTED)]
    assert len(stopped) == 2
    assert not any(e.counted or e.trainable for e in stopped)
    with pytest.raises(ValueError, match='not trainable'):
        episode_transitions(stopped[0])


def test_sr_and_apl_per_policy(recorded) -> None:
    bag, truth = recorded
    stats = episode_stats(iter_episodes(bag, events_only=True))
    for policy in ('bilinear', 'random'):
        mine = [t.result for t in truth if t.policy == policy and t.result.counted]
        wins = [r for r in mine if r.success]
        s = stats[policy]
        assert s.counted == len(mine)
        assert s.sr == pytest.approx(len(wins) / len(mine))
        if wins:
            assert s.apl == pytest.approx(np.mean([r.path_length for r in wins]))
        assert s.apl_all == pytest.approx(np.mean([r.path_length for r in mine]))
    total = sum(sum(s.outcomes.values()) for s in stats.values())
    assert total == len(OUTCOMES)


def test_transitions_chain_views_and_end_where_the_episode_ends(recorded) -> None:
    bag, truth = recorded
    transitions = list(iter_transitions(bag))
    trainable = [t for t in truth if t.result.counted]
    assert len(transitions) == sum(len(t.result.actions) for t in trainable)
    by_episode: dict[str, list] = {}
    for tr in transitions:
        by_episode.setdefault(tr.episode_id, []).append(tr)
    for t in trainable:
        steps = by_episode.get(t.result.episode_id, [])
        assert tuple(s.action for s in steps) == t.result.actions
        assert [s.reward for s in steps] == t.rewards
        for a, b in zip(steps, steps[1:]):
            np.testing.assert_array_equal(a.next_obs, b.obs)
        if steps:
            assert steps[-1].terminated and not steps[-1].truncated
            assert not any(s.terminated or s.truncated for s in steps[:-1])
    first = transitions[0]
    assert first.obs.shape == (3, 64, 64) and first.obs.dtype == np.uint8


def test_failures_can_be_marked_truncated_instead(recorded) -> None:
    bag, _ = recorded
    failed = next(e for e in iter_episodes(bag) if e.outcome == Outcome.FAILURE)
    last = episode_transitions(failed, failure_terminates=False)[-1]
    assert (last.terminated, last.truncated) == (False, True)
    assert last.reward == -1.0


def test_observation_fn_gets_image_detection_and_episode(recorded) -> None:
    bag, _ = recorded
    calls = []

    def observe(image, detection, episode):
        calls.append((detection.step, episode.episode_id))
        return np.array([image[0, 0, 0], detection.view_index], np.int64)

    transitions = list(iter_transitions(bag, observe, policies=['random']))
    assert transitions and all(int(t.obs[0]) == int(t.obs[1]) % 256 for t in transitions)
    assert calls and all(isinstance(step, int) for step, _ in calls)


def test_episodes_are_yielded_as_they_complete(tmp_path: Path) -> None:
    bag = tmp_path / 'bag'
    write_synthetic_bag(bag, ['success'] * 5, steps=3, interleave=1, jitter_ns=1_500_000)
    assembler = EpisodeAssembler()
    done_at = []
    with BagReader(bag) as reader:
        messages = list(reader.messages(assembler.topics))
    for i, message in enumerate(messages):
        done_at.extend((i, e.episode_id) for e in assembler.add(message))
    assert [e for _, e in done_at] == [f'ep{i}' for i in range(5)]
    # Every episode but the last is out before the bag ends, the first well before.
    assert done_at[0][0] < len(messages) // 4
    assert [i for i, _ in done_at][:-1] == sorted(i for i, _ in done_at[:-1])
    assert assembler.finish() == []


def test_a_bag_cut_mid_episode_yields_an_incomplete_one(tmp_path: Path) -> None:
    bag = tmp_path / 'bag'
    write_synthetic_bag(bag, ['success'] * 4, steps=3, interleave=1)
    assembler = EpisodeAssembler()
    with BagReader(bag) as reader:
        messages = list(reader.messages(assembler.topics))
    cut = [m for m in messages if not (m.topic == '/aod/episode' and m.msg.episode_id == 'ep3')]
    cut = [m for m in cut if getattr(m.msg, 'episode_id', '') != 'ep3' or m.msg.step < 2]
    episodes = [e for m in cut for e in assembler.add(m)] + assembler.finish()
    last = next(e for e in episodes if e.episode_id == 'ep3')
    assert last.outcome == Outcome.INCOMPLETE and not last.trainable
    assert any('START' in p for p in last.problems)
    assert all(e.trainable for e in episodes if e.episode_id != 'ep3')


def test_a_missing_image_makes_the_episode_untrainable(tmp_path: Path) -> None:
    bag = tmp_path / 'bag'
    write_synthetic_bag(bag, ['success'], steps=3)
    assembler = EpisodeAssembler(reorder_window_ns=0)
    with BagReader(bag) as reader:
        messages = [m for m in reader.messages(assembler.topics)]
    images = [i for i, m in enumerate(messages) if m.topic == '/aod/image']
    del messages[images[2]]
    episodes = [e for m in messages for e in assembler.add(m)] + assembler.finish()
    (episode,) = episodes
    assert episode.outcome == Outcome.SUCCESS and not episode.trainable
    assert any('no image for step 2' in p for p in episode.problems)


def _image(encoding: str, data: np.ndarray, width: int, height: int, step: int):
    T = typestore().types
    return T['sensor_msgs/msg/Image'](
        header=T['std_msgs/msg/Header'](
            stamp=T['builtin_interfaces/msg/Time'](sec=0, nanosec=0), frame_id=''
        ),
        height=height,
        width=width,
        encoding=encoding,
        is_bigendian=0,
        step=step,
        data=data,
    )


def test_image_array_handles_padding_bgr_and_mono() -> None:
    rgb = np.arange(2 * 3 * 3, dtype=np.uint8).reshape(2, 3, 3)
    padded = np.zeros((2, 12), np.uint8)
    padded[:, :9] = rgb.reshape(2, 9)
    np.testing.assert_array_equal(image_array(_image('rgb8', padded.reshape(-1), 3, 2, 12)), rgb)
    bgr = rgb[:, :, ::-1].copy()
    np.testing.assert_array_equal(image_array(_image('bgr8', bgr.reshape(-1), 3, 2, 9)), rgb)
    mono = np.arange(6, dtype=np.uint8)
    out = image_array(_image('mono8', mono, 3, 2, 3))
    assert out.shape == (2, 3, 3) and (out[..., 0] == out[..., 2]).all()
    with pytest.raises(ValueError, match='16UC1'):
        image_array(_image('16UC1', mono, 3, 1, 6))
    with pytest.raises(ValueError, match='too short'):
        image_array(_image('rgb8', mono, 3, 2, 9))


@pytest.mark.parametrize('namespace', ['/robot1', '/lab/robot2', '/'])
def test_episodes_are_read_under_the_namespace_the_bag_was_recorded_in(tmp_path, namespace):
    from bilinear_aod.episodes import bag_namespace, iter_transitions
    from bilinear_aod.episodes.reader import BagReader

    truth = write_synthetic_bag(
        tmp_path / 'bag', ['success', 'failure', 'success'], namespace=namespace
    )
    with BagReader(tmp_path / 'bag') as bag:
        assert bag_namespace(bag) == namespace
    got = list(iter_episodes(tmp_path / 'bag'))
    assert [e.result for e in got] == [t.result for t in truth]
    assert len(list(iter_transitions(tmp_path / 'bag'))) == sum(
        t.result.path_length for t in truth
    )
    # the old default, named explicitly, finds nothing there
    assert list(iter_episodes(tmp_path / 'bag', namespace='/aod')) == []


def test_a_bag_of_two_namespaces_must_be_told_which(tmp_path):
    from bilinear_aod.episodes import AmbiguousNamespaceError
    from bilinear_aod.episodes.synthetic import synthetic_episode
    from bilinear_aod.episodes.writer import BagWriter

    rng = random.Random(0)
    with BagWriter(tmp_path / 'bag') as bag:
        for number, ns in enumerate(('/robot1', '/robot2')):
            ep = synthetic_episode(number, 10**18 + number * 10**9, rng=rng, namespace=ns)
            for topic, msg, t in ep.messages:
                bag.write(topic, msg, t)
    with pytest.raises(AmbiguousNamespaceError, match='/robot1, /robot2'):
        list(iter_episodes(tmp_path / 'bag'))
    assert [e.episode_id for e in iter_episodes(tmp_path / 'bag', namespace='/robot2')] == ['ep1']


def test_bag_info_reads_a_bag_of_another_namespace(tmp_path, capsys):
    from bilinear_aod.cli import main

    write_synthetic_bag(tmp_path / 'bag', ['success', 'failure'], namespace='/robot1')
    assert main(['bag', 'info', str(tmp_path / 'bag'), '--json']) == 0
    info = json.loads(capsys.readouterr().out)
    assert info['episodes']['total'] == 2 and info['episodes']['success'] == 1
    assert main(['bag', 'info', str(tmp_path / 'bag'), '--namespace', '/aod', '--json']) == 0
    assert json.loads(capsys.readouterr().out)['episodes']['total'] == 0


def test_an_error_the_episode_went_on_after_is_not_its_end(tmp_path):
    """A forged ERROR (or another node's) in the middle of an episode: the policy ignored it
    and went on, so the bag's account must too; bag check names it."""
    from bilinear_aod.episodes import check_bag
    from bilinear_aod.episodes.synthetic import synthetic_episode
    from bilinear_aod.episodes.writer import BagWriter
    from bilinear_aod.interfaces import messages

    ep = synthetic_episode(0, 10**18, rng=random.Random(0), outcome='success', steps=4)
    _, _, t_mid = ep.messages[len(ep.messages) // 2]
    forged = messages.episode_event(
        t_mid, messages.ERROR, episode_id=ep.result.episode_id, step=1, message='forged'
    )
    with BagWriter(tmp_path / 'bag') as bag:
        for topic, msg, t in sorted(
            [*ep.messages, ('/aod/episode', forged, t_mid)], key=lambda r: r[2]
        ):
            bag.write(topic, msg, t)
    (got,) = list(iter_episodes(tmp_path / 'bag'))
    assert got.result == ep.result and got.success and got.problems == []
    assert len(got.ignored_events) == 1 and 'forged' in got.ignored_events[0]
    report = check_bag(tmp_path / 'bag')
    assert report.ok
    assert [p.kind for p in report.problems if p.kind == 'foreign'] == ['foreign']


def test_an_error_that_ends_an_episode_still_ends_it(tmp_path):
    truth = write_synthetic_bag(tmp_path / 'bag', ['error', 'success'])
    got = {e.episode_id: e for e in iter_episodes(tmp_path / 'bag')}
    assert got[truth[0].result.episode_id].outcome == Outcome.ERROR
    assert got[truth[1].result.episode_id].success
