"""Run the four node processes to a recorded episode bag: demo, replay and collect.

:func:`run_graph` is the one code path: it starts the episode recorder, the viewpoint server,
the detector stub and the policy as ``bilinear-aod node`` processes on one DDS domain
(:class:`~bilinear_aod.graph.launch.GraphLauncher`), waits for the policy's schedule to end,
stops them in order and reports; with ``compose`` the server, the detector and the policy
share one process (a :class:`~bilinear_aod.graph.runner.ComponentContainer`). ``bilinear-aod
demo`` runs it on a dataset folder;

- :func:`replay` runs it with every node on a *scene bag* (``source=bag``: no BOP folder),
  one episode from every start view of the bag's scenes, and compares the episodes the bag
  rebuilds with in-process :func:`bilinear_aod.evaluate.evaluate` on the same scenes,
  episode by episode;
- :func:`collect` runs it with the policy's seeded ``random`` schedule to record behaviour
  bags (random, oracle or a checkpoint, optionally epsilon-noisy) for offline training.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from datetime import datetime
import json
import os
from pathlib import Path
import time
from typing import Any

from bilinear_aod.envs import AODEnv
from bilinear_aod.envs.baselines import QPolicy, make_baseline
from bilinear_aod.episodes import Episode, check_bag, episode_stats, iter_episodes
from bilinear_aod.episodes.scene_bag import SceneBagDataset
from bilinear_aod.evaluate import EvalResult, evaluate
from bilinear_aod.graph.errors import GraphError
from bilinear_aod.graph.launch import GraphLauncher, free_domain, graph_running
from bilinear_aod.interfaces import NAMESPACE
from bilinear_aod.nodes.errors import MissingCheckpointError
from bilinear_aod.nodes.policy import SHIPPED_CHECKPOINT
from bilinear_aod.outcome import EpisodeOutcome
from bilinear_aod.task import TaskConfig

__all__ = [
    'GraphRun',
    'GraphRunError',
    'collect',
    'compare_episodes',
    'layout',
    'new_bag_path',
    'replay',
    'run_graph',
]


class GraphRunError(GraphError):
    """A node of the graph failed, or the run cannot start as asked."""


@dataclass
class GraphRun:
    """What :func:`run_graph` did."""

    bag: Path
    """The episode bag recorded."""
    logs: Path
    """The node logs and parameter files (``<bag>-logs``)."""
    domain: int
    """The DDS domain the nodes ran on."""
    seconds: float
    """Wall time from the first node start to the last node stop."""
    policy_summary: dict[str, Any]
    """The policy's own summary (SR, APL, every episode, step latencies)."""


def new_bag_path(folder: Path, prefix: str) -> Path:
    """``<folder>/<prefix>-<local time>`` where neither it nor its ``-logs`` folder exists.

    :param folder: the parent folder.
    :param prefix: the name's prefix (``demo``, ``replay``, ``collect``).
    :return: the path.
    """
    stamp = datetime.now().strftime('%Y%m%d-%H%M%S')
    bag = folder / f'{prefix}-{stamp}'
    n = 1
    while bag.exists() or bag.with_name(bag.name + '-logs').exists():
        n += 1
        bag = folder / f'{prefix}-{stamp}-{n}'
    return bag


def _domain(domain: int | None, namespace: str) -> int:
    """The run's domain: the one given, else ``ROS_DOMAIN_ID``, else a free private one.

    A domain that was pinned (given or set) must not carry another graph under the same
    namespace: the two runs would answer each other's requests and record each other's
    episodes.
    """
    pinned = domain
    env_domain = os.environ.get('ROS_DOMAIN_ID', '').strip()
    if pinned is None and env_domain:
        pinned = int(env_domain)
    if pinned is None:
        return free_domain()
    if graph_running(pinned, namespace):
        raise GraphRunError(
            f'another graph is running on DDS domain {pinned} under {namespace} (a writer of '
            f'{namespace.rstrip("/")}/episode was seen): two runs on one domain and namespace '
            'would mix their episodes. Run this one under its own namespace (--namespace '
            f'{namespace.rstrip("/")}_2), on another domain (ROS_DOMAIN_ID), or unset '
            'ROS_DOMAIN_ID to let it pick a free one'
        )
    return pinned


def run_graph(
    bag: Path,
    *,
    scenes: Mapping[str, Any],
    policy: Mapping[str, Any],
    domain: int | None = None,
    logs: Path | None = None,
    say: Callable[[str], None] | None = None,
    running: str = '',
    namespace: str = NAMESPACE,
    compose: bool = False,
) -> GraphRun:
    """Run the four nodes until the policy's schedule is done; record the bag.

    :param bag: the episode bag to record (must not exist).
    :param scenes: parameters of the viewpoint server and the detector (``data``, or
        ``source`` and ``scene_bag``); the policy gets them too, under its own.
    :param policy: the policy's parameters; ``exit_when_done``, ``journal`` and
        ``summary_file`` are set here.
    :param domain: the DDS domain; default ``ROS_DOMAIN_ID``, else a free private one. A
        pinned domain (given, or ``ROS_DOMAIN_ID``) where a graph already runs under
        ``namespace`` is refused.
    :param logs: folder for node logs and parameter files; default ``<bag>-logs``.
    :param say: progress lines go here (``None``: nowhere).
    :param running: the line said once the nodes are started.
    :param namespace: the graph's namespace: every node and topic under it (``/robot1``:
        ``/robot1/image``...), recorded as such.
    :param compose: run the viewpoint server, the detector and the policy in one process
        with intra-process delivery (:class:`~bilinear_aod.graph.runner.ComponentContainer`;
        the recorder in its own, still over DDS); default: four processes.
    :return: what was run.
    :raises GraphRunError: when the bag exists, the pinned domain carries another graph under
        the namespace, or a node exits with an error.
    :raises KeyboardInterrupt: on Ctrl-C (every process stopped first).
    """

    tell = say or (lambda _text: None)
    if bag.exists():
        raise GraphRunError(f'{bag} exists; choose another output folder')
    logs = logs or bag.with_name(bag.name + '-logs')
    dom = _domain(domain, namespace)
    summary_file = logs / 'policy_summary.json'
    policy_params = {
        **scenes,
        'require_recorder': True,  # no episode runs while nothing records it
        **policy,
        'exit_when_done': True,
        'journal': str((logs / 'policy_journal.json').resolve()),
        'summary_file': str(summary_file.resolve()),
    }
    tell(f'domain {dom}; bag {bag}; node logs {logs}/')
    started = time.monotonic()
    with GraphLauncher(dom, logs, namespace=namespace) as graph:
        graph.start('recorder', {'output': str(bag.resolve())})
        nodes = {
            'viewpoint-server': {k: v for k, v in scenes.items() if k in _SERVER},
            'detector': dict(scenes),
            # in one thread with the detector, a decision ahead overlaps nothing
            'policy': {'decide_early': False, **policy_params} if compose else policy_params,
        }
        if compose:
            graph.compose(nodes)
        else:
            for kind, params in nodes.items():
                graph.start(kind, params)
        if running:
            tell(running)
        while graph.wait('policy', 0.5) is None:
            policy_proc = graph.nodes['policy'].proc
            dead = [n for n in graph.nodes.values() if n.proc is not policy_proc and not n.alive()]
            if dead:
                graph.stop()
                raise GraphRunError(
                    f'node {dead[0].name} exited with status {dead[0].proc.returncode}; its '
                    f'log ({dead[0].log_path}) ends with:\n{dead[0].log()[-1500:]}'
                )
        status = graph.stop()
    elapsed = time.monotonic() - started
    failed = {k: v for k, v in status.items() if v != 0}
    if failed:
        name = next(iter(failed))
        raise GraphRunError(
            f'node {name} exited with status {failed[name]}; see {logs / (name + ".log")}:\n'
            f'{graph.nodes[name].log()[-1500:]}'
        )
    summary = json.loads(summary_file.read_text(encoding='utf-8'))
    return GraphRun(bag, logs, dom, elapsed, summary)


_SERVER = ('source', 'data', 'scene_bag', 'frame_id')


def layout(compose: bool) -> str:
    """How the nodes run, in words, for progress lines: ``four processes`` or ``two ...``."""
    return 'two processes (server, detector and policy in one)' if compose else 'four processes'


"""The parameters of ``scenes`` the viewpoint server takes."""


def _say(quiet: bool) -> Callable[[str], None]:
    return (lambda _text: None) if quiet else (lambda text: print(text, flush=True))


def _checkpoint_path(behaviour: str, checkpoint: Path | None) -> Path | None:

    if behaviour != 'checkpoint':
        return None
    ckpt = checkpoint or SHIPPED_CHECKPOINT
    if not (ckpt / 'checkpoint.pt').is_file() and not ckpt.is_file():
        raise GraphRunError(str(MissingCheckpointError(ckpt)))
    return ckpt


def compare_episodes(
    graph_episodes: Sequence[Episode], in_process: Sequence[EpisodeOutcome]
) -> list[dict[str, Any]]:
    """Where the episodes rebuilt from a bag differ from in-process evaluation.

    Two episodes agree when their :class:`~bilinear_aod.outcome.EpisodeOutcome` do, but for
    the graph's episode id and message (an in-process episode has neither).

    :param graph_episodes: episodes rebuilt from the bag, in schedule order.
    :param in_process: the episodes of :func:`bilinear_aod.evaluate.evaluate`, in the same
        order.
    :return: one entry per differing episode (empty when they all agree).
    """
    out = []
    if len(graph_episodes) != len(in_process):
        out.append(
            {'problem': f'{len(graph_episodes)} episodes in the bag, {len(in_process)} in process'}
        )
    for k, (episode, want) in enumerate(zip(graph_episodes, in_process)):
        got = episode.result
        if replace(got, episode_id='', message='') != want or not got.counted:
            out.append(
                {
                    'episode': k,
                    'episode_id': got.episode_id,
                    'graph': {'outcome': str(got.outcome), 'views': list(got.views)},
                    'in_process': {'success': want.success, 'views': list(want.views)},
                }
            )
    return out


def replay(
    scene_bag: Path,
    *,
    behaviour: str = 'checkpoint',
    checkpoint: Path | None = None,
    epsilon: float = 0.0,
    seed: int = 0,
    split: str = 'all',
    scenes: Sequence[str] = (),
    episodes: int = 0,
    out: Path | None = None,
    bags: Path = Path('bags'),
    compare: bool = True,
    domain: int | None = None,
    quiet: bool = False,
    namespace: str = NAMESPACE,
    compose: bool = False,
) -> dict[str, Any]:
    """Evaluate a policy through the four node processes on the scenes of a scene bag.

    One episode from every start view (``all_starts``) of every chosen scene; the server,
    the detector and the policy read the scene bag only (``source=bag``).

    :param scene_bag: the scene bag (made by ``bilinear-aod scenes to-bag``).
    :param behaviour: ``checkpoint``, ``oracle`` or ``random``.
    :param checkpoint: the run folder for ``checkpoint`` (default: the shipped one).
    :param epsilon: epsilon-noise of the behaviour (0: none; no in-process comparison).
    :param seed: seeds the random and epsilon choices per episode, as ``evaluate`` does.
    :param split: ``seen``, ``unseen`` or ``all`` of the bag's scenes.
    :param scenes: only these scene ids.
    :param episodes: only the first this many episodes (0: all).
    :param out: the episode bag to record; default ``<bags>/replay-<time>``.
    :param bags: the folder of the default ``out``.
    :param compare: also evaluate in-process on the scene bag's scenes and compare.
    :param domain: the DDS domain (default: ``ROS_DOMAIN_ID`` or a free one).
    :param quiet: no progress output.
    :param namespace: the graph's namespace (see :func:`run_graph`).
    :param compose: three nodes in one process (see :func:`run_graph`).
    :return: the report (what ``--json`` prints).
    :raises GraphRunError: for a missing checkpoint or a failed node.
    :raises SceneBagError: for a scene bag without ground truth.
    """

    tell = _say(quiet)
    ckpt = _checkpoint_path(behaviour, checkpoint)
    truth = SceneBagDataset(scene_bag, images=compare and not epsilon)
    ids = truth.scene_ids if split == 'all' else list(truth.splits[split])
    if scenes:
        unknown = [s for s in scenes if s not in ids]
        if unknown:
            raise GraphRunError(
                f'scenes {unknown} are not among the {split} scenes of {scene_bag}: {ids}'
            )
        ids = sorted(scenes)  # the schedule's order, and evaluate's
    if not ids:
        raise GraphRunError(f'{scene_bag} holds no {split} scene; it has {truth.splits}')
    bag = out or new_bag_path(bags, 'replay')
    scene_params = {'source': 'bag', 'scene_bag': str(scene_bag.resolve())}
    policy: dict[str, Any] = {
        'behaviour': behaviour,
        'epsilon': float(epsilon),
        'seed': int(seed),
        'split': split,
        'scenes': ','.join(ids) if scenes else '',
        'schedule': 'all_starts',
        'episodes': int(episodes),
    }
    if ckpt is not None:
        policy['checkpoint'] = str(ckpt.resolve())
    run = run_graph(
        bag,
        scenes=scene_params,
        policy=policy,
        domain=domain,
        say=tell,
        running=f'replaying {behaviour} on {len(ids)} scenes of {scene_bag} over '
        f'{layout(compose)} ...',
        namespace=namespace,
        compose=compose,
    )
    got = sorted(iter_episodes(bag, images=False, namespace=namespace), key=lambda e: e.episode_id)
    stats = episode_stats(got)
    report: dict[str, Any] = {
        'scene_bag': str(scene_bag),
        'scenes': ids,
        'split': split,
        'behaviour': behaviour,
        'checkpoint': str(ckpt) if ckpt is not None else None,
        'epsilon': epsilon,
        'seed': seed,
        'domain': run.domain,
        'bag': str(bag),
        'logs': str(run.logs),
        'bag_ok': check_bag(bag).ok,
        'seconds': run.seconds,
        'graph': [{**s.to_dict(), 'split': split, 'where': 'graph (bag)'} for s in stats.values()],
        'policy_summary': {
            k: run.policy_summary[k]
            for k in ('policy', 'episodes', 'sr', 'apl', 'running_s', 'running_cpu_s', 'latency_s')
        },
    }
    if compare and not epsilon:
        result = _in_process(truth, ids, behaviour, ckpt, seed, run.policy_summary)
        records = result.episodes[:episodes] if episodes else result.episodes
        result = EvalResult(result.policy, split, result.variant, list(records))
        report['in_process'] = {**result.summary(), 'where': 'in-process (scene bag)'}
        report['mismatches'] = compare_episodes(got, records)
        report['agree'] = not report['mismatches']
        report['baselines'] = _baselines(
            truth, ids, split, seed, run.policy_summary, behaviour, episodes
        )
    return report


def _env(truth: Any, ids: Sequence[str], variant: str, image_size: int) -> Any:

    scenes = [truth.scene(s) for s in ids]
    return AODEnv(
        scenes,
        {s: truth.targets(s) for s in ids},
        TaskConfig(variant=variant),
        image_size=image_size,
    )


def _in_process(
    truth: Any,
    ids: Sequence[str],
    behaviour: str,
    ckpt: Path | None,
    seed: int,
    summary: Mapping[str, Any],
) -> Any:

    variant = str(summary.get('variant') or 'map')
    if behaviour == 'checkpoint':
        import torch

        from bilinear_aod.agents.checkpoint import aod_policy_spec, load_policy

        torch.set_num_threads(1)
        assert ckpt is not None
        env = _env(truth, ids, variant, aod_policy_spec(ckpt, variant).image_size)
        greedy = load_policy(ckpt)
        return evaluate(env, QPolicy(greedy), seed=seed)
    env = _env(truth, ids, variant, 64)
    return evaluate(env, make_baseline(behaviour, env, seed), seed=seed)


def _baselines(
    truth: Any,
    ids: Sequence[str],
    split: str,
    seed: int,
    summary: Mapping[str, Any],
    behaviour: str,
    episodes: int = 0,
) -> list[dict[str, Any]]:

    env = _env(truth, ids, str(summary.get('variant') or 'map'), 64)
    rows = []
    for name in ('oracle', 'random'):
        if name == behaviour:  # already the in-process row
            continue
        result = evaluate(env, make_baseline(name, env, seed), split=split, seed=seed)
        if episodes:
            result = EvalResult(result.policy, split, result.variant, result.episodes[:episodes])
        rows.append({**result.summary(), 'where': 'in-process (scene bag)'})
    return rows


def collect(
    *,
    behaviour: str,
    episodes: int,
    data: Path | None = None,
    scene_bag: Path | None = None,
    checkpoint: Path | None = None,
    epsilon: float = 0.0,
    split: str = 'seen',
    scenes: Sequence[str] = (),
    variant: str = 'map',
    seed: int = 0,
    out: Path | None = None,
    bags: Path = Path('bags'),
    domain: int | None = None,
    quiet: bool = False,
    namespace: str = NAMESPACE,
    compose: bool = False,
) -> dict[str, Any]:
    """Record behaviour episodes through the four node processes (seeded random schedule).

    :param behaviour: ``random``, ``oracle`` or ``checkpoint``.
    :param episodes: how many episodes (random (scene, start view) draws of the split).
    :param data: the dataset folder (or give ``scene_bag``).
    :param scene_bag: a scene bag instead of ``data``.
    :param checkpoint: the run folder for ``checkpoint``.
    :param epsilon: probability of a uniformly random action instead of the behaviour's.
    :param split: ``seen``, ``unseen`` or ``all``.
    :param scenes: only these scene ids of the split.
    :param variant: task variant of ``random`` and ``oracle`` (a checkpoint has its own).
    :param seed: seeds the schedule and, per episode, the random and epsilon choices.
    :param out: the episode bag to record; default ``<bags>/collect-<time>``.
    :param bags: the folder of the default ``out``.
    :param domain: the DDS domain.
    :param quiet: no progress output.
    :param namespace: the graph's namespace (see :func:`run_graph`).
    :param compose: three nodes in one process (see :func:`run_graph`).
    :return: the report (what ``--json`` prints).
    :raises GraphRunError: for a missing checkpoint, bad settings or a failed node.
    """

    if episodes < 1:
        raise GraphRunError(f'episodes must be >= 1, got {episodes}')
    if (data is None) == (scene_bag is None):
        raise GraphRunError('give the scenes as a dataset folder or a scene bag (one of them)')
    ckpt = _checkpoint_path(behaviour, checkpoint)
    if scene_bag is not None:
        scene_params: dict[str, Any] = {'source': 'bag', 'scene_bag': str(scene_bag.resolve())}
    else:
        assert data is not None
        scene_params = {'data': str(data.resolve())}
    bag = out or new_bag_path(bags, 'collect')
    policy: dict[str, Any] = {
        'behaviour': behaviour,
        'epsilon': float(epsilon),
        'seed': int(seed),
        'split': split,
        'scenes': ','.join(scenes),
        'schedule': 'random',
        'episodes': int(episodes),
    }
    if ckpt is not None:
        policy['checkpoint'] = str(ckpt.resolve())
    else:
        policy['variant'] = variant
    run = run_graph(
        bag,
        scenes=scene_params,
        policy=policy,
        domain=domain,
        say=_say(quiet),
        running=f'collecting {episodes} episodes of {behaviour}'
        + (f' (epsilon {epsilon:g})' if epsilon else '')
        + f' on the {split} scenes over {layout(compose)} ...',
        namespace=namespace,
        compose=compose,
    )
    eps = list(iter_episodes(bag, images=False, namespace=namespace))
    stats = episode_stats(eps)
    return {
        'behaviour': behaviour,
        'policy': run.policy_summary.get('policy'),
        'epsilon': epsilon,
        'checkpoint': str(ckpt) if ckpt is not None else None,
        'scenes_from': str(scene_bag if scene_bag is not None else data),
        'split': split,
        'seed': seed,
        'episodes': episodes,
        'trainable': sum(e.trainable for e in eps),
        'transitions': sum(len(e.actions) for e in eps if e.trainable),
        'domain': run.domain,
        'bag': str(bag),
        'logs': str(run.logs),
        'bag_ok': check_bag(bag).ok,
        'seconds': run.seconds,
        'graph': [{**s.to_dict(), 'split': split} for s in stats.values()],
    }
