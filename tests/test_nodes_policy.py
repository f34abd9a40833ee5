"""The policy node driven by messages: the protocol, equivalence with evaluate, faults."""

from __future__ import annotations

from dataclasses import replace
import os
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from bilinear_aod.envs import make_aod_env
from bilinear_aod.envs.baselines import make_baseline
from bilinear_aod.episodes import episode_stats, iter_episodes
from bilinear_aod.evaluate import evaluate
from bilinear_aod.graph.local import LocalGraph
from bilinear_aod.interfaces import messages as m
from bilinear_aod.nodes import (
    DetectorNode,
    DetectorParams,
    EpisodeRecorder,
    PolicyNode,
    PolicyParams,
    RecorderParams,
    RecordingPorts,
    SessionLockedError,
    ViewpointServer,
    ViewpointServerParams,
)
from bilinear_aod.outcome import EpisodeOutcome
from bilinear_aod.scenes.dataset import Dataset
from bilinear_aod.scenes.source import BopSceneSource


def _graph(
    tmp_path: Path, dataset: Dataset, source: BopSceneSource, greedy: Any = None, **params: Any
) -> tuple[LocalGraph, PolicyNode, EpisodeRecorder]:
    graph = LocalGraph()
    graph.add(lambda p: ViewpointServer(ViewpointServerParams(), p, source=source))
    graph.add(lambda p: DetectorNode(DetectorParams(), p, source=source))
    rec = graph.add(lambda p: EpisodeRecorder(RecorderParams(output=str(tmp_path / 'bag')), p))
    settings = {'start_delay_s': 0.0, 'journal': str(tmp_path / 'journal.json'), **params}
    policy = graph.add(lambda p: PolicyNode(PolicyParams(**settings), p, dataset, greedy))
    assert isinstance(policy, PolicyNode) and isinstance(rec, EpisodeRecorder)
    return graph, policy, rec


def _same_episodes(graph_results: list[EpisodeOutcome], records: list[EpisodeOutcome]) -> None:
    """The node's episodes are evaluation's, but for the graph's episode ids."""
    assert [replace(r, episode_id='') for r in graph_results] == records


@pytest.mark.parametrize('behaviour', ['oracle', 'random'])
def test_graph_episodes_equal_in_process_evaluation_episode_by_episode(
    tmp_path: Path, dataset: Dataset, source: BopSceneSource, behaviour: str
) -> None:
    graph, policy, rec = _graph(tmp_path, dataset, source, behaviour=behaviour, split='seen')
    graph.run(until=lambda: policy.finished)
    rec.close()
    env = make_aod_env(dataset, split='seen')
    want = evaluate(env, make_baseline(behaviour, env, 0), seed=0)
    _same_episodes(policy.results, want.episodes)
    summary = policy.summary()
    assert summary['sr'] == pytest.approx(want.sr) and summary['apl'] == pytest.approx(want.apl)
    # the view round trip (image and viewpoint back) is timed apart from the detection's
    view, full = (
        summary['latency_s']['request_to_view'],
        summary['latency_s']['request_to_detection'],
    )
    served = sum(len(r.views) for r in want.episodes)
    assert view['n'] == full['n'] == served
    assert view['p50'] <= full['p50'] and view['p99'] <= full['p99']
    # the process's CPU over the running time: the graph of this test is all in this process
    assert 0 < summary['running_cpu_s'] <= (os.cpu_count() or 1) * summary['running_s'] + 0.05
    episodes = list(iter_episodes(tmp_path / 'bag'))
    assert [e.problems for e in episodes] == [[] for _ in episodes]
    assert all(e.trainable for e in episodes)
    for ep, rec_ in zip(episodes, want.episodes):
        assert replace(ep.result, episode_id='') == rec_ and ep.policy == behaviour
        assert ep.rewards[-1] == (1.0 if rec_.success else -1.0)
    (stats,) = episode_stats(episodes).values()
    assert stats.sr == pytest.approx(want.sr) and stats.apl == pytest.approx(want.apl)


class _RecordingGreedy:
    """A stand-in for GreedyPolicy: fixed Q-values, and every observation it was shown."""

    def __init__(self, n_actions: int, kind: str = 'bilinear') -> None:
        self.q = np.linspace(0.0, 1.0, n_actions, dtype=np.float32)[::-1].copy()
        self.seen: list[np.ndarray] = []
        self.net = type('Net', (), {'config': type('Cfg', (), {'kind': kind})()})()

    def q_values(self, obs: np.ndarray) -> np.ndarray:
        self.seen.append(obs.copy())
        rng = np.random.default_rng(int(obs.sum()))  # depends on the observation only
        return rng.permutation(self.q)


@pytest.mark.parametrize('variant', ['map', 'mop2'])
def test_the_policy_sees_exactly_the_env_observations(
    tmp_path: Path, dataset: Dataset, source: BopSceneSource, variant: str
) -> None:
    env = make_aod_env(dataset, split='unseen', variant=variant)
    greedy = _RecordingGreedy(int(env.action_space.n))
    graph, policy, rec = _graph(
        tmp_path,
        dataset,
        source,
        greedy,
        variant=variant,
        episodes=6,
        schedule='random',
        seed=3,
    )
    graph.run(until=lambda: policy.finished)
    rec.close()
    graph_obs = list(greedy.seen)
    greedy.seen.clear()
    env_obs, acted = [], 0
    for res in policy.results:
        obs, info = env.reset(options={'scene_id': res.scene_id, 'start_view': res.start_view})
        views = []
        for action in res.actions:
            views.append(obs)
            obs, *_ = env.step(action)
        env_obs.append((views, obs))  # the views acted on, and the last one
        acted += len(views)
    assert acted > 6
    # MAP: the decision on a view is prepared while the detector works on it, so the last
    # view of an episode (whose detection ends it) is seen too; MOP2's observation needs the
    # detection's boxes and is built only once it is here
    prepared = variant == 'map'
    assert len(graph_obs) == acted + (len(env_obs) if prepared else 0)
    seen = iter(graph_obs)
    for views, last in env_obs:
        for want in views + ([last] if prepared else []):
            np.testing.assert_array_equal(next(seen), want)
    episodes = list(iter_episodes(tmp_path / 'bag', images=False))
    q = [nv.q_values for ep in episodes for nv in ep.next_views]
    assert len(q) == acted and all(len(v) == env.action_space.n for v in q)


def test_epsilon_noise_changes_actions_and_the_recorded_name(
    tmp_path: Path, dataset: Dataset, source: BopSceneSource
) -> None:
    graph, policy, rec = _graph(tmp_path, dataset, source, behaviour='oracle', epsilon=0.5)
    graph.run(until=lambda: policy.finished)
    rec.close()
    env = make_aod_env(dataset, split='unseen')
    oracle = evaluate(env, make_baseline('oracle', env, 0))
    assert policy.policy_name == 'oracle-eps0.5'
    assert [r.actions for r in policy.results] != [e.actions for e in oracle.episodes]
    assert {e.policy for e in iter_episodes(tmp_path / 'bag', events_only=True)} == {
        'oracle-eps0.5'
    }


def _lone_policy(tmp_path: Path, dataset: Dataset, **params: Any) -> tuple[PolicyNode, Any]:
    ports = RecordingPorts()
    settings = {
        'behaviour': 'random',
        'start_delay_s': 0.0,
        'view_timeout_s': 2.0,
        'journal': str(tmp_path / 'journal.json'),
        'schedule': 'random',
        'episodes': 3,
        **params,
    }
    return PolicyNode(PolicyParams(**settings), ports, dataset), ports


def test_start_waits_for_the_graph_then_starts_anyway(tmp_path: Path, dataset: Dataset) -> None:
    policy, ports = _lone_policy(tmp_path, dataset, startup_timeout_s=5.0)
    ports.matches[('sub', 'detection')] = 0
    policy.tick()
    assert not ports.sent
    ports.time_s = 5.0
    policy.tick()
    assert 'did not appear' in ports.logged('warning')[0]
    start, request = ports.take()
    assert start[0] == 'episode' and start[1].event == m.START
    assert request[0] == 'view_request' and request[1].step == 0
    assert request[1].index == start[1].view_index


def test_a_lost_view_is_requested_once_more_then_the_episode_errors(
    tmp_path: Path, dataset: Dataset
) -> None:
    policy, ports = _lone_policy(tmp_path, dataset)
    policy.tick()
    (_, start), (_, first) = ports.take()
    ports.time_s = 2.5
    policy.tick()
    ((topic, again),) = ports.take()
    assert topic == 'view_request' and (again.episode_id, again.step, again.index) == (
        first.episode_id,
        0,
        first.index,
    )
    ports.time_s = 5.0
    policy.tick()
    (_, error), (_, nxt_start), (_, nxt_request) = ports.take()
    assert error.event == m.ERROR and error.episode_id == start.episode_id
    assert 'asked twice' in error.message
    assert nxt_start.event == m.START and nxt_start.episode_id != start.episode_id
    assert policy.results[0].outcome == 'error'


def test_a_missing_detection_is_named_as_such_not_as_a_missing_view(
    tmp_path: Path, dataset: Dataset, source: BopSceneSource
) -> None:
    """A dead detector: the server's image and viewpoint come, the detection does not; the
    warning and the ERROR say which part was missing (they once said "no view")."""
    clock = {'t': 0.0}
    graph = LocalGraph(monotonic=lambda: clock['t'])
    graph.add(lambda p: ViewpointServer(ViewpointServerParams(), p, source=source))
    settings = {
        'start_delay_s': 0.0,
        'view_timeout_s': 2.0,
        'journal': str(tmp_path / 'journal.json'),
        'episodes': 1,
        'schedule': 'random',
    }
    policy = graph.add(lambda p: PolicyNode(PolicyParams(**settings), p, dataset))
    assert isinstance(policy, PolicyNode)
    while not policy.results and clock['t'] < 60:  # the start waits for the graph, then
        clock['t'] += 0.5  # goes on without the detector; each step times out twice
        graph.run()
    (result,) = policy.results
    assert result.outcome == 'error'
    assert 'no detection (image and viewpoint came) for step 0' in result.message
    assert 'asked twice' in result.message


def test_an_error_from_the_server_ends_the_episode_without_a_second_error(
    tmp_path: Path, dataset: Dataset
) -> None:
    policy, ports = _lone_policy(tmp_path, dataset)
    policy.tick()
    (_, start), (_, request) = ports.take()
    # a forged ERROR: the running episode and step, but it answers no request of the policy
    policy.on_episode(
        m.episode_event(1, m.ERROR, episode_id=start.episode_id, message='viewpoint_server: x')
    )
    assert not ports.sent and policy.running_episode == start.episode_id
    assert policy.summary()['rejected'] == {'ERROR that answers no request of this policy': 1}
    # the server's ERROR carries the request's stamp
    policy.on_episode(
        m.episode_event(
            m.stamp_ns(request),
            m.ERROR,
            episode_id=start.episode_id,
            message='viewpoint_server: x',
        )
    )
    (_, nxt), _ = ports.take()
    assert nxt.event == m.START and policy.results[0].outcome == 'error'


def test_shutdown_mid_episode_publishes_aborted(tmp_path: Path, dataset: Dataset) -> None:
    policy, ports = _lone_policy(tmp_path, dataset)
    policy.tick()
    (_, start), _ = ports.take()
    assert (tmp_path / 'journal.json').is_file()
    policy.close()
    policy.close()
    ((_, aborted),) = ports.take()
    assert aborted.event == m.ABORTED and aborted.episode_id == start.episode_id
    assert not (tmp_path / 'journal.json').exists()


def test_a_restarted_policy_aborts_the_episode_a_dead_session_left_open(
    tmp_path: Path, dataset: Dataset
) -> None:
    dead, ports = _lone_policy(tmp_path, dataset)
    dead.tick()
    (_, start), _ = ports.take()
    with pytest.raises(SessionLockedError, match='another policy process'):
        _lone_policy(tmp_path, dataset)
    # what SIGKILL does: the lock goes with the process, close() never runs
    dead._journal.release()  # noqa: SLF001
    fresh, fresh_ports = _lone_policy(tmp_path, dataset)
    fresh.tick()
    (_, aborted), (_, own_start), _ = fresh_ports.take()
    assert aborted.event == m.ABORTED and aborted.episode_id == start.episode_id
    assert list(aborted.target_ids) == list(start.target_ids) and aborted.policy == 'random'
    assert dead.session in aborted.message and fresh.session in aborted.message
    assert own_start.event == m.START and own_start.episode_id.startswith(fresh.session)


def test_schedules(tmp_path: Path, dataset: Dataset) -> None:
    env = make_aod_env(dataset, split='all')
    starts = sum(env.task(s).start_views().size for s in env.scene_ids)
    policy, _ = _lone_policy(tmp_path, dataset, split='all', schedule='all_starts', episodes=0)
    assert len(policy.schedule) == starts
    assert policy.schedule == sorted(policy.schedule, key=lambda p: (p.scene_id, p.start_view))
    policy.close()
    a, _ = _lone_policy(tmp_path / 'a', dataset, episodes=20, seed=5)
    b, _ = _lone_policy(tmp_path / 'b', dataset, episodes=20, seed=5)
    assert a.schedule == b.schedule and len({p.scene_id for p in a.schedule}) == 1
    with pytest.raises(ValueError, match='not in split'):
        _lone_policy(tmp_path / 'c', dataset, scenes='000001')
